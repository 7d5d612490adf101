#include "pointcloud/geometry.h"

#include <cmath>
#include <cstdint>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "pointcloud/preprocess.h"

namespace hitpr::pointcloud {

namespace {

constexpr char kMagic[4] = {'H', 'P', 'G', '1'};
constexpr char kLevelledMagic[4] = {'H', 'P', 'G', '2'};
constexpr std::size_t kHeader = 12;
constexpr std::size_t kLevellingBytes = 16;  // HPG2: float32 w x y z after the header

}  // namespace

bool QuantizeGeometry(float v, int16_t* out) {
  const double q = std::round(static_cast<double>(v) / kGeometryQuantum);
  if (!(q >= -32767 && q <= 32767)) return false;  // also false for NaN
  *out = static_cast<int16_t>(q);
  return true;
}

absl::StatusOr<Quaternion> DecodeLevelling(const char* bytes, absl::string_view what) {
  Quaternion q;
  double norm = 0;
  for (int k = 0; k < 4; ++k) {
    float v;
    std::memcpy(&v, bytes + 4 * k, 4);
    q[k] = v;
    norm += q[k] * q[k];
  }
  norm = std::sqrt(norm);
  if (!(std::fabs(norm - 1) <= 1e-3)) {
    return absl::DataLossError(
        absl::StrCat(what, ": levelling rotation of norm ", norm, "; expected a unit quaternion"));
  }
  for (double& v : q) v /= norm;
  return q;
}

PointCloud MakeGeometry(const PointCloud& metric) {
  PointCloud voxels = VoxelDownsample(metric, kGeometryVoxel);
  PointCloud kept;
  kept.Reserve(voxels.size(), false);
  int16_t q;
  for (std::size_t i = 0; i < voxels.size(); ++i) {
    const float* p = voxels.point(i);
    if (QuantizeGeometry(p[0], &q) && QuantizeGeometry(p[1], &q) && QuantizeGeometry(p[2], &q))
      kept.Add(p[0], p[1], p[2]);
  }
  if (kept.size() > kMaxGeometryPoints) kept = ResampleToN(kept, kMaxGeometryPoints);
  return kept;
}

std::string EncodeGeometry(const PointCloud& geometry, const Quaternion& levelling) {
  PointCloud g =
      geometry.size() > kMaxGeometryPoints ? ResampleToN(geometry, kMaxGeometryPoints) : geometry;
  const bool levelled = levelling != kIdentityRotation;
  const std::size_t header = kHeader + (levelled ? kLevellingBytes : 0);
  std::string out(header, '\0');
  std::memcpy(out.data(), levelled ? kLevelledMagic : kMagic, 4);
  const float quantum = kGeometryQuantum;
  std::memcpy(out.data() + 8, &quantum, 4);
  if (levelled) {
    for (int k = 0; k < 4; ++k) {
      const float v = static_cast<float>(levelling[k]);
      std::memcpy(out.data() + kHeader + 4 * k, &v, 4);
    }
  }
  uint32_t n = 0;
  out.reserve(header + 6 * g.size());
  for (std::size_t i = 0; i < g.size(); ++i) {
    int16_t v[3];
    const float* p = g.point(i);
    if (!QuantizeGeometry(p[0], &v[0]) || !QuantizeGeometry(p[1], &v[1]) ||
        !QuantizeGeometry(p[2], &v[2]))
      continue;
    out.append(reinterpret_cast<const char*>(v), sizeof(v));
    ++n;
  }
  std::memcpy(out.data() + 4, &n, 4);
  return out;
}

absl::StatusOr<PointCloud> DecodeGeometry(absl::string_view bytes, absl::string_view what,
                                          Quaternion* levelling) {
  const bool levelled = bytes.size() >= 4 && std::memcmp(bytes.data(), kLevelledMagic, 4) == 0;
  const std::size_t header = kHeader + (levelled ? kLevellingBytes : 0);
  if (bytes.size() < header || (!levelled && std::memcmp(bytes.data(), kMagic, 4) != 0)) {
    return absl::DataLossError(absl::StrCat(
        what, ": not an HPG1 or HPG2 geometry (", bytes.size(),
        " bytes; expected the magic 'HPG1' and a 12-byte header, or 'HPG2' and 28 bytes)"));
  }
  uint32_t n;
  float quantum;
  std::memcpy(&n, bytes.data() + 4, 4);
  std::memcpy(&quantum, bytes.data() + 8, 4);
  if (n > kMaxGeometryPoints) {
    return absl::DataLossError(
        absl::StrCat(what, ": ", n, " points; at most ", kMaxGeometryPoints, " are expected"));
  }
  if (!(quantum > 0 && quantum <= 1)) {
    return absl::DataLossError(
        absl::StrCat(what, ": quantum ", quantum, " m; expected a value in (0, 1]"));
  }
  if (bytes.size() != header + 6 * static_cast<std::size_t>(n)) {
    return absl::DataLossError(absl::StrCat(what, ": ", bytes.size(), " bytes for ", n,
                                            " points; expected ", header + 6 * std::size_t{n}));
  }
  Quaternion q = kIdentityRotation;
  if (levelled) {
    HITPR_ASSIGN_OR_RETURN(q, DecodeLevelling(bytes.data() + kHeader, what));
  }
  if (levelling) *levelling = q;
  std::vector<float> xyz(3 * static_cast<std::size_t>(n));
  for (std::size_t k = 0; k < xyz.size(); ++k) {
    int16_t v;
    std::memcpy(&v, bytes.data() + header + 2 * k, 2);
    xyz[k] = static_cast<float>(v) * quantum;
  }
  return PointCloud(std::move(xyz));
}

namespace {
constexpr char kSourceMagic[4] = {'H', 'P', 'M', '1'};
}  // namespace

std::string EncodeModelSource(const PointCloud& cloud, bool normalized) {
  const uint32_t n = static_cast<uint32_t>(cloud.size());
  const uint32_t flags = normalized ? 1u : 0u;
  std::string out(kHeader + 12 * static_cast<std::size_t>(n), '\0');
  std::memcpy(out.data(), kSourceMagic, 4);
  std::memcpy(out.data() + 4, &n, 4);
  std::memcpy(out.data() + 8, &flags, 4);
  if (n) std::memcpy(out.data() + kHeader, cloud.xyz().data(), 12 * static_cast<std::size_t>(n));
  return out;
}

absl::StatusOr<ModelSource> DecodeModelSource(absl::string_view bytes, absl::string_view what) {
  if (bytes.size() < kHeader || std::memcmp(bytes.data(), kSourceMagic, 4) != 0) {
    return absl::DataLossError(
        absl::StrCat(what, ": not an HPM1 model source (", bytes.size(),
                     " bytes; expected the magic 'HPM1' and a 12-byte header)"));
  }
  uint32_t n, flags;
  std::memcpy(&n, bytes.data() + 4, 4);
  std::memcpy(&flags, bytes.data() + 8, 4);
  if (n == 0 || n > kMaxSourcePoints) {
    return absl::DataLossError(
        absl::StrCat(what, ": ", n, " points; expected 1..", kMaxSourcePoints));
  }
  if (flags > 1) {
    return absl::DataLossError(absl::StrCat(what, ": flags ", flags, "; expected 0 or 1"));
  }
  if (bytes.size() != kHeader + 12 * static_cast<std::size_t>(n)) {
    return absl::DataLossError(absl::StrCat(what, ": ", bytes.size(), " bytes for ", n,
                                            " points; expected ", kHeader + 12 * std::size_t{n}));
  }
  std::vector<float> xyz(3 * static_cast<std::size_t>(n));
  std::memcpy(xyz.data(), bytes.data() + kHeader, 12 * static_cast<std::size_t>(n));
  for (std::size_t k = 0; k < xyz.size(); ++k) {
    if (!std::isfinite(xyz[k])) {
      return absl::DataLossError(
          absl::StrCat(what, ": point ", k / 3, " has a non-finite coordinate"));
    }
  }
  ModelSource out;
  out.cloud = PointCloud(std::move(xyz));
  out.normalized = flags & 1u;
  return out;
}

PointCloud Denormalize(const PointCloud& model_input, const Normalization& d) {
  PointCloud out = model_input;
  absl::Span<float> xyz = out.mutable_xyz();
  for (std::size_t k = 0; k < xyz.size(); ++k) {
    xyz[k] = static_cast<float>(xyz[k] * d.scale + d.origin[k % 3]);
  }
  return out;
}

}  // namespace hitpr::pointcloud
