#include "bag/reader.h"

#include <algorithm>
#include <filesystem>
#include <map>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr::bag {

#if HITPR_HAS_ROSBAG1
absl::StatusOr<std::unique_ptr<BagReader>> OpenRos1(const std::string& path);
bool HasRosbag1() { return true; }
#else
bool HasRosbag1() { return false; }
#endif

namespace {

// A split ROS 2 bag: its files one after another, topics merged by name.
class MultiReader : public BagReader {
 public:
  MultiReader(std::string path, std::vector<std::unique_ptr<BagReader>> parts)
      : path_(std::move(path)), parts_(std::move(parts)) {
    for (std::size_t p = 0; p < parts_.size(); ++p) {
      const auto& ts = parts_[p]->Topics();
      map_.emplace_back();
      for (const TopicInfo& t : ts) {
        int k = -1;
        for (std::size_t i = 0; i < topics_.size(); ++i) {
          if (topics_[i].name == t.name) k = static_cast<int>(i);
        }
        if (k < 0) {
          topics_.push_back(t);
          topics_.back().messages = 0;
          k = static_cast<int>(topics_.size()) - 1;
        }
        topics_[k].messages += t.messages;
        map_.back().push_back(k);
      }
    }
  }
  const std::vector<TopicInfo>& Topics() const override { return topics_; }
  const std::string& path() const override { return path_; }
  absl::StatusOr<std::unique_ptr<MessageCursor>> Read(const std::vector<int>& topics) override {
    return std::unique_ptr<MessageCursor>(new Cursor(this, topics));
  }

 private:
  class Cursor : public MessageCursor {
   public:
    Cursor(MultiReader* r, std::vector<int> topics) : r_(r), topics_(std::move(topics)) {}
    absl::StatusOr<bool> Next(BagMessage* out) override {
      for (;;) {
        if (cursor_ == nullptr) {
          if (part_ >= r_->parts_.size()) return false;
          std::vector<int> local;
          const auto& m = r_->map_[part_];
          for (std::size_t i = 0; i < m.size(); ++i) {
            if (std::find(topics_.begin(), topics_.end(), m[i]) != topics_.end()) {
              local.push_back(static_cast<int>(i));
            }
          }
          HITPR_ASSIGN_OR_RETURN(cursor_, r_->parts_[part_]->Read(local));
        }
        HITPR_ASSIGN_OR_RETURN(bool more, cursor_->Next(out));
        if (more) {
          out->topic = r_->map_[part_][out->topic];
          return true;
        }
        cursor_.reset();
        ++part_;
      }
    }

   private:
    MultiReader* r_;
    std::vector<int> topics_;
    std::size_t part_ = 0;
    std::unique_ptr<MessageCursor> cursor_;
  };

  std::string path_;
  std::vector<std::unique_ptr<BagReader>> parts_;
  std::vector<std::vector<int>> map_;  // per part: its topic index -> merged index
  std::vector<TopicInfo> topics_;
};

// "name_10.db3" after "name_9.db3": digit runs compare as numbers.
bool NaturalLess(const std::string& a, const std::string& b) {
  std::size_t i = 0, j = 0;
  while (i < a.size() && j < b.size()) {
    if (std::isdigit(static_cast<unsigned char>(a[i])) &&
        std::isdigit(static_cast<unsigned char>(b[j]))) {
      std::size_t i2 = i, j2 = j;
      while (i2 < a.size() && std::isdigit(static_cast<unsigned char>(a[i2]))) ++i2;
      while (j2 < b.size() && std::isdigit(static_cast<unsigned char>(b[j2]))) ++j2;
      const std::string x = a.substr(i, i2 - i), y = b.substr(j, j2 - j);
      if (x.size() != y.size()) return x.size() < y.size();
      if (x != y) return x < y;
      i = i2;
      j = j2;
    } else {
      if (a[i] != b[j]) return a[i] < b[j];
      ++i;
      ++j;
    }
  }
  return a.size() - i < b.size() - j;
}

absl::StatusOr<std::unique_ptr<BagReader>> OpenRos2File(const std::string& path) {
  if (absl::EndsWith(path, ".mcap")) return OpenMcap(path);
  if (absl::EndsWith(path, ".db3")) return OpenDb3(path);
  return absl::InvalidArgumentError(
      absl::StrCat(Quoted(path), ": a ROS 2 bag file ends in .mcap or .db3"));
}

}  // namespace

absl::StatusOr<BagFormat> ParseBagFormat(const std::string& name) {
  if (name == "rosbag") return BagFormat::kRosbag;
  if (name == "rosbag2") return BagFormat::kRosbag2;
  return absl::InvalidArgumentError(
      absl::StrCat("bag format ", Quoted(name), "; expected rosbag or rosbag2"));
}

absl::StatusOr<std::unique_ptr<BagReader>> OpenBag(BagFormat format, const std::string& path) {
  std::error_code ec;
  if (!std::filesystem::exists(path, ec)) {
    return absl::NotFoundError(absl::StrCat(Quoted(path), ": no such file or directory"));
  }
  if (format == BagFormat::kRosbag) {
#if HITPR_HAS_ROSBAG1
    return OpenRos1(path);
#else
    return absl::UnimplementedError(
        "this hitpr was built without librosbag (install librosbag-dev and rebuild) and reads no "
        "ROS 1 bags");
#endif
  }
  if (!std::filesystem::is_directory(path, ec)) return OpenRos2File(path);
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::directory_iterator(path, ec)) {
    const std::string p = e.path().string();
    if (e.is_regular_file() && (absl::EndsWith(p, ".mcap") || absl::EndsWith(p, ".db3"))) {
      files.push_back(p);
    }
  }
  if (ec) return absl::NotFoundError(absl::StrCat(Quoted(path), ": ", ec.message()));
  if (files.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(Quoted(path), ": a directory without .mcap or .db3 files"));
  }
  std::sort(files.begin(), files.end(), NaturalLess);
  std::vector<std::unique_ptr<BagReader>> parts;
  for (const auto& f : files) {
    HITPR_ASSIGN_OR_RETURN(auto r, OpenRos2File(f));
    parts.push_back(std::move(r));
  }
  if (parts.size() == 1) return std::move(parts[0]);
  return std::unique_ptr<BagReader>(new MultiReader(path, std::move(parts)));
}

}  // namespace hitpr::bag
