// The `hitpr` command line against a real in-process server: every ingest format on small
// fixtures written here, resume after a kill, output formats.

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>
#include <set>
#include <thread>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "common/strings.h"
#include "pointcloud/io.h"
#include "pointcloud/levelling.h"
#include "pointcloud/synthetic.h"
#include "server/grpc/server.h"
#include "server/metrics.h"
#include "tests/server/test_util.h"
#include "tests/test_support.h"

namespace hitpr::client {
namespace {

using ::testing::HasSubstr;
namespace fs = std::filesystem;

class CliTest : public ::testing::Test {
 protected:
  // A server of the tiny model (with `overrides` of its configuration) on a free port, ready.
  static absl::StatusOr<std::unique_ptr<server::HitprServer>> StartTinyServer(
      const std::string& data_dir, const std::string& overrides = "") {
    server::ServerConfig c;
    c.listen = "127.0.0.1:0";
    c.core.data_dir = data_dir;
    c.core.model.config = "tiny";
    c.core.model.config_overrides = overrides;
    c.core.model.device = "cpu";
    c.core.model.threads = 1;
    auto s = server::HitprServer::Start(c);
    if (!s.ok()) return s.status();
    if (absl::Status ready = (*s)->WaitReady(); !ready.ok()) return ready;
    return s;
  }

  void SetUp() override {
    const std::string data_dir = hitpr::testing::TempDir(
        std::string("cli_") + ::testing::UnitTest::GetInstance()->current_test_info()->name());
    auto s = StartTinyServer(data_dir);
    ASSERT_TRUE(s.ok()) << s.status();
    server_ = std::move(*s);
    target_ = "127.0.0.1:" + std::to_string(server_->port());
    dir_ = data_dir + "/fixtures";
    fs::create_directories(dir_);
  }

  // Runs the CLI; returns (exit status, stdout, and stderr when `with_stderr`).
  std::pair<int, std::string> Run(const std::string& args, bool with_stderr = false) {
    const std::string cmd = absl::StrCat(HITPR_CLI_BINARY, " --server ", target_, " ", args,
                                         with_stderr ? " 2>&1" : " 2>/dev/null");
    FILE* p = popen(cmd.c_str(), "r");
    std::string out;
    char buf[4096];
    while (std::size_t n = fread(buf, 1, sizeof(buf), p)) out.append(buf, n);
    const int status = pclose(p);
    return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
  }

  // IngestPlaces calls that have finished on the server, whatever their code (the metrics
  // interceptor counts each one when its handler returns).
  static uint64_t FinishedIngests() {
    uint64_t n = 0;
    const std::string prefix = "hitpr_requests_total{method=\"IngestPlaces\",";
    for (absl::string_view line : absl::StrSplit(server::Metrics::Global().Render(), '\n')) {
      if (!absl::StartsWith(line, prefix)) continue;
      uint64_t v = 0;
      if (absl::SimpleAtoi(line.substr(line.rfind(' ') + 1), &v)) n += v;
    }
    return n;
  }
  uint64_t Places(const std::string& map) {
    for (const auto& m : server_->core()->ListMaps())
      if (m.record.name == map) return m.num_places;
    return 0;
  }

  void KittiBevFixture(const std::string& path, int frames) {
    fs::create_directories(path + "/imgs");
    std::string poses;
    for (int i = 0; i < frames; ++i) {
      pointcloud::Gray8 img{151, 151, std::vector<uint8_t>(151 * 151, 0)};
      for (int k = 0; k < 300; ++k)
        img.pixels[(i * 7919 + k * 104729) % (151 * 151)] = 26 * (1 + (k + i) % 10);
      ASSERT_TRUE(WriteStringToFile(absl::StrFormat("%s/imgs/%06d.png", path, i),
                                    *pointcloud::EncodeGray8Png(img))
                      .ok());
      absl::StrAppend(&poses, "1 0 0 ", 2.0 * i, " 0 1 0 0 0 0 1 0\n");
    }
    ASSERT_TRUE(WriteStringToFile(path + "/pose.txt", poses).ok());
  }

  std::unique_ptr<server::HitprServer> server_;
  std::string target_, dir_;
};

TEST_F(CliTest, IngestEveryFormatAndRerunAddsNothing) {
  const auto scene = pointcloud::MakeStreetScene({});
  // kitti-bev
  KittiBevFixture(dir_ + "/bev", 6);
  // kitti: velodyne scans with poses, calib and times
  fs::create_directories(dir_ + "/kitti/velodyne");
  std::string poses, times;
  for (int i = 0; i < 4; ++i) {
    PointCloud scan = pointcloud::ScanScene(scene, 10.f * i, 0, 0, {});
    ASSERT_TRUE(pointcloud::WriteCloud(scan, absl::StrFormat("%s/kitti/velodyne/%06d.bin", dir_, i),
                                       pointcloud::CloudFormat::kKittiBin)
                    .ok());
    absl::StrAppend(&poses, "1 0 0 0 0 1 0 0 0 0 1 ", 10.0 * i, "\n");
    absl::StrAppend(&times, 0.1 * i, "\n");
  }
  ASSERT_TRUE(WriteStringToFile(dir_ + "/kitti/poses.txt", poses).ok());
  ASSERT_TRUE(WriteStringToFile(dir_ + "/kitti/times.txt", times).ok());
  ASSERT_TRUE(WriteStringToFile(dir_ + "/kitti/calib.txt", "Tr: 0 -1 0 0 0 0 -1 0 1 0 0 0\n").ok());
  // pnv run folder
  fs::create_directories(dir_ + "/pnv/pointcloud_20m");
  std::string csv = "timestamp,northing,easting\n";
  for (int i = 0; i < 3; ++i) {
    PointCloud sub;
    for (int j = 0; j < 4096; ++j)
      sub.Add(std::sin(j * 0.37f + i) * 0.9f, std::cos(j * 0.11f) * 0.9f,
              0.1f * std::sin(j * 1.3f));
    const std::string ts = std::to_string(1400000000000000LL + i * 1000000);
    ASSERT_TRUE(pointcloud::WriteCloud(sub, dir_ + "/pnv/pointcloud_20m/" + ts + ".bin",
                                       pointcloud::CloudFormat::kPnvBin)
                    .ok());
    absl::StrAppend(&csv, ts, ",", 5735000 + 20 * i, ",620000\n");
  }
  ASSERT_TRUE(WriteStringToFile(dir_ + "/pnv/pointcloud_locations_20m.csv", csv).ok());
  // files: a KITTI .bin and a PCD, with a poses CSV
  fs::create_directories(dir_ + "/files");
  ASSERT_TRUE(
      pointcloud::WriteCloud(pointcloud::ScanScene(scene, 50, 0, 0, {}), dir_ + "/files/a.bin")
          .ok());
  ASSERT_TRUE(
      pointcloud::WriteCloud(pointcloud::ScanScene(scene, 60, 0, 0, {}), dir_ + "/files/b.pcd")
          .ok());
  ASSERT_TRUE(WriteStringToFile(dir_ + "/files/poses.csv",
                                "file,timestamp,x,y,z\na.bin,1,50,0,0\nb.pcd,2,60,0,0\n")
                  .ok());

  struct Case {
    std::string format, path;
    uint64_t n;
  };
  for (const Case& c : {Case{"kitti-bev", dir_ + "/bev", 6}, Case{"kitti", dir_ + "/kitti", 4},
                        Case{"pnv", dir_ + "/pnv", 3}, Case{"files", dir_ + "/files", 2}}) {
    auto [rc, out] =
        Run(absl::StrCat("ingest --map m-", c.format, " --format ", c.format, " ", c.path));
    EXPECT_EQ(rc, 0) << c.format << ": " << out;
    EXPECT_THAT(out, HasSubstr(absl::StrCat(c.n, " added, 0 already there"))) << c.format;
    EXPECT_EQ(Places("m-" + c.format), c.n);
    auto [rc2, out2] =
        Run(absl::StrCat("ingest --map m-", c.format, " --format ", c.format, " ", c.path));
    EXPECT_EQ(rc2, 0);
    EXPECT_THAT(out2, HasSubstr(absl::StrCat("0 added, ", c.n, " already there"))) << c.format;
    EXPECT_EQ(Places("m-" + c.format), c.n);
  }
  // Every metric format gets the pipeline of the server's model (this test's paper-style
  // network: "bev"); only PointNetVLAD submaps, normalised without a metric scale, "pnv".
  auto maps = server_->core()->ListMaps();
  for (const auto& m : maps) {
    const server::Pipeline want =
        m.record.name == "m-pnv" ? server::Pipeline::kPnv : server::Pipeline::kBev;
    EXPECT_EQ(m.record.settings.pipeline, want) << m.record.name;
  }
  // A pipeline asked for: the map is created with it; `map create` likewise, with an index.
  ASSERT_EQ(Run("ingest --map m-asked --pipeline pnv --format files " + dir_ + "/files").first, 0);
  auto [rc_create, out_create] = Run("map create --map m-created --pipeline bev-disc --index flat");
  EXPECT_EQ(rc_create, 0) << out_create;
  EXPECT_THAT(
      out_create,
      HasSubstr("created map 'm-created' (pipeline bev-disc, index flat, verification 4-DoF)"));
  // An existing map keeps its pipeline: asking for another is refused, nothing added.
  auto [rc_other, out_other] =
      Run("ingest --map m-asked --pipeline bev --format files " + dir_ + "/files", true);
  EXPECT_NE(rc_other, 0);
  EXPECT_THAT(out_other, HasSubstr("exists with pipeline pnv"));
  EXPECT_NE(Run("map create --map m-bad --pipeline lidar").first, 0);
  // IVF codes after PCA, named at creation; more dimensions than the descriptor's refused.
  ASSERT_EQ(Run("map create --map m-pca --index ivf --pca-dim 8").first, 0);
  for (const auto& m : server_->core()->ListMaps()) {
    if (m.record.name == "m-pca") {
      EXPECT_EQ(m.record.settings.pca_dim, 8);
    }
  }
  EXPECT_NE(Run("map create --map m-pca-big --index ivf --pca-dim 100000", true).first, 0);
  // A sensor profile sets the pipeline; a typo lists the profiles before anything is sent.
  auto [rc_sensor, out_sensor] = Run("map create --map m-ouster --sensor ouster64");
  EXPECT_EQ(rc_sensor, 0) << out_sensor;
  EXPECT_THAT(out_sensor,
              HasSubstr("created map 'm-ouster' (pipeline bev-disc, index auto, sensor ouster64, "
                        "verification 4-DoF)"));
  auto [rc_six, out_six] = Run("map create --map m-legged --sensor livox-mid360");
  EXPECT_EQ(rc_six, 0) << out_six;
  EXPECT_THAT(out_six, HasSubstr("sensor livox-mid360, verification 6-DoF)"));
  // A legged robot's tilted scans: the verified pose prints its roll and pitch.
  {
    const auto street = pointcloud::MakeStreetScene({});
    const std::string tilted = dir_ + "/tilted";
    fs::create_directories(tilted + "/place");
    auto scan = [&](float x, double roll, double pitch) {
      return pointcloud::Rotated(pointcloud::ScanScene(street, x, 0, 0, {}),
                                 pointcloud::Conjugate(pointcloud::FromRollPitchYaw(
                                     roll * M_PI / 180, pitch * M_PI / 180, 0)));
    };
    ASSERT_TRUE(pointcloud::WriteCloud(scan(50, 0, -10), tilted + "/place/a.bin").ok());
    ASSERT_TRUE(pointcloud::WriteCloud(scan(51, 8, 0), tilted + "/query.bin").ok());
    ASSERT_EQ(Run("ingest --map m-legged --format files " + tilted + "/place").first, 0);
    auto [rc_q, out_q] = Run("query --map m-legged --k 1 --verify " + tilted + "/query.bin");
    EXPECT_EQ(rc_q, 0) << out_q;
    EXPECT_THAT(out_q, HasSubstr("verified"));
    EXPECT_THAT(out_q, ::testing::ContainsRegex("roll 8\\.[0-9] pitch 1?[0-9]\\.[0-9] deg"));
  }
  auto [rc_four, out_four] = Run("map create --map m-flat --sensor livox-mid360 --verify-dof 4");
  EXPECT_EQ(rc_four, 0) << out_four;
  EXPECT_THAT(out_four, HasSubstr("verification 4-DoF)"));
  EXPECT_NE(Run("map create --map m-five --verify-dof 5", true).first, 0);
  auto [rc_views, out_views] = Run("map create --map m-views --place-views 8");
  EXPECT_EQ(rc_views, 0) << out_views;
  EXPECT_THAT(out_views, HasSubstr("verification 4-DoF, 8 place views)"));
  EXPECT_NE(Run("map create --map m-nine --place-views 9", true).first, 0);
  auto [rc_typo, out_typo] = Run("map create --map m-typo --sensor ouster65", true);
  EXPECT_EQ(rc_typo, 2);
  EXPECT_THAT(out_typo, HasSubstr("--sensor: sensor 'ouster65' has no profile; expected one of "));
  auto [rc_list, out_list] = Run("map sensors");
  EXPECT_EQ(rc_list, 0);
  EXPECT_THAT(out_list, ::testing::ContainsRegex("livox-avia +bev-disc +1000 +150"));
  auto [rc_maps, out_maps] = Run("maps");
  EXPECT_EQ(rc_maps, 0);
  EXPECT_THAT(out_maps, ::testing::ContainsRegex("m-created +0 +bev-disc +flat +0 "));
  for (const auto& m : server_->core()->ListMaps()) {
    if (m.record.name == "m-asked") {
      EXPECT_EQ(m.record.settings.pipeline, server::Pipeline::kPnv);
    } else if (m.record.name == "m-created") {
      EXPECT_EQ(m.record.settings.pipeline, server::Pipeline::kBevDisc);
    }
  }
  // A missing folder: exit status non-zero, nothing added.
  EXPECT_NE(Run("ingest --map m-x --format kitti " + dir_ + "/nope").first, 0);
}

// A ROS 1 bag recorded the way an Ouster driver writes it (48-byte points with NaN returns,
// is_dense false, odometry beside it), written by python3-rosbag: one command ingests every
// cloud as a place with its interpolated pose and stamp; a rerun adds nothing; --every-m thins
// it; query takes the bag too.
TEST_F(CliTest, IngestRosbagAsAnOusterDriverRecordsIt) {
  if (std::system("/usr/bin/python3 -c 'import rosbag, sensor_msgs.msg, nav_msgs.msg' "
                  "> /dev/null 2>&1") != 0) {
    GTEST_SKIP() << "python3-rosbag is absent (scripts/install-deps.sh installs it)";
  }
  const std::string drive = dir_ + "/drive";
  fs::create_directories(drive);
  const auto scene = pointcloud::MakeStreetScene({});
  pointcloud::LidarOptions lidar;
  lidar.beams = 16;
  lidar.azimuth_steps = 360;
  const auto start = pointcloud::DrivePoses(scene, 1.f, 0.05f)[0];
  const double yaw0 = 2 * std::atan2(start.orientation[3], start.orientation[0]);
  // 10 m/s along the heading; clouds at 10 Hz from t = 50 s, odometry at 20 Hz between them.
  auto at = [&](double t) {
    const double d = 10 * (t - 50);
    return std::array<double, 2>{start.position[0] + d * std::cos(yaw0),
                                 start.position[1] + d * std::sin(yaw0)};
  };
  std::string clouds, poses;
  std::vector<uint64_t> dropped;
  for (int i = 0; i < 10; ++i) {
    const double t = 50 + 0.1 * i;
    const auto xy = at(t);
    PointCloud scan =
        pointcloud::ScanScene(scene, static_cast<float>(xy[0]), static_cast<float>(xy[1]),
                              static_cast<float>(yaw0), lidar);
    const std::string name = absl::StrFormat("%06d.bin", i);
    ASSERT_TRUE(WriteStringToFile(drive + "/" + name, pointcloud::SerializeKittiBin(scan)).ok());
    absl::StrAppend(&clouds, absl::StrFormat("%.3f %s\n", t, name));
    const uint64_t n = scan.size(), nan = n / 10;
    dropped.push_back(nan + (16 - (n + nan) % 16) % 16);
  }
  for (int j = 0; j < 21; ++j) {
    const double t = 49.975 + 0.05 * j;
    const auto xy = at(t);
    absl::StrAppend(&poses, absl::StrFormat("%.3f %.9f %.9f 0 0 0 %.12f %.12f\n", t, xy[0], xy[1],
                                            std::sin(yaw0 / 2), std::cos(yaw0 / 2)));
  }
  ASSERT_TRUE(WriteStringToFile(drive + "/clouds.txt", clouds).ok());
  ASSERT_TRUE(WriteStringToFile(drive + "/poses.tum", poses).ok());
  const std::string bag = dir_ + "/ouster_drive.bag";
  ASSERT_EQ(std::system(absl::StrCat("/usr/bin/python3 ", HITPR_SOURCE_DIR,
                                     "/tests/bag/write_ros1.py ", bag, " --drive ", drive)
                            .c_str()),
            0);

  auto [rc, out] = Run("ingest --map ouster --format rosbag " + bag, true);
  if (absl::StrContains(out, "built without librosbag")) GTEST_SKIP() << out;
  ASSERT_EQ(rc, 0) << out;
  uint64_t total_dropped = 0;
  for (uint64_t d : dropped) total_dropped += d;
  EXPECT_THAT(out, HasSubstr("clouds from /os_cloud_node/points (sensor_msgs/PointCloud2, 10 "
                             "messages); poses from /odom (nav_msgs/Odometry, 21 messages)"));
  EXPECT_THAT(out, HasSubstr("10 added, 0 already there"));
  EXPECT_THAT(out, HasSubstr(absl::StrCat("clouds read 10: 0 skipped without a pose, 0 skipped "
                                          "by --every-m/--every-deg, 0 unreadable; ",
                                          total_dropped, " NaN/Inf points dropped")));
  ASSERT_EQ(Places("ouster"), 10u);
  std::set<int64_t> stamps_ms;
  for (uint64_t id = 1; id <= 10; ++id) {
    auto p = server_->core()->GetPlace("ouster", id, false, false);
    ASSERT_TRUE(p.ok()) << p.status();
    const int i = static_cast<int>(std::lround((p->timestamp - 50) * 10));
    stamps_ms.insert(std::llround(p->timestamp * 1000));
    EXPECT_NEAR(p->timestamp, 50 + 0.1 * i, 1e-9);
    EXPECT_EQ(p->session, "ouster_drive.bag");
    ASSERT_TRUE(p->pose.has_value());
    const auto xy = at(p->timestamp);  // the odometry is linear: interpolation is exact
    EXPECT_NEAR(p->pose->position[0], xy[0], 1e-6) << "place " << id;
    EXPECT_NEAR(p->pose->position[1], xy[1], 1e-6) << "place " << id;
    EXPECT_NEAR(2 * std::atan2(p->pose->orientation[3], p->pose->orientation[0]), yaw0, 1e-9);
  }
  EXPECT_EQ(stamps_ms.size(), 10u) << "every cloud a place of its own";

  auto [rc2, again] = Run("ingest --map ouster --format rosbag " + bag);
  EXPECT_EQ(rc2, 0) << again;
  EXPECT_THAT(again, HasSubstr("0 added, 10 already there"));
  EXPECT_EQ(Places("ouster"), 10u);

  // 1 m between clouds: a place every 3 m keeps clouds 0, 3, 6, 9; the map is made for the
  // sensor (its profile: bev-disc; the scans are above its minima).
  auto [rc3, spaced] =
      Run("ingest --map ouster-3m --format rosbag --every-m 3 --sensor ouster32 " + bag, true);
  EXPECT_EQ(rc3, 0) << spaced;
  EXPECT_THAT(spaced, HasSubstr("4 added"));
  EXPECT_THAT(spaced, HasSubstr("6 skipped by --every-m/--every-deg"));
  EXPECT_EQ(Places("ouster-3m"), 4u);
  EXPECT_THAT(spaced, HasSubstr("created map 'ouster-3m' (pipeline bev-disc, sensor ouster32)"));
  auto [rc4, other] = Run("ingest --map ouster-3m --format rosbag --sensor vlp16 " + bag, true);
  EXPECT_NE(rc4, 0);
  EXPECT_THAT(other, HasSubstr("exists with sensor profile 'ouster32'; --sensor vlp16 applies to "
                               "a map this creates"));

  auto [qrc, q] = Run("query --map ouster --k 1 --limit 2 --format rosbag " + bag);
  EXPECT_EQ(qrc, 0) << q;
  EXPECT_THAT(q, HasSubstr(bag + ":/os_cloud_node/points@50000000000"));
  EXPECT_THAT(q, HasSubstr(bag + ":/os_cloud_node/points@50100000000"));

  // Errors name the input and what was expected.
  auto [erc, err] = Run("ingest --map x --format rosbag --topic /points " + bag, true);
  EXPECT_NE(erc, 0);
  EXPECT_THAT(err, HasSubstr("no topic '/points'; its topics: /odom (nav_msgs/Odometry, 21 "
                             "messages), /os_cloud_node/points"));
  auto [frc, ferr] = Run("ingest --map x --format rosbag2 " + bag, true);
  EXPECT_EQ(frc, 2);
  EXPECT_THAT(ferr, HasSubstr("a ROS 2 bag file ends in .mcap or .db3"));
}

TEST_F(CliTest, QueryStatsAndHealthOutputFormats) {
  KittiBevFixture(dir_ + "/bev", 8);
  ASSERT_EQ(Run("ingest --map city --format kitti-bev " + dir_ + "/bev").first, 0);
  auto [rc, out] = Run(absl::StrCat("query --map city --k 3 --format kitti-bev --json ", dir_,
                                    "/bev/imgs/000002.png ", dir_, "/bev/imgs/000005.png"));
  EXPECT_EQ(rc, 0) << out;
  std::vector<std::string> lines = absl::StrSplit(out, '\n', absl::SkipEmpty());
  ASSERT_EQ(lines.size(), 2u);
  {  // One JSON object per query file, its matches with their places' metadata.
    const auto first = nlohmann::json::parse(lines[0]);
    EXPECT_THAT(first.at("file").get<std::string>(), HasSubstr("000002.png"));
    ASSERT_EQ(first.at("matches").size(), 3u);
    const auto& top = first.at("matches")[0];
    EXPECT_GT(top.at("place_id").get<uint64_t>(), 0u);
    EXPECT_GE(top.at("score").get<double>(), first.at("matches")[1].at("score").get<double>());
    EXPECT_NEAR(top.at("distance").get<double>(), 2 - 2 * top.at("score").get<double>(), 1e-5);
    EXPECT_EQ(top.at("session"), "bev");
    EXPECT_EQ(top.at("position"), nlohmann::json::array({4.0, 0.0, 0.0}));  // frame 2's pose
    EXPECT_EQ(top.at("orientation"), nlohmann::json::array({1.0, 0.0, 0.0, 0.0}));
    EXPECT_FALSE(top.contains("verification"));
    EXPECT_EQ(nlohmann::json::parse(lines[1]).at("matches").size(), 3u);
  }
  auto [trc, table] = Run("query --map city --format kitti-bev " + dir_ + "/bev/imgs/000001.png");
  EXPECT_EQ(trc, 0);
  EXPECT_THAT(table, HasSubstr("rank"));
  // Verified: a frame of the map finds itself first, verified, at relative pose ~0 (its
  // geometry came from the client's conversion with the frame's metric scale).
  auto [vrc, verified] = Run("query --map city --k 2 --format kitti-bev --json --verify " + dir_ +
                             "/bev/imgs/000005.png");
  EXPECT_EQ(vrc, 0) << verified;
  {
    const auto v = nlohmann::json::parse(verified).at("matches")[0];
    EXPECT_EQ(v.at("position")[0], 10.0) << verified;  // frame 5 itself
    EXPECT_EQ(v.at("verification"), "verified");
    EXPECT_EQ(v.at("verified"), true);
    EXPECT_GE(v.at("fitness").get<double>(), 0.9);
    EXPECT_LT(v.at("rmse").get<double>(), 0.3);
    for (int a = 0; a < 3; ++a)
      EXPECT_LT(std::fabs(v.at("relative_pose").at("position")[a].get<double>()), 0.1) << verified;
    EXPECT_GT(v.at("relative_pose").at("orientation")[0].get<double>(), 0.9999);
  }
  auto [vtrc, vtable] =
      Run("query --map city --k 1 --format kitti-bev --verify " + dir_ + "/bev/imgs/000005.png");
  EXPECT_EQ(vtrc, 0);
  EXPECT_THAT(vtable, HasSubstr("verified    fitness"));
  EXPECT_THAT(vtable, HasSubstr("relative pose x "));
  EXPECT_NE(Run("query --map city --verify --verify-k 51 --format kitti-bev " + dir_ +
                "/bev/imgs/000005.png")
                .first,
            0);
  auto [src, stats] = Run("stats --json");
  EXPECT_EQ(src, 0);
  const auto j = nlohmann::json::parse(stats);
  ASSERT_EQ(j["maps"].size(), 1u) << stats;
  EXPECT_EQ(j["maps"][0]["name"], "city");
  EXPECT_EQ(j["maps"][0]["places"], 8);
  EXPECT_EQ(j["maps"][0]["index_type"], "auto");
  EXPECT_EQ(j["maps"][0]["search"], "exact");
  // 8 places of a descriptor each (and their geometry): more than 8 descriptors' bytes.
  EXPECT_GT(j["maps"][0]["stored_bytes"].get<uint64_t>(), 8u * 4 * 64);
  EXPECT_GT(j["store_file_bytes"].get<uint64_t>(), j["maps"][0]["stored_bytes"].get<uint64_t>());
  EXPECT_TRUE(j["batch_size_histogram"].is_array());
  auto [hrc, health] = Run("health");
  EXPECT_EQ(hrc, 0);
  EXPECT_EQ(health, "SERVING\n");
  EXPECT_EQ(Run("query --map nope " + dir_ + "/bev/imgs/000001.png").first, 1);
  auto [mrc, maps] = Run("maps");
  EXPECT_THAT(maps, HasSubstr("city"));
  EXPECT_EQ(Run("delete --map city --session bev").first, 0);
  EXPECT_EQ(Places("city"), 0u);
  // No server there: health fails.
  const std::string saved = target_;
  target_ = "127.0.0.1:1";
  EXPECT_EQ(Run("--deadline-ms 500 health").first, 1);
  target_ = saved;
}

// kitti-bev maps created by `hitpr ingest` take the pipeline the server's model wants: "bev"
// for the paper's network, "bev-disc" for a turn-invariant one (GetStats.bev_pipeline).
TEST_F(CliTest, SnapshotSaveListRestoreDelete) {
  KittiBevFixture(dir_ + "/bev", 6);
  ASSERT_EQ(Run("ingest --map city --format kitti-bev " + dir_ + "/bev").first, 0);
  const std::string file = dir_ + "/city.hps";
  auto [src, saved] = Run("snapshot save --map city --out " + file);
  ASSERT_EQ(src, 0) << saved;
  EXPECT_THAT(saved, HasSubstr("6 places"));
  EXPECT_THAT(saved, HasSubstr("checksum verified"));
  ASSERT_TRUE(fs::exists(file));
  EXPECT_FALSE(fs::exists(file + ".part"));
  auto [lrc, listed] = Run("snapshot list --json");
  ASSERT_EQ(lrc, 0);
  const auto j = nlohmann::json::parse(listed);
  ASSERT_EQ(j.size(), 1u) << listed;
  EXPECT_EQ(j[0]["maps"], std::vector<std::string>{"city"});
  EXPECT_EQ(j[0]["places"], 6);
  EXPECT_EQ(j[0]["bytes"], fs::file_size(file));
  const std::string id = j[0]["id"];
  // The map exists: refused (exit 1), nothing changes; --replace restores it.
  EXPECT_EQ(Run("snapshot restore " + file).first, 1);
  ASSERT_EQ(Run("delete --map city --ids 1,2").first, 0);
  EXPECT_EQ(Places("city"), 4u);
  auto [rrc, restored] = Run("snapshot restore --replace " + file);
  ASSERT_EQ(rrc, 0) << restored;
  EXPECT_THAT(restored, HasSubstr("restored 1 maps (city), 6 places"));
  EXPECT_EQ(Places("city"), 6u);
  // A damaged file is refused before it is sent.
  std::string bytes = *ReadFileToString(file);
  bytes[bytes.size() / 2] ^= 1;
  ASSERT_TRUE(WriteStringToFile(dir_ + "/bad.hps", bytes).ok());
  EXPECT_NE(Run("snapshot restore --replace " + dir_ + "/bad.hps").first, 0);
  EXPECT_EQ(Places("city"), 6u);
  // Download again by id, then delete it on the server.
  ASSERT_EQ(Run("snapshot download " + id + " --out " + dir_ + "/again.hps").first, 0);
  EXPECT_EQ(*ReadFileToString(dir_ + "/again.hps"), *ReadFileToString(file));
  ASSERT_EQ(Run("snapshot delete " + id).first, 0);
  EXPECT_THAT(Run("snapshot list").second, HasSubstr("no snapshots"));
  EXPECT_EQ(Run("snapshot delete " + id).first, 1);
}

TEST_F(CliTest, MapExportImportRoundTripAndRerunAddsNothing) {
  KittiBevFixture(dir_ + "/bev", 7);
  ASSERT_EQ(Run("ingest --map city --format kitti-bev " + dir_ + "/bev").first, 0);
  const std::string out = dir_ + "/export";
  auto [erc, exported] = Run("map export --map city --out " + out);
  ASSERT_EQ(erc, 0) << exported;
  EXPECT_THAT(exported, HasSubstr("7 places"));
  for (const char* f : {"manifest.json", "places.jsonl", "descriptors.npy", "geometry.bin"}) {
    EXPECT_TRUE(fs::exists(out + "/" + f)) << f;
  }
  const auto manifest = nlohmann::json::parse(*ReadFileToString(out + "/manifest.json"));
  EXPECT_EQ(manifest["places"], 7);
  EXPECT_EQ(manifest["settings"]["pipeline"],
            server::PipelineName(server_->core()->ListMaps()[0].record.settings.pipeline));
  // The documented Python reader (python/read_export.py) reads it with numpy.
  if (std::system("/usr/bin/python3 -c 'import numpy' 2>/dev/null") == 0) {
    FILE* p = popen(
        absl::StrCat("/usr/bin/python3 ", HITPR_SOURCE_DIR, "/python/read_export.py ", out).c_str(),
        "r");
    std::string py;
    char buf[512];
    while (std::size_t n = fread(buf, 1, sizeof buf, p)) py.append(buf, n);
    EXPECT_EQ(pclose(p), 0) << py;
    EXPECT_THAT(py, HasSubstr("map city: 7 places, descriptors (7, 64) float32"));
    EXPECT_THAT(py, HasSubstr("norms 1.0000..1.0000"));
    EXPECT_THAT(py, HasSubstr("geometry points"));
  }
  auto [irc, imported] = Run("map import " + out + " --map copy");
  ASSERT_EQ(irc, 0) << imported;
  EXPECT_THAT(imported, HasSubstr("7 added, 0 already there"));
  auto [rrc, rerun] = Run("map import " + out + " --map copy");
  ASSERT_EQ(rrc, 0) << rerun;
  EXPECT_THAT(rerun, HasSubstr("0 added, 7 already there"));
  // The same places, descriptors and geometry under the copy's own ids.
  for (uint64_t id = 1; id <= 7; ++id) {
    auto a = server_->core()->GetPlace("city", id, true, true);
    ASSERT_TRUE(a.ok()) << a.status();
    auto q = server_->core()->QueryByDescriptor("copy", a->descriptor, 1, {});
    ASSERT_TRUE(q.ok()) << q.status();
    auto b = server_->core()->GetPlace("copy", (*q)[0].place.id, true, true);
    EXPECT_EQ(b->idempotency_key, a->idempotency_key);
    EXPECT_EQ(b->descriptor, a->descriptor);
    EXPECT_EQ(b->geometry, a->geometry);
    EXPECT_EQ(b->attributes, a->attributes);
    // And its model source, so that the copy can be re-embedded.
    auto sa = server_->core()->ExportPlaces("city", id - 1, 1, false, true);
    auto sb = server_->core()->ExportPlaces("copy", (*q)[0].place.id - 1, 1, false, true);
    ASSERT_TRUE(sa.ok() && sb.ok() && sa->size() == 1 && sb->size() == 1);
    EXPECT_FALSE((*sa)[0].source.empty());
    EXPECT_EQ((*sb)[0].source, (*sa)[0].source);
  }
  auto job = server_->core()->ReembedMap("copy", server_->core()->model_version());
  ASSERT_TRUE(job.ok()) << job.status();
  // Another model's export is refused before anything is sent.
  auto other = manifest;
  other["model_versions"] = {"paper-0123456789abcdef"};
  ASSERT_TRUE(WriteStringToFile(out + "/manifest.json", other.dump()).ok());
  auto [mrc, mismatch] = Run("map import " + out + " --map third", true);
  EXPECT_EQ(mrc, 1);
  EXPECT_THAT(
      mismatch,
      HasSubstr("holds descriptors of model 'paper-0123456789abcdef'; the server runs model"));
  // A damaged folder is refused with the file named.
  ASSERT_TRUE(WriteStringToFile(out + "/manifest.json", manifest.dump()).ok());
  const std::string npy = *ReadFileToString(out + "/descriptors.npy");
  ASSERT_TRUE(WriteStringToFile(out + "/descriptors.npy", npy.substr(0, npy.size() - 4)).ok());
  auto [drc, damaged] = Run("map import " + out + " --map third", true);
  EXPECT_EQ(drc, 2);
  EXPECT_THAT(damaged, HasSubstr("descriptors.npy"));
  EXPECT_EQ(Places("third"), 0u);
}

TEST_F(CliTest, MapReembedWatchAndJobList) {
  KittiBevFixture(dir_ + "/bev", 12);
  ASSERT_EQ(Run("ingest --map city --format kitti-bev " + dir_ + "/bev").first, 0);
  // The same store under a server that also loads a second model.
  const std::string data_dir = server_->core() ? dir_.substr(0, dir_.rfind('/')) : "";
  server_.reset();
  server::ServerConfig c;
  c.listen = "127.0.0.1:0";
  c.core.data_dir = data_dir;
  c.core.model.config = "tiny";
  c.core.model.device = "cpu";
  c.core.model.threads = 1;
  c.core.extra_models = {c.core.model};
  c.core.extra_models[0].seed = 2;
  auto s = server::HitprServer::Start(c);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_TRUE((*s)->WaitReady().ok());
  server_ = std::move(*s);
  target_ = "127.0.0.1:" + std::to_string(server_->port());
  auto [src, stats] = Run("stats --json");
  ASSERT_EQ(src, 0);
  const auto versions = nlohmann::json::parse(stats)["model_versions"];
  ASSERT_EQ(versions.size(), 2u);
  const std::string next = versions[1];
  // Each model with its short id for people and its full configuration.
  const auto models = nlohmann::json::parse(stats)["models"];
  ASSERT_EQ(models.size(), 2u);
  EXPECT_EQ(models[1]["version"], next);
  EXPECT_EQ(models[1]["config"]["num_points"], 256);  // the tiny configuration, as an object
  const std::string id = models[1]["id"];
  EXPECT_THAT(id, ::testing::StartsWith("tiny"));
  EXPECT_THAT(id, ::testing::EndsWith("-d)"));
  EXPECT_THAT(Run("stats").second, HasSubstr("also loaded: model " + id + " (" + next + ")"));
  auto [rrc, reembed] = Run("map reembed --map city --watch --poll 0.05 --model " + next, true);
  EXPECT_EQ(rrc, 0) << reembed;
  EXPECT_THAT(reembed, HasSubstr("re-embedding city"));
  EXPECT_THAT(reembed, HasSubstr("done  12/12"));
  auto [lrc, listed] = Run("job list");
  EXPECT_EQ(lrc, 0);
  EXPECT_THAT(listed, HasSubstr("job 1  reembed  map city  model " + next + "  done  12/12"));
  EXPECT_THAT(Run("maps").second, HasSubstr(next));
  EXPECT_EQ(Run("job watch 1").first, 0);
  auto [urc, unknown] = Run("map reembed --map city --model nope", true);
  EXPECT_EQ(urc, 1);
  EXPECT_THAT(unknown, HasSubstr("model 'nope' is not loaded by this server"));
  EXPECT_EQ(Run("job watch 99").first, 1);
  // Place views turned on with the map's own model: the job says so, and so does `maps`.
  auto [vrc, views] = Run("map reembed --map city --place-views 8 --watch --poll 0.05", true);
  EXPECT_EQ(vrc, 0) << views;
  EXPECT_THAT(views, HasSubstr("model " + next + "  place views 8  done  12/12"));
  EXPECT_THAT(Run("maps").second, ::testing::ContainsRegex("city +12 +[a-z-]+ +[a-z]+ +8 " + next));
  auto [nrc, neither] = Run("map reembed --map city", true);
  EXPECT_NE(nrc, 0);
  EXPECT_THAT(neither, HasSubstr("--model"));
  EXPECT_NE(Run("map reembed --map city --place-views 9", true).first, 0);
}

// `map rebuild` rebuilds a map's index from the store: a plain rebuild keeps an IVF map's
// training, --retrain makes a new one (its time printed, as GetStats has it); an unknown map is
// refused with its name.
TEST_F(CliTest, MapRebuildKeepsOrRetrainsTheIndex) {
  server::MapSettings ivf;
  ivf.index_type = server::IndexType::kIvf;
  ivf.ivf_nlist = 8;
  auto* core = server_->core();
  ASSERT_TRUE(core->CreateMap("m", ivf).ok());
  constexpr uint64_t kPlaces = 1100;  // IVF from 1,024 places
  std::vector<server::PlaceInput> places;
  for (uint64_t i = 0; i < kPlaces; ++i) {
    server::PlaceInput p;
    p.descriptor = server::testing::UnitDescriptor(100 + i);
    p.session = "s";
    places.push_back(std::move(p));
  }
  auto added = core->AddPlaces("m", std::move(places),
                               std::chrono::steady_clock::now() + std::chrono::seconds(120));
  ASSERT_TRUE(added.ok()) << added.status();
  for (const auto& a : *added) ASSERT_TRUE(a.status.ok()) << a.status;
  auto trained_at = [&] {
    for (const auto& m : core->Stats().maps)
      if (m.name == "m") return std::make_pair(m.search, m.index_trained_at);
    return std::make_pair(std::string(), 0.0);
  };
  const auto before = trained_at();
  ASSERT_EQ(before.first, "ivf");
  ASSERT_GT(before.second, 0);
  auto [rc, out] = Run("map rebuild --map m", true);
  EXPECT_EQ(rc, 0) << out;
  EXPECT_THAT(out,
              HasSubstr("rebuilt map 'm': 1100 places, 0 invalid dropped, index ivf (trained "));
  EXPECT_EQ(trained_at().second, before.second);
  std::this_thread::sleep_for(std::chrono::milliseconds(1100));  // a later second to print
  auto [rrc, rout] = Run("map rebuild --map m --retrain", true);
  EXPECT_EQ(rrc, 0) << rout;
  const auto after = trained_at();
  EXPECT_EQ(after.first, "ivf");
  EXPECT_GT(after.second, before.second);
  const std::string when = absl::FormatTime(
      "%Y-%m-%d %H:%M:%S UTC", absl::FromUnixSeconds(static_cast<int64_t>(after.second)),
      absl::UTCTimeZone());
  EXPECT_THAT(rout, HasSubstr("index ivf (trained " + when + ")"));
  auto [nrc, nout] = Run("map rebuild --map nope", true);
  EXPECT_EQ(nrc, 1);
  EXPECT_THAT(nout, HasSubstr("map rebuild: "));
  EXPECT_THAT(nout, HasSubstr("'nope'"));
}

TEST_F(CliTest, IngestGivesKittiBevMapsTheModelsPipeline) {
  KittiBevFixture(dir_ + "/bev", 3);
  auto pipeline_of = [](server::HitprServer& s, const std::string& map) {
    for (const auto& m : s.core()->ListMaps())
      if (m.record.name == map)
        return std::string(server::PipelineName(m.record.settings.pipeline));
    return std::string("(no map)");
  };
  ASSERT_EQ(Run("ingest --map plain --format kitti-bev " + dir_ + "/bev").first, 0);
  EXPECT_EQ(pipeline_of(*server_, "plain"), "bev");
  auto invariant = StartTinyServer(dir_ + "/invariant-server", "yaw_invariant=1");
  ASSERT_TRUE(invariant.ok()) << invariant.status();
  const std::string saved = target_;
  target_ = "127.0.0.1:" + std::to_string((*invariant)->port());
  auto [rc, out] = Run("ingest --map turned --format kitti-bev " + dir_ + "/bev");
  target_ = saved;
  EXPECT_EQ(rc, 0) << out;
  EXPECT_EQ(pipeline_of(**invariant, "turned"), "bev-disc");
  EXPECT_EQ((*invariant)->core()->ListMaps().at(0).num_places, 3u);
}

TEST_F(CliTest, ResumeAfterAKillAddsNothingTwice) {
  KittiBevFixture(dir_ + "/long", 200);
  const std::string cmd = absl::StrCat(HITPR_CLI_BINARY, " --server ", target_,
                                       " ingest --map long --format kitti-bev ", dir_, "/long");
  const uint64_t ingests_before = FinishedIngests();
  pid_t pid = fork();
  if (pid == 0) {
    freopen("/dev/null", "w", stdout);
    freopen("/dev/null", "w", stderr);
    execl("/bin/sh", "sh", "-c", ("exec " + cmd).c_str(), nullptr);
    _exit(127);
  }
  // Kill it once part of the drive is stored.
  for (int i = 0; i < 600 && Places("long") < 40; ++i) usleep(20'000);
  kill(pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  // The server still commits the group it had already received from the killed client; its
  // handler returns only after that group is stored, so the count is final once the stream's
  // RPC is counted as finished (a timed "count is stable" wait is not: under a sanitizer one
  // forward pass outlasts any such window).
  for (int i = 0; i < 6000 && FinishedIngests() < ingests_before + 1; ++i) usleep(20'000);
  ASSERT_EQ(FinishedIngests(), ingests_before + 1)
      << "the killed ingest stream never finished on the server";
  const uint64_t before = Places("long");
  ASSERT_GE(before, 40u);
  ASSERT_LT(before, 200u) << "the ingest finished before it could be killed";
  auto [rc, out] = Run("ingest --map long --format kitti-bev " + dir_ + "/long");
  EXPECT_EQ(rc, 0) << out;
  EXPECT_EQ(Places("long"), 200u);
  EXPECT_THAT(out, HasSubstr(absl::StrCat(200 - before, " added, ", before, " already there")));
  EXPECT_TRUE(server_->core()->CheckConsistency().ok());
}

TEST_F(CliTest, RealKittiBevFrames) {
  HITPR_REQUIRE_SHARED_DATA(data);
  auto [rc, out] = Run("ingest --map kb06 --format kitti-bev --limit 60 " + data + "/kitti-bev/06");
  EXPECT_EQ(rc, 0) << out;
  EXPECT_EQ(Places("kb06"), 60u);
  auto [qrc, q] = Run("query --map kb06 --k 1 --format kitti-bev --json " + data +
                      "/kitti-bev/06/imgs/000030.png");
  EXPECT_EQ(qrc, 0);
  // The frame itself is in the map: it is its own best match (distance ~0).
  EXPECT_LT(nlohmann::json::parse(q).at("matches")[0].at("distance").get<double>(), 1e-5) << q;
  // Raw KITTI scans (server-side BEV pipeline) and the real PCD files (pnv pipeline).
  auto [krc, kout] = Run("ingest --map k00 --format kitti " + data + "/kitti-scans/sequences/00");
  EXPECT_EQ(krc, 0) << kout;
  EXPECT_EQ(Places("k00"), 15u);
  auto [prc, pout] = Run("ingest --map pcd --format files " + data + "/pcd");
  EXPECT_EQ(prc, 0) << pout;
  EXPECT_EQ(Places("pcd"), 4u);
  auto [qrc2, q2] = Run("query --map k00 --k 1 --format kitti --json " + data +
                        "/kitti-scans/sequences/00/velodyne/000094.bin");
  EXPECT_EQ(qrc2, 0);
  // The same scan again: its own match, up to float rounding (batches of other sizes).
  EXPECT_LT(nlohmann::json::parse(q2).at("matches")[0].at("distance").get<double>(), 1e-5) << q2;
}

}  // namespace
}  // namespace hitpr::client
