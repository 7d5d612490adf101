#pragma once
#include <memory>
#include <string>
#include <vector>

#include "builtin_interfaces/msg/time.hpp"
namespace std_msgs::msg {
struct Header {
  builtin_interfaces::msg::Time stamp;
  std::string frame_id;
};
}  // namespace std_msgs::msg
namespace sensor_msgs::msg {
struct PointField {
  std::string name;
  uint32_t offset;
  uint8_t datatype;
  uint32_t count;
};
struct PointCloud2 {
  std_msgs::msg::Header header;
  uint32_t height, width;
  std::vector<PointField> fields;
  bool is_bigendian;
  uint32_t point_step, row_step;
  std::vector<uint8_t> data;
  bool is_dense;
  using ConstSharedPtr = std::shared_ptr<const PointCloud2>;
};
}  // namespace sensor_msgs::msg
