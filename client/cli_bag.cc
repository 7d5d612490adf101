#include "client/cli_bag.h"

#include <filesystem>
#include <optional>

#include "absl/strings/str_cat.h"
#include "bag/source.h"
#include "client/cli_common.h"
#include "client/wire.h"

namespace hitpr::client {
namespace {

absl::StatusOr<bag::BagSourceOptions> SourceOptions(const BagArgs& a, const std::string& format,
                                                    const std::string& path) {
  bag::BagSourceOptions o;
  auto f = bag::ParseBagFormat(format);
  if (!f.ok()) return f.status();
  o.format = *f;
  o.path = path;
  o.topic = a.topic;
  o.pose_topic = a.pose_topic;
  o.fixed_frame = a.frame;
  o.base_frame = a.base_frame;
  o.pose_file = a.poses;
  if (!a.poses.empty()) {
    auto pf = bag::ParsePoseFileFormat(a.poses_format);
    if (!pf.ok()) return pf.status();
    o.pose_file_format = *pf;
  }
  o.max_pose_gap_s = a.max_pose_gap;
  o.keyframes.every_m = a.every_m;
  o.keyframes.every_deg = a.every_deg;
  return o;
}

// The bag's name: its file name, or its folder's for a ROS 2 bag directory.
std::string BagName(const std::string& path) {
  std::filesystem::path p(path);
  if (p.filename().empty()) p = p.parent_path();
  return p.filename().string();
}

void PrintCounts(const bag::BagCounts& c) {
  std::printf(
      "  clouds read %llu: %llu skipped without a pose, %llu skipped by --every-m/--every-deg, "
      "%llu unreadable; %llu NaN/Inf points dropped\n",
      static_cast<unsigned long long>(c.clouds), static_cast<unsigned long long>(c.no_pose),
      static_cast<unsigned long long>(c.spaced), static_cast<unsigned long long>(c.unreadable),
      static_cast<unsigned long long>(c.points_dropped));
  for (const auto& f : c.failures) std::printf("  unreadable: %s\n", f.c_str());
}

}  // namespace

void AddBagOptions(CLI::App* command, BagArgs* a) {
  command->add_option("--topic", a->topic,
                      "rosbag/rosbag2: the sensor_msgs/PointCloud2 topic (default: the bag's only "
                      "one)");
  command->add_option("--pose-topic", a->pose_topic,
                      "rosbag/rosbag2: poses from this nav_msgs/Odometry or "
                      "geometry_msgs/PoseStamped topic (default: the bag's only one, if any)");
  command->add_option("--frame", a->frame,
                      "rosbag/rosbag2: poses from /tf instead: the fixed frame (e.g. map, odom)");
  command->add_option("--base-frame", a->base_frame,
                      "rosbag/rosbag2: with --frame: the frame whose pose each place gets (e.g. "
                      "base_link, os_sensor)");
  command->add_option("--poses", a->poses, "rosbag/rosbag2: poses from this trajectory file");
  command
      ->add_option("--poses-format", a->poses_format,
                   "tum (t x y z qx qy qz qw), csv (header t,x,y,z,qx,qy,qz,qw) or kitti (12 "
                   "values per line, one line per cloud in bag order)")
      ->capture_default_str();
  command
      ->add_option("--max-pose-gap", a->max_pose_gap,
                   "seconds: a cloud needs pose samples this close either side of its stamp; "
                   "one without is skipped and counted")
      ->capture_default_str();
  command
      ->add_option("--every-m", a->every_m,
                   "a place every this many metres travelled (0: every cloud)")
      ->capture_default_str();
  command
      ->add_option("--every-deg", a->every_deg,
                   "and a place every this many degrees turned (0: off)")
      ->capture_default_str();
}

int IngestBag(MapClient& client, const BagIngestArgs& a) {
  auto options = SourceOptions(a.bag, a.format, a.path);
  if (!options.ok()) return Fail(options.status());
  auto source = bag::BagSource::Create(*options);
  if (!source.ok()) return Fail(source.status());
  bag::BagSource& src = **source;
  std::fprintf(stderr, "%s: %s\n", a.path.c_str(), src.description().c_str());
  const std::string session = a.session.empty() ? BagName(a.path) : a.session;
  // A sensor profile picks the pipeline of a map this creates unless one is named.
  const std::string pipeline = !a.pipeline.empty() ? a.pipeline
                               : a.sensor.empty()  ? ModelBevPipeline(client)
                                                   : "";
  auto info = EnsureMap(client, a.map, pipeline, a.sensor);
  if (!info.ok()) return Fail(info.status());
  if (!a.sensor.empty() && info->settings().sensor() != a.sensor) {
    return Fail(absl::FailedPreconditionError(
        absl::StrCat("map '", a.map, "' exists with sensor profile '", info->settings().sensor(),
                     "'; --sensor ", a.sensor, " applies to a map this creates")));
  }
  Progress progress("ingest " + a.map, src.cloud_messages());
  absl::Status read_error;
  uint64_t sent = 0;
  auto next = [&]() -> std::optional<v1::PlaceInput> {
    if (a.limit > 0 && sent >= static_cast<uint64_t>(a.limit)) return std::nullopt;
    auto place = src.Next();
    progress.Update(src.counts().clouds);
    if (!place.ok()) {
      read_error = place.status();
      return std::nullopt;
    }
    if (!place->has_value()) return std::nullopt;
    const bag::BagPlace& b = **place;
    v1::PlaceInput p;
    *p.mutable_cloud() = ToWire(b.cloud, /*raw=*/true);
    p.set_session(session);
    p.set_timestamp(static_cast<double>(b.stamp_ns) / 1e9);
    if (b.pose) ToWire(*b.pose, p.mutable_pose());
    (*p.mutable_attributes())["bag"] = BagName(a.path);
    (*p.mutable_attributes())["frame"] = b.key;
    p.set_idempotency_key(absl::StrCat(session, "/", b.key));
    ++sent;
    return p;
  };
  const auto t0 = Clock::now();
  auto summary = client.Ingest(a.map, next, [](const v1::IngestAck&) {});
  if (!summary.ok()) return Fail(summary.status());
  progress.Update(src.cloud_messages());
  const double s = std::chrono::duration<double>(Clock::now() - t0).count();
  std::printf(
      "ingest %s into '%s' (session %s): %llu added, %llu already there (skipped), %llu failed, "
      "in %.1f s\n",
      a.path.c_str(), a.map.c_str(), session.c_str(),
      static_cast<unsigned long long>(summary->added),
      static_cast<unsigned long long>(summary->duplicates),
      static_cast<unsigned long long>(summary->failed), s);
  PrintCounts(src.counts());
  for (const auto& r : summary->failures) std::printf("  failed (server): %s\n", r.c_str());
  if (!read_error.ok()) return Fail(read_error);
  return summary->failed + src.counts().unreadable == 0 ? 0 : 1;
}

int QueryBag(const BagArgs& args, const std::string& format, const std::vector<std::string>& paths,
             int limit, const std::function<int(const std::string&, v1::PointCloud)>& query) {
  int rc = 0;
  for (const std::string& path : paths) {
    auto options = SourceOptions(args, format, path);
    if (!options.ok()) return Fail(options.status());
    auto source = bag::BagSource::Create(*options);
    if (!source.ok()) {
      rc = Fail(source.status());
      continue;
    }
    std::fprintf(stderr, "%s: %s\n", path.c_str(), (*source)->description().c_str());
    for (int n = 0; limit <= 0 || n < limit; ++n) {
      auto place = (*source)->Next();
      if (!place.ok()) {
        rc = Fail(place.status());
        break;
      }
      if (!place->has_value()) break;
      const int r = query(absl::StrCat(path, ":", (*place)->key), ToWire((*place)->cloud, true));
      if (r != 0 && rc == 0) rc = r;
    }
  }
  return rc;
}

}  // namespace hitpr::client
