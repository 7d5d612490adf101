#pragma once

// Poses for the clouds of a bag: a stamped trajectory interpolated at each cloud's stamp, a
// transform tree built from /tf and /tf_static, trajectory files (TUM, CSV, KITTI), and the
// keyframe rule that turns a 10 Hz stream into a place every few metres.

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "bag/messages.h"
#include "pointcloud/dataset.h"

namespace hitpr::bag {

// a * b (b expressed in a's frame), and the inverse.
pointcloud::Pose Compose(const pointcloud::Pose& a, const pointcloud::Pose& b);
pointcloud::Pose Inverse(const pointcloud::Pose& a);

// Stamped poses of one frame. Add in any order, then Finish() (sorts; a repeated stamp keeps
// the last pose given).
class Trajectory {
 public:
  void Add(int64_t stamp_ns, const pointcloud::Pose& pose) { samples_.push_back({stamp_ns, pose}); }
  void Finish();
  std::size_t size() const { return samples_.size(); }
  bool empty() const { return samples_.empty(); }
  // The pose at `stamp_ns`: position linear, orientation slerp between the samples either side,
  // each at most `max_gap_ns` away; a sample within 1 ms of it when it lies outside the
  // trajectory's span. nullopt when no such samples exist.
  std::optional<pointcloud::Pose> At(int64_t stamp_ns, int64_t max_gap_ns) const;

 private:
  struct Sample {
    int64_t t;
    pointcloud::Pose pose;
  };
  std::vector<Sample> samples_;
};

// tf2's tree: each child frame has one parent; an edge is static (/tf_static) or a
// trajectory (/tf). Frame names lose a leading '/'.
class TfTree {
 public:
  void Add(const PoseMessage& transform, bool is_static);
  void Finish();
  // The pose of `frame` in `fixed_frame` at `stamp_ns` (every dynamic edge on the path
  // interpolated as Trajectory::At); NotFound naming the frame when the two are not connected
  // or an edge has no transform near the stamp.
  absl::StatusOr<pointcloud::Pose> Lookup(const std::string& fixed_frame, const std::string& frame,
                                          int64_t stamp_ns, int64_t max_gap_ns) const;
  bool empty() const { return edges_.empty(); }

 private:
  struct Edge {
    std::string parent;
    bool is_static = false;
    pointcloud::Pose fixed;
    Trajectory moving;
  };
  // The pose of `frame` in each of its ancestors, nearest first (the frame itself first, as
  // the identity); NotFound when an edge has no pose at the stamp.
  absl::StatusOr<std::vector<std::pair<std::string, pointcloud::Pose>>> Chain(
      const std::string& frame, int64_t stamp_ns, int64_t max_gap_ns) const;
  std::map<std::string, Edge> edges_;  // by child frame
};

enum class PoseFileFormat { kTum, kCsv, kKitti };

// "tum" (timestamp tx ty tz qx qy qz qw per line, '#' comments), "csv" (a header naming
// columns t|time|timestamp, x, y, z, qx, qy, qz, qw; seconds), "kitti" (12 values of a 3x4
// matrix per line, the i-th line for the i-th cloud of the topic).
absl::StatusOr<PoseFileFormat> ParsePoseFileFormat(const std::string& name);

struct PoseFile {
  Trajectory stamped;                      // tum, csv
  std::vector<pointcloud::Pose> by_index;  // kitti
};
absl::StatusOr<PoseFile> ReadPoseFile(const std::string& path, PoseFileFormat format);

// A place every `every_m` metres travelled (path length since the last place) or every
// `every_deg` degrees turned (against the last place's orientation); 0 disables a rule; both
// 0 keeps every cloud. The first cloud is always kept.
struct KeyframeOptions {
  double every_m = 0;
  double every_deg = 0;
  bool enabled() const { return every_m > 0 || every_deg > 0; }
};
class KeyframeSelector {
 public:
  explicit KeyframeSelector(const KeyframeOptions& options) : options_(options) {}
  bool Accept(const pointcloud::Pose& pose);

 private:
  KeyframeOptions options_;
  std::optional<pointcloud::Pose> last_seen_, last_kept_;
  double travelled_ = 0;
};

}  // namespace hitpr::bag
