// hitpr_ros2_node: the ROS 2 (rclcpp) twin of hitpr_ros (ros/node.h), on the same client
// library: PointCloud2 on `points` and nav_msgs/Odometry on `odom` in; every `every_m` metres
// the cloud, as the driver sent it (hitpr's POINTCLOUD2 wire layout, no repacking), is queried
// with verification, each verified match published as hitpr_ros2/msg/LoopClosure on
// ~/loop_closures, and the cloud added as a place with its interpolated odometry pose.
// Parameters: server, token, map, session, every_m, k, verify_k, closures_per_cloud,
// exclude_recent_s, max_pose_gap, add_places. Network calls run on a worker thread.
//
// Built only where rclcpp is found (ROS 2 is not packaged for Debian 12, where hitpr's CI
// runs), so this file is compiled by ROS 2 users, not by hitpr's CI.

#include <algorithm>
#include <array>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <nav_msgs/msg/odometry.hpp>
#include <optional>
#include <rclcpp/rclcpp.hpp>
#include <sensor_msgs/msg/point_cloud2.hpp>
#include <string_view>
#include <thread>

#include "client/map_client.h"
#include "client/wire.h"
#include "common/point_cloud2.h"
#include "hitpr_ros2/msg/loop_closure.hpp"

namespace {

using hitpr_ros2::msg::LoopClosure;
using nav_msgs::msg::Odometry;
using sensor_msgs::msg::PointCloud2;

int64_t Ns(const builtin_interfaces::msg::Time& t) {
  return int64_t{t.sec} * 1'000'000'000 + t.nanosec;
}

struct Stamped {
  int64_t t;
  double p[3], q[4];  // x y z, w x y z
};

class HitprRos2Node : public rclcpp::Node {
 public:
  HitprRos2Node() : Node("hitpr_ros2") {
    hitpr::client::MapClientOptions o;
    o.target = declare_parameter<std::string>("server", "127.0.0.1:50051");
    o.token = declare_parameter<std::string>("token", "");
    map_ = declare_parameter<std::string>("map", "ros");
    session_ = declare_parameter<std::string>("session", "hitpr_ros2");
    every_m_ = declare_parameter<double>("every_m", 2.0);
    k_ = declare_parameter<int>("k", 5);
    verify_k_ = declare_parameter<int>("verify_k", 10);
    per_cloud_ = declare_parameter<int>("closures_per_cloud", 1);
    exclude_recent_s_ = declare_parameter<double>("exclude_recent_s", 20.0);
    max_gap_ns_ = static_cast<int64_t>(declare_parameter<double>("max_pose_gap", 0.2) * 1e9);
    add_places_ = declare_parameter<bool>("add_places", true);
    auto client = hitpr::client::MapClient::Create(o);
    if (!client.ok()) throw std::runtime_error(std::string(client.status().message()));
    client_ = std::move(*client);
    pub_ = create_publisher<LoopClosure>("~/loop_closures", 20);
    odom_sub_ = create_subscription<Odometry>(
        "odom", 200, [this](Odometry::ConstSharedPtr m) { OnOdometry(*m); });
    cloud_sub_ = create_subscription<PointCloud2>(
        "points", rclcpp::SensorDataQoS(), [this](PointCloud2::ConstSharedPtr m) { OnCloud(m); });
    worker_ = std::thread([this] { Work(); });
  }
  ~HitprRos2Node() override {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
    }
    cv_.notify_all();
    worker_.join();
  }

 private:
  struct Keyframe {
    PointCloud2::ConstSharedPtr cloud;
    Stamped pose;
  };

  void OnOdometry(const Odometry& m) {
    const auto& p = m.pose.pose;
    odom_.push_back({Ns(m.header.stamp),
                     {p.position.x, p.position.y, p.position.z},
                     {p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z}});
    while (odom_.size() > 2000) odom_.pop_front();
    Resolve();
  }
  void OnCloud(PointCloud2::ConstSharedPtr m) {
    pending_.push_back(std::move(m));
    Resolve();
    while (pending_.size() > 20) pending_.pop_front();
  }
  // Linear position, normalised linear quaternion between the odometry samples either side.
  bool PoseAt(int64_t t, Stamped* out) const {
    auto hi = std::lower_bound(odom_.begin(), odom_.end(), t,
                               [](const Stamped& s, int64_t v) { return s.t < v; });
    if (hi != odom_.end() && hi->t == t) {
      *out = *hi;
      return true;
    }
    if (hi == odom_.end() || hi == odom_.begin()) return false;
    auto lo = hi - 1;
    if (t - lo->t > max_gap_ns_ || hi->t - t > max_gap_ns_) return false;
    const double u = double(t - lo->t) / double(hi->t - lo->t);
    double dot = 0, n = 0;
    for (int i = 0; i < 4; ++i) dot += lo->q[i] * hi->q[i];
    out->t = t;
    for (int i = 0; i < 3; ++i) out->p[i] = (1 - u) * lo->p[i] + u * hi->p[i];
    for (int i = 0; i < 4; ++i) {
      out->q[i] = (1 - u) * lo->q[i] + u * (dot < 0 ? -hi->q[i] : hi->q[i]);
      n += out->q[i] * out->q[i];
    }
    for (double& v : out->q) v /= std::sqrt(n);
    return true;
  }
  void Resolve() {
    while (!pending_.empty() && !odom_.empty() &&
           odom_.back().t >= Ns(pending_.front()->header.stamp)) {
      auto cloud = pending_.front();
      pending_.pop_front();
      Stamped pose;
      if (!PoseAt(Ns(cloud->header.stamp), &pose)) continue;
      if (last_) travelled_ += std::hypot(pose.p[0] - last_->p[0], pose.p[1] - last_->p[1]);
      const bool keep = !kept_ || travelled_ >= every_m_;
      last_ = pose;
      if (!keep) continue;
      kept_ = true;
      travelled_ = 0;
      std::lock_guard<std::mutex> lock(mu_);
      if (queue_.size() >= 4) queue_.pop_front();
      queue_.push_back({cloud, pose});
      cv_.notify_one();
    }
  }
  void Work() {
    for (;;) {
      Keyframe k;
      {
        std::unique_lock<std::mutex> lock(mu_);
        cv_.wait(lock, [&] { return stop_ || !queue_.empty(); });
        if (stop_) return;
        k = std::move(queue_.front());
        queue_.pop_front();
      }
      Process(k);
    }
  }
  void Process(const Keyframe& k) {
    const PointCloud2& m = *k.cloud;
    hitpr::PointCloud2View v;
    v.height = m.height;
    v.width = m.width;
    for (const auto& f : m.fields) v.fields.push_back({f.name, f.offset, f.datatype, f.count});
    v.is_bigendian = m.is_bigendian;
    v.point_step = m.point_step;
    v.row_step = m.row_step;
    v.data = std::string_view(reinterpret_cast<const char*>(m.data.data()), m.data.size());
    const hitpr::v1::PointCloud wire = hitpr::client::ToWire(v, /*raw=*/true);
    const int64_t stamp = Ns(m.header.stamp);
    hitpr::v1::QueryPlaceRequest req;
    req.set_map(map_);
    req.set_k(k_);
    req.set_verify(true);
    req.set_verify_k(verify_k_);
    req.mutable_filter()->set_max_timestamp(stamp / 1e9 - exclude_recent_s_);
    *req.mutable_cloud() = wire;
    auto resp = client_->QueryPlace(req);
    if (resp.ok()) {
      int published = 0;
      for (const auto& match : resp->matches()) {
        if (!match.verified() || published++ >= per_cloud_) continue;
        LoopClosure c;
        c.verdict = LoopClosure::VERIFIED;
        c.stamp = m.header.stamp;
        c.frame_id = m.header.frame_id;
        c.map = map_;
        c.place_id = match.place().id();
        c.place_session = match.place().session();
        c.place_timestamp = match.place().timestamp();
        c.place_has_pose = match.place().has_pose();
        const auto put = [](const hitpr::v1::Pose& p, std::array<double, 7>& o) {
          o = {p.position().x(),    p.position().y(),    p.position().z(),   p.orientation().x(),
               p.orientation().y(), p.orientation().z(), p.orientation().w()};
        };
        if (c.place_has_pose) put(match.place().pose(), c.place_pose);
        put(match.relative_pose(), c.relative_pose);
        const double st =
            std::max(match.rmse(), 0.05f) / std::sqrt(std::max(match.fitness(), 0.01f));
        for (int i = 0; i < 3; ++i) {
          c.covariance[7 * i] = st * st;
          c.covariance[7 * (i + 3)] = st * st / 100.0;
        }
        c.score = match.score();
        c.fitness = match.fitness();
        c.rmse = match.rmse();
        c.overlap = match.overlap();
        c.ambiguity = match.ambiguity();
        pub_->publish(c);
      }
    } else {
      RCLCPP_WARN(get_logger(), "query: %s", std::string(resp.status().message()).c_str());
    }
    if (!add_places_) return;
    hitpr::v1::PlaceInput place;
    *place.mutable_cloud() = wire;
    place.set_session(session_);
    place.set_timestamp(stamp / 1e9);
    auto* pose = place.mutable_pose();
    pose->mutable_position()->set_x(k.pose.p[0]);
    pose->mutable_position()->set_y(k.pose.p[1]);
    pose->mutable_position()->set_z(k.pose.p[2]);
    pose->mutable_orientation()->set_w(k.pose.q[0]);
    pose->mutable_orientation()->set_x(k.pose.q[1]);
    pose->mutable_orientation()->set_y(k.pose.q[2]);
    pose->mutable_orientation()->set_z(k.pose.q[3]);
    place.set_idempotency_key(session_ + "/" + m.header.frame_id + "@" + std::to_string(stamp));
    if (auto a = client_->AddPlace(map_, place); !a.ok()) {
      RCLCPP_WARN(get_logger(), "add: %s", std::string(a.status().message()).c_str());
    }
  }

  std::unique_ptr<hitpr::client::MapClient> client_;
  std::string map_, session_;
  double every_m_, exclude_recent_s_;
  int k_, verify_k_, per_cloud_;
  int64_t max_gap_ns_;
  bool add_places_;
  rclcpp::Publisher<LoopClosure>::SharedPtr pub_;
  rclcpp::Subscription<Odometry>::SharedPtr odom_sub_;
  rclcpp::Subscription<PointCloud2>::SharedPtr cloud_sub_;
  std::deque<Stamped> odom_;
  std::deque<PointCloud2::ConstSharedPtr> pending_;
  std::optional<Stamped> last_;
  bool kept_ = false;
  double travelled_ = 0;
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Keyframe> queue_;
  bool stop_ = false;
  std::thread worker_;
};

}  // namespace

int main(int argc, char** argv) {
  rclcpp::init(argc, argv);
  rclcpp::spin(std::make_shared<HitprRos2Node>());
  rclcpp::shutdown();
  return 0;
}
