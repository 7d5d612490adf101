#pragma once

// BagSource: a bag as a stream of places, what `hitpr ingest --format rosbag|rosbag2` sends:
// the clouds of one PointCloud2 topic, each with its pose (from a pose topic, the /tf tree
// or a trajectory file, interpolated at the cloud's stamp), thinned to keyframes, keyed by
// the bag's name, the topic and the cloud's stamp so that a rerun adds nothing twice.
// Create() reads every pose first (one pass over the pose topics), Next() then streams the
// clouds. Not thread-safe.

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "bag/reader.h"
#include "bag/trajectory.h"
#include "common/point_cloud.h"

namespace hitpr::bag {

struct BagSourceOptions {
  BagFormat format = BagFormat::kRosbag2;
  std::string path;
  // The cloud topic; empty: the bag's only sensor_msgs/PointCloud2 topic (several: an error
  // listing them).
  std::string topic;
  // Poses, at most one source: a pose topic (nav_msgs/Odometry or geometry_msgs/PoseStamped),
  // the /tf tree (fixed_frame and base_frame both set: the pose of base_frame in
  // fixed_frame), or a file. None given: the bag's only pose topic when it has exactly one;
  // else the places carry no pose.
  std::string pose_topic;
  std::string fixed_frame, base_frame;
  std::string pose_file;
  PoseFileFormat pose_file_format = PoseFileFormat::kTum;
  // A cloud needs pose samples within this many seconds either side of its stamp; one
  // without is skipped and counted (when the bag has a pose source).
  double max_pose_gap_s = 0.2;
  KeyframeOptions keyframes;
  int64_t max_points = 10'000'000;  // per cloud, before dropping NaNs
};

struct BagPlace {
  PointCloud cloud;      // sensor frame, metres; NaN and infinite points dropped
  int64_t stamp_ns = 0;  // header.stamp (the log time when the header has none)
  std::optional<pointcloud::Pose> pose;
  std::string key;       // "<topic>@<stamp_ns>", unique within the bag
  uint64_t message = 0;  // the cloud's number on its topic, from 0
  uint64_t points_dropped = 0;
};

struct BagCounts {
  uint64_t clouds = 0;                // cloud messages read
  uint64_t no_pose = 0;               // skipped: no pose within max_pose_gap_s
  uint64_t spaced = 0;                // skipped: under every_m / every_deg from the last place
  uint64_t unreadable = 0;            // skipped: a message that does not decode (reasons below)
  uint64_t points_dropped = 0;        // NaN / infinite points of the places yielded
  std::vector<std::string> failures;  // the first 20 reasons
};

class BagSource {
 public:
  static absl::StatusOr<std::unique_ptr<BagSource>> Create(const BagSourceOptions& options);
  // The next place; nullopt at the end. A message that does not decode is counted and
  // skipped; an error of the bag itself (a damaged chunk, a truncated record) is returned.
  absl::StatusOr<std::optional<BagPlace>> Next();
  const BagCounts& counts() const { return counts_; }
  // Messages on the cloud topic (for a progress bar).
  uint64_t cloud_messages() const { return reader_->Topics()[cloud_topic_].messages; }
  // One line: the cloud topic and where the poses come from.
  const std::string& description() const { return description_; }

 private:
  BagSource() = default;
  absl::Status ResolveTopics();
  absl::Status LoadPoses();
  std::optional<pointcloud::Pose> PoseAt(int64_t stamp_ns, uint64_t message) const;

  BagSourceOptions options_;
  std::unique_ptr<BagReader> reader_;
  std::unique_ptr<MessageCursor> cursor_;
  int cloud_topic_ = -1;
  enum class Poses { kNone, kTopic, kTf, kFile } poses_ = Poses::kNone;
  int pose_topic_ = -1;
  Trajectory trajectory_;
  TfTree tf_;
  std::vector<pointcloud::Pose> by_index_;
  std::unique_ptr<KeyframeSelector> keyframes_;
  BagCounts counts_;
  std::string description_;
};

}  // namespace hitpr::bag
