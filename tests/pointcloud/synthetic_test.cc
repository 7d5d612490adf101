#include "pointcloud/synthetic.h"

#include <cmath>

#include <gtest/gtest.h>

namespace hitpr::pointcloud {
namespace {

TEST(SyntheticTest, ScanSeesGroundAndStructures) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  EXPECT_GT(scene.boxes.size(), 20u);
  LidarOptions lidar;
  PointCloud scan = ScanScene(scene, 40, 0, 0, lidar);
  EXPECT_GT(scan.size(), 10000u);
  EXPECT_TRUE(scan.Validate().ok());
  std::size_t ground = 0, high = 0;
  for (std::size_t i = 0; i < scan.size(); ++i) {
    if (std::fabs(scan.z(i) + lidar.sensor_height) < 0.05f) ++ground;
    if (scan.z(i) > -1.f) ++high;  // 0.73 m above the road: walls, cars, poles
    EXPECT_LE(std::hypot(scan.x(i), scan.y(i)), lidar.max_range + 0.1f);
  }
  EXPECT_GT(ground, scan.size() / 5);
  EXPECT_GT(high, 3000u);
}

TEST(SyntheticTest, DeterministicAndRotationConsistent) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  LidarOptions lidar;
  lidar.noise = 0;
  EXPECT_EQ(ScanScene(scene, 40, 0, 0, lidar), ScanScene(scene, 40, 0, 0, lidar));
  // The same place seen with another heading: the same points, rotated (compare the
  // horizontal range distribution, which rotation preserves).
  PointCloud a = ScanScene(scene, 40, 0, 0, lidar);
  PointCloud b = ScanScene(scene, 40, 0, float(M_PI) / 2, lidar);
  double ra = 0, rb = 0;
  for (std::size_t i = 0; i < a.size(); ++i) ra += std::hypot(a.x(i), a.y(i));
  for (std::size_t i = 0; i < b.size(); ++i) rb += std::hypot(b.x(i), b.y(i));
  EXPECT_NEAR(ra / a.size(), rb / b.size(), 0.5);
}

TEST(SyntheticTest, DriveLoopsBack) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  auto poses = DrivePoses(scene, 2.f, 2.f);
  const std::size_t lap = poses.size() / 2;
  ASSERT_GT(lap, 100u);
  EXPECT_NEAR(poses[0].position[0], poses[lap].position[0], 1e-3);
  EXPECT_NEAR(poses[10].position[1], poses[lap + 10].position[1], 1e-3);
}

}  // namespace
}  // namespace hitpr::pointcloud
