#include "pointcloud/bev.h"

#include <png.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <map>
#include <tuple>
#include <unordered_map>

#include "absl/strings/str_cat.h"

namespace hitpr::pointcloud {

int BevGridOptions::half() const { return static_cast<int>(std::floor(range / cell + 1e-4f)); }

absl::Status BevGridOptions::Validate() const {
  if (!(cell > 0.f) || !std::isfinite(cell)) {
    return absl::InvalidArgumentError(absl::StrCat("bev.cell = ", cell, "; expected > 0 metres"));
  }
  if (!(range >= cell) || !std::isfinite(range) || range / cell > 4096) {
    return absl::InvalidArgumentError(absl::StrCat(
        "bev.range = ", range, "; expected between bev.cell and 4096 cells (", cell, " m each)"));
  }
  if (max_count < 1 || max_count > 255) {
    return absl::InvalidArgumentError(
        absl::StrCat("bev.max_count = ", max_count, "; expected 1..255"));
  }
  return absl::OkStatus();
}

std::size_t BevImage::occupied() const {
  return static_cast<std::size_t>(
      std::count_if(counts.begin(), counts.end(), [](uint8_t c) { return c > 0; }));
}

namespace {

struct VoxelKey {
  int64_t x, y, z;
  bool operator==(const VoxelKey& o) const { return x == o.x && y == o.y && z == o.z; }
};
struct VoxelKeyHash {
  std::size_t operator()(const VoxelKey& k) const {
    return static_cast<std::size_t>(k.x * 73856093LL ^ k.y * 19349663LL ^ k.z * 83492791LL);
  }
};

}  // namespace

absl::StatusOr<BevImage> RasterizeBev(const PointCloud& scan, const BevRasterOptions& options) {
  const BevGridOptions& grid = options.grid;
  if (auto s = grid.Validate(); !s.ok()) return s;
  const int half = grid.half();
  const int n = grid.size();
  const float cell = grid.cell;

  // Crop as the generator does, before voxelisation (so it also sets Open3D's anchor).
  std::vector<std::size_t> kept;
  kept.reserve(scan.size());
  for (std::size_t i = 0; i < scan.size(); ++i) {
    const float* p = scan.point(i);
    if (std::fabs(p[0]) < options.crop_xy && std::fabs(p[1]) < options.crop_xy &&
        std::fabs(p[2]) < options.crop_z && p[2] > options.min_z) {
      kept.push_back(i);
    }
  }

  // Voxel set: either the occupied voxels themselves (aligned grid), or the centroids of the
  // occupied voxels of an Open3D-style grid, re-binned into columns.
  std::vector<std::array<float, 3>> voxel_points;
  {
    double origin[3] = {0, 0, 0};
    if (options.open3d_voxels && !kept.empty()) {
      for (int a = 0; a < 3; ++a) origin[a] = scan.point(kept[0])[a];
      for (std::size_t i : kept)
        for (int a = 0; a < 3; ++a) origin[a] = std::min<double>(origin[a], scan.point(i)[a]);
      for (int a = 0; a < 3; ++a) origin[a] -= 0.5 * cell;
    }
    struct Acc {
      double sum[3] = {0, 0, 0};
      int n = 0;
    };
    std::unordered_map<VoxelKey, Acc, VoxelKeyHash> voxels;
    voxels.reserve(kept.size() / 4 + 16);
    for (std::size_t i : kept) {
      const float* p = scan.point(i);
      VoxelKey key{FloorIndex(p[0] - origin[0], cell), FloorIndex(p[1] - origin[1], cell),
                   FloorIndex(p[2] - origin[2], cell)};
      Acc& acc = voxels[key];
      for (int a = 0; a < 3; ++a) acc.sum[a] += p[a];
      ++acc.n;
    }
    voxel_points.reserve(voxels.size());
    for (const auto& [key, acc] : voxels) {
      if (options.open3d_voxels) {
        voxel_points.push_back({static_cast<float>(acc.sum[0] / acc.n),
                                static_cast<float>(acc.sum[1] / acc.n),
                                static_cast<float>(acc.sum[2] / acc.n)});
      } else {
        voxel_points.push_back(
            {(key.x + 0.5f) * cell, (key.y + 0.5f) * cell, (key.z + 0.5f) * cell});
      }
    }
  }

  BevImage image;
  image.rows = image.cols = n;
  image.counts.assign(static_cast<std::size_t>(n) * n, 0);
  for (const auto& p : voxel_points) {
    const int64_t row = half - ColumnIndex(p[0], cell);
    const int64_t col = half - ColumnIndex(p[1], cell);
    if (row < 0 || row >= n || col < 0 || col >= n) continue;
    uint8_t& c = image.counts[static_cast<std::size_t>(row) * n + col];
    if (c < grid.max_count) ++c;
  }
  if (options.min_count_exclusive > 0) {
    for (uint8_t& c : image.counts)
      if (c <= options.min_count_exclusive) c = 0;
  }
  return image;
}

PointCloud LiftBev(const BevImage& image, const BevGridOptions& grid) {
  const int half_r = image.rows / 2;
  const int half_c = image.cols / 2;
  PointCloud cloud;
  std::size_t total = 0;
  for (uint8_t c : image.counts) total += c;
  cloud.Reserve(total, false);
  for (int r = 0; r < image.rows; ++r) {
    for (int c = 0; c < image.cols; ++c) {
      const int count = image.at(r, c);
      if (count == 0) continue;
      // Invert row = half - trunc(x / cell).
      const float x = ColumnCentre(half_r - r, grid.cell);
      const float y = ColumnCentre(half_c - c, grid.cell);
      for (int i = 0; i < count; ++i) cloud.Add(x, y, grid.lift_base_z + (i + 0.5f) * grid.cell);
    }
  }
  return cloud;
}

absl::StatusOr<Gray8> DecodeGray8Png(absl::string_view png_bytes, absl::string_view name) {
  png_image img;
  std::memset(&img, 0, sizeof(img));
  img.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_memory(&img, png_bytes.data(), png_bytes.size())) {
    return absl::InvalidArgumentError(
        absl::StrCat(name, ": not a readable PNG (", img.message, ")"));
  }
  if (img.width == 0 || img.height == 0 || img.width > 16384 || img.height > 16384) {
    png_image_free(&img);
    return absl::InvalidArgumentError(absl::StrCat(name, ": PNG is ", img.width, " x ", img.height,
                                                   "; expected 1..16384 per side"));
  }
  img.format = PNG_FORMAT_GRAY;
  Gray8 out;
  out.rows = static_cast<int>(img.height);
  out.cols = static_cast<int>(img.width);
  out.pixels.resize(PNG_IMAGE_SIZE(img));
  if (!png_image_finish_read(&img, nullptr, out.pixels.data(), 0, nullptr)) {
    std::string msg = img.message;
    png_image_free(&img);
    return absl::InvalidArgumentError(absl::StrCat(name, ": PNG decoding failed (", msg, ")"));
  }
  return out;
}

absl::StatusOr<std::string> EncodeGray8Png(const Gray8& image) {
  png_image img;
  std::memset(&img, 0, sizeof(img));
  img.version = PNG_IMAGE_VERSION;
  img.width = static_cast<png_uint_32>(image.cols);
  img.height = static_cast<png_uint_32>(image.rows);
  img.format = PNG_FORMAT_GRAY;
  png_alloc_size_t size = 0;
  if (!png_image_write_to_memory(&img, nullptr, &size, 0, image.pixels.data(), 0, nullptr)) {
    return absl::InternalError(absl::StrCat("PNG encoding failed: ", img.message));
  }
  std::string out(size, '\0');
  if (!png_image_write_to_memory(&img, out.data(), &size, 0, image.pixels.data(), 0, nullptr)) {
    return absl::InternalError(absl::StrCat("PNG encoding failed: ", img.message));
  }
  out.resize(size);
  return out;
}

absl::StatusOr<std::string> EncodeRgb8Png(int rows, int cols, const std::vector<uint8_t>& rgb) {
  if (rows < 1 || cols < 1 || rgb.size() != static_cast<std::size_t>(rows) * cols * 3) {
    return absl::InvalidArgumentError("RGB image: size does not match rows x cols x 3");
  }
  png_image img;
  std::memset(&img, 0, sizeof(img));
  img.version = PNG_IMAGE_VERSION;
  img.width = static_cast<png_uint_32>(cols);
  img.height = static_cast<png_uint_32>(rows);
  img.format = PNG_FORMAT_RGB;
  png_alloc_size_t size = 0;
  if (!png_image_write_to_memory(&img, nullptr, &size, 0, rgb.data(), 0, nullptr)) {
    return absl::InternalError(absl::StrCat("PNG encoding failed: ", img.message));
  }
  std::string out(size, '\0');
  if (!png_image_write_to_memory(&img, out.data(), &size, 0, rgb.data(), 0, nullptr)) {
    return absl::InternalError(absl::StrCat("PNG encoding failed: ", img.message));
  }
  out.resize(size);
  return out;
}

absl::StatusOr<BevImage> DecodeBevPng(absl::string_view png_bytes, absl::string_view name,
                                      const BevGridOptions& grid) {
  if (auto s = grid.Validate(); !s.ok()) return s;
  auto gray = DecodeGray8Png(png_bytes, name);
  if (!gray.ok()) return gray.status();
  if (gray->rows != gray->cols || gray->rows % 2 != 1) {
    return absl::InvalidArgumentError(absl::StrCat(name, ": BEV image is ", gray->rows, " x ",
                                                   gray->cols,
                                                   "; expected a square of odd side, the sensor "
                                                   "at the centre pixel"));
  }
  BevImage image;
  image.rows = gray->rows;
  image.cols = gray->cols;
  image.counts.resize(gray->pixels.size());
  for (std::size_t i = 0; i < gray->pixels.size(); ++i) {
    image.counts[i] = static_cast<uint8_t>(
        std::lround(gray->pixels[i] * static_cast<double>(grid.max_count) / 255.0));
  }
  return image;
}

absl::StatusOr<std::string> EncodeBevPng(const BevImage& image, const BevGridOptions& grid) {
  Gray8 gray{image.rows, image.cols, std::vector<uint8_t>(image.counts.size())};
  for (std::size_t i = 0; i < image.counts.size(); ++i) {
    const int c = std::min<int>(image.counts[i], grid.max_count);
    gray.pixels[i] = static_cast<uint8_t>(std::lround(c * 255.0 / grid.max_count));
  }
  return EncodeGray8Png(gray);
}

absl::StatusOr<double> OccupancyIoU(const BevImage& a, const BevImage& b) {
  if (a.rows != b.rows || a.cols != b.cols) {
    return absl::InvalidArgumentError(absl::StrCat("BEV images differ in size: ", a.rows, "x",
                                                   a.cols, " vs ", b.rows, "x", b.cols));
  }
  std::size_t inter = 0, uni = 0;
  for (std::size_t i = 0; i < a.counts.size(); ++i) {
    const bool oa = a.counts[i] > 0, ob = b.counts[i] > 0;
    inter += (oa && ob);
    uni += (oa || ob);
  }
  return uni == 0 ? 1.0 : static_cast<double>(inter) / static_cast<double>(uni);
}

}  // namespace hitpr::pointcloud
