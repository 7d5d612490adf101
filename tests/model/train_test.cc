#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <set>

#include "model/train/loss.h"
#include "model/train/tuples.h"

namespace hitpr::model::train {
namespace {

// A hand computation with 2-d unit descriptors.
TEST(LossTest, LazyQuadrupletMatchesHandComputation) {
  auto q = torch::tensor({{1.f, 0.f}});
  auto pos = torch::tensor({{{0.f, 1.f}, {0.6f, 0.8f}}});   // |q-p|^2 = 2, 0.8 -> d_pos 0.8
  auto neg = torch::tensor({{{0.8f, 0.6f}, {-1.f, 0.f}}});  // |q-n|^2 = 0.4, 4
  auto other = torch::tensor({{0.f, -1.f}});                // |o-n|^2 = 0.64+2.56=3.2, 2
  // triplet: max(0.5 + 0.8 - 0.4, 0.5 + 0.8 - 4)_+ = 0.9
  // second:  max(0.2 + 0.8 - 3.2, 0.2 + 0.8 - 2)_+ = max(-2.2, -1.0)_+ = 0
  EXPECT_NEAR(LazyQuadrupletLoss(q, pos, neg, other).item<float>(), 0.9f, 1e-6);
  // Move the other negative next to the first negative: the second term becomes active.
  auto close_other = torch::tensor({{0.8f, 0.5f}});  // |o-n1|^2 = 0.01
  EXPECT_NEAR(LazyQuadrupletLoss(q, pos, neg, close_other).item<float>(),
              0.9f + (0.2f + 0.8f - 0.01f), 1e-5);
  // Batch mean.
  auto q2 = torch::cat({q, q});
  EXPECT_NEAR(LazyQuadrupletLoss(q2, torch::cat({pos, pos}), torch::cat({neg, neg}),
                                 torch::cat({other, close_other}))
                  .item<float>(),
              (0.9f + 0.9f + 0.99f) / 2, 1e-5);
}

// Unit descriptors for the in-batch tests: 6 random 4-d vectors (3 places x 2 noisy views,
// noisy enough that both losses have active terms), and the relation of each pair. Row 5 has no
// negative (it ignores everything but its own positive), so it is no anchor.
struct InBatchCase {
  std::vector<std::vector<double>> d;
  std::vector<std::vector<int>> rel;
  InBatchCase() {
    std::mt19937 rng(7);
    std::normal_distribution<double> g(0, 1);
    for (int place = 0; place < 3; ++place) {
      std::vector<double> base(4);
      for (double& v : base) v = g(rng);
      for (int view = 0; view < 2; ++view) {
        std::vector<double> x(4);
        double n = 0;
        for (int j = 0; j < 4; ++j) n += (x[j] = base[j] + 1.5 * g(rng)) * x[j];
        for (double& v : x) v /= std::sqrt(n);
        d.push_back(x);
      }
    }
    rel.assign(6, std::vector<int>(6, -1));
    for (int i = 0; i < 6; ++i) {
      rel[i][i] = 0;
      rel[i][i ^ 1] = 1;
    }
    for (int j = 0; j < 6; ++j)
      if (j != 4) rel[5][j] = rel[j][5] = 0;
    rel[0][2] = rel[2][0] = 0;  // between the radii
  }
  torch::Tensor D() const {
    auto t = torch::empty({6, 4});
    for (int i = 0; i < 6; ++i)
      for (int j = 0; j < 4; ++j) t[i][j] = d[i][j];
    return t;
  }
  torch::Tensor R() const {
    auto t = torch::empty({6, 6}, torch::kInt8);
    for (int i = 0; i < 6; ++i)
      for (int j = 0; j < 6; ++j) t[i][j] = rel[i][j];
    return t;
  }
  double Dot(int i, int j) const {
    double s = 0;
    for (int k = 0; k < 4; ++k) s += d[i][k] * d[j][k];
    return s;
  }
};

// Scalar loops, independent of the vectorised masks.
TEST(LossTest, InBatchLossesMatchScalarComputation) {
  const InBatchCase c;
  const MultiSimilarityParams p;
  double ms = 0, bh = 0;
  int anchors = 0;
  for (int i = 0; i < 6; ++i) {
    double min_pos = 1e9, max_neg = -1e9, far_pos = -1e9, near_neg = 1e9;
    for (int j = 0; j < 6; ++j) {
      const double s = c.Dot(i, j), dist = std::sqrt(std::max(0.0, 2 - 2 * s));
      if (c.rel[i][j] == 1) min_pos = std::min(min_pos, s), far_pos = std::max(far_pos, dist);
      if (c.rel[i][j] == -1) max_neg = std::max(max_neg, s), near_neg = std::min(near_neg, dist);
    }
    if (far_pos < 0 || near_neg > 1e8) continue;
    ++anchors;
    double sp = 0, sn = 0;
    for (int j = 0; j < 6; ++j) {
      const double s = c.Dot(i, j);
      if (c.rel[i][j] == 1 && s - p.eps < max_neg) sp += std::exp(-p.alpha * (s - p.lambda));
      if (c.rel[i][j] == -1 && s + p.eps > min_pos) sn += std::exp(p.beta * (s - p.lambda));
    }
    ms += std::log1p(sp) / p.alpha + std::log1p(sn) / p.beta;
    bh += std::max(0.0, 0.2 + far_pos - near_neg);
  }
  ASSERT_EQ(anchors, 5);
  EXPECT_GT(ms, 0.01) << "a case where mining keeps nothing tests little";
  EXPECT_GT(bh, 0.01);
  EXPECT_NEAR(MultiSimilarityLoss(c.D(), c.R()).item<double>(), ms / anchors, 1e-5);
  EXPECT_NEAR(BatchHardTripletLoss(c.D(), c.R(), 0.2).item<double>(), bh / anchors, 1e-5);
  // Large margins make every anchor active; a wide eps keeps every pair.
  EXPECT_GT(BatchHardTripletLoss(c.D(), c.R(), 5.0).item<double>(), 5.0 - 2.0);
}

TEST(LossTest, InBatchLossesGradientsAndEdgeCases) {
  const InBatchCase c;
  // The relations reversed (every view's own pair a negative, the other places positives): both
  // losses are large and pull on every descriptor.
  auto d = c.D().requires_grad_(true);
  auto reversed = -c.R();
  auto loss = MultiSimilarityLoss(d, reversed) + BatchHardTripletLoss(d, reversed);
  EXPECT_GT(loss.item<double>(), 0.5);
  loss.backward();
  EXPECT_TRUE(torch::isfinite(d.grad()).all().item<bool>());
  EXPECT_GT(d.grad().abs().sum().item<double>(), 0);
  // No anchor with both a positive and a negative: exactly zero, and still differentiable.
  auto only_pos = torch::zeros({6, 6}, torch::kInt8);
  only_pos[0][1] = only_pos[1][0] = 1;
  auto d2 = c.D().requires_grad_(true);
  auto zero = MultiSimilarityLoss(d2, only_pos) + BatchHardTripletLoss(d2, only_pos);
  EXPECT_EQ(zero.item<double>(), 0.0);
  zero.backward();
  EXPECT_EQ(d2.grad().abs().sum().item<double>(), 0.0);
  // Identical views and far negatives: batch-hard is 0 beyond the margin; multi-similarity
  // mines nothing (every positive is more similar than every negative by more than eps) and
  // is 0 too.
  auto sep = torch::tensor({{1.f, 0.f}, {1.f, 0.f}, {-1.f, 0.f}, {-1.f, 0.f}});
  auto rel =
      torch::tensor({{0, 1, -1, -1}, {1, 0, -1, -1}, {-1, -1, 0, 1}, {-1, -1, 1, 0}}, torch::kInt8);
  EXPECT_NEAR(BatchHardTripletLoss(sep, rel, 0.2).item<double>(), 0.0, 1e-6);
  EXPECT_NEAR(MultiSimilarityLoss(sep, rel).item<double>(), 0.0, 1e-6);
  // Swap the roles: the loss is large.
  auto swapped =
      torch::tensor({{0, -1, 1, 1}, {-1, 0, 1, 1}, {1, 1, 0, -1}, {1, 1, -1, 0}}, torch::kInt8);
  EXPECT_NEAR(BatchHardTripletLoss(sep, swapped, 0.2).item<double>(), 2.2, 1e-5);
  EXPECT_GT(MultiSimilarityLoss(sep, swapped).item<double>(), 1.0);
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
    EXPECT_EQ(t.negatives[0],
              41);  // the hard candidate that is a negative comes first; 70, 2 are not
    ASSERT_GE(t.other_negative, 0);
    EXPECT_NE(t.other_negative, 3);
    for (int p : miner.positives(3)) EXPECT_NE(t.other_negative, p);
    for (int n : t.negatives) {
      EXPECT_NE(t.other_negative, n);
      for (int p : miner.positives(n)) EXPECT_NE(t.other_negative, p);
    }
  }
}

// A query always gets its full tuple: a frame with fewer than 8 negatives in the sequence is
// no query (before, a short loop with no frame beyond the negative radius gave tuples short of
// negatives, and the trainer read past them), and exactly 8 negatives are all found.
TEST(TupleTest, QueriesHaveEnoughNegativesAndGetThemAll) {
  // A 60 m line every 2 m, revisited 1 m beside; only frames within 6 m of either end have
  // frames beyond 50 m: frame 0 (x 0) has x 52..60 (5 frames) plus their revisits (4), 9.
  std::vector<std::array<double, 3>> pos;
  for (int i = 0; i <= 30; ++i) pos.push_back({2.0 * i, 0, 0});
  for (int i = 0; i <= 30; ++i) pos.push_back({2.0 * i + 1, 0, 0});
  TupleOptions o;
  o.exclude_window = 3;
  TupleMiner miner(pos, o);
  const auto& q = miner.queries();
  ASSERT_FALSE(q.empty());
  for (int i : q) {
    int negatives = 0;
    for (std::size_t j = 0; j < pos.size(); ++j) negatives += std::fabs(pos[j][0] - pos[i][0]) > 50;
    EXPECT_GE(negatives, 8) << "frame " << i;
  }
  EXPECT_EQ(std::count(q.begin(), q.end(), 15), 0);  // mid-line: nothing beyond 50 m
  std::mt19937_64 rng(4);
  for (int i : q) {
    Tuple t = miner.Sample(i, rng);
    ASSERT_EQ(t.negatives.size(), 8u) << "frame " << i;
    for (int n : t.negatives) EXPECT_GT(std::fabs(pos[n][0] - pos[i][0]), 50.0);
  }
}

}  // namespace
}  // namespace hitpr::model::train
