#include "pointcloud/dataset.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <cmath>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/strings.h"
#include "tests/test_support.h"

namespace hitpr::pointcloud {
namespace {

using ::testing::HasSubstr;
namespace fs = std::filesystem;

void Write(const std::string& path, const std::string& data) {
  fs::create_directories(fs::path(path).parent_path());
  ASSERT_TRUE(WriteStringToFile(path, data).ok());
}

// Frames NNNNNN.png of DIR/imgs, each one full column of 10 voxels near the centre.
void WriteBevFrames(const std::string& dir, int n) {
  Gray8 img{151, 151, std::vector<uint8_t>(151 * 151, 0)};
  img.pixels[70 * 151 + 70] = 255;
  auto png = EncodeGray8Png(img);
  ASSERT_TRUE(png.ok());
  for (int i = 0; i < n; ++i) Write(absl::StrFormat("%s/imgs/%06d.png", dir, i), *png);
}

PointCloud Tiny(float offset) {
  PointCloud c;
  for (int i = 0; i < 40; ++i) c.Add(offset + i, 1, 2, 0.5f);
  return c;
}

TEST(QuaternionTest, YawRotation) {
  const double yaw = 0.7;
  std::array<double, 9> r = {
      std::cos(yaw), -std::sin(yaw), 0, std::sin(yaw), std::cos(yaw), 0, 0, 0, 1};
  auto q = QuaternionFromRotation(r);
  EXPECT_NEAR(q[0], std::cos(yaw / 2), 1e-12);
  EXPECT_NEAR(q[3], std::sin(yaw / 2), 1e-12);
  // A 180-degree turn about z (trace -1) takes the non-trace branch.
  auto q2 = QuaternionFromRotation({-1, 0, 0, 0, -1, 0, 0, 0, 1});
  EXPECT_NEAR(std::fabs(q2[3]), 1.0, 1e-12);
  EXPECT_FALSE(PoseFromMatrix3x4({2, 0, 0, 0, 0, 2, 0, 0, 0, 0, 2, 0}, "m").ok());
}

TEST(DatasetTest, KittiBevFixture) {
  const std::string dir = hitpr::testing::TempDir("kittibev");
  WriteBevFrames(dir, 3);
  Write(dir + "/pose.txt",
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 1.5 0 1 0 -2 0 0 1 0.25\n0 -1 0 3 1 0 0 4 0 0 1 0\n");
  auto ds = OpenDataset(DatasetFormat::kKittiBev, dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ(ds->frames.size(), 3u);
  EXPECT_EQ(ds->frames[1].index, 1);
  EXPECT_DOUBLE_EQ(ds->frames[1].pose->position[0], 1.5);
  EXPECT_DOUBLE_EQ(ds->frames[1].pose->position[2], 0.25);
  EXPECT_NEAR(ds->frames[2].pose->orientation[3], std::sin(M_PI / 4), 1e-12);
  EXPECT_NEAR(ds->frames[2].timestamp, 0.2, 1e-12);
  auto cloud = ReadFrame(*ds, ds->frames[0]);
  ASSERT_TRUE(cloud.ok());
  EXPECT_EQ(cloud->size(), 10u);  // one full column of 10 voxels

  Write(dir + "/pose.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0\n");
  auto bad = OpenDataset(DatasetFormat::kKittiBev, dir);
  EXPECT_THAT(std::string(bad.status().message()), HasSubstr("line 2 has 7 values"));
}

TEST(DatasetSpecTest, ParsesFormatPathAndFrameRange) {
  auto plain = ParseDatasetSpec("kitti-bev:/data/00");
  ASSERT_TRUE(plain.ok()) << plain.status();
  EXPECT_EQ(plain->format, DatasetFormat::kKittiBev);
  EXPECT_EQ(plain->path, "/data/00");
  EXPECT_FALSE(plain->ranged());
  auto ranged = ParseDatasetSpec("kitti-bev:/data/00#0-2999");
  ASSERT_TRUE(ranged.ok()) << ranged.status();
  EXPECT_EQ(ranged->path, "/data/00");
  EXPECT_EQ(ranged->first, 0);
  EXPECT_EQ(ranged->last, 2999);
  EXPECT_TRUE(ranged->ranged());
  // A '#' that is not a range belongs to the path.
  auto hash_path = ParseDatasetSpec("files:/scans/run#2");
  ASSERT_TRUE(hash_path.ok());
  EXPECT_EQ(hash_path->path, "/scans/run#2");
  EXPECT_FALSE(hash_path->ranged());
  EXPECT_THAT(std::string(ParseDatasetSpec("kitti-bev:/d#9-3").status().message()),
              HasSubstr("is empty"));
  EXPECT_THAT(std::string(ParseDatasetSpec("/data/00").status().message()),
              HasSubstr("expected FORMAT:PATH"));
  EXPECT_THAT(std::string(ParseDatasetSpec("velodyne:/d").status().message()),
              HasSubstr("'velodyne' is unknown"));
}

TEST(DatasetSpecTest, RangeKeepsFrameNumbers) {
  const std::string dir = hitpr::testing::TempDir("kittibev-range");
  WriteBevFrames(dir, 5);
  std::string poses;
  for (int i = 0; i < 5; ++i) poses += absl::StrCat("1 0 0 ", i, " 0 1 0 0 0 0 1 0\n");
  Write(dir + "/pose.txt", poses);
  auto ds = OpenDatasetSpec(absl::StrCat("kitti-bev:", dir, "#1-3"));
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ(ds->frames.size(), 3u);
  EXPECT_EQ(ds->frames[0].index, 1);
  EXPECT_EQ(ds->frames[2].index, 3);
  EXPECT_DOUBLE_EQ(ds->frames[2].pose->position[0], 3.0);
  auto tail = OpenDatasetSpec(absl::StrCat("kitti-bev:", dir, "#3-99"));
  ASSERT_TRUE(tail.ok());
  EXPECT_EQ(tail->frames.size(), 2u);
  EXPECT_THAT(
      std::string(OpenDatasetSpec(absl::StrCat("kitti-bev:", dir, "#5-9")).status().message()),
      HasSubstr("has 5 frames"));
}

TEST(DatasetTest, KittiFixtureAppliesCalibration) {
  const std::string dir = hitpr::testing::TempDir("kitti");
  Write(dir + "/velodyne/000000.bin", SerializeKittiBin(Tiny(0)));
  Write(dir + "/velodyne/000002.bin", SerializeKittiBin(Tiny(5)));
  // Tr maps velodyne (x fwd, y left, z up) to camera (x right, y down, z fwd).
  Write(dir + "/calib.txt", "P0: 1 0 0 0 0 1 0 0 0 0 1 0\nTr: 0 -1 0 0 0 0 -1 0 1 0 0 0\n");
  // Camera pose of frame 2: moved 10 m along camera z (forward) and 3 m along camera x.
  Write(dir + "/poses.txt",
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 3 0 1 0 0 0 0 1 10\n");
  Write(dir + "/times.txt", "0.0\n0.1\n0.2075\n");
  auto ds = OpenDataset(DatasetFormat::kKitti, dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ(ds->frames.size(), 2u);
  EXPECT_EQ(ds->frames[1].index, 2);
  EXPECT_DOUBLE_EQ(ds->frames[1].timestamp, 0.2075);
  // In the LiDAR frame that is 10 m forward (x) and 3 m to the right (-y).
  EXPECT_NEAR(ds->frames[1].pose->position[0], 10, 1e-12);
  EXPECT_NEAR(ds->frames[1].pose->position[1], -3, 1e-12);
  EXPECT_NEAR(ds->frames[1].pose->position[2], 0, 1e-12);
  EXPECT_EQ(ReadFrame(*ds, ds->frames[1])->x(0), 5.f);

  Write(dir + "/times.txt", "0.0\n");
  EXPECT_THAT(std::string(OpenDataset(DatasetFormat::kKitti, dir).status().message()),
              HasSubstr("times.txt has 1 lines"));
}

// The same conversion for ground truth alone (no scans): poses.txt with Tr from a line that
// starts with any key (the shared data keeps the Tr of each sequence as "00 v1 .. v12").
TEST(DatasetTest, KittiLidarPosesFromPosesAndCalibration) {
  const std::string dir = hitpr::testing::TempDir("kitti_truth");
  Write(dir + "/poses.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n0 0 1 3 0 1 0 0 -1 0 0 10\n");
  // Tr: the nominal axes and a lever arm of 0.3 m along the camera's z (the LiDAR's x).
  Write(dir + "/tr.txt", "# comment\n00 0 -1 0 0 0 0 -1 0 1 0 0 -0.3\n");
  auto poses = ReadKittiLidarPoses(dir + "/poses.txt", dir + "/tr.txt", "00 ");
  ASSERT_TRUE(poses.ok()) << poses.status();
  ASSERT_EQ(poses->size(), 2u);
  EXPECT_NEAR((*poses)[0].position[0], 0, 1e-12);
  // Frame 2's camera turned by +90 degrees about its y axis (down), so the LiDAR turned by -90
  // degrees about z (to the right); the expected pose is Tr^-1 P Tr computed with Eigen.
  Eigen::Matrix4d tr = Eigen::Matrix4d::Identity(), p = Eigen::Matrix4d::Identity();
  tr.topRows<3>() << 0, -1, 0, 0, 0, 0, -1, 0, 1, 0, 0, -0.3;
  p.topRows<3>() << 0, 0, 1, 3, 0, 1, 0, 0, -1, 0, 0, 10;
  const Eigen::Matrix4d lidar = tr.inverse() * p * tr;
  for (int a = 0; a < 3; ++a) EXPECT_NEAR((*poses)[1].position[a], lidar(a, 3), 1e-12) << a;
  const Eigen::Quaterniond q(lidar.topLeftCorner<3, 3>());
  EXPECT_NEAR(std::abs(q.w() * (*poses)[1].orientation[0] + q.x() * (*poses)[1].orientation[1] +
                       q.y() * (*poses)[1].orientation[2] + q.z() * (*poses)[1].orientation[3]),
              1.0, 1e-12);
  EXPECT_NEAR(std::atan2(lidar(1, 0), lidar(0, 0)), -M_PI / 2, 1e-12);

  EXPECT_TRUE(absl::IsNotFound(ReadKittiLidarPoses(dir + "/poses.txt", dir + "/tr.txt").status()));
  Write(dir + "/tr.txt", "Tr: 0 -1 0 0 0 0 -1 0 1 0 0\n");
  EXPECT_THAT(
      std::string(ReadKittiLidarPoses(dir + "/poses.txt", dir + "/tr.txt").status().message()),
      HasSubstr("has 11 values; expected 12"));
  Write(dir + "/tr.txt", "Tr: 0 -1 0 0 0 0 -1 0 1 0 0 nan\n");
  EXPECT_THAT(
      std::string(ReadKittiLidarPoses(dir + "/poses.txt", dir + "/tr.txt").status().message()),
      HasSubstr("'nan' is not a finite number"));
}

TEST(DatasetTest, FilesFolderWithPosesCsv) {
  const std::string dir = hitpr::testing::TempDir("files");
  Write(dir + "/b.pcd", SerializePcd(Tiny(1), true));
  Write(dir + "/a.bin", SerializeKittiBin(Tiny(2)));
  Write(dir + "/notes.txt", "ignored");
  Write(dir + "/poses.csv", "file,timestamp,x,y,z,qw,qx,qy,qz\nb.pcd,12.5,1,2,3,2,0,0,0\n");
  auto ds = OpenDataset(DatasetFormat::kFiles, dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ(ds->frames.size(), 2u);
  EXPECT_EQ(ds->frames[0].key, "a.bin");
  EXPECT_FALSE(ds->frames[0].pose.has_value());
  EXPECT_DOUBLE_EQ(ds->frames[1].timestamp, 12.5);
  EXPECT_DOUBLE_EQ(ds->frames[1].pose->orientation[0], 1.0);  // normalised
  EXPECT_EQ(ReadFrame(*ds, ds->frames[1])->x(0), 1.f);

  Write(dir + "/poses.csv", "file,timestamp,x,y,z\nb.pcd,abc,1,2,3\n");
  EXPECT_THAT(std::string(OpenDataset(DatasetFormat::kFiles, dir).status().message()),
              HasSubstr("line 2: column timestamp"));
  Write(dir + "/poses.csv", "file,x,y,z,qw,qx,qy,qz\nb.pcd,1,2,3,0,0,0,0\n");
  EXPECT_THAT(std::string(OpenDataset(DatasetFormat::kFiles, dir).status().message()),
              HasSubstr("zero norm"));
  EXPECT_EQ(OpenDataset(DatasetFormat::kFiles, dir + "/nope").status().code(),
            absl::StatusCode::kNotFound);
}

TEST(DatasetTest, PnvRunFolder) {
  const std::string dir = hitpr::testing::TempDir("pnv");
  PointCloud c;
  for (std::size_t i = 0; i < kPnvPoints; ++i) c.Add(0.1f, 0.2f, -0.3f);
  Write(dir + "/pointcloud_20m/1400000000000000.bin", *SerializePnvBin(c));
  Write(dir + "/pointcloud_20m/1400000001500000.bin", *SerializePnvBin(c));
  Write(dir + "/pointcloud_locations_20m.csv",
        "timestamp,northing,easting\n1400000000000000,5735747.5,619998.25\n"
        "1400000001500000,5735750,620000\n");
  auto ds = OpenDataset(DatasetFormat::kPnv, dir);
  ASSERT_TRUE(ds.ok()) << ds.status();
  ASSERT_EQ(ds->frames.size(), 2u);
  EXPECT_DOUBLE_EQ(ds->frames[0].pose->position[0], 5735747.5);
  EXPECT_DOUBLE_EQ(ds->frames[1].timestamp - ds->frames[0].timestamp, 1.5);
  EXPECT_EQ(ReadFrame(*ds, ds->frames[1])->size(), kPnvPoints);
}

TEST(DatasetRealDataTest, KittiBevSequencesAndCalibratedScansAgree) {
  HITPR_REQUIRE_SHARED_DATA(data);
  auto bev06 = OpenDataset(DatasetFormat::kKittiBev, data + "/kitti-bev/06");
  ASSERT_TRUE(bev06.ok()) << bev06.status();
  EXPECT_EQ(bev06->frames.size(), 1101u);
  auto bev00 = OpenDataset(DatasetFormat::kKittiBev, data + "/kitti-bev/00");
  ASSERT_TRUE(bev00.ok());
  EXPECT_EQ(bev00->frames.size(), 4541u);
  auto scans = OpenDataset(DatasetFormat::kKitti, data + "/kitti-scans/sequences/00");
  ASSERT_TRUE(scans.ok()) << scans.status();
  ASSERT_EQ(scans->frames.size(), 15u);
  // This calib.txt has no Tr line, so the nominal axes are assumed (and said).
  EXPECT_EQ(scans->warnings.size(), 1u);
  // The camera poses of poses.txt, moved into the LiDAR frame, must give the LiDAR poses that
  // kitti-bev's pose.txt lists for the same frame numbers. That file comes from another
  // estimator: the two drift apart by up to ~2 m over the first 200 frames (measured), while
  // a wrong axis mapping would put frame 198 about 100 m off.
  for (const Frame& f : scans->frames) {
    const Frame& b = bev00->frames[f.index];
    EXPECT_LT(std::hypot(f.pose->position[0] - b.pose->position[0],
                         f.pose->position[1] - b.pose->position[1]),
              2.5)
        << "frame " << f.index;
  }
  EXPECT_GT(
      std::hypot(scans->frames.back().pose->position[0], scans->frames.back().pose->position[1]),
      50.0);
}

}  // namespace
}  // namespace hitpr::pointcloud
