// ROS message decoders (bag/messages.h) in both wire forms, and the PointCloud2 layout check
// (common/point_cloud2.h) on whatever cloud decodes: the first byte picks the decoder, the
// rest is the message. Any bytes give a value or an error, never a crash or an allocation the
// bytes cannot back.
#include <cstddef>
#include <cstdint>

#include "bag/messages.h"
#include "common/point_cloud2.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  using hitpr::bag::Encoding;
  const Encoding enc = (data[0] & 1) ? Encoding::kCdr : Encoding::kRos1;
  const absl::string_view bytes(reinterpret_cast<const char*>(data + 1), size - 1);
  switch ((data[0] >> 1) % 4) {
    case 0: {
      auto cloud = hitpr::bag::DecodeCloud(bytes, enc, "fuzz");
      if (cloud.ok()) {
        hitpr::PointCloud2Options o;
        o.max_points = 1 << 20;
        auto points = hitpr::DecodePointCloud2(cloud->view(), o);
        if (points.ok() && points->size() > uint64_t{cloud->height} * cloud->width)
          __builtin_trap();
      }
      break;
    }
    case 1:
      hitpr::bag::DecodePose("nav_msgs/Odometry", bytes, enc, "fuzz").status().IgnoreError();
      break;
    case 2:
      hitpr::bag::DecodePose("geometry_msgs/msg/PoseStamped", bytes, enc, "fuzz")
          .status()
          .IgnoreError();
      break;
    default:
      hitpr::bag::DecodeTf(bytes, enc, "fuzz").status().IgnoreError();
  }
  return 0;
}
