#include <cmath>
#include <random>
#include <set>

#include <gtest/gtest.h>

#include "model/train/loss.h"
#include "model/train/tuples.h"

namespace hitpr::model::train {
namespace {

// A hand computation with 2-d unit descriptors.
TEST(LossTest, LazyQuadrupletMatchesHandComputation) {
  auto q = torch::tensor({{1.f, 0.f}});
  auto pos = torch::tensor({{{0.f, 1.f}, {0.6f, 0.8f}}});    // |q-p|^2 = 2, 0.8 -> d_pos 0.8
  auto neg = torch::tensor({{{0.8f, 0.6f}, {-1.f, 0.f}}});   // |q-n|^2 = 0.4, 4
  auto other = torch::tensor({{0.f, -1.f}});                 // |o-n|^2 = 0.64+2.56=3.2, 2
  // triplet: max(0.5 + 0.8 - 0.4, 0.5 + 0.8 - 4)_+ = 0.9
  // second:  max(0.2 + 0.8 - 3.2, 0.2 + 0.8 - 2)_+ = max(-2.2, -1.0)_+ = 0
  EXPECT_NEAR(LazyQuadrupletLoss(q, pos, neg, other).item<float>(), 0.9f, 1e-6);
  // Move the other negative next to the first negative: the second term becomes active.
  auto close_other = torch::tensor({{0.8f, 0.5f}});          // |o-n1|^2 = 0.01
  EXPECT_NEAR(LazyQuadrupletLoss(q, pos, neg, close_other).item<float>(), 0.9f + (0.2f + 0.8f - 0.01f), 1e-5);
  // Batch mean.
  auto q2 = torch::cat({q, q});
  EXPECT_NEAR(LazyQuadrupletLoss(q2, torch::cat({pos, pos}), torch::cat({neg, neg}),
                                 torch::cat({other, close_other})).item<float>(),
              (0.9f + 0.9f + 0.99f) / 2, 1e-5);
}

TEST(TupleTest, MiningRules) {
  // Frames every 4 m on a line, then a second pass over the first 20 frames.
  std::vector<std::array<double, 3>> pos;
  for (int i = 0; i < 60; ++i) pos.push_back({4.0 * i, 0, 0});
  for (int i = 0; i < 20; ++i) pos.push_back({4.0 * i + 1, 0, 0});
  TupleOptions o;
  o.exclude_window = 5;
  TupleMiner miner(pos, o);
  // Frame 3 (12 m): temporal neighbours 0..8 are excluded, so its positives are the revisits
  // 61..65 within 10 m (x = 5, 9, 13, 17, 21 -> distances 7, 3, 1, 5, 9 m).
  EXPECT_EQ(miner.positives(3), std::vector<int>({61, 62, 63, 64, 65}));
  // Frame 40 (160 m) has no revisit: not a query.
  EXPECT_EQ(std::count(miner.queries().begin(), miner.queries().end(), 40), 0);
  std::mt19937_64 rng(1);
  for (int r = 0; r < 50; ++r) {
    Tuple t = miner.Sample(3, rng, {70, 41, 2});
    ASSERT_EQ(t.positives.size(), 2u);
    ASSERT_EQ(t.negatives.size(), 8u);
    for (int p : t.positives) EXPECT_LE(std::fabs(pos[p][0] - pos[3][0]), 10.0);
    std::set<int> unique(t.negatives.begin(), t.negatives.end());
    EXPECT_EQ(unique.size(), 8u);
    for (int n : t.negatives) EXPECT_GT(std::fabs(pos[n][0] - pos[3][0]), 50.0);
    EXPECT_EQ(t.negatives[0], 41);  // the hard candidate that is a negative comes first; 70, 2 are not
    ASSERT_GE(t.other_negative, 0);
    EXPECT_NE(t.other_negative, 3);
    for (int p : miner.positives(3)) EXPECT_NE(t.other_negative, p);
    for (int n : t.negatives) {
      EXPECT_NE(t.other_negative, n);
      for (int p : miner.positives(n)) EXPECT_NE(t.other_negative, p);
    }
  }
}

}  // namespace
}  // namespace hitpr::model::train
