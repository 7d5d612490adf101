#pragma once
#include <memory>

#include "sensor_msgs/msg/point_cloud2.hpp"
namespace nav_msgs::msg {
struct P {
  double x, y, z;
};
struct Q {
  double x, y, z, w;
};
struct Pose {
  P position;
  Q orientation;
};
struct PWC {
  Pose pose;
};
struct Odometry {
  std_msgs::msg::Header header;
  PWC pose;
  using ConstSharedPtr = std::shared_ptr<const Odometry>;
};
}  // namespace nav_msgs::msg
