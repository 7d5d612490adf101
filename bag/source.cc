#include "bag/source.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/point_cloud2.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr::bag {
namespace {

std::string Listing(const std::vector<TopicInfo>& topics, const std::vector<int>& which) {
  std::vector<std::string> parts;
  for (int i : which) {
    parts.push_back(
        absl::StrCat(topics[i].name, " (", topics[i].type, ", ", topics[i].messages, " messages)"));
  }
  return absl::StrJoin(parts, ", ");
}

}  // namespace

absl::StatusOr<std::unique_ptr<BagSource>> BagSource::Create(const BagSourceOptions& options) {
  auto s = std::unique_ptr<BagSource>(new BagSource());
  s->options_ = options;
  const bool tf = !options.fixed_frame.empty() || !options.base_frame.empty();
  if (tf && (options.fixed_frame.empty() || options.base_frame.empty())) {
    return absl::InvalidArgumentError(
        "--frame and --base-frame go together: the pose of --base-frame in --frame, from /tf");
  }
  if (int(tf) + int(!options.pose_topic.empty()) + int(!options.pose_file.empty()) > 1) {
    return absl::InvalidArgumentError(
        "poses from one source only: --pose-topic, --frame/--base-frame or --poses");
  }
  if (!(options.max_pose_gap_s > 0) || options.max_pose_gap_s > 3600) {
    return absl::InvalidArgumentError(absl::StrCat("--max-pose-gap ", options.max_pose_gap_s,
                                                   " s; expected a value in (0, 3600]"));
  }
  if (options.keyframes.every_m < 0 || options.keyframes.every_deg < 0 ||
      !std::isfinite(options.keyframes.every_m) || !std::isfinite(options.keyframes.every_deg)) {
    return absl::InvalidArgumentError("--every-m and --every-deg must be 0 (off) or positive");
  }
  HITPR_ASSIGN_OR_RETURN(s->reader_, OpenBag(options.format, options.path));
  HITPR_RETURN_IF_ERROR(s->ResolveTopics());
  HITPR_RETURN_IF_ERROR(s->LoadPoses());
  if (options.keyframes.enabled() && s->poses_ == Poses::kNone) {
    return absl::InvalidArgumentError(
        absl::StrCat(s->reader_->path(),
                     ": --every-m / --every-deg need poses, and the bag has no "
                     "nav_msgs/Odometry or geometry_msgs/PoseStamped topic; give --pose-topic, "
                     "--frame with --base-frame, or --poses FILE"));
  }
  s->keyframes_ = std::make_unique<KeyframeSelector>(options.keyframes);
  HITPR_ASSIGN_OR_RETURN(s->cursor_, s->reader_->Read({s->cloud_topic_}));
  return s;
}

absl::Status BagSource::ResolveTopics() {
  const auto& topics = reader_->Topics();
  std::vector<int> clouds, poses, all;
  for (std::size_t i = 0; i < topics.size(); ++i) {
    all.push_back(static_cast<int>(i));
    if (IsCloudType(topics[i].type)) clouds.push_back(static_cast<int>(i));
    if (IsPoseType(topics[i].type)) poses.push_back(static_cast<int>(i));
  }
  auto find = [&](const std::string& name) {
    for (std::size_t i = 0; i < topics.size(); ++i) {
      if (topics[i].name == name) return static_cast<int>(i);
    }
    return -1;
  };
  const std::string& bag = reader_->path();
  if (!options_.topic.empty()) {
    cloud_topic_ = find(options_.topic);
    if (cloud_topic_ < 0) {
      return absl::NotFoundError(absl::StrCat(bag, ": no topic ", Quoted(options_.topic),
                                              "; its topics: ", Listing(topics, all)));
    }
    if (!IsCloudType(topics[cloud_topic_].type)) {
      return absl::InvalidArgumentError(absl::StrCat(bag, ": topic ", Quoted(options_.topic),
                                                     " is ", topics[cloud_topic_].type,
                                                     "; --topic needs sensor_msgs/PointCloud2"));
    }
  } else if (clouds.size() == 1) {
    cloud_topic_ = clouds[0];
  } else if (clouds.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(bag, ": no sensor_msgs/PointCloud2 topic; its topics: ",
                     all.empty() ? std::string("none") : Listing(topics, all)));
  } else {
    return absl::InvalidArgumentError(absl::StrCat(bag, ": ", clouds.size(),
                                                   " PointCloud2 topics; choose one with "
                                                   "--topic: ",
                                                   Listing(topics, clouds)));
  }
  description_ = absl::StrCat("clouds from ", Listing(topics, {cloud_topic_}));
  if (!options_.pose_file.empty()) {
    poses_ = Poses::kFile;
  } else if (!options_.fixed_frame.empty()) {
    poses_ = Poses::kTf;
  } else if (!options_.pose_topic.empty()) {
    pose_topic_ = find(options_.pose_topic);
    if (pose_topic_ < 0) {
      return absl::NotFoundError(absl::StrCat(bag, ": no pose topic ", Quoted(options_.pose_topic),
                                              "; its topics: ", Listing(topics, all)));
    }
    if (!IsPoseType(topics[pose_topic_].type)) {
      return absl::InvalidArgumentError(absl::StrCat(
          bag, ": topic ", Quoted(options_.pose_topic), " is ", topics[pose_topic_].type,
          "; --pose-topic needs nav_msgs/Odometry or geometry_msgs/PoseStamped"));
    }
    poses_ = Poses::kTopic;
  } else if (poses.size() == 1) {
    pose_topic_ = poses[0];
    poses_ = Poses::kTopic;
  } else if (poses.size() > 1) {
    return absl::InvalidArgumentError(
        absl::StrCat(bag, ": ", poses.size(),
                     " pose topics; choose one with --pose-topic: ", Listing(topics, poses)));
  }
  return absl::OkStatus();
}

absl::Status BagSource::LoadPoses() {
  const auto& topics = reader_->Topics();
  const std::string& bag = reader_->path();
  switch (poses_) {
    case Poses::kNone:
      absl::StrAppend(&description_, "; no poses");
      return absl::OkStatus();
    case Poses::kFile: {
      HITPR_ASSIGN_OR_RETURN(PoseFile f,
                             ReadPoseFile(options_.pose_file, options_.pose_file_format));
      trajectory_ = std::move(f.stamped);
      by_index_ = std::move(f.by_index);
      absl::StrAppend(&description_, "; poses from ", options_.pose_file, " (",
                      trajectory_.size() + by_index_.size(), ")");
      return absl::OkStatus();
    }
    case Poses::kTopic: {
      HITPR_ASSIGN_OR_RETURN(auto cursor, reader_->Read({pose_topic_}));
      BagMessage m;
      uint64_t n = 0;
      for (;;) {
        HITPR_ASSIGN_OR_RETURN(bool more, cursor->Next(&m));
        if (!more) break;
        const std::string what =
            absl::StrCat(bag, ": ", topics[pose_topic_].name, " message ", n++);
        HITPR_ASSIGN_OR_RETURN(PoseMessage p, DecodePose(topics[pose_topic_].type, m.data,
                                                         topics[pose_topic_].encoding, what));
        trajectory_.Add(p.stamp_ns != 0 ? p.stamp_ns : m.log_time_ns, p.pose);
      }
      trajectory_.Finish();
      absl::StrAppend(&description_, "; poses from ", Listing(topics, {pose_topic_}));
      return absl::OkStatus();
    }
    case Poses::kTf: {
      std::vector<int> tf_topics;
      for (std::size_t i = 0; i < topics.size(); ++i) {
        if (IsTfType(topics[i].type)) tf_topics.push_back(static_cast<int>(i));
      }
      if (tf_topics.empty()) {
        return absl::InvalidArgumentError(
            absl::StrCat(bag,
                         ": --frame/--base-frame need /tf, and the bag has no "
                         "tf2_msgs/TFMessage topic"));
      }
      HITPR_ASSIGN_OR_RETURN(auto cursor, reader_->Read(tf_topics));
      BagMessage m;
      uint64_t n = 0;
      for (;;) {
        HITPR_ASSIGN_OR_RETURN(bool more, cursor->Next(&m));
        if (!more) break;
        const TopicInfo& t = topics[m.topic];
        const std::string what = absl::StrCat(bag, ": ", t.name, " message ", n++);
        HITPR_ASSIGN_OR_RETURN(auto transforms, DecodeTf(m.data, t.encoding, what));
        const bool is_static = t.name == "/tf_static" || t.name == "tf_static";
        for (const PoseMessage& p : transforms) tf_.Add(p, is_static);
      }
      tf_.Finish();
      absl::StrAppend(&description_, "; poses of ", Quoted(options_.base_frame), " in ",
                      Quoted(options_.fixed_frame), " from ", Listing(topics, tf_topics));
      return absl::OkStatus();
    }
  }
  return absl::OkStatus();
}

std::optional<pointcloud::Pose> BagSource::PoseAt(int64_t stamp_ns, uint64_t message) const {
  const auto gap = static_cast<int64_t>(options_.max_pose_gap_s * 1e9);
  switch (poses_) {
    case Poses::kNone:
      return std::nullopt;
    case Poses::kFile:
      if (!by_index_.empty()) {
        return message < by_index_.size() ? std::optional(by_index_[message]) : std::nullopt;
      }
      return trajectory_.At(stamp_ns, gap);
    case Poses::kTopic:
      return trajectory_.At(stamp_ns, gap);
    case Poses::kTf: {
      auto p = tf_.Lookup(options_.fixed_frame, options_.base_frame, stamp_ns, gap);
      if (!p.ok()) return std::nullopt;
      return *p;
    }
  }
  return std::nullopt;
}

absl::StatusOr<std::optional<BagPlace>> BagSource::Next() {
  const TopicInfo& topic = reader_->Topics()[cloud_topic_];
  BagMessage m;
  for (;;) {
    HITPR_ASSIGN_OR_RETURN(bool more, cursor_->Next(&m));
    if (!more) return std::nullopt;
    const uint64_t index = counts_.clouds++;
    const std::string what = absl::StrCat(reader_->path(), ": ", topic.name, " message ", index);
    auto skip = [&](const absl::Status& s) {
      ++counts_.unreadable;
      if (counts_.failures.size() < 20) counts_.failures.emplace_back(s.message());
    };
    auto msg = DecodeCloud(m.data, topic.encoding, what);
    if (!msg.ok()) {
      skip(msg.status());
      continue;
    }
    BagPlace place;
    place.stamp_ns = msg->stamp_ns != 0 ? msg->stamp_ns : m.log_time_ns;
    place.message = index;
    place.pose = PoseAt(place.stamp_ns, index);
    if (poses_ != Poses::kNone && !place.pose) {
      ++counts_.no_pose;
      continue;
    }
    if (place.pose && !keyframes_->Accept(*place.pose)) {
      ++counts_.spaced;
      continue;
    }
    PointCloud2Options o;
    o.what = what;
    o.max_points = options_.max_points;
    PointCloud2Stats stats;
    auto cloud = DecodePointCloud2(msg->view(), o, &stats);
    if (!cloud.ok()) {
      skip(cloud.status());
      continue;
    }
    place.cloud = std::move(*cloud);
    place.points_dropped = stats.non_finite;
    counts_.points_dropped += stats.non_finite;
    place.key = absl::StrCat(topic.name, "@", place.stamp_ns);
    return std::optional<BagPlace>(std::move(place));
  }
}

}  // namespace hitpr::bag
