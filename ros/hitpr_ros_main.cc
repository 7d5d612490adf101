// hitpr_ros: see node.h. Parameters (private, ~name): server, token, token_file, tls_ca, map,
// session, every_m, every_deg, k, verify_k, closures_per_cloud, exclude_recent_s, min_fitness,
// max_rmse, min_overlap, sensor, verify_dof, max_pose_gap, add_places, queue. Topics: points
// (sensor_msgs/PointCloud2) and odom (nav_msgs/Odometry) in, ~loop_closures (hitpr_ros/LoopClosure)
// out; remap them.

#include <fstream>

#include "ros/node.h"

int main(int argc, char** argv) {
  ros::init(argc, argv, "hitpr_ros");
  ros::NodeHandle nh, pnh("~");
  hitpr::ros_node::NodeOptions o;
  pnh.param<std::string>("server", o.client.target, "127.0.0.1:50051");
  pnh.param<std::string>("token", o.client.token, "");
  std::string token_file;
  pnh.param<std::string>("token_file", token_file, "");
  if (!token_file.empty()) {
    std::ifstream in(token_file);
    if (!in || !(in >> o.client.token)) {
      ROS_FATAL("hitpr_ros: ~token_file %s: cannot read a token from it", token_file.c_str());
      return 2;
    }
  }
  pnh.param<std::string>("tls_ca", o.client.tls_ca, "");
  pnh.param<std::string>("map", o.map, o.map);
  pnh.param<std::string>("session", o.session, "");
  pnh.param("every_m", o.every_m, o.every_m);
  pnh.param("every_deg", o.every_deg, o.every_deg);
  pnh.param("k", o.k, o.k);
  pnh.param("verify_k", o.verify_k, o.verify_k);
  pnh.param("closures_per_cloud", o.closures_per_cloud, o.closures_per_cloud);
  pnh.param("exclude_recent_s", o.exclude_recent_s, o.exclude_recent_s);
  pnh.param("min_fitness", o.min_fitness, o.min_fitness);
  pnh.param("max_rmse", o.max_rmse, o.max_rmse);
  pnh.param("min_overlap", o.min_overlap, o.min_overlap);
  pnh.param("sensor", o.sensor, o.sensor);
  pnh.param("verify_dof", o.verify_dof, o.verify_dof);
  pnh.param("max_pose_gap", o.max_pose_gap_s, o.max_pose_gap_s);
  pnh.param("add_places", o.add_places, o.add_places);
  pnh.param("queue", o.queue, o.queue);
  auto node = hitpr::ros_node::HitprRosNode::Create(o, nh, pnh);
  if (!node.ok()) {
    ROS_FATAL("%s", std::string(node.status().message()).c_str());
    return 2;
  }
  ros::spin();
  return 0;
}
