#include "common/point_cloud2.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "common/strings.h"

namespace hitpr {
namespace {

constexpr std::size_t kMaxFields = 64;

bool HostIsBigEndian() {
  const uint16_t one = 1;
  unsigned char b[2];
  std::memcpy(b, &one, 2);
  return b[0] == 0;
}

// One element of `datatype` at `p`, as a double; `swap` reverses its bytes first.
double ReadElement(const char* p, uint32_t datatype, bool swap) {
  unsigned char b[8];
  const int n = PointFieldSize(datatype);
  std::memcpy(b, p, n);
  if (swap) std::reverse(b, b + n);
  switch (static_cast<PointFieldType>(datatype)) {
    case PointFieldType::kInt8: {
      int8_t v;
      std::memcpy(&v, b, 1);
      return v;
    }
    case PointFieldType::kUint8:
      return b[0];
    case PointFieldType::kInt16: {
      int16_t v;
      std::memcpy(&v, b, 2);
      return v;
    }
    case PointFieldType::kUint16: {
      uint16_t v;
      std::memcpy(&v, b, 2);
      return v;
    }
    case PointFieldType::kInt32: {
      int32_t v;
      std::memcpy(&v, b, 4);
      return v;
    }
    case PointFieldType::kUint32: {
      uint32_t v;
      std::memcpy(&v, b, 4);
      return v;
    }
    case PointFieldType::kFloat32: {
      float v;
      std::memcpy(&v, b, 4);
      return v;
    }
    case PointFieldType::kFloat64: {
      double v;
      std::memcpy(&v, b, 8);
      return v;
    }
  }
  return 0;
}

std::string FieldName(const PointCloud2Options& o, std::size_t i, const PointField& f) {
  return absl::StrCat(o.what, ".fields[", i, "] ", Quoted(f.name));
}

}  // namespace

int PointFieldSize(uint32_t datatype) {
  switch (datatype) {
    case 1:
    case 2:
      return 1;
    case 3:
    case 4:
      return 2;
    case 5:
    case 6:
    case 7:
      return 4;
    case 8:
      return 8;
    default:
      return 0;
  }
}

absl::StatusOr<PointCloud> DecodePointCloud2(const PointCloud2View& c, const PointCloud2Options& o,
                                             PointCloud2Stats* stats) {
  const std::string& w = o.what;
  if (c.fields.size() > kMaxFields) {
    return absl::InvalidArgumentError(
        absl::StrCat(w, ".fields: ", c.fields.size(), " fields; at most ", kMaxFields));
  }
  if (c.point_step == 0) {
    return absl::InvalidArgumentError(absl::StrCat(w,
                                                   ".point_step: 0; expected the bytes of one "
                                                   "point (12 or more for x, y, z)"));
  }
  // Each field inside the point and apart from every other.
  std::vector<std::pair<uint64_t, std::size_t>> spans;  // (offset, field index)
  int ix[3] = {-1, -1, -1};
  int intensity = -1, intensity_rank = 1 << 20;
  for (std::size_t i = 0; i < c.fields.size(); ++i) {
    const PointField& f = c.fields[i];
    const int size = PointFieldSize(f.datatype);
    if (size == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(FieldName(o, i, f), ".datatype: ", f.datatype,
                       "; expected 1..8 (INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, "
                       "FLOAT64)"));
    }
    if (f.count == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(FieldName(o, i, f), ".count: 0; expected 1 or more elements"));
    }
    const uint64_t end = uint64_t{f.offset} + uint64_t{f.count} * static_cast<uint64_t>(size);
    if (end > c.point_step) {
      return absl::InvalidArgumentError(absl::StrCat(FieldName(o, i, f), ": bytes ", f.offset, "..",
                                                     end, " end past point_step ", c.point_step));
    }
    spans.emplace_back(f.offset, i);
    for (int a = 0; a < 3; ++a) {
      if (f.name != std::string(1, "xyz"[a])) continue;
      if (ix[a] >= 0) {
        return absl::InvalidArgumentError(absl::StrCat(FieldName(o, i, f),
                                                       ": a second field named ", Quoted(f.name),
                                                       " (first at fields[", ix[a], "])"));
      }
      if (f.count != 1 || (f.datatype != 7 && f.datatype != 8)) {
        return absl::InvalidArgumentError(
            absl::StrCat(FieldName(o, i, f), ": datatype ", f.datatype, " count ", f.count,
                         "; expected FLOAT32 (7) or FLOAT64 (8) with count 1"));
      }
      ix[a] = static_cast<int>(i);
    }
    if (o.intensity) {
      for (int r = 0; r < static_cast<int>(std::size(kIntensityNames)); ++r) {
        if (f.name == kIntensityNames[r] && r < intensity_rank) {
          intensity = static_cast<int>(i);
          intensity_rank = r;
        }
      }
    }
  }
  std::sort(spans.begin(), spans.end());
  for (std::size_t k = 1; k < spans.size(); ++k) {
    const PointField& prev = c.fields[spans[k - 1].second];
    const uint64_t prev_end =
        uint64_t{prev.offset} + uint64_t{prev.count} * PointFieldSize(prev.datatype);
    if (spans[k].first < prev_end) {
      const std::size_t i = spans[k].second;
      return absl::InvalidArgumentError(
          absl::StrCat(FieldName(o, i, c.fields[i]), ": offset ", spans[k].first, " overlaps ",
                       Quoted(prev.name), " (bytes ", prev.offset, "..", prev_end, ")"));
    }
  }
  for (int a = 0; a < 3; ++a) {
    if (ix[a] < 0) {
      return absl::InvalidArgumentError(absl::StrCat(
          w, ".fields: no field named '", std::string(1, "xyz"[a]), "'; expected x, y and z"));
    }
  }
  const uint64_t points = uint64_t{c.height} * c.width;
  if (points == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat(w, ": no points (height ", c.height, " x width ", c.width, ")"));
  }
  if (points > static_cast<uint64_t>(o.max_points)) {
    return absl::InvalidArgumentError(absl::StrCat(w, ": ", points, " points (height ", c.height,
                                                   " x width ", c.width, "); at most ",
                                                   o.max_points, " are accepted"));
  }
  const uint64_t row_bytes = uint64_t{c.width} * c.point_step;
  if (c.row_step < row_bytes) {
    return absl::InvalidArgumentError(absl::StrCat(
        w, ".row_step: ", c.row_step, "; expected at least width x point_step = ", c.width, " x ",
        c.point_step, " = ", row_bytes));
  }
  const uint64_t expected = uint64_t{c.row_step} * c.height;
  if (c.data.size() != expected) {
    return absl::InvalidArgumentError(absl::StrCat(
        w, ".data: ", c.data.size(), " bytes; expected row_step x height = ", c.row_step, " x ",
        c.height, " = ", expected));
  }

  const bool swap = c.is_bigendian != HostIsBigEndian();
  const PointField* f[3] = {&c.fields[ix[0]], &c.fields[ix[1]], &c.fields[ix[2]]};
  const PointField* fi = intensity >= 0 ? &c.fields[intensity] : nullptr;
  PointCloud out;
  out.Reserve(points, fi != nullptr);
  uint64_t non_finite = 0;
  for (uint32_t r = 0; r < c.height; ++r) {
    const char* row = c.data.data() + uint64_t{r} * c.row_step;
    for (uint32_t col = 0; col < c.width; ++col) {
      const char* p = row + uint64_t{col} * c.point_step;
      double v[3];
      for (int a = 0; a < 3; ++a) v[a] = ReadElement(p + f[a]->offset, f[a]->datatype, swap);
      const float x = static_cast<float>(v[0]), y = static_cast<float>(v[1]),
                  z = static_cast<float>(v[2]);
      if (!std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) {
        ++non_finite;
        continue;
      }
      if (fi == nullptr) {
        out.Add(x, y, z);
        continue;
      }
      const float in = static_cast<float>(ReadElement(p + fi->offset, fi->datatype, swap));
      if (!std::isfinite(in)) {
        ++non_finite;
        continue;
      }
      out.Add(x, y, z, in);
    }
  }
  if (stats != nullptr) {
    stats->points = points;
    stats->non_finite = non_finite;
    stats->intensity_field = fi != nullptr ? fi->name : "";
  }
  if (out.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(w, ": all ", points, " points are NaN or infinite"));
  }
  return out;
}

PointCloud2View EncodePointCloud2(const PointCloud& cloud, std::string* storage) {
  const bool wi = cloud.has_intensity();
  PointCloud2View v;
  v.height = 1;
  v.width = static_cast<uint32_t>(cloud.size());
  v.fields = {{"x", 0, 7, 1}, {"y", 4, 7, 1}, {"z", 8, 7, 1}};
  if (wi) v.fields.push_back({"intensity", 12, 7, 1});
  v.point_step = wi ? 16 : 12;
  v.row_step = v.width * v.point_step;
  v.is_bigendian = HostIsBigEndian();
  v.is_dense = true;
  storage->resize(std::size_t{v.row_step});
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    std::memcpy(storage->data() + i * v.point_step, cloud.point(i), 12);
    if (wi) std::memcpy(storage->data() + i * v.point_step + 12, &cloud.intensity()[i], 4);
  }
  v.data = *storage;
  return v;
}

}  // namespace hitpr
