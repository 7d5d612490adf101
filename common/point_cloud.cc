#include "common/point_cloud.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"

namespace hitpr {

void PointCloud::Reserve(std::size_t n, bool with_intensity) {
  xyz_.reserve(3 * n);
  if (with_intensity) intensity_.reserve(n);
}

void PointCloud::AddFrom(const PointCloud& other, std::size_t i) {
  const float* p = other.point(i);
  xyz_.insert(xyz_.end(), p, p + 3);
  if (other.has_intensity() && (has_intensity() || size() == 1)) {
    intensity_.push_back(other.intensity_[i]);
  }
}

void PointCloud::Clear() {
  xyz_.clear();
  intensity_.clear();
}

absl::Status PointCloud::Validate(const char* what) const {
  if (xyz_.size() % 3 != 0) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": coordinate array has ", xyz_.size(),
                                                   " floats; expected a multiple of 3"));
  }
  if (!intensity_.empty() && intensity_.size() != size()) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": ", intensity_.size(),
                                                   " intensities for ", size(),
                                                   " points; expected one per point"));
  }
  for (std::size_t k = 0; k < xyz_.size(); ++k) {
    if (!std::isfinite(xyz_[k])) {
      static const char* kAxis[] = {"x", "y", "z"};
      return absl::InvalidArgumentError(absl::StrCat(what, ": point ", k / 3, " has ", kAxis[k % 3],
                                                     " = ", xyz_[k],
                                                     "; coordinates must be finite"));
    }
  }
  for (std::size_t k = 0; k < intensity_.size(); ++k) {
    if (!std::isfinite(intensity_[k])) {
      return absl::InvalidArgumentError(absl::StrCat(
          what, ": point ", k, " has intensity = ", intensity_[k], "; must be finite"));
    }
  }
  return absl::OkStatus();
}

Bounds ComputeBounds(const PointCloud& cloud) {
  Bounds b;
  if (cloud.empty()) return b;
  for (int a = 0; a < 3; ++a) b.min[a] = b.max[a] = cloud.point(0)[a];
  for (std::size_t i = 1; i < cloud.size(); ++i) {
    const float* p = cloud.point(i);
    for (int a = 0; a < 3; ++a) {
      b.min[a] = std::min(b.min[a], p[a]);
      b.max[a] = std::max(b.max[a], p[a]);
    }
  }
  return b;
}

}  // namespace hitpr
