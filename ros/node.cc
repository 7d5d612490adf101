#include "ros/node.h"

#include <hitpr_ros/LoopClosure.h>

#include <cmath>
#include <optional>

#include "absl/strings/str_cat.h"
#include "client/wire.h"
#include "common/point_cloud2.h"

namespace hitpr::ros_node {
namespace {

int64_t Ns(const ros::Time& t) { return static_cast<int64_t>(t.toNSec()); }

// The driver's message as hitpr's PointCloud2 view: the bytes are not copied here.
PointCloud2View View(const sensor_msgs::PointCloud2& m) {
  PointCloud2View v;
  v.height = m.height;
  v.width = m.width;
  for (const auto& f : m.fields) v.fields.push_back({f.name, f.offset, f.datatype, f.count});
  v.is_bigendian = m.is_bigendian;
  v.point_step = m.point_step;
  v.row_step = m.row_step;
  v.data = std::string_view(reinterpret_cast<const char*>(m.data.data()), m.data.size());
  v.is_dense = m.is_dense;
  return v;
}

void Put7(const v1::Pose& p, boost::array<double, 7>& out) {
  out = {p.position().x(),    p.position().y(),    p.position().z(),   p.orientation().x(),
         p.orientation().y(), p.orientation().z(), p.orientation().w()};
}

}  // namespace

absl::StatusOr<std::unique_ptr<HitprRosNode>> HitprRosNode::Create(const NodeOptions& options,
                                                                   ros::NodeHandle& nh,
                                                                   ros::NodeHandle& private_nh) {
  if (!(options.every_m >= 0) || !(options.every_deg >= 0) || options.k < 1 ||
      options.verify_k < 0 || options.verify_k > 50 || options.queue < 1 ||
      options.closures_per_cloud < 1 || !(options.max_pose_gap_s > 0)) {
    return absl::InvalidArgumentError(
        "hitpr_ros: every_m and every_deg must be >= 0, k >= 1, verify_k in 0..50, queue >= 1, "
        "closures_per_cloud >= 1, max_pose_gap > 0");
  }
  auto node = std::unique_ptr<HitprRosNode>(new HitprRosNode(options));
  if (node->options_.session.empty()) {
    node->options_.session =
        absl::StrCat(ros::this_node::getName().substr(1), "-", ros::WallTime::now().sec);
  }
  auto client = client::MapClient::Create(options.client);
  if (!client.ok()) return client.status();
  node->client_ = std::move(*client);
  node->closures_pub_ = private_nh.advertise<hitpr_ros::LoopClosure>("loop_closures", 20);
  node->odom_sub_ = nh.subscribe("odom", 200, &HitprRosNode::OnOdometry, node.get());
  node->cloud_sub_ = nh.subscribe("points", 4, &HitprRosNode::OnCloud, node.get());
  node->worker_ = std::thread([n = node.get()] { n->Work(); });
  ROS_INFO(
      "hitpr_ros: server %s, map '%s', session '%s', a place every %.1f m%s; clouds from %s, "
      "odometry from %s, loop closures on %s",
      options.client.target.c_str(), options.map.c_str(), node->options_.session.c_str(),
      options.every_m,
      options.every_deg > 0 ? absl::StrCat(" or ", options.every_deg, " deg").c_str() : "",
      node->cloud_sub_.getTopic().c_str(), node->odom_sub_.getTopic().c_str(),
      node->closures_pub_.getTopic().c_str());
  return node;
}

HitprRosNode::~HitprRosNode() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
  }
  cv_.notify_all();
  if (worker_.joinable()) worker_.join();
  ROS_INFO(
      "hitpr_ros: %llu places added, %llu loop closures published, %llu keyframes dropped "
      "(worker behind), %llu clouds without odometry",
      static_cast<unsigned long long>(places_), static_cast<unsigned long long>(closures_),
      static_cast<unsigned long long>(dropped_), static_cast<unsigned long long>(no_pose_));
}

void HitprRosNode::OnOdometry(const nav_msgs::OdometryConstPtr& msg) {
  const auto& p = msg->pose.pose;
  pointcloud::Pose pose;
  pose.position = {p.position.x, p.position.y, p.position.z};
  pose.orientation = {p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z};
  odom_window_.emplace_back(Ns(msg->header.stamp), pose);
  while (odom_window_.size() > 2000) odom_window_.pop_front();
  ResolvePending(false);
}

void HitprRosNode::OnCloud(const sensor_msgs::PointCloud2ConstPtr& msg) {
  pending_.push_back(msg);
  ResolvePending(false);
  while (pending_.size() > 20) {  // odometry stopped: the oldest cloud cannot get a pose
    pending_.pop_front();
    ++no_pose_;
  }
}

// Clouds whose stamp the odometry has passed get their interpolated pose; a keyframe goes to
// the worker.
void HitprRosNode::ResolvePending(bool flush) {
  const auto gap = static_cast<int64_t>(options_.max_pose_gap_s * 1e9);
  std::optional<bag::Trajectory> tr;  // of the window as it is now, made once for this call
  while (!pending_.empty()) {
    const int64_t t = Ns(pending_.front()->header.stamp);
    if (!flush && (odom_window_.empty() || odom_window_.back().first < t)) return;
    if (!tr) {
      tr.emplace();
      for (const auto& [s, p] : odom_window_) tr->Add(s, p);
      tr->Finish();
    }
    auto pose = tr->At(t, gap);
    auto cloud = pending_.front();
    pending_.pop_front();
    if (!pose) {
      ++no_pose_;
      ROS_WARN_THROTTLE(5, "hitpr_ros: no odometry within %.2f s of cloud stamp %.3f",
                        options_.max_pose_gap_s, t / 1e9);
      continue;
    }
    if (!keyframes_.Accept(*pose)) continue;
    std::lock_guard<std::mutex> lock(mu_);
    if (static_cast<int>(queue_.size()) >= options_.queue) {
      queue_.pop_front();
      ++dropped_;
    }
    queue_.push_back({cloud, *pose});
    cv_.notify_one();
  }
}

absl::Status HitprRosNode::EnsureMap() {
  auto maps = client_->ListMaps();
  if (!maps.ok()) return maps.status();
  for (const auto& m : maps->maps()) {
    if (m.name() == options_.map) return absl::OkStatus();
  }
  v1::MapSettings settings;
  if (options_.min_fitness > 0) settings.set_verify_min_fitness(options_.min_fitness);
  if (options_.max_rmse > 0) settings.set_verify_max_rmse(options_.max_rmse);
  if (options_.min_overlap > 0) settings.set_verify_min_overlap(options_.min_overlap);
  settings.set_sensor(options_.sensor);
  if (options_.verify_dof > 0) settings.set_verify_dof(static_cast<uint32_t>(options_.verify_dof));
  auto created = client_->CreateMap(options_.map, settings);
  if (!created.ok() && created.status().code() != absl::StatusCode::kAlreadyExists) {
    return created.status();
  }
  ROS_INFO("hitpr_ros: created map '%s'", options_.map.c_str());
  return absl::OkStatus();
}

void HitprRosNode::Work() {
  bool ready = false;
  for (;;) {
    Keyframe k;
    {
      std::unique_lock<std::mutex> lock(mu_);
      cv_.wait(lock, [&] { return stop_ || !queue_.empty(); });
      if (stop_) return;
      k = std::move(queue_.front());
      queue_.pop_front();
    }
    if (!ready) {
      absl::Status s = EnsureMap();
      if (!s.ok()) {
        ROS_WARN_THROTTLE(5, "hitpr_ros: map '%s' on %s: %s", options_.map.c_str(),
                          options_.client.target.c_str(), std::string(s.message()).c_str());
        continue;
      }
      ready = true;
    }
    Process(k);
  }
}

void HitprRosNode::Process(const Keyframe& k) {
  const sensor_msgs::PointCloud2& m = *k.cloud;
  const int64_t stamp = Ns(m.header.stamp);
  const v1::PointCloud wire = client::ToWire(View(m), /*raw=*/true);
  v1::QueryPlaceRequest req;
  req.set_map(options_.map);
  req.set_k(static_cast<uint32_t>(options_.k));
  req.set_verify(true);
  req.set_verify_k(static_cast<uint32_t>(options_.verify_k));
  req.mutable_filter()->set_max_timestamp(stamp / 1e9 - options_.exclude_recent_s);
  *req.mutable_cloud() = wire;
  auto resp = client_->QueryPlace(req);
  if (!resp.ok()) {
    ROS_WARN("hitpr_ros: query of cloud %.3f: %s", stamp / 1e9,
             std::string(resp.status().message()).c_str());
  } else {
    int published = 0;
    for (const v1::Match& match : resp->matches()) {
      if (!match.verified()) continue;
      if (published++ >= options_.closures_per_cloud) break;
      hitpr_ros::LoopClosure c;
      c.verdict = hitpr_ros::LoopClosure::VERIFIED;
      c.stamp = m.header.stamp;
      c.frame_id = m.header.frame_id;
      c.map = options_.map;
      c.place_id = match.place().id();
      c.place_session = match.place().session();
      c.place_timestamp = match.place().timestamp();
      c.place_has_pose = match.place().has_pose();
      if (match.place().has_pose()) Put7(match.place().pose(), c.place_pose);
      Put7(match.relative_pose(), c.relative_pose);
      const double st = std::max(match.rmse(), 0.05f) / std::sqrt(std::max(match.fitness(), 0.01f));
      const double sr = st / 10.0;
      for (int i = 0; i < 3; ++i) {
        c.covariance[7 * i] = st * st;
        c.covariance[7 * (i + 3)] = sr * sr;
      }
      c.score = match.score();
      c.fitness = match.fitness();
      c.rmse = match.rmse();
      c.overlap = match.overlap();
      c.ambiguity = match.ambiguity();
      closures_pub_.publish(c);
      ++closures_;
      ROS_INFO(
          "hitpr_ros: loop closure: cloud %.3f is place %llu (session %s, %.3f), fitness "
          "%.2f rmse %.2f m",
          stamp / 1e9, static_cast<unsigned long long>(c.place_id), c.place_session.c_str(),
          c.place_timestamp, c.fitness, c.rmse);
    }
  }
  if (!options_.add_places) return;
  v1::PlaceInput place;
  *place.mutable_cloud() = wire;
  place.set_session(options_.session);
  place.set_timestamp(stamp / 1e9);
  client::ToWire(k.pose, place.mutable_pose());
  place.set_idempotency_key(absl::StrCat(options_.session, "/", m.header.frame_id, "@", stamp));
  auto added = client_->AddPlace(options_.map, place);
  if (!added.ok()) {
    ROS_WARN("hitpr_ros: adding cloud %.3f: %s", stamp / 1e9,
             std::string(added.status().message()).c_str());
    return;
  }
  ++places_;
}

}  // namespace hitpr::ros_node
