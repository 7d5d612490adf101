#pragma once

#include <array>
#include <cstddef>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/types/span.h"

namespace hitpr {

// A LiDAR point cloud: N points, x y z float32 interleaved ([N, 3] row-major), metres, sensor
// frame unless a preprocessing step says otherwise, plus an optional per-point intensity [N].
// Cheap to move (two vectors); `xyz()` is a contiguous view that can be wrapped as a tensor
// without copying. Not thread-safe for concurrent mutation; concurrent const use is fine.
class PointCloud {
 public:
  PointCloud() = default;
  // `xyz` holds 3 floats per point; `intensity` is empty or holds one float per point.
  // Sizes are checked by Validate(), not here, so readers can build then check.
  explicit PointCloud(std::vector<float> xyz, std::vector<float> intensity = {})
      : xyz_(std::move(xyz)), intensity_(std::move(intensity)) {}

  std::size_t size() const { return xyz_.size() / 3; }
  bool empty() const { return xyz_.empty(); }
  bool has_intensity() const { return !intensity_.empty(); }

  absl::Span<const float> xyz() const { return xyz_; }
  absl::Span<float> mutable_xyz() { return absl::MakeSpan(xyz_); }
  absl::Span<const float> intensity() const { return intensity_; }
  absl::Span<float> mutable_intensity() { return absl::MakeSpan(intensity_); }

  const float* point(std::size_t i) const { return xyz_.data() + 3 * i; }
  float x(std::size_t i) const { return xyz_[3 * i]; }
  float y(std::size_t i) const { return xyz_[3 * i + 1]; }
  float z(std::size_t i) const { return xyz_[3 * i + 2]; }

  void Reserve(std::size_t n, bool with_intensity);
  void Add(float x, float y, float z) {
    xyz_.push_back(x);
    xyz_.push_back(y);
    xyz_.push_back(z);
  }
  void Add(float x, float y, float z, float intensity) {
    Add(x, y, z);
    intensity_.push_back(intensity);
  }
  // Appends point i of `other`, with its intensity when both clouds carry one.
  void AddFrom(const PointCloud& other, std::size_t i);
  void Clear();

  // Releases the storage (for zero-copy hand-over to another owner).

  // Checks the invariants: xyz size a multiple of 3, intensity empty or one per point,
  // every coordinate finite. The message names `what` (a file or request field), the first
  // offending point index and the value found.
  absl::Status Validate(const char* what = "cloud") const;

  bool operator==(const PointCloud& o) const {
    return xyz_ == o.xyz_ && intensity_ == o.intensity_;
  }

 private:
  std::vector<float> xyz_;
  std::vector<float> intensity_;
};

struct Bounds {
  std::array<float, 3> min{0.f, 0.f, 0.f};
  std::array<float, 3> max{0.f, 0.f, 0.f};
};

// Axis-aligned bounds; all zero for an empty cloud.
Bounds ComputeBounds(const PointCloud& cloud);

}  // namespace hitpr
