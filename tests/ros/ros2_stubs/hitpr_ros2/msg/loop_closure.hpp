#pragma once
#include <array>
#include <string>

#include "builtin_interfaces/msg/time.hpp"
namespace hitpr_ros2::msg {
struct LoopClosure {
  static constexpr uint8_t VERIFIED = 1;
  uint8_t verdict;
  builtin_interfaces::msg::Time stamp;
  std::string frame_id, map;
  uint64_t place_id;
  std::string place_session;
  double place_timestamp;
  bool place_has_pose;
  std::array<double, 7> place_pose, relative_pose;
  std::array<double, 36> covariance;
  float score, fitness, rmse, overlap, ambiguity;
};
}  // namespace hitpr_ros2::msg
