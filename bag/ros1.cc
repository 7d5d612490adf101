// ROS 1 bags through Debian's librosbag: the raw serialised bytes of each message, decoded by
// bag/messages.h like every other format.

#include <ros/serialization.h>
#include <rosbag/bag.h>
#include <rosbag/view.h>

#include <map>

#include "absl/strings/str_cat.h"
#include "bag/reader.h"
#include "common/status.h"

namespace hitpr::bag {
namespace {

class Ros1Cursor : public MessageCursor {
 public:
  Ros1Cursor(const std::string& path, rosbag::Bag* bag, const std::vector<std::string>& names,
             std::map<std::string, int> topic_of)
      : path_(path), view_(*bag, rosbag::TopicQuery(names)), topic_of_(std::move(topic_of)) {
    it_ = view_.begin();
  }
  absl::StatusOr<bool> Next(BagMessage* out) override {
    try {
      if (started_) ++it_;
      started_ = true;
      if (it_ == view_.end()) return false;
      const rosbag::MessageInstance& m = *it_;
      out->topic = topic_of_.at(m.getTopic());
      out->log_time_ns = static_cast<int64_t>(m.getTime().toNSec());
      out->data.resize(m.size());
      ros::serialization::OStream s(reinterpret_cast<uint8_t*>(out->data.data()),
                                    static_cast<uint32_t>(out->data.size()));
      m.write(s);
      return true;
    } catch (const std::exception& e) {
      return absl::InvalidArgumentError(absl::StrCat(path_, ": ", e.what()));
    }
  }

 private:
  const std::string& path_;
  rosbag::View view_;
  rosbag::View::iterator it_;
  bool started_ = false;
  std::map<std::string, int> topic_of_;
};

class Ros1Reader : public BagReader {
 public:
  static absl::StatusOr<std::unique_ptr<BagReader>> Open(const std::string& path) {
    auto r = std::unique_ptr<Ros1Reader>(new Ros1Reader(path));
    try {
      r->bag_.open(path, rosbag::bagmode::Read);
      rosbag::View all(r->bag_);
      std::map<std::string, TopicInfo> by_name;
      for (const rosbag::ConnectionInfo* c : all.getConnections()) {
        TopicInfo& t = by_name[c->topic];
        t.name = c->topic;
        t.type = c->datatype;
        t.encoding = Encoding::kRos1;
      }
      for (auto& [name, t] : by_name) {
        rosbag::View one(r->bag_, rosbag::TopicQuery(name));
        t.messages = one.size();
        r->topics_.push_back(t);
      }
    } catch (const std::exception& e) {
      return absl::InvalidArgumentError(
          absl::StrCat(path, ": not a readable ROS 1 bag: ", e.what()));
    }
    return std::unique_ptr<BagReader>(std::move(r));
  }
  const std::vector<TopicInfo>& Topics() const override { return topics_; }
  const std::string& path() const override { return path_; }
  absl::StatusOr<std::unique_ptr<MessageCursor>> Read(const std::vector<int>& topics) override {
    std::vector<std::string> names;
    std::map<std::string, int> topic_of;
    for (int t : topics) {
      names.push_back(topics_[t].name);
      topic_of[topics_[t].name] = t;
    }
    try {
      return std::unique_ptr<MessageCursor>(
          new Ros1Cursor(path_, &bag_, names, std::move(topic_of)));
    } catch (const std::exception& e) {
      return absl::InvalidArgumentError(absl::StrCat(path_, ": ", e.what()));
    }
  }

 private:
  explicit Ros1Reader(std::string path) : path_(std::move(path)) {}
  std::string path_;
  rosbag::Bag bag_;
  std::vector<TopicInfo> topics_;
};

}  // namespace

absl::StatusOr<std::unique_ptr<BagReader>> OpenRos1(const std::string& path) {
  return Ros1Reader::Open(path);
}

}  // namespace hitpr::bag
