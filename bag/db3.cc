// rosbag2's SQLite storage: table `topics` (id, name, type, serialization_format) and table
// `messages` (topic_id, timestamp in nanoseconds, data), opened read-only.

#include <sqlite3.h>

#include <map>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "bag/reader.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr::bag {
namespace {

class Db3Reader;

class Db3Cursor : public MessageCursor {
 public:
  Db3Cursor(const std::string& path, sqlite3_stmt* stmt, std::map<int64_t, int> topic_of)
      : path_(path), stmt_(stmt), topic_of_(std::move(topic_of)) {}
  ~Db3Cursor() override { sqlite3_finalize(stmt_); }
  absl::StatusOr<bool> Next(BagMessage* out) override {
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_DONE) return false;
    if (rc != SQLITE_ROW) {
      return absl::DataLossError(
          absl::StrCat(path_, ": reading messages: ", sqlite3_errmsg(sqlite3_db_handle(stmt_))));
    }
    out->topic = topic_of_.at(sqlite3_column_int64(stmt_, 0));
    out->log_time_ns = sqlite3_column_int64(stmt_, 1);
    const void* blob = sqlite3_column_blob(stmt_, 2);
    const int n = sqlite3_column_bytes(stmt_, 2);
    out->data.assign(static_cast<const char*>(blob), blob == nullptr ? 0 : n);
    return true;
  }

 private:
  const std::string& path_;
  sqlite3_stmt* stmt_;
  std::map<int64_t, int> topic_of_;
};

class Db3Reader : public BagReader {
 public:
  static absl::StatusOr<std::unique_ptr<BagReader>> Open(const std::string& path) {
    auto r = std::unique_ptr<Db3Reader>(new Db3Reader(path));
    HITPR_RETURN_IF_ERROR(r->Init());
    return std::unique_ptr<BagReader>(std::move(r));
  }
  ~Db3Reader() override { sqlite3_close(db_); }
  const std::vector<TopicInfo>& Topics() const override { return topics_; }
  const std::string& path() const override { return path_; }

  absl::StatusOr<std::unique_ptr<MessageCursor>> Read(const std::vector<int>& topics) override {
    std::vector<std::string> ids;
    std::map<int64_t, int> topic_of;
    for (int t : topics) {
      ids.push_back(absl::StrCat(ids_[t]));
      topic_of[ids_[t]] = t;
    }
    if (ids.empty()) ids.push_back("NULL");
    const std::string sql =
        absl::StrCat("SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN (",
                     absl::StrJoin(ids, ","), ") ORDER BY timestamp, id");
    sqlite3_stmt* stmt = nullptr;
    if (sqlite3_prepare_v2(db_, sql.c_str(), -1, &stmt, nullptr) != SQLITE_OK) {
      return Error("the messages table");
    }
    return std::unique_ptr<MessageCursor>(new Db3Cursor(path_, stmt, std::move(topic_of)));
  }

 private:
  explicit Db3Reader(std::string path) : path_(std::move(path)) {}

  absl::Status Error(const char* what) const {
    return absl::InvalidArgumentError(absl::StrCat(path_, ": ", what, ": ", sqlite3_errmsg(db_),
                                                   " (expected a rosbag2 SQLite storage file)"));
  }

  absl::Status Init() {
    if (sqlite3_open_v2(path_.c_str(), &db_, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
      return absl::NotFoundError(absl::StrCat(path_, ": cannot open: ", sqlite3_errmsg(db_)));
    }
    sqlite3_stmt* stmt = nullptr;
    if (sqlite3_prepare_v2(db_,
                           "SELECT t.id, t.name, t.type, t.serialization_format, "
                           "(SELECT COUNT(*) FROM messages m WHERE m.topic_id = t.id) "
                           "FROM topics t ORDER BY t.id",
                           -1, &stmt, nullptr) != SQLITE_OK) {
      return Error("the topics table");
    }
    int rc;
    while ((rc = sqlite3_step(stmt)) == SQLITE_ROW) {
      TopicInfo t;
      auto text = [&](int col) {
        const unsigned char* s = sqlite3_column_text(stmt, col);
        return s == nullptr ? std::string() : std::string(reinterpret_cast<const char*>(s));
      };
      t.name = text(1);
      t.type = text(2);
      const std::string format = text(3);
      t.encoding = format == "cdr" ? Encoding::kCdr : Encoding::kRos1;
      if (format != "cdr") t.type += " (serialization " + Escaped(format) + ", not read)";
      t.messages = static_cast<uint64_t>(sqlite3_column_int64(stmt, 4));
      ids_.push_back(sqlite3_column_int64(stmt, 0));
      topics_.push_back(std::move(t));
    }
    sqlite3_finalize(stmt);
    if (rc != SQLITE_DONE) return Error("the topics table");
    return absl::OkStatus();
  }

  std::string path_;
  sqlite3* db_ = nullptr;
  std::vector<TopicInfo> topics_;
  std::vector<int64_t> ids_;
};

}  // namespace

absl::StatusOr<std::unique_ptr<BagReader>> OpenDb3(const std::string& path) {
  return Db3Reader::Open(path);
}

}  // namespace hitpr::bag
