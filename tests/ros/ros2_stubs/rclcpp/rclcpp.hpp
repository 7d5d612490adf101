#pragma once
#include <functional>
#include <memory>
#include <string>
namespace rclcpp {
struct Logger {};
struct SensorDataQoS {
  operator size_t() const { return 5; }
};
template <class M>
struct Publisher {
  using SharedPtr = std::shared_ptr<Publisher>;
  void publish(const M&) {}
};
template <class M>
struct Subscription {
  using SharedPtr = std::shared_ptr<Subscription>;
};
class Node {
 public:
  explicit Node(const std::string&) {}
  virtual ~Node() = default;
  template <class T>
  T declare_parameter(const std::string&, const T& v) {
    return v;
  }
  template <class M>
  typename Publisher<M>::SharedPtr create_publisher(const std::string&, size_t) {
    return nullptr;
  }
  template <class M, class F>
  typename Subscription<M>::SharedPtr create_subscription(const std::string&, size_t, F) {
    return nullptr;
  }
  Logger get_logger() const { return {}; }
};
inline void init(int, char**) {}
inline void spin(std::shared_ptr<Node>) {}
inline void shutdown() {}
}  // namespace rclcpp
#define RCLCPP_WARN(logger, ...) (void)(logger)
