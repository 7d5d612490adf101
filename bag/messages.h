#pragma once

// Decoders for the few ROS message types a bag's clouds and poses come in, from either wire
// form: ROS 1 serialisation (packed little-endian, uint32 length prefixes) and ROS 2's CDR
// (an encapsulation header, then little- or big-endian values aligned to their size). Written
// against the message definitions, not generated code, so that no ROS headers are needed.
// Every decoder checks each length against the bytes left and names the message in errors.

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/point_cloud2.h"
#include "pointcloud/dataset.h"

namespace hitpr::bag {

enum class Encoding { kRos1, kCdr };

// sensor_msgs/PointCloud2 with its bytes owned; view() points into `data`.
struct CloudMessage {
  int64_t stamp_ns = 0;  // header.stamp
  std::string frame_id;
  uint32_t height = 0, width = 0, point_step = 0, row_step = 0;
  bool is_bigendian = false, is_dense = false;
  std::vector<PointField> fields;
  std::string data;
  PointCloud2View view() const;
};

// A stamped pose of `child_frame_id` in `frame_id` (nav_msgs/Odometry: pose.pose;
// geometry_msgs/PoseStamped: pose; geometry_msgs/TransformStamped: transform).
struct PoseMessage {
  int64_t stamp_ns = 0;
  std::string frame_id;
  std::string child_frame_id;  // empty for PoseStamped
  pointcloud::Pose pose;
};

// The ROS type names each decoder takes, in both spellings ("sensor_msgs/PointCloud2" in
// ROS 1, "sensor_msgs/msg/PointCloud2" in ROS 2).
bool IsCloudType(absl::string_view type);
bool IsPoseType(absl::string_view type);  // nav_msgs/Odometry, geometry_msgs/PoseStamped
bool IsTfType(absl::string_view type);    // tf2_msgs/TFMessage (also tf/tfMessage)

// `what` names the message in errors ("bag.bag: /points message 12").
absl::StatusOr<CloudMessage> DecodeCloud(absl::string_view bytes, Encoding encoding,
                                         const std::string& what);
absl::StatusOr<PoseMessage> DecodePose(absl::string_view type, absl::string_view bytes,
                                       Encoding encoding, const std::string& what);
absl::StatusOr<std::vector<PoseMessage>> DecodeTf(absl::string_view bytes, Encoding encoding,
                                                  const std::string& what);

}  // namespace hitpr::bag
