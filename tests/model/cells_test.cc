#include "model/cells.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <random>

#include "model/internal/hitpr_net.h"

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
