#pragma once

// Reading recorded ROS bags: ROS 1 `.bag` files (Debian's librosbag, when the build found it),
// ROS 2 MCAP files (chunks uncompressed, lz4 or zstd) and ROS 2 SQLite `.db3` storage. A reader
// lists the bag's topics and yields the raw messages of chosen topics in log-time order (per
// file; a split ROS 2 bag's files in name order); bag/messages.h decodes them.
// Every reader treats the file as hostile: lengths are checked against the bytes left, sizes
// are bounded before allocation, and errors name the file, the record and what was expected.
// Not thread-safe; one reader per thread.

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "bag/messages.h"

namespace hitpr::bag {

enum class BagFormat { kRosbag, kRosbag2 };

// "rosbag" (ROS 1) or "rosbag2" (ROS 2: an .mcap or .db3 file, or a bag directory).
absl::StatusOr<BagFormat> ParseBagFormat(const std::string& name);

struct TopicInfo {
  std::string name;
  std::string type;  // e.g. "sensor_msgs/PointCloud2" or "sensor_msgs/msg/PointCloud2"
  Encoding encoding = Encoding::kRos1;
  uint64_t messages = 0;
};

struct BagMessage {
  int topic = 0;            // index into Topics()
  int64_t log_time_ns = 0;  // when the recorder received it
  std::string data;         // the serialised message
};

class MessageCursor {
 public:
  virtual ~MessageCursor() = default;
  // The next message of the chosen topics into `out`: true, or false at the end.
  virtual absl::StatusOr<bool> Next(BagMessage* out) = 0;
};

class BagReader {
 public:
  virtual ~BagReader() = default;
  virtual const std::vector<TopicInfo>& Topics() const = 0;
  // A cursor over the messages of `topics` (indices into Topics()), from the start.
  virtual absl::StatusOr<std::unique_ptr<MessageCursor>> Read(const std::vector<int>& topics) = 0;
  // The bag as named in errors and keys (the path given).
  virtual const std::string& path() const = 0;
};

// Opens `path` in `format`. rosbag2: a `.mcap` or `.db3` file, or a directory holding them.
absl::StatusOr<std::unique_ptr<BagReader>> OpenBag(BagFormat format, const std::string& path);

// Whether this build reads ROS 1 bags (librosbag was found).
bool HasRosbag1();

// For tests and tools: one MCAP file or one .db3 file on its own.
absl::StatusOr<std::unique_ptr<BagReader>> OpenMcap(const std::string& path);
absl::StatusOr<std::unique_ptr<BagReader>> OpenDb3(const std::string& path);

}  // namespace hitpr::bag
