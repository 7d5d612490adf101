#pragma once

#include <cmath>
#include <cstdint>

// Bird's-eye-view (BEV) occupancy: the 2.5-D voxel-column representation of the kitti-bev
// frames (BEVPlace's generator): a square grid of `cell` metre columns around the sensor,
// each holding the number of occupied `cell`-sized voxels in that column, capped at `max_count`.
//
// Grid geometry (measured on ../shared/data/kitti-bev against the raw scans of kitti-scans):
// the sensor is at pixel (half, half) with half = floor(range / cell); row = half - trunc(x /
// cell), col = half - trunc(y / cell) (x forward, y left), trunc rounding toward zero as the
// generator's int() cast does. So the sensor's row spans -cell < x < cell, twice the others,
// and row half - k spans [k cell, (k + 1) cell) for k >= 1, (-(|k| + 1) cell, -|k| cell] for
// k <= -1. With range 30 m and 0.4 m cells the grid is 151 x 151. (The README of the data
// says floor; the raw scans rasterised with floor agree with their frames at an occupied-column
// IoU of 0.52, with trunc at 0.90: pointcloud/README.md.)

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/point_cloud.h"

namespace hitpr::pointcloud {

// A whole number `q` as an integer index, clamped to +-2^40 (and NaN to the lower bound) so that
// hostile coordinates such as 1e30 cannot overflow the float-to-integer conversion (which is
// undefined behaviour; found by fuzz/fuzz_preprocess).
inline int64_t ClampedIndex(double q) {
  constexpr double kMax = 1099511627776.0;  // 2^40
  if (!(q > -kMax)) return -static_cast<int64_t>(kMax);
  if (q > kMax) return static_cast<int64_t>(kMax);
  return static_cast<int64_t>(q);
}

// floor(v / cell) as an integer index, clamped (ClampedIndex).
inline int64_t FloorIndex(double v, double cell) { return ClampedIndex(std::floor(v / cell)); }

// trunc(v / cell) as an integer index (the column of coordinate v), clamped (ClampedIndex).
inline int64_t ColumnIndex(double v, double cell) { return ClampedIndex(std::trunc(v / cell)); }

// The centre of column k (the inverse of ColumnIndex): 0 for k = 0, whose column spans
// (-cell, cell); (k + 0.5) cell for k > 0 and (k - 0.5) cell for k < 0.
inline float ColumnCentre(int64_t k, float cell) {
  return k == 0 ? 0.f : (static_cast<float>(k) + (k > 0 ? 0.5f : -0.5f)) * cell;
}

struct BevGridOptions {
  float range = 30.f;  // metres either side of the sensor
  float cell = 0.4f;   // metres per pixel and per voxel
  int max_count = 10;  // voxels per column at which the count saturates
  // Lifting: the z of the lowest voxel centre of a column, metres. Heights above it are
  // cell * (i + 0.5) for i = 0 .. count-1.
  float lift_base_z = 0.f;

  int half() const;  // floor(range / cell)
  int size() const { return 2 * half() + 1; }
  absl::Status Validate() const;
};

// Per-column voxel counts, row-major [rows, cols].
struct BevImage {
  int rows = 0;
  int cols = 0;
  std::vector<uint8_t> counts;

  uint8_t at(int r, int c) const { return counts[static_cast<std::size_t>(r) * cols + c]; }
  std::size_t occupied() const;
};

// How a raw metric scan becomes column counts.
struct BevRasterOptions {
  BevGridOptions grid;
  // Defaults reproduce the kitti-bev frames best (measured on the 15 raw scans of
  // ../shared/data/kitti-scans against their PNGs: mean occupied-column IoU 0.523, min 0.497;
  // see pointcloud/README.md for the variants tried).
  // Points outside |x|, |y| < crop_xy or |z| < crop_z are dropped first (the generator's crop).
  float crop_xy = 25.f;
  float crop_z = 25.f;
  // Points at or below this height (sensor frame, metres) are dropped: a height cut that
  // removes the road (the sensor sits 1.73 m above it on the KITTI car).
  float min_z = -1.2f;
  // Columns with at most this many occupied voxels are cleared (the generator clears <= 1,
  // which removes flat ground). 0 keeps every column.
  int min_count_exclusive = 0;
  // Voxel grid origin: false = voxels aligned to multiples of `cell` from the sensor origin;
  // true = anchored at the cloud's minimum corner minus half a cell (Open3D voxel_down_sample,
  // which the generator used), with each voxel represented by the centroid of its points.
  bool open3d_voxels = false;
};

// Rasterises a metric scan (sensor frame) into column counts.
absl::StatusOr<BevImage> RasterizeBev(const PointCloud& scan, const BevRasterOptions& options);

// Lifts column counts to a 2.5-D cloud: `count` points stacked at the column's centre
// (ColumnCentre).
PointCloud LiftBev(const BevImage& image, const BevGridOptions& grid);

// The kitti-bev PNG encoding: pixel = round(count * 255 / max_count); decoding inverts it
// (a pixel value v means round(v * max_count / 255) voxels).
absl::StatusOr<BevImage> DecodeBevPng(absl::string_view png_bytes, absl::string_view name,
                                      const BevGridOptions& grid);
absl::StatusOr<std::string> EncodeBevPng(const BevImage& image, const BevGridOptions& grid);

// Intersection over union of the occupied columns of two images of the same size.
absl::StatusOr<double> OccupancyIoU(const BevImage& a, const BevImage& b);

// 8-bit grayscale PNG codec (libpng). Errors name the input.
struct Gray8 {
  int rows = 0;
  int cols = 0;
  std::vector<uint8_t> pixels;
};
absl::StatusOr<Gray8> DecodeGray8Png(absl::string_view png_bytes, absl::string_view name);
absl::StatusOr<std::string> EncodeGray8Png(const Gray8& image);
// 8-bit RGB, row-major [rows, cols, 3] (for plots).
absl::StatusOr<std::string> EncodeRgb8Png(int rows, int cols, const std::vector<uint8_t>& rgb);

}  // namespace hitpr::pointcloud
