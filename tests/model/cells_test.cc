#include "model/cells.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>

#include "model/internal/hitpr_net.h"
#include "pointcloud/dataset.h"
#include "pointcloud/preprocess.h"
#include "tests/test_support.h"

namespace hitpr::model {
namespace {

std::vector<float> RandomCloud(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  std::vector<float> xyz(3 * n);
  for (float& v : xyz) v = u(rng);
  return xyz;
}

TEST(CellsTest, MatchesBruteForceReference) {
  for (uint64_t seed : {1, 2, 3}) {
    auto xyz = RandomCloud(300, seed);
    Cells fast = ComputeCells(xyz.data(), 300, 40, 8);
    Cells ref = ComputeCellsReference(xyz.data(), 300, 40, 8);
    EXPECT_EQ(fast.centers, ref.centers) << "seed " << seed;
    EXPECT_EQ(fast.neighbors, ref.neighbors) << "seed " << seed;
  }
}

// Stacks of points on a grid, as lifted BEV frames are: exact ties of squared distance
// everywhere, and repeated points. The grid search of the kNN must pick what sorting every
// distance picks.
std::vector<float> GriddedCloud(int n, uint64_t seed, float spread_x, float spread_y) {
  std::mt19937_64 rng(seed);
  std::uniform_int_distribution<int> cell(-40, 40), level(1, 4);
  std::vector<float> xyz;
  while (static_cast<int>(xyz.size()) < 3 * n) {
    const float x = spread_x * cell(rng) / 40.f, y = spread_y * cell(rng) / 40.f;
    xyz.insert(xyz.end(), {x, y, 0.02f * level(rng)});
  }
  return xyz;
}

TEST(CellsTest, GridSearchMatchesTheReferenceOnGriddedAndDegenerateClouds) {
  struct Case {
    const char* what;
    std::vector<float> xyz;
  };
  std::vector<Case> cases = {{"gridded", GriddedCloud(1500, 9, 1.f, 1.f)},
                             {"elongated", GriddedCloud(1500, 10, 1.f, 0.05f)},
                             {"a line (no y extent)", GriddedCloud(600, 11, 1.f, 0.f)},
                             {"one column", GriddedCloud(300, 12, 0.f, 0.f)}};
  // One far outlier crowds every other point into one grid cell.
  std::vector<float> outlier = GriddedCloud(800, 13, 1.f, 1.f);
  outlier[0] = 1e6f, outlier[1] = -1e6f;
  cases.push_back({"a far outlier", outlier});
  for (const Case& c : cases) {
    const int n = static_cast<int>(c.xyz.size() / 3);
    Cells fast = ComputeCells(c.xyz.data(), n, n / 8, 16);
    Cells ref = ComputeCellsReference(c.xyz.data(), n, n / 8, 16);
    EXPECT_EQ(fast.centers, ref.centers) << c.what;
    EXPECT_EQ(fast.neighbors, ref.neighbors) << c.what;
  }
}

// A real frame's model input (4,096 points, 512 cells of 16), upright and turned.
TEST(CellsTest, GridSearchMatchesTheReferenceOnARealFrame) {
  HITPR_REQUIRE_SHARED_DATA(data);
  auto ds = pointcloud::OpenDataset(pointcloud::DatasetFormat::kKittiBev, data + "/kitti-bev/02");
  ASSERT_TRUE(ds.ok()) << ds.status();
  auto pipeline = pointcloud::PipelineForInput("bev-disc", ds->cloud_format);
  ASSERT_TRUE(pipeline.ok());
  pipeline->num_points = 4096;
  auto cloud = pointcloud::ReadFrame(*ds, ds->frames[1200]);
  ASSERT_TRUE(cloud.ok()) << cloud.status();
  for (double yaw : {0.0, 2.2}) {
    PointCloud turned = *cloud;
    pointcloud::RotateAboutZ(turned, yaw);
    auto input = pointcloud::Preprocess(turned, *pipeline);
    ASSERT_TRUE(input.ok()) << input.status();
    const std::vector<float> xyz(input->xyz().begin(), input->xyz().end());
    Cells fast = ComputeCells(xyz.data(), 4096, 512, 16);
    Cells ref = ComputeCellsReference(xyz.data(), 4096, 512, 16);
    EXPECT_EQ(fast.centers, ref.centers) << yaw;
    EXPECT_EQ(fast.neighbors, ref.neighbors) << yaw;
  }
}

TEST(CellsTest, CentresAreDistinctAndNeighboursExcludeTheCentre) {
  auto xyz = RandomCloud(500, 4);
  Cells c = ComputeCells(xyz.data(), 500, 64, 16);
  std::vector<int32_t> centers = c.centers;
  std::sort(centers.begin(), centers.end());
  EXPECT_EQ(std::unique(centers.begin(), centers.end()), centers.end());
  for (int i = 0; i < 64; ++i) {
    for (int j = 0; j < 16; ++j) EXPECT_NE(c.neighbors[i * 16 + j], c.centers[i]);
  }
}

TEST(CellsTest, IndependentOfPointOrder) {
  const int n = 400;
  auto xyz = RandomCloud(n, 5);
  std::vector<int> perm(n);
  for (int i = 0; i < n; ++i) perm[i] = i;
  std::shuffle(perm.begin(), perm.end(), std::mt19937_64(6));
  std::vector<float> shuffled(3 * n);
  for (int i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) shuffled[3 * i + a] = xyz[3 * perm[i] + a];
  Cells a = ComputeCells(xyz.data(), n, 50, 10);
  Cells b = ComputeCells(shuffled.data(), n, 50, 10);
  for (int i = 0; i < 50; ++i) {
    EXPECT_EQ(perm[b.centers[i]], a.centers[i]);
    for (int j = 0; j < 10; ++j) EXPECT_EQ(perm[b.neighbors[i * 10 + j]], a.neighbors[i * 10 + j]);
  }
}

TEST(CellsTest, DuplicatePointsStillGiveKNeighbours) {
  // A cloud padded by repetition: 50 distinct points, each 4 times.
  auto base = RandomCloud(50, 7);
  std::vector<float> xyz;
  for (int r = 0; r < 4; ++r) xyz.insert(xyz.end(), base.begin(), base.end());
  Cells c = ComputeCells(xyz.data(), 200, 25, 8);
  EXPECT_EQ(c.neighbors.size(), 200u);
  // The first neighbours of a centre are its own copies (distance 0).
  for (int i = 0; i < 25; ++i) {
    const int nb = c.neighbors[i * 8];
    for (int a = 0; a < 3; ++a) EXPECT_EQ(xyz[3 * nb + a], xyz[3 * c.centers[i] + a]);
  }
}

TEST(CellsTest, TensorPathEqualsPlainCpp) {
  auto xyz = RandomCloud(2 * 256, 8);
  auto t = torch::from_blob(xyz.data(), {2, 256, 3}, torch::kFloat32).clone();
  auto [centers, neighbors] = internal::ComputeCellsTensor(t, 32, 8);
  for (int b = 0; b < 2; ++b) {
    Cells c = ComputeCells(xyz.data() + b * 256 * 3, 256, 32, 8);
    for (int i = 0; i < 32; ++i) {
      EXPECT_EQ(centers[b][i].item<int64_t>(), c.centers[i]);
      EXPECT_EQ(neighbors[b][i][3].item<int64_t>(), c.neighbors[i * 8 + 3]);
    }
  }
}

}  // namespace
}  // namespace hitpr::model
