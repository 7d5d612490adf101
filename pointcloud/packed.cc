#include "pointcloud/packed.h"

#include <zstd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "pointcloud/preprocess.h"

namespace hitpr::pointcloud {

namespace {

constexpr char kSourceMagic[4] = {'H', 'P', 'M', '2'};
constexpr char kGeometryMagic[4] = {'H', 'P', 'G', '3'};
constexpr std::size_t kSourceHeader = 20;
constexpr std::size_t kGeometryHeader = 16;
constexpr int kZstdLevel = 9;  // 24 KB of planes in about a millisecond
using Point = std::array<int16_t, 3>;

PointCloud Dequantized(const std::vector<Point>& points, float q) {
  std::vector<float> xyz(3 * points.size());
  for (std::size_t i = 0; i < points.size(); ++i)
    for (int a = 0; a < 3; ++a) xyz[3 * i + a] = static_cast<float>(points[i][a]) * q;
  return PointCloud(std::move(xyz));
}

// `prefix`, then the three planes (dx, dy, z), each its low bytes then its high bytes, in one
// zstd frame.
std::string Compress(const std::vector<Point>& points, const std::string& prefix = "") {
  const std::size_t n = points.size();
  std::string planes(6 * n, '\0');
  auto put = [&](int plane, std::size_t i, uint16_t v) {
    planes[2 * plane * n + i] = static_cast<char>(v & 0xff);
    planes[2 * plane * n + n + i] = static_cast<char>(v >> 8);
  };
  Point prev{0, 0, 0};
  for (std::size_t i = 0; i < n; ++i) {
    const Point& p = points[i];
    const bool same_x = i > 0 && p[0] == prev[0];
    put(0, i, static_cast<uint16_t>(p[0] - prev[0]));
    put(1, i, static_cast<uint16_t>(same_x ? p[1] - prev[1] : p[1]));
    put(2, i, static_cast<uint16_t>(p[2]));
    prev = p;
  }
  planes.insert(0, prefix);
  std::string out(ZSTD_compressBound(planes.size()), '\0');
  const std::size_t size =
      ZSTD_compress(out.data(), out.size(), planes.data(), planes.size(), kZstdLevel);
  out.resize(ZSTD_isError(size) ? 0 : size);
  return out;
}

// The inverse of Compress, with `prefix_bytes` of prefix (into *prefix); `sorted`: the points
// must come in ascending order.
absl::StatusOr<std::vector<Point>> Decompress(absl::string_view block, std::size_t n,
                                              absl::string_view what, std::size_t prefix_bytes = 0,
                                              std::string* prefix = nullptr, bool sorted = true) {
  const unsigned long long content = ZSTD_getFrameContentSize(block.data(), block.size());
  if (content != prefix_bytes + 6 * n) {
    return absl::DataLossError(
        absl::StrCat(what, ": the compressed block holds ",
                     content == ZSTD_CONTENTSIZE_ERROR     ? "no zstd frame"
                     : content == ZSTD_CONTENTSIZE_UNKNOWN ? "a frame of unknown size"
                                                           : absl::StrCat(content, " bytes"),
                     "; expected ", prefix_bytes + 6 * n, " for ", n, " points"));
  }
  std::string planes(prefix_bytes + 6 * n, '\0');
  const std::size_t got = ZSTD_decompress(planes.data(), planes.size(), block.data(), block.size());
  if (ZSTD_isError(got) || got != planes.size()) {
    return absl::DataLossError(absl::StrCat(what, ": the compressed block does not decompress (",
                                            ZSTD_isError(got) ? ZSTD_getErrorName(got) : "short",
                                            ")"));
  }
  if (prefix) *prefix = planes.substr(0, prefix_bytes);
  const char* base = planes.data() + prefix_bytes;
  auto get = [&](int plane, std::size_t i) {
    return static_cast<uint16_t>(static_cast<uint8_t>(base[2 * plane * n + i]) |
                                 (static_cast<uint8_t>(base[2 * plane * n + n + i]) << 8));
  };
  std::vector<Point> points(n);
  Point prev{0, 0, 0};
  for (std::size_t i = 0; i < n; ++i) {
    Point p;
    p[0] = static_cast<int16_t>(static_cast<uint16_t>(prev[0] + get(0, i)));
    const bool same_x = i > 0 && p[0] == prev[0];
    p[1] = static_cast<int16_t>(same_x ? static_cast<uint16_t>(prev[1] + get(1, i)) : get(1, i));
    p[2] = static_cast<int16_t>(get(2, i));
    if (sorted && i > 0 && p < prev) {
      return absl::DataLossError(absl::StrCat(what, ": point ", i, " comes before point ", i - 1,
                                              "; expected the points sorted by x, then y, then z"));
    }
    points[i] = p;
    prev = p;
  }
  return points;
}

template <typename T>
void Put(std::string& out, std::size_t at, T v) {
  std::memcpy(out.data() + at, &v, sizeof(v));
}
template <typename T>
T Get(absl::string_view bytes, std::size_t at) {
  T v;
  std::memcpy(&v, bytes.data() + at, sizeof(v));
  return v;
}

bool HasMagic(absl::string_view bytes, const char magic[4]) {
  return bytes.size() >= 4 && std::memcmp(bytes.data(), magic, 4) == 0;
}

}  // namespace

namespace {

// Lossless: each axis's distinct float values (by bit pattern) in a table, each point three
// indices into them. Sorted by those indices, the points pack as the geometry's do; the order a
// source was in comes back when it is the order ResampleToN gives the distinct points (what
// every pipeline's resampling gives), else the points are kept in their order.
struct Tables {
  std::array<std::vector<uint32_t>, 3> values;  // float bits, ascending by value then bits
  std::vector<std::array<uint16_t, 3>> index;   // per point
};

bool FloatBefore(uint32_t a, uint32_t b) {
  float fa, fb;
  std::memcpy(&fa, &a, 4);
  std::memcpy(&fb, &b, 4);
  return fa < fb || (fa == fb && a < b);
}

Tables MakeTables(const PointCloud& cloud) {
  Tables t;
  const std::size_t n = cloud.size();
  std::vector<uint32_t> bits(3 * n);
  std::memcpy(bits.data(), cloud.xyz().data(), 3 * n * sizeof(float));
  for (int a = 0; a < 3; ++a) {
    std::vector<uint32_t>& v = t.values[a];
    for (std::size_t i = 0; i < n; ++i) v.push_back(bits[3 * i + a]);
    std::sort(v.begin(), v.end(), FloatBefore);
    v.erase(std::unique(v.begin(), v.end()), v.end());
  }
  t.index.resize(n);
  for (std::size_t i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) {
      const std::vector<uint32_t>& v = t.values[a];
      t.index[i][a] = static_cast<uint16_t>(
          std::lower_bound(v.begin(), v.end(), bits[3 * i + a], FloatBefore) - v.begin());
    }
  return t;
}

PointCloud FromTables(const Tables& t, const std::vector<std::array<uint16_t, 3>>& index) {
  std::vector<float> xyz(3 * index.size());
  for (std::size_t i = 0; i < index.size(); ++i)
    for (int a = 0; a < 3; ++a) std::memcpy(&xyz[3 * i + a], &t.values[a][index[i][a]], 4);
  return PointCloud(std::move(xyz));
}

bool SameBits(const PointCloud& a, const PointCloud& b) {
  return a.size() == b.size() &&
         std::memcmp(a.xyz().data(), b.xyz().data(), a.xyz().size() * sizeof(float)) == 0;
}

// The order ResampleToN gives the distinct points of `sorted` (points sorted, repeats adjacent).
PointCloud ResampledOrder(const PointCloud& sorted) {
  PointCloud distinct;
  for (std::size_t i = 0; i < sorted.size(); ++i) {
    if (i > 0 && std::memcmp(sorted.point(i), sorted.point(i - 1), 12) == 0) continue;
    distinct.AddFrom(sorted, i);
  }
  return ResampleToN(distinct, sorted.size());
}

// A decoded source: finite values, its order back (flag bit 1), its flag bit 0.
absl::StatusOr<ModelSource> Finished(PointCloud cloud, uint32_t flags, absl::string_view what) {
  for (float v : cloud.xyz()) {
    if (!std::isfinite(v)) {
      return absl::DataLossError(absl::StrCat(what, ": a non-finite coordinate"));
    }
  }
  ModelSource out;
  out.cloud = (flags & 2u) ? ResampledOrder(cloud) : std::move(cloud);
  out.normalized = flags & 1u;
  return out;
}

}  // namespace

std::string PackModelSource(const PointCloud& cloud_in, bool normalized) {
  const PointCloud cloud(std::vector<float>(cloud_in.xyz().begin(), cloud_in.xyz().end()));
  Tables t = MakeTables(cloud);
  const std::size_t n = cloud.size();
  std::vector<std::array<uint16_t, 3>> order = t.index;
  std::sort(order.begin(), order.end());
  // Sorted when the resampling's order can be had back from the sorted points.
  const bool derived = SameBits(ResampledOrder(FromTables(t, order)), cloud);
  if (!derived) order = t.index;
  std::vector<Point> points(n);
  for (std::size_t i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) points[i][a] = static_cast<int16_t>(order[i][a]);
  // The block: the three tables' sizes and values, then the planes (Compress's layout).
  std::string tables;
  for (int a = 0; a < 3; ++a) {
    const uint32_t size = static_cast<uint32_t>(t.values[a].size());
    tables.append(reinterpret_cast<const char*>(&size), 4);
    tables.append(reinterpret_cast<const char*>(t.values[a].data()), 4 * t.values[a].size());
  }
  std::string block = Compress(points, tables);
  uint32_t flags = (normalized ? 1u : 0u) | (derived ? 2u : 0u);
  // Mostly distinct values (voxel centroids, raw clouds): the floats themselves, each of their
  // bytes a plane, when that is smaller.
  if (tables.size() > 3 * n) {
    const PointCloud stored = FromTables(t, order);
    std::string planes(12 * n, '\0');
    const auto* bytes = reinterpret_cast<const unsigned char*>(stored.xyz().data());
    for (std::size_t k = 0; k < 3 * n; ++k)
      for (int b = 0; b < 4; ++b) planes[b * 3 * n + k] = static_cast<char>(bytes[4 * k + b]);
    std::string raw(ZSTD_compressBound(planes.size()), '\0');
    const std::size_t size =
        ZSTD_compress(raw.data(), raw.size(), planes.data(), planes.size(), kZstdLevel);
    if (!ZSTD_isError(size) && size < block.size()) {
      raw.resize(size);
      block = std::move(raw);
      tables.clear();
      flags |= 4u;
    }
  }
  std::string out(kSourceHeader, '\0');
  std::memcpy(out.data(), kSourceMagic, 4);
  Put(out, 4, static_cast<uint32_t>(n));
  Put(out, 8, flags);
  Put(out, 12, static_cast<uint32_t>(tables.size()));
  Put(out, 16, static_cast<uint32_t>(block.size()));
  return out + block;
}

absl::StatusOr<ModelSource> UnpackModelSource(absl::string_view bytes, absl::string_view what) {
  if (!HasMagic(bytes, kSourceMagic)) return DecodeModelSource(bytes, what);
  if (bytes.size() < kSourceHeader) {
    return absl::DataLossError(absl::StrCat(what, ": ", bytes.size(),
                                            " bytes; an HPM2 model source has a 20-byte header"));
  }
  const uint32_t n = Get<uint32_t>(bytes, 4), flags = Get<uint32_t>(bytes, 8);
  const uint32_t table_bytes = Get<uint32_t>(bytes, 12), block = Get<uint32_t>(bytes, 16);
  if (n == 0 || n > kMaxSourcePoints) {
    return absl::DataLossError(
        absl::StrCat(what, ": ", n, " points; expected 1..", kMaxSourcePoints));
  }
  if (flags > 7) {
    return absl::DataLossError(absl::StrCat(what, ": flags ", flags, "; expected 0..7"));
  }
  if (bytes.size() != kSourceHeader + std::size_t{block}) {
    return absl::DataLossError(absl::StrCat(what, ": ", bytes.size(), " bytes; the header says ",
                                            kSourceHeader + std::size_t{block}));
  }
  if (flags & 4u) {  // the floats' byte planes
    const absl::string_view frame = bytes.substr(kSourceHeader);
    if (table_bytes != 0 || ZSTD_getFrameContentSize(frame.data(), frame.size()) != 12 * n) {
      return absl::DataLossError(absl::StrCat(what, ": the float planes' block does not hold ",
                                              12 * n, " bytes for ", n, " points"));
    }
    std::string planes(12 * std::size_t{n}, '\0');
    const std::size_t got =
        ZSTD_decompress(planes.data(), planes.size(), frame.data(), frame.size());
    if (ZSTD_isError(got) || got != planes.size()) {
      return absl::DataLossError(absl::StrCat(what, ": the float planes do not decompress"));
    }
    std::vector<float> xyz(3 * std::size_t{n});
    auto* out_bytes = reinterpret_cast<unsigned char*>(xyz.data());
    for (std::size_t k = 0; k < 3 * std::size_t{n}; ++k)
      for (int b = 0; b < 4; ++b)
        out_bytes[4 * k + b] = static_cast<unsigned char>(planes[b * 3 * std::size_t{n} + k]);
    return Finished(PointCloud(std::move(xyz)), flags, what);
  }
  if (table_bytes < 12 || table_bytes > 12 + 3 * 4 * std::size_t{n}) {
    return absl::DataLossError(absl::StrCat(what, ": ", table_bytes,
                                            " bytes of value tables; expected 12..",
                                            12 + 12 * std::size_t{n}, " for ", n, " points"));
  }
  std::string tables;
  HITPR_ASSIGN_OR_RETURN(std::vector<Point> points,
                         Decompress(bytes.substr(kSourceHeader), n, what, table_bytes, &tables,
                                    /*sorted=*/(flags & 2u) != 0));
  Tables t;
  std::size_t at = 0;
  for (int a = 0; a < 3; ++a) {
    uint32_t size = 0;
    if (at + 4 <= tables.size()) std::memcpy(&size, tables.data() + at, 4);
    at += 4;
    if (size == 0 || size > n || at + 4 * std::size_t{size} > tables.size()) {
      return absl::DataLossError(absl::StrCat(what, ": value table ", a, " of ", size,
                                              " values does not fit its ", tables.size(),
                                              " bytes"));
    }
    t.values[a].resize(size);
    std::memcpy(t.values[a].data(), tables.data() + at, 4 * std::size_t{size});
    at += 4 * std::size_t{size};
  }
  if (at != tables.size()) {
    return absl::DataLossError(
        absl::StrCat(what, ": value tables of ", at, " bytes in ", tables.size()));
  }
  std::vector<std::array<uint16_t, 3>> index(n);
  for (std::size_t i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) {
      const uint16_t k = static_cast<uint16_t>(points[i][a]);
      if (k >= t.values[a].size()) {
        return absl::DataLossError(absl::StrCat(what, ": point ", i, " names value ", k,
                                                " of a table of ", t.values[a].size()));
      }
      index[i][a] = k;
    }
  return Finished(FromTables(t, index), flags, what);
}

std::string PackGeometry(const PointCloud& geometry, const Quaternion& levelling) {
  const PointCloud g =
      geometry.size() > kMaxGeometryPoints ? ResampleToN(geometry, kMaxGeometryPoints) : geometry;
  std::vector<Point> points;
  points.reserve(g.size());
  for (std::size_t i = 0; i < g.size(); ++i) {
    const float* p = g.point(i);
    Point v;
    if (QuantizeGeometry(p[0], &v[0]) && QuantizeGeometry(p[1], &v[1]) &&
        QuantizeGeometry(p[2], &v[2])) {
      points.push_back(v);
    }
  }
  std::sort(points.begin(), points.end());
  const bool levelled = levelling != kIdentityRotation;
  std::string out(kGeometryHeader + (levelled ? 16 : 0) + 4, '\0');
  std::memcpy(out.data(), kGeometryMagic, 4);
  Put(out, 4, static_cast<uint32_t>(points.size()));
  Put(out, 8, kGeometryQuantum);
  Put(out, 12, static_cast<uint32_t>(levelled ? 1 : 0));
  std::size_t at = kGeometryHeader;
  if (levelled) {
    for (int k = 0; k < 4; ++k) Put(out, at + 4 * k, static_cast<float>(levelling[k]));
    at += 16;
  }
  const std::string block = points.empty() ? std::string() : Compress(points);
  Put(out, at, static_cast<uint32_t>(block.size()));
  return out + block;
}

absl::StatusOr<PointCloud> UnpackGeometry(absl::string_view bytes, absl::string_view what,
                                          Quaternion* levelling) {
  if (!HasMagic(bytes, kGeometryMagic)) return DecodeGeometry(bytes, what, levelling);
  if (bytes.size() < kGeometryHeader + 4) {
    return absl::DataLossError(
        absl::StrCat(what, ": ", bytes.size(), " bytes; an HPG3 geometry has a 20-byte header"));
  }
  const uint32_t n = Get<uint32_t>(bytes, 4), flags = Get<uint32_t>(bytes, 12);
  const float q = Get<float>(bytes, 8);
  if (n > kMaxGeometryPoints) {
    return absl::DataLossError(
        absl::StrCat(what, ": ", n, " points; at most ", kMaxGeometryPoints, " are expected"));
  }
  if (!(q > 0 && q <= 1)) {
    return absl::DataLossError(
        absl::StrCat(what, ": quantum ", q, " m; expected a value in (0, 1]"));
  }
  if (flags > 1) {
    return absl::DataLossError(absl::StrCat(what, ": flags ", flags, "; expected 0 or 1"));
  }
  std::size_t at = kGeometryHeader;
  Quaternion rotation = kIdentityRotation;
  if (flags & 1u) {
    if (bytes.size() < at + 16 + 4) {
      return absl::DataLossError(absl::StrCat(what, ": ", bytes.size(),
                                              " bytes; a levelled HPG3 geometry has 36 of header"));
    }
    HITPR_ASSIGN_OR_RETURN(rotation, DecodeLevelling(bytes.data() + at, what));
    at += 16;
  }
  const uint32_t block = Get<uint32_t>(bytes, at);
  at += 4;
  if (bytes.size() != at + std::size_t{block}) {
    return absl::DataLossError(absl::StrCat(what, ": ", bytes.size(), " bytes; the header says ",
                                            at + std::size_t{block}));
  }
  if (levelling) *levelling = rotation;
  if (n == 0) {
    if (block != 0) return absl::DataLossError(absl::StrCat(what, ": no points but a block"));
    return PointCloud();
  }
  HITPR_ASSIGN_OR_RETURN(std::vector<Point> points, Decompress(bytes.substr(at), n, what));
  return Dequantized(points, q);
}

absl::StatusOr<std::string> PackedGeometry(absl::string_view bytes, absl::string_view what) {
  if (HasMagic(bytes, kGeometryMagic)) {
    HITPR_RETURN_IF_ERROR(UnpackGeometry(bytes, what).status());
    return std::string(bytes);
  }
  Quaternion levelling;
  HITPR_ASSIGN_OR_RETURN(PointCloud g, DecodeGeometry(bytes, what, &levelling));
  return PackGeometry(g, levelling);
}

absl::StatusOr<std::string> PlainGeometry(absl::string_view bytes, absl::string_view what) {
  if (!HasMagic(bytes, kGeometryMagic)) {
    HITPR_RETURN_IF_ERROR(DecodeGeometry(bytes, what).status());
    return std::string(bytes);
  }
  Quaternion levelling;
  HITPR_ASSIGN_OR_RETURN(PointCloud g, UnpackGeometry(bytes, what, &levelling));
  return EncodeGeometry(g, levelling);
}

}  // namespace hitpr::pointcloud
