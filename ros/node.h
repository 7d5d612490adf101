#pragma once

// hitpr_ros: a ROS 1 node between a robot and a hitpr map server. It subscribes to a
// sensor_msgs/PointCloud2 topic and a nav_msgs/Odometry topic; every `every_m` metres
// travelled (or `every_deg` turned) it queries the map with the cloud as the driver sent it
// (the PointCloud2 layout, forwarded without repacking), with verification, publishes each
// verified match as a hitpr_ros/LoopClosure on ~loop_closures, then adds the cloud as a
// place with its odometry pose. Network calls run on a worker thread, never in a ROS callback;
// when the worker falls behind, the oldest waiting keyframe is dropped and counted.

#include <nav_msgs/Odometry.h>
#include <ros/ros.h>
#include <sensor_msgs/PointCloud2.h>

#include <condition_variable>
#include <deque>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "bag/trajectory.h"
#include "client/map_client.h"

namespace hitpr::ros_node {

struct NodeOptions {
  client::MapClientOptions client;  // server address (target), token, TLS
  std::string map = "ros";          // created (with the thresholds below) when missing
  std::string session;              // empty: "<node name>-<start time>"
  double every_m = 2.0;             // a keyframe every this many metres
  double every_deg = 0;             // and every this many degrees (0: off)
  int k = 5, verify_k = 0;          // verify_k 0: the map's default (10, or its sensor profile's)
  // Verified matches published per cloud, best first (several: neighbouring places that also
  // register, each a constraint of its own).
  int closures_per_cloud = 1;
  // Places of the last `exclude_recent_s` seconds are not candidates (the robot's own trail).
  double exclude_recent_s = 20;
  // Set on a map this node creates (0: the server's defaults).
  double min_fitness = 0, max_rmse = 0, min_overlap = 0;
  // ... and its sensor profile ("" none: the server's pipeline) and verification degrees of
  // freedom (0: the profile's; 6 levels every scan, for handheld and legged robots).
  std::string sensor;
  int verify_dof = 0;
  double max_pose_gap_s = 0.2;  // odometry within this of the cloud's stamp, both sides
  bool add_places = true;       // false: query only (a robot localising on a fixed map)
  int queue = 4;                // keyframes waiting for the worker
};

class HitprRosNode {
 public:
  static absl::StatusOr<std::unique_ptr<HitprRosNode>> Create(const NodeOptions& options,
                                                              ros::NodeHandle& nh,
                                                              ros::NodeHandle& private_nh);
  ~HitprRosNode();

 private:
  struct Keyframe {
    sensor_msgs::PointCloud2ConstPtr cloud;
    pointcloud::Pose pose;
  };
  explicit HitprRosNode(const NodeOptions& options)
      : options_(options), keyframes_(Keyframes(options)) {}
  static bag::KeyframeOptions Keyframes(const NodeOptions& o) { return {o.every_m, o.every_deg}; }
  void OnOdometry(const nav_msgs::OdometryConstPtr& msg);
  void OnCloud(const sensor_msgs::PointCloud2ConstPtr& msg);
  void Work();
  void Process(const Keyframe& k);

  absl::Status EnsureMap();
  NodeOptions options_;
  std::unique_ptr<client::MapClient> client_;
  ros::Subscriber cloud_sub_, odom_sub_;
  ros::Publisher closures_pub_;
  // The ROS callback thread's (a single-threaded spinner): the last odometry samples, and the
  // clouds waiting for the odometry sample after their stamp.
  std::deque<std::pair<int64_t, pointcloud::Pose>> odom_window_;
  std::deque<sensor_msgs::PointCloud2ConstPtr> pending_;
  bag::KeyframeSelector keyframes_;
  void ResolvePending(bool flush);
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Keyframe> queue_;
  bool stop_ = false;
  uint64_t dropped_ = 0, no_pose_ = 0, closures_ = 0, places_ = 0;
  std::thread worker_;
};

}  // namespace hitpr::ros_node
