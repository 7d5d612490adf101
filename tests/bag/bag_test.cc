// Bags written by independent writers (Debian's python3-rosbag; npm's @mcap/core with
// @foxglove/rosmsg2-serialization; sqlite3 with @foxglove/cdr), read back by hitpr's readers
// and checked point for point and pose for pose against the scenario's formulas
// (tests/bag/writers/scenario.mjs), computed again here.

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <iomanip>

#include "bag/messages.h"
#include "bag/reader.h"
#include "bag/source.h"
#include "bag/trajectory.h"
#include "tests/test_support.h"

namespace hitpr::bag {
namespace {

using ::testing::HasSubstr;

constexpr int kClouds = 12, kHeight = 4, kWidth = 8;
const char* kCloudTopic = "/os_cloud_node/points";

std::string Src(const std::string& rel) { return std::string(HITPR_SOURCE_DIR) + "/" + rel; }

// The writers need node with the npm packages of tests/bag/writers (scripts/install-deps.sh
// installs them) and /usr/bin/python3 with python3-rosbag.
bool HaveNodeWriters() {
  return std::filesystem::exists(Src("tests/bag/writers/node_modules/@mcap/core")) &&
         std::system("node --version > /dev/null 2>&1") == 0;
}
bool HaveRos1Writer() {
  return std::system(
             "/usr/bin/python3 -c 'import rosbag, sensor_msgs.msg, nav_msgs.msg' "
             "> /dev/null 2>&1") == 0;
}

int64_t CloudStamp(int i) { return 1000'000'000'000LL + int64_t{i} * 100'000'000; }

PointCloud ExpectedCloud(int i) {
  PointCloud e;
  for (int r = 0; r < kHeight; ++r) {
    for (int k = 0; k < kWidth; ++k) {
      if ((i + r * kWidth + k) % 5 == 3) continue;
      e.Add(static_cast<float>(i + 0.5 * k), static_cast<float>(-0.25 * r),
            static_cast<float>(0.125 * (k + r)), static_cast<float>(10 * k + r + i));
    }
  }
  return e;
}
uint64_t ExpectedDropped(int i) {
  uint64_t n = 0;
  for (int p = 0; p < kHeight * kWidth; ++p) n += (i + p) % 5 == 3;
  return n;
}
// The odometry is x = 2 t, yaw = 0.1 t (t in seconds after 1000 s), sampled at 20 Hz off the
// clouds' stamps, so each cloud's pose is an interpolation.
void ExpectPoseAt(const pointcloud::Pose& p, int64_t stamp_ns, const std::string& what) {
  const double t = (stamp_ns - 1000'000'000'000LL) / 1e9;
  EXPECT_NEAR(p.position[0], 2 * t, 1e-9) << what;
  EXPECT_NEAR(p.position[1], 0, 1e-12) << what;
  const double yaw = 2 * std::atan2(p.orientation[3], p.orientation[0]);
  EXPECT_NEAR(yaw, 0.1 * t, 1e-9) << what;
}

struct Written {
  BagFormat format;
  std::string path;
  std::string name;
};

// Every bag the available writers make, in `dir`.
std::vector<Written> WriteBags(const std::string& dir) {
  std::vector<Written> out;
  if (HaveNodeWriters()) {
    for (const char* c : {"none", "lz4", "zstd"}) {
      const std::string p = dir + "/scenario_" + c + ".mcap";
      const std::string cmd = "node " + Src("tests/bag/writers/write_mcap.mjs") + " " + p + " " + c;
      EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
      out.push_back({BagFormat::kRosbag2, p, std::string("mcap ") + c});
    }
    const std::string db = dir + "/scenario.db3";
    const std::string cmd = "node " + Src("tests/bag/writers/write_db3.mjs") + " | sqlite3 " + db;
    EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
    out.push_back({BagFormat::kRosbag2, db, "db3"});
  }
  if (HaveRos1Writer() && HasRosbag1()) {
    for (const char* c : {"none", "lz4", "bz2"}) {
      const std::string p = dir + "/scenario_" + c + ".bag";
      const std::string cmd =
          "/usr/bin/python3 " + Src("tests/bag/write_ros1.py") + " " + p + " " + c;
      EXPECT_EQ(std::system(cmd.c_str()), 0) << cmd;
      out.push_back({BagFormat::kRosbag, p, std::string("ros1 ") + c});
    }
  }
  return out;
}

class BagTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new std::string(testing::TempDir("bag"));
    bags_ = new std::vector<Written>(WriteBags(*dir_));
  }
  static void TearDownTestSuite() {
    std::filesystem::remove_all(*dir_);
    delete bags_;
    delete dir_;
  }
  void SetUp() override {
    if (bags_->empty()) {
      GTEST_SKIP() << "no bag writer here (node with tests/bag/writers/node_modules, or "
                      "python3-rosbag): run scripts/install-deps.sh";
    }
  }
  static std::string* dir_;
  static std::vector<Written>* bags_;
};
std::string* BagTest::dir_ = nullptr;
std::vector<Written>* BagTest::bags_ = nullptr;

TEST_F(BagTest, EveryWriterCoversEveryFormat) {
  // CI has both writers: a bag format that silently stopped being tested would show here.
  int ros1 = 0, ros2 = 0;
  for (const auto& b : *bags_) (b.format == BagFormat::kRosbag ? ros1 : ros2)++;
  EXPECT_EQ(ros2, HaveNodeWriters() ? 4 : 0);
  EXPECT_EQ(ros1, HaveRos1Writer() && HasRosbag1() ? 3 : 0);
}

TEST_F(BagTest, TopicsAreListedWithTypesAndCounts) {
  for (const auto& b : *bags_) {
    auto r = OpenBag(b.format, b.path);
    ASSERT_TRUE(r.ok()) << b.name << ": " << r.status();
    std::map<std::string, std::pair<std::string, uint64_t>> got;
    for (const auto& t : (*r)->Topics()) got[t.name] = {t.type, t.messages};
    ASSERT_EQ(got.size(), 4u) << b.name;
    EXPECT_TRUE(IsTfType(got["/tf"].first)) << b.name;
    EXPECT_EQ(got["/tf"].second, 26u) << b.name;
    EXPECT_EQ(got["/tf_static"].second, 1u) << b.name;
    EXPECT_TRUE(IsCloudType(got[kCloudTopic].first)) << b.name << ": " << got[kCloudTopic].first;
    EXPECT_EQ(got[kCloudTopic].second, 12u) << b.name;
    EXPECT_TRUE(IsPoseType(got["/odom"].first)) << b.name;
    EXPECT_EQ(got["/odom"].second, 26u) << b.name;
  }
}

TEST_F(BagTest, EveryCloudDecodesPointForPointWithItsInterpolatedPose) {
  for (const auto& b : *bags_) {
    BagSourceOptions o;
    o.format = b.format;
    o.path = b.path;
    auto s = BagSource::Create(o);
    ASSERT_TRUE(s.ok()) << b.name << ": " << s.status();
    EXPECT_THAT((*s)->description(), HasSubstr("poses from /odom")) << b.name;
    EXPECT_EQ((*s)->cloud_messages(), 12u);
    for (int i = 0; i < kClouds; ++i) {
      auto p = (*s)->Next();
      ASSERT_TRUE(p.ok()) << b.name << ": " << p.status();
      ASSERT_TRUE(p->has_value()) << b.name << " ended at cloud " << i;
      const BagPlace& place = **p;
      const std::string what = b.name + " cloud " + std::to_string(i);
      EXPECT_EQ(place.stamp_ns, CloudStamp(i)) << what;
      EXPECT_EQ(place.cloud, ExpectedCloud(i)) << what;
      EXPECT_EQ(place.points_dropped, ExpectedDropped(i)) << what;
      EXPECT_EQ(place.key, std::string(kCloudTopic) + "@" + std::to_string(CloudStamp(i)));
      ASSERT_TRUE(place.pose.has_value()) << what;
      ExpectPoseAt(*place.pose, place.stamp_ns, what);
    }
    auto end = (*s)->Next();
    ASSERT_TRUE(end.ok());
    EXPECT_FALSE(end->has_value()) << b.name;
    EXPECT_EQ((*s)->counts().clouds, 12u);
    EXPECT_EQ((*s)->counts().no_pose, 0u);
    EXPECT_EQ((*s)->counts().unreadable, 0u);
  }
}

// The same poses from /tf: odom -> base_link (moving) -> os_sensor (static, 1.5 m up).
TEST_F(BagTest, PosesFromTheTfTree) {
  for (const auto& b : *bags_) {
    BagSourceOptions o;
    o.format = b.format;
    o.path = b.path;
    o.fixed_frame = "odom";
    o.base_frame = "os_sensor";
    auto s = BagSource::Create(o);
    ASSERT_TRUE(s.ok()) << b.name << ": " << s.status();
    EXPECT_THAT((*s)->description(), HasSubstr("poses of 'os_sensor' in 'odom' from /tf"));
    int n = 0;
    for (;;) {
      auto p = (*s)->Next();
      ASSERT_TRUE(p.ok()) << p.status();
      if (!p->has_value()) break;
      ASSERT_TRUE((*p)->pose.has_value());
      ExpectPoseAt(*(*p)->pose, (*p)->stamp_ns, b.name + " tf");
      EXPECT_NEAR((*p)->pose->position[2], 1.5, 1e-12) << b.name;
      ++n;
    }
    EXPECT_EQ(n, kClouds) << b.name;
    o.base_frame = "camera";
    s = BagSource::Create(o);
    ASSERT_TRUE(s.ok());
    auto none = (*s)->Next();
    ASSERT_TRUE(none.ok());
    EXPECT_FALSE(none->has_value());
    EXPECT_EQ((*s)->counts().no_pose, 12u) << "a frame the tree lacks: every cloud without a pose";
  }
}

TEST_F(BagTest, SeveralCloudOrPoseTopicsMustBeChosen) {
  const std::string db = *dir_ + "/two.db3";
  const std::string sql =
      "CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT, type TEXT, serialization_format "
      "TEXT, offered_qos_profiles TEXT); CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id "
      "INTEGER, timestamp INTEGER, data BLOB); INSERT INTO topics VALUES (1, '/front', "
      "'sensor_msgs/msg/PointCloud2', 'cdr', ''), (2, '/rear', 'sensor_msgs/msg/PointCloud2', "
      "'cdr', ''), (3, '/odom', 'nav_msgs/msg/Odometry', 'cdr', ''), (4, '/gps_pose', "
      "'geometry_msgs/msg/PoseStamped', 'cdr', '');";
  ASSERT_EQ(std::system(("sqlite3 " + db + " \"" + sql + "\"").c_str()), 0);
  BagSourceOptions o;
  o.path = db;
  auto s = BagSource::Create(o);
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(std::string(s.status().message()),
              HasSubstr("2 PointCloud2 topics; choose one with --topic: /front "
                        "(sensor_msgs/msg/PointCloud2, 0 messages), /rear"));
  o.topic = "/rear";
  s = BagSource::Create(o);
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(std::string(s.status().message()),
              HasSubstr("2 pose topics; choose one with --pose-topic: /odom"));
  o.pose_topic = "/gps_pose";
  s = BagSource::Create(o);
  EXPECT_TRUE(s.ok()) << s.status();
}

// The message numbers of the places `b` gives with `keyframes`, and the clouds spaced out.
std::pair<std::vector<uint64_t>, uint64_t> Kept(const Written& b,
                                                const KeyframeOptions& keyframes) {
  BagSourceOptions o;
  o.format = b.format;
  o.path = b.path;
  o.keyframes = keyframes;
  auto s = BagSource::Create(o);
  EXPECT_TRUE(s.ok()) << s.status();
  std::vector<uint64_t> kept;
  while (s.ok()) {
    auto p = (*s)->Next();
    EXPECT_TRUE(p.ok()) << p.status();
    if (!p.ok() || !p->has_value()) break;
    kept.push_back((*p)->message);
  }
  return {kept, s.ok() ? (*s)->counts().spaced : 0};
}

TEST_F(BagTest, KeyframesEveryHalfMetre) {
  // 0.2 m between clouds: travelled 0.2, 0.4, 0.6 -> clouds 0, 3, 6, 9 become places.
  for (const auto& b : *bags_) {
    const auto [kept, spaced] = Kept(b, {/*every_m=*/0.5, /*every_deg=*/0});
    EXPECT_EQ(kept, (std::vector<uint64_t>{0, 3, 6, 9})) << b.name;
    EXPECT_EQ(spaced, 8u) << b.name;
  }
}

TEST_F(BagTest, KeyframesEveryDegreesTurned) {
  // yaw 0.1 rad/s: 0.573 degrees between clouds; every 1.5 degrees -> every third cloud.
  const auto [kept, spaced] = Kept(bags_->front(), {/*every_m=*/0, /*every_deg=*/1.5});
  EXPECT_EQ(kept, (std::vector<uint64_t>{0, 3, 6, 9}));
  EXPECT_EQ(spaced, 8u);
}

TEST_F(BagTest, CloudsWithoutAPoseWithinTheGapAreSkippedAndCounted) {
  const auto& b = bags_->front();
  BagSourceOptions o;
  o.format = b.format;
  o.path = b.path;
  o.max_pose_gap_s = 0.025;  // the poses are 0.02 s before and 0.03 s after each cloud
  auto s = BagSource::Create(o);
  ASSERT_TRUE(s.ok());
  auto p = (*s)->Next();
  ASSERT_TRUE(p.ok());
  EXPECT_FALSE(p->has_value());
  EXPECT_EQ((*s)->counts().no_pose, 12u);
}

TEST_F(BagTest, TopicChoiceErrorsListTheTopics) {
  const auto& b = bags_->front();
  BagSourceOptions o;
  o.format = b.format;
  o.path = b.path;
  o.topic = "/velodyne_points";
  auto s = BagSource::Create(o);
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kNotFound);
  EXPECT_THAT(std::string(s.status().message()),
              HasSubstr("no topic '/velodyne_points'; its topics: "));
  EXPECT_THAT(std::string(s.status().message()), HasSubstr("/odom ("));
  o.topic = "/odom";
  s = BagSource::Create(o);
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(std::string(s.status().message()),
              HasSubstr("--topic needs sensor_msgs/PointCloud2"));
  o.topic = "";
  o.pose_topic = kCloudTopic;
  s = BagSource::Create(o);
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(std::string(s.status().message()), HasSubstr("--pose-topic needs nav_msgs/Odometry"));
}

TEST_F(BagTest, PosesFromATumFileInsteadOfTheTopic) {
  const auto& b = bags_->front();
  const std::string tum = *dir_ + "/poses.tum";
  {
    std::ofstream f(tum);
    f << "# t x y z qx qy qz qw\n";
    for (int j = 0; j <= 30; ++j) {
      const double t = 999.9 + 0.05 * j;
      f << std::setprecision(17) << t << " " << 10 + t << " 5 1 0 0 0 1\n";
    }
  }
  BagSourceOptions o;
  o.format = b.format;
  o.path = b.path;
  o.pose_file = tum;
  auto s = BagSource::Create(o);
  ASSERT_TRUE(s.ok()) << s.status();
  auto p = (*s)->Next();
  ASSERT_TRUE(p.ok() && p->has_value());
  ASSERT_TRUE((*p)->pose.has_value());
  EXPECT_NEAR((*p)->pose->position[0], 1010.0, 1e-6);
  EXPECT_NEAR((*p)->pose->position[1], 5.0, 1e-12);
}

// A split ROS 2 bag (a folder of files, in natural name order, MCAP and .db3 mixed): topics
// merged by name, every file's messages once.
TEST_F(BagTest, ABagFolderIsReadFileByFile) {
  std::string mcap, db3;
  for (const auto& b : *bags_) {
    if (b.name == "mcap lz4") mcap = b.path;
    if (b.name == "db3") db3 = b.path;
  }
  if (mcap.empty() || db3.empty()) GTEST_SKIP() << "no ROS 2 writer";
  const std::string folder = *dir_ + "/split";
  std::filesystem::create_directories(folder);
  std::filesystem::copy_file(mcap, folder + "/run_0.mcap");
  std::filesystem::copy_file(db3, folder + "/run_2.db3");
  std::filesystem::copy_file(mcap, folder + "/run_10.mcap");
  std::ofstream(folder + "/metadata.yaml") << "rosbag2_bagfile_information: {}\n";
  auto r = OpenBag(BagFormat::kRosbag2, folder);
  ASSERT_TRUE(r.ok()) << r.status();
  std::map<std::string, uint64_t> counts;
  for (const auto& t : (*r)->Topics()) counts[t.name] = t.messages;
  EXPECT_EQ(counts[kCloudTopic], 36u);
  EXPECT_EQ(counts["/odom"], 78u);
  BagSourceOptions o;
  o.path = folder;
  auto s = BagSource::Create(o);
  ASSERT_TRUE(s.ok()) << s.status();
  int n = 0;
  for (;;) {
    auto p = (*s)->Next();
    ASSERT_TRUE(p.ok()) << p.status();
    if (!p->has_value()) break;
    EXPECT_EQ((*p)->cloud, ExpectedCloud(n % kClouds)) << "cloud " << n;
    ++n;
  }
  EXPECT_EQ(n, 36);
}

// A damaged MCAP chunk is an error naming the file and the record, not a crash or a silent
// skip; a file cut mid-record likewise.
TEST_F(BagTest, DamagedMcapIsRefusedNamingTheRecord) {
  std::string path;
  for (const auto& b : *bags_) {
    if (b.name == "mcap zstd") path = b.path;
  }
  if (path.empty()) GTEST_SKIP() << "no MCAP writer";
  std::string bytes;
  {
    std::ifstream in(path, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  const std::string damaged = *dir_ + "/damaged.mcap";
  // The first chunk's compressed records, a byte in their middle.
  std::size_t at = 8, flip = 0;
  while (at + 9 <= bytes.size() && flip == 0) {
    uint64_t len = 0;
    std::memcpy(&len, bytes.data() + at + 1, 8);
    if (bytes[at] == 0x06) {
      uint32_t name = 0;
      std::memcpy(&name, bytes.data() + at + 9 + 28, 4);
      const std::size_t records = at + 9 + 28 + 4 + name + 8;
      uint64_t n = 0;
      std::memcpy(&n, bytes.data() + records - 8, 8);
      flip = records + n / 2;
    }
    at += 9 + len;
  }
  ASSERT_GT(flip, 0u) << "no chunk in " << path;
  std::string copy = bytes;
  copy[flip] ^= 0x5a;
  std::ofstream(damaged, std::ios::binary) << copy;
  BagSourceOptions o;
  o.path = damaged;
  absl::Status status;
  auto s = BagSource::Create(o);
  if (!s.ok()) {
    status = s.status();
  } else {
    for (;;) {
      auto p = (*s)->Next();
      if (!p.ok()) {
        status = p.status();
        break;
      }
      if (!p->has_value()) break;
    }
  }
  ASSERT_FALSE(status.ok()) << "a flipped byte inside a compressed chunk went unnoticed";
  EXPECT_THAT(std::string(status.message()), HasSubstr(damaged));

  const std::string cut = *dir_ + "/cut.mcap";
  std::ofstream(cut, std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  o.path = cut;
  s = BagSource::Create(o);
  ASSERT_FALSE(s.ok());
  EXPECT_THAT(std::string(s.status().message()), HasSubstr("runs past the end of the file"));
}

TEST(BagFormatTest, NotABagIsRefused) {
  const std::string dir = testing::TempDir("notbag");
  std::ofstream(dir + "/x.mcap") << "hello, not an mcap file";
  std::ofstream(dir + "/x.db3") << "hello, not sqlite either at all, no";
  auto m = OpenBag(BagFormat::kRosbag2, dir + "/x.mcap");
  ASSERT_FALSE(m.ok());
  EXPECT_THAT(std::string(m.status().message()), HasSubstr("not an MCAP file"));
  auto d = OpenBag(BagFormat::kRosbag2, dir + "/x.db3");
  ASSERT_FALSE(d.ok());
  EXPECT_THAT(std::string(d.status().message()), HasSubstr("expected a rosbag2 SQLite storage"));
  auto n = OpenBag(BagFormat::kRosbag2, dir + "/missing.mcap");
  EXPECT_EQ(n.status().code(), absl::StatusCode::kNotFound);
  auto e = OpenBag(BagFormat::kRosbag2, dir + "/x.txt");
  EXPECT_FALSE(e.ok());
  if (HasRosbag1()) {
    auto r = OpenBag(BagFormat::kRosbag, dir + "/x.mcap");
    ASSERT_FALSE(r.ok());
    EXPECT_THAT(std::string(r.status().message()), HasSubstr("not a readable ROS 1 bag"));
  }
  EXPECT_FALSE(ParseBagFormat("rosbag3").ok());
  std::filesystem::remove_all(dir);
}

// Messages cut short anywhere are refused naming the field, in both encodings.
TEST(MessagesTest, TruncatedMessagesNameTheField) {
  // A ROS 1 PoseStamped: seq, stamp, frame_id "map", 7 float64.
  std::string ros1(4 + 8 + 4 + 3 + 56, '\0');
  ros1[12] = 3;
  ros1.replace(16, 3, "map");
  const double w = 1.0;
  std::memcpy(ros1.data() + 19 + 48, &w, 8);
  auto ok = DecodePose("geometry_msgs/PoseStamped", ros1, Encoding::kRos1, "m");
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ(ok->frame_id, "map");
  EXPECT_EQ(ok->pose.orientation[0], 1.0);
  for (std::size_t n = 0; n < ros1.size(); ++n) {
    auto bad = DecodePose("geometry_msgs/PoseStamped", ros1.substr(0, n), Encoding::kRos1, "m");
    ASSERT_FALSE(bad.ok()) << n;
    EXPECT_THAT(std::string(bad.status().message()), HasSubstr("m: truncated at byte"));
  }
  // CDR with an unknown encapsulation.
  auto cdr = DecodeCloud(std::string("\x00\x07\x00\x00", 4), Encoding::kCdr, "c");
  ASSERT_FALSE(cdr.ok());
  EXPECT_THAT(std::string(cdr.status().message()), HasSubstr("CDR encapsulation 0x0007"));
}

TEST(TrajectoryTest, InterpolatesInsideTheGapOnly) {
  Trajectory t;
  pointcloud::Pose a, b;
  b.position = {10, 0, 0};
  b.orientation = {std::cos(0.5), 0, 0, std::sin(0.5)};  // yaw 1 rad
  t.Add(2'000'000'000, b);
  t.Add(1'000'000'000, a);
  t.Finish();
  auto mid = t.At(1'250'000'000, 750'000'000);
  ASSERT_TRUE(mid.has_value());
  EXPECT_NEAR(mid->position[0], 2.5, 1e-12);
  EXPECT_NEAR(2 * std::atan2(mid->orientation[3], mid->orientation[0]), 0.25, 1e-12);
  EXPECT_FALSE(t.At(1'250'000'000, 749'000'000).has_value());  // the later sample 0.75 s away
  EXPECT_FALSE(t.At(2'100'000'000, 500'000'000).has_value());  // past the end
  EXPECT_TRUE(t.At(2'000'500'000, 1).has_value());             // within 1 ms of the end
}

TEST(TfTreeTest, ChainsStaticAndMovingEdges) {
  // map -> odom (static, 5 m along y), odom -> base_link (moving along x), base_link -> lidar
  // (static, 1 m up, yawed 90 degrees).
  TfTree tf;
  PoseMessage m;
  m.frame_id = "/map";
  m.child_frame_id = "odom";
  m.pose.position = {0, 5, 0};
  tf.Add(m, true);
  m.frame_id = "base_link";
  m.child_frame_id = "lidar";
  m.pose.position = {0, 0, 1};
  m.pose.orientation = {std::sqrt(0.5), 0, 0, std::sqrt(0.5)};
  tf.Add(m, true);
  for (int i = 0; i <= 10; ++i) {
    PoseMessage d;
    d.frame_id = "odom";
    d.child_frame_id = "base_link";
    d.stamp_ns = int64_t{i} * 100'000'000;
    d.pose.position = {1.0 * i, 0, 0};
    tf.Add(d, false);
  }
  tf.Finish();
  auto p = tf.Lookup("map", "lidar", 450'000'000, 200'000'000);
  ASSERT_TRUE(p.ok()) << p.status();
  EXPECT_NEAR(p->position[0], 4.5, 1e-12);
  EXPECT_NEAR(p->position[1], 5, 1e-12);
  EXPECT_NEAR(p->position[2], 1, 1e-12);
  EXPECT_NEAR(p->orientation[3], std::sqrt(0.5), 1e-12);
  // The inverse direction composes to the identity with the forward one.
  auto q = tf.Lookup("lidar", "map", 450'000'000, 200'000'000);
  ASSERT_TRUE(q.ok());
  const pointcloud::Pose id = Compose(*p, *q);
  EXPECT_NEAR(id.position[0], 0, 1e-12);
  EXPECT_NEAR(std::fabs(id.orientation[0]), 1, 1e-12);
  auto none = tf.Lookup("map", "camera", 450'000'000, 200'000'000);
  EXPECT_FALSE(none.ok());
  auto late = tf.Lookup("map", "lidar", 5'000'000'000, 200'000'000);
  EXPECT_EQ(late.status().code(), absl::StatusCode::kNotFound);
}

TEST(PoseFileTest, TumCsvKitti) {
  const std::string dir = testing::TempDir("posefile");
  std::ofstream(dir + "/p.tum") << "# comment\n1.5 1 2 3 0 0 0 1\n2.5 2 2 3 0 0 0 2\n";
  auto tum = ReadPoseFile(dir + "/p.tum", PoseFileFormat::kTum);
  ASSERT_TRUE(tum.ok()) << tum.status();
  auto at = tum->stamped.At(2'000'000'000, 1'000'000'000);
  ASSERT_TRUE(at.has_value());
  EXPECT_NEAR(at->position[0], 1.5, 1e-12);
  EXPECT_NEAR(at->orientation[0], 1, 1e-12);  // 2 normalised to 1
  std::ofstream(dir + "/p.csv") << "qw,qx,qy,qz,timestamp,x,y,z\n1,0,0,0,7,1,2,3\n";
  auto csv = ReadPoseFile(dir + "/p.csv", PoseFileFormat::kCsv);
  ASSERT_TRUE(csv.ok()) << csv.status();
  ASSERT_TRUE(csv->stamped.At(7'000'000'000, 1).has_value());
  EXPECT_EQ(csv->stamped.At(7'000'000'000, 1)->position[2], 3);
  std::ofstream(dir + "/p.kitti") << "1 0 0 4 0 1 0 5 0 0 1 6\n0 -1 0 1 1 0 0 2 0 0 1 3\n";
  auto kitti = ReadPoseFile(dir + "/p.kitti", PoseFileFormat::kKitti);
  ASSERT_TRUE(kitti.ok()) << kitti.status();
  ASSERT_EQ(kitti->by_index.size(), 2u);
  EXPECT_EQ(kitti->by_index[0].position[1], 5);
  EXPECT_NEAR(kitti->by_index[1].orientation[3], std::sqrt(0.5), 1e-12);  // yaw 90 degrees
  std::ofstream(dir + "/bad.tum") << "1 2 3\n";
  auto bad = ReadPoseFile(dir + "/bad.tum", PoseFileFormat::kTum);
  ASSERT_FALSE(bad.ok());
  EXPECT_THAT(std::string(bad.status().message()),
              HasSubstr("bad.tum line 1: 3 values; expected 8"));
  std::ofstream(dir + "/bad.csv") << "t,x,y\n";
  EXPECT_THAT(std::string(ReadPoseFile(dir + "/bad.csv", PoseFileFormat::kCsv).status().message()),
              HasSubstr("the header has no column z"));
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace hitpr::bag
