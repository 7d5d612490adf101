#include "pointcloud/synthetic.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <set>
#include <tuple>

#include "pointcloud/preprocess.h"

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
  // And the heading is really applied: b turned back by a quarter turn (one of the two
  // senses) lands on a's structures, while b as it is does not (the street runs along x).
  // Only points 0.5 m above the lowest are compared: the ground looks the same either way.
  float ground = 1e9f;
  for (std::size_t i = 0; i < a.size(); ++i) ground = std::min(ground, a.z(i));
  auto overlap = [&](const PointCloud& p) {
    std::set<std::tuple<int, int, int>> cells;
    auto key = [](float x, float y, float z) {
      return std::make_tuple(int(std::floor(x / 0.5f)), int(std::floor(y / 0.5f)),
                             int(std::floor(z / 0.5f)));
    };
    for (std::size_t i = 0; i < a.size(); ++i)
      if (a.z(i) > ground + 0.5f) cells.insert(key(a.x(i), a.y(i), a.z(i)));
    std::size_t hit = 0, n = 0;
    for (std::size_t i = 0; i < p.size(); ++i) {
      if (p.z(i) <= ground + 0.5f) continue;
      ++n;
      hit += cells.count(key(p.x(i), p.y(i), p.z(i)));
    }
    return static_cast<double>(hit) / std::max<std::size_t>(n, 1);
  };
  PointCloud back = b, forth = b;
  RotateAboutZ(back, M_PI / 2);
  RotateAboutZ(forth, -M_PI / 2);
  EXPECT_GT(std::max(overlap(back), overlap(forth)), 0.9);
  EXPECT_LT(overlap(b), 0.5) << "the heading was ignored";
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
