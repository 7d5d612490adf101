#pragma once

// Datasets on disk: an ordered list of frames (cloud files) with optional timestamps and
// poses. Opening a dataset reads only its index files (poses, CSVs, directory listings);
// clouds are read on demand with ReadFrame.

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/point_cloud.h"
#include "pointcloud/io.h"

namespace hitpr::pointcloud {

struct Pose {
  std::array<double, 3> position{0, 0, 0};        // metres
  std::array<double, 4> orientation{1, 0, 0, 0};  // unit quaternion w, x, y, z
};

struct Frame {
  std::string path;      // the cloud file
  std::string key;       // stable identifier within the dataset (file name without folder)
  int64_t index = 0;     // frame number (from the file name where the format numbers them)
  double timestamp = 0;  // seconds; 0 when the dataset has none
  std::optional<Pose> pose;
};

enum class DatasetFormat {
  kKittiBev,  // PATH/imgs/NNNNNN.png + PATH/pose.txt (3x4 LiDAR poses, one line per frame)
  kKitti,     // odometry sequence: PATH/velodyne/*.bin, poses.txt, calib.txt, times.txt
  kPnv,       // PointNetVLAD run folder: pointcloud_locations_*.csv + pointcloud_*/ *.bin
  kFiles,     // PATH/*.bin|*.pcd|*.png sorted by name, optional PATH/poses.csv
};

absl::StatusOr<DatasetFormat> ParseDatasetFormat(absl::string_view name);
const char* DatasetFormatName(DatasetFormat format);

struct Dataset {
  DatasetFormat format = DatasetFormat::kFiles;
  std::string root;
  CloudFormat cloud_format = CloudFormat::kAuto;
  std::vector<Frame> frames;
  // Things the caller should tell the user (e.g. a calibration that had to be assumed).
  std::vector<std::string> warnings;
};

// Opens the dataset at `path`. Errors name the file and line that is malformed.
absl::StatusOr<Dataset> OpenDataset(DatasetFormat format, const std::string& path);

// A dataset named on a command line: "FORMAT:PATH", optionally with a range of frames
// "FORMAT:PATH#FIRST-LAST" (0-based positions in the dataset's frame order, both included; for
// kitti-bev and KITTI sequences the position is the frame number). A '#' not followed by
// digits, '-' and digits to the end belongs to the path.
struct DatasetSpec {
  DatasetFormat format = DatasetFormat::kFiles;
  std::string path;
  int64_t first = 0;
  int64_t last = -1;  // -1: to the end
  bool ranged() const { return first != 0 || last != -1; }
};
// InvalidArgument naming the spec when the format is unknown, the colon is missing or the
// range is empty (LAST < FIRST).
absl::StatusOr<DatasetSpec> ParseDatasetSpec(absl::string_view spec);
// OpenDataset, then only the frames of the range (their index and key unchanged);
// InvalidArgument when the range starts beyond the last frame.
absl::StatusOr<Dataset> OpenDatasetSpec(const DatasetSpec& spec);
absl::StatusOr<Dataset> OpenDatasetSpec(absl::string_view spec);

// Reads the cloud of one frame in the dataset's cloud format.
absl::StatusOr<PointCloud> ReadFrame(const Dataset& dataset, const Frame& frame);

// KITTI odometry ground truth as LiDAR poses: for each line of `poses_path` (a camera-0 pose,
// 12 numbers, KITTI's poses.txt), Tr^-1 * P * Tr, with Tr (velodyne to camera 0, 3x4 row-major)
// the 12 numbers after `key` on the first line of `calib_path` that starts with it (KITTI's
// calib.txt: "Tr:"). Errors name the file, the line and what was expected.
absl::StatusOr<std::vector<Pose>> ReadKittiLidarPoses(const std::string& poses_path,
                                                      const std::string& calib_path,
                                                      absl::string_view key = "Tr:");

// Parses a 3x4 row-major pose (12 numbers) into a Pose. `what` names the input in errors.
absl::StatusOr<Pose> PoseFromMatrix3x4(const std::array<double, 12>& m, absl::string_view what);

// Rotation matrix (row-major 3x3) <-> unit quaternion (w, x, y, z, w >= 0).
std::array<double, 4> QuaternionFromRotation(const std::array<double, 9>& r);

}  // namespace hitpr::pointcloud
