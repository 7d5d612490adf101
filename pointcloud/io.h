#pragma once

// Point-cloud file formats. Every reader returns absl::StatusOr with a message that names the
// file, the byte offset or line where it went wrong, and what was expected. Readers never
// return a cloud with non-finite values or a size that contradicts the file.

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/point_cloud.h"
#include "pointcloud/bev.h"

namespace hitpr::pointcloud {

enum class CloudFormat {
  kAuto,      // from the extension (.pcd, .png, .bin: PNV if it looks like one, else KITTI)
  kKittiBin,  // float32 x y z reflectance, 16 bytes per point, no header
  kPnvBin,    // PointNetVLAD benchmark submap: float64 x y z, exactly 4096 points
  kPcd,       // PCD v0.7, DATA ascii or binary
  kBevPng,    // kitti-bev frame: 8-bit grayscale BEV image lifted to a 2.5-D cloud
};

// "auto", "kitti", "pnv", "pcd", "bev" (also "kitti-bev", "png"); InvalidArgument otherwise.
absl::StatusOr<CloudFormat> ParseCloudFormat(absl::string_view name);
const char* CloudFormatName(CloudFormat format);

inline constexpr std::size_t kPnvPoints = 4096;
inline constexpr std::size_t kPnvFileBytes = kPnvPoints * 3 * sizeof(double);

// Picks the format of `path` from its extension and, for .bin, its size and content.
absl::StatusOr<CloudFormat> DetectFormat(const std::string& path);

struct ReadOptions {
  CloudFormat format = CloudFormat::kAuto;
  BevGridOptions bev;  // geometry used to lift BEV images
};

absl::StatusOr<PointCloud> ReadCloud(const std::string& path, const ReadOptions& options = {});

// Parsers over bytes already in memory; `name` is used in error messages.
absl::StatusOr<PointCloud> ParseKittiBin(absl::string_view bytes, absl::string_view name);
absl::StatusOr<PointCloud> ParsePnvBin(absl::string_view bytes, absl::string_view name);
absl::StatusOr<PointCloud> ParsePcd(absl::string_view bytes, absl::string_view name);

// Writers. KITTI bin writes intensity 0 when the cloud has none. PNV bin requires exactly
// 4096 points. PCD writes x y z [intensity] as float32, ascii or binary.
std::string SerializeKittiBin(const PointCloud& cloud);
absl::StatusOr<std::string> SerializePnvBin(const PointCloud& cloud);
std::string SerializePcd(const PointCloud& cloud, bool binary);

// Writes `cloud` in the format named by `format` (kAuto: from the extension of `path`).
absl::Status WriteCloud(const PointCloud& cloud, const std::string& path,
                        CloudFormat format = CloudFormat::kAuto, bool pcd_binary = true);

}  // namespace hitpr::pointcloud
