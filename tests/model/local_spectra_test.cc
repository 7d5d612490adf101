// Local spectra (model/local_spectra.h): values from a hand computation, invariance of the VLAD
// under any turn and shift of the cloud, k-means and VLAD against independent computations,
// the three-part fusion, the configuration fields, and the codebook in a checkpoint.

#include "model/local_spectra.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>
#include <random>

#include "model/config.h"
#include "model/descriptor_extractor.h"
#include "model/internal/checkpoint.h"
#include "model/polar_spectrum.h"
#include "pointcloud/preprocess.h"

namespace hitpr::model {
namespace {

double Norm(absl::Span<const float> v) {
  double s = 0;
  for (float x : v) s += static_cast<double>(x) * x;
  return std::sqrt(s);
}

// Column A at the origin (1 point), column B at (0.1, 0) (2 points, at two heights); radius
// 0.32, 4 rings (tents of half-width 0.08 at 0.04, 0.12, ...), orders 0..1.
//   About A: A itself (r = 0) gives 0.5 of its count to ring 0, k = 0 only; B (r = 0.1,
//   u = 0.1 / 0.08 - 0.5 = 0.75) gives 0.25 * 2 to ring 0 and 0.75 * 2 to ring 1, at azimuth 0:
//   c_00 = 1, c_01 = 0.5, c_10 = c_11 = 1.5.
//   About B: B itself: c_00 = 0.5 * 2 = 1; A at azimuth 180 degrees: ring 0 gets 0.25
//   (c_00 += 0.25, c_01 += -0.25), ring 1 gets 0.75 (c_10 = 0.75, c_11 = -0.75).
TEST(LocalSpectraTest, MatchesAHandComputation) {
  const std::vector<float> xyz = {0.1f, 0.f, 0.02f, 0.f, 0.f, 0.05f, 0.1f, 0.f, 0.06f};
  LocalSpectraOptions o;
  o.radius = 0.32, o.rings = 4, o.orders = 1;
  const std::vector<float> f = LocalSpectra(xyz, o);
  ASSERT_EQ(f.size(), 2u * 8u);
  // Columns in (x, y) order: A first.
  const std::vector<std::vector<double>> magnitudes = {{1, 0.5, 1.5, 1.5, 0, 0, 0, 0},
                                                       {1.25, 0.25, 0.75, 0.75, 0, 0, 0, 0}};
  for (int c = 0; c < 2; ++c) {
    double norm = 0;
    for (double m : magnitudes[c]) norm += m;
    for (int q = 0; q < 8; ++q) {
      EXPECT_NEAR(f[c * 8 + q], std::sqrt(magnitudes[c][q] / norm), 1e-6) << c << " " << q;
    }
  }
  // A column beyond the radius adds nothing.
  std::vector<float> far = xyz;
  far.insert(far.end(), {0.9f, 0.f, 0.1f});
  const std::vector<float> g = LocalSpectra(far, o);
  ASSERT_EQ(g.size(), 3u * 8u);
  for (int q = 0; q < 16; ++q) EXPECT_NEAR(g[q], f[q], 1e-7) << q;
}

// A random scene of voxel columns on a grid (several points per column).
std::vector<float> ColumnScene(int columns, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> cell(-60, 60), count(1, 6);
  std::vector<float> xyz;
  for (int c = 0; c < columns; ++c) {
    const float x = cell(rng) / 62.f, y = cell(rng) / 62.f;
    for (int k = count(rng); k > 0; --k) xyz.insert(xyz.end(), {x, y, 0.016f * k});
  }
  return xyz;
}

std::vector<float> Transformed(std::vector<float> xyz, double yaw, float dx, float dy) {
  const float c = static_cast<float>(std::cos(yaw)), s = static_cast<float>(std::sin(yaw));
  for (std::size_t i = 0; i + 2 < xyz.size(); i += 3) {
    const float x = xyz[i], y = xyz[i + 1];
    xyz[i] = c * x - s * y + dx;
    xyz[i + 1] = s * x + c * y + dy;
  }
  return xyz;
}

TEST(LocalSpectraTest, VladIsUnchangedByAnyTurnAndShift) {
  const std::vector<float> scene = ColumnScene(700, 11);
  LocalSpectraOptions o;
  const std::vector<float> features = LocalSpectra(scene, o);
  // A codebook of other scenes (over the scene's own features, k-means makes every residual
  // sum zero, and what is left is rounding).
  std::vector<float> training;
  for (uint32_t seed : {21u, 22u, 23u}) {
    const std::vector<float> f = LocalSpectra(ColumnScene(700, seed), o);
    training.insert(training.end(), f.begin(), f.end());
  }
  auto codebook = FitCodebook(training, o.feature_dim(), 16, 3);
  ASSERT_TRUE(codebook.ok()) << codebook.status();
  const std::vector<float> upright = LocalVlad(features, o.feature_dim(), *codebook);
  ASSERT_EQ(upright.size(), 16u * o.feature_dim());
  EXPECT_NEAR(Norm(upright), 1.0, 1e-6);
  for (auto [yaw, dx, dy] : {std::tuple{0.1047, 0.f, 0.f}, std::tuple{2.5, 0.3f, -0.2f},
                             std::tuple{-3.0, -0.5f, 0.25f}}) {
    const std::vector<float> moved =
        LocalVlad(LocalSpectra(Transformed(scene, yaw, dx, dy), o), o.feature_dim(), *codebook);
    double worst = 0;
    for (std::size_t q = 0; q < moved.size(); ++q)
      worst = std::max(worst, static_cast<double>(std::abs(moved[q] - upright[q])));
    EXPECT_LT(worst, 1e-4) << yaw;
  }
  // Another scene differs (the check can fail).
  const std::vector<float> other =
      LocalVlad(LocalSpectra(ColumnScene(700, 12), o), o.feature_dim(), *codebook);
  double d = 0;
  for (std::size_t q = 0; q < other.size(); ++q) d += std::abs(other[q] - upright[q]);
  EXPECT_GT(d, 1.0);
}

// Hostile clouds cost bounded work: 4,096 distinct columns crowded into one patch (16.8
// million pairs) use every third column as a centre (8 million at most); points spread over a huge
// extent do not ask for a huge grid. A real frame's columns are all centres (the check above, and
// here).
TEST(LocalSpectraTest, HostileCloudsCostBoundedWork) {
  LocalSpectraOptions o;
  std::vector<float> crowded;
  for (int i = 0; i < 4096; ++i)
    crowded.insert(crowded.end(), {1e-4f * (i % 64), 1e-4f * (i / 64), 0.1f});
  const std::vector<float> f = LocalSpectra(crowded, o);
  EXPECT_EQ(f.size(), static_cast<std::size_t>((4096 + 2) / 3) * o.feature_dim());
  for (float v : f) ASSERT_TRUE(std::isfinite(v));
  std::vector<float> far;
  for (int i = 0; i < 4096; ++i) far.insert(far.end(), {i % 2 ? 1e30f : -1e30f, 1e6f * i, 0.f});
  // (Their grid cells are wide, so the bound counts many candidate pairs and thins the
  // centres, though no two columns are within the radius.)
  const std::vector<float> g = LocalSpectra(far, o);
  EXPECT_LE(g.size(), 4096u * o.feature_dim());
  EXPECT_GE(g.size(), 1024u * o.feature_dim());
  for (float v : g) ASSERT_TRUE(std::isfinite(v));
  const std::vector<float> scene = ColumnScene(1300, 9);
  const std::size_t columns = LocalSpectra(scene, o).size() / o.feature_dim();
  EXPECT_GT(columns, 1100u);  // every distinct column (some of the 1,300 draws coincide)
}

// The per-point form (a network's local_input): every point carries the row of its own column,
// found here by an independent search of the sorted distinct (x, y); a permutation of the points
// permutes the rows with them; a turn and a shift of the scene leave every point's row as it was.
TEST(LocalSpectraTest, PerPointRowsAreTheirColumnsRows) {
  const std::vector<float> scene = ColumnScene(400, 5);
  LocalSpectraOptions o;
  const int dim = o.feature_dim();
  const std::vector<float> rows = LocalSpectra(scene, o);
  const std::vector<float> per_point = LocalSpectraPerPoint(scene, o);
  const std::size_t points = scene.size() / 3;
  ASSERT_EQ(per_point.size(), points * dim);
  std::vector<std::pair<float, float>> columns;
  for (std::size_t i = 0; i < points; ++i) columns.emplace_back(scene[3 * i], scene[3 * i + 1]);
  std::sort(columns.begin(), columns.end());
  columns.erase(std::unique(columns.begin(), columns.end()), columns.end());
  ASSERT_EQ(rows.size(), columns.size() * dim);
  for (std::size_t i = 0; i < points; ++i) {
    const auto at = std::lower_bound(columns.begin(), columns.end(),
                                     std::make_pair(scene[3 * i], scene[3 * i + 1]));
    const std::size_t c = static_cast<std::size_t>(at - columns.begin());
    for (int q = 0; q < dim; ++q) ASSERT_EQ(per_point[i * dim + q], rows[c * dim + q]) << i;
  }
  std::vector<std::size_t> perm(points);
  for (std::size_t i = 0; i < points; ++i) perm[i] = i;
  std::shuffle(perm.begin(), perm.end(), std::mt19937(4));
  std::vector<float> shuffled(scene.size());
  for (std::size_t i = 0; i < points; ++i)
    std::copy_n(scene.data() + 3 * perm[i], 3, shuffled.data() + 3 * i);
  const std::vector<float> again = LocalSpectraPerPoint(shuffled, o);
  for (std::size_t i = 0; i < points; ++i)
    for (int q = 0; q < dim; ++q) ASSERT_EQ(again[i * dim + q], per_point[perm[i] * dim + q]);
  const std::vector<float> moved = LocalSpectraPerPoint(Transformed(scene, 2.2, 0.2f, -0.1f), o);
  double worst = 0;
  for (std::size_t q = 0; q < moved.size(); ++q)
    worst = std::max(worst, static_cast<double>(std::abs(moved[q] - per_point[q])));
  EXPECT_LT(worst, 1e-4);
  // Another scene's points differ (the check can fail).
  const std::vector<float> other = LocalSpectraPerPoint(ColumnScene(400, 6), o);
  double d = 0;
  for (std::size_t q = 0; q < std::min(other.size(), moved.size()); ++q)
    d += std::abs(other[q] - per_point[q]);
  EXPECT_GT(d, 1.0);
  EXPECT_TRUE(LocalSpectraPerPoint({}, o).empty());
}

TEST(LocalSpectraTest, InputFieldsAreTheNetworksShape) {
  HiTPRConfig c = *NamedConfig("lite");
  auto bad = ApplyOverrides(c, "local_input=1");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("yaw-invariant"), std::string::npos) << bad.status();
  auto four = ApplyOverrides(c, "yaw_invariant=2,local_input=4");
  ASSERT_FALSE(four.ok());
  EXPECT_NE(four.status().message().find("local_input = 4"), std::string::npos) << four.status();
  auto heights = ApplyOverrides(c, "yaw_invariant=2,local_input=3,local_rings=5,local_orders=7");
  ASSERT_TRUE(heights.ok()) << heights.status();
  EXPECT_EQ(heights->point_features(), 1 + 40);  // the height and the spectrum
  EXPECT_EQ(heights->pool_features(), 256 + 40);
  auto pooled = ApplyOverrides(c, "yaw_invariant=2,local_input=2,local_rings=5,local_orders=7");
  ASSERT_TRUE(pooled.ok()) << pooled.status();
  EXPECT_EQ(pooled->pool_features(), 256 + 40);
  EXPECT_EQ(pooled->descriptor_dim(), 256);
  EXPECT_EQ(*HiTPRConfig::FromJson(pooled->ToJson()), *pooled);
  auto on = ApplyOverrides(c, "yaw_invariant=2,local_input=1,local_rings=5,local_orders=7");
  ASSERT_TRUE(on.ok()) << on.status();
  EXPECT_EQ(on->point_features(), 3 + 40);
  EXPECT_EQ(on->pool_features(), 256);
  EXPECT_EQ(on->descriptor_dim(), 256);  // nothing appended
  const std::string json = on->ToJson();
  for (const char* key : {"\"local_input\": 1", "\"local_rings\": 5", "\"local_orders\": 7",
                          "\"local_radius_pct\": 32"})
    EXPECT_NE(json.find(key), std::string::npos) << key << " in " << json;
  EXPECT_EQ(json.find("local_words"), std::string::npos) << json;
  EXPECT_EQ(*HiTPRConfig::FromJson(json), *on);
  // The input's shape needs training; the network's other inference fields do not.
  auto rings = InferenceOnlyChange(*on, *ApplyOverrides(*on, "local_rings=4"));
  ASSERT_FALSE(rings.ok());
  EXPECT_NE(rings.message().find("local_input"), std::string::npos) << rings;
  EXPECT_FALSE(InferenceOnlyChange(*on, *ApplyOverrides(*on, "local_radius_pct=40")).ok());
  EXPECT_TRUE(InferenceOnlyChange(*on, *ApplyOverrides(*on, "polar_rings=8")).ok());
  EXPECT_FALSE(InferenceOnlyChange(*ApplyOverrides(c, "yaw_invariant=2"), *on).ok());
}

TEST(LocalSpectraTest, FitCodebookFindsSeparatedClusters) {
  // Three tight clusters in 2-D: the words are their means, whatever the draw.
  const std::vector<std::array<float, 2>> centres = {{0, 0}, {10, 0}, {0, 10}};
  std::vector<float> features;
  std::vector<std::array<double, 2>> sums(3, {0, 0});
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> jitter(-0.5f, 0.5f);
  for (int i = 0; i < 90; ++i) {
    const auto& c = centres[i % 3];
    const float x = c[0] + jitter(rng), y = c[1] + jitter(rng);
    features.insert(features.end(), {x, y});
    sums[i % 3][0] += x, sums[i % 3][1] += y;
  }
  for (uint64_t seed : {1u, 2u, 3u}) {
    auto codebook = FitCodebook(features, 2, 3, seed);
    ASSERT_TRUE(codebook.ok()) << codebook.status();
    for (int k = 0; k < 3; ++k) {
      bool found = false;
      for (int w = 0; w < 3; ++w) {
        found |= std::abs((*codebook)[2 * w] - sums[k][0] / 30) < 1e-4 &&
                 std::abs((*codebook)[2 * w + 1] - sums[k][1] / 30) < 1e-4;
      }
      EXPECT_TRUE(found) << "seed " << seed << " cluster " << k;
    }
  }
  // Restarts keep the run with the least inertia: never more than any single run's, and
  // the sum of squared distances to the nearest word, computed here independently.
  std::vector<float> scene = LocalSpectra(ColumnScene(700, 31), LocalSpectraOptions{});
  const int dim = LocalSpectraOptions{}.feature_dim();
  double best = 0, single_min = std::numeric_limits<double>::infinity();
  auto restarted = FitCodebook(scene, dim, 8, 1, 25, 4, &best);
  ASSERT_TRUE(restarted.ok()) << restarted.status();
  for (uint64_t seed = 1; seed <= 4; ++seed) {
    double e = 0;
    ASSERT_TRUE(FitCodebook(scene, dim, 8, seed, 25, 1, &e).ok());
    single_min = std::min(single_min, e);
  }
  EXPECT_DOUBLE_EQ(best, single_min);
  double recomputed = 0;
  for (std::size_t i = 0; i < scene.size() / dim; ++i) {
    double nearest = std::numeric_limits<double>::infinity();
    for (int w = 0; w < 8; ++w) {
      double d = 0;
      for (int q = 0; q < dim; ++q) {
        const double x = scene[i * dim + q] - (*restarted)[w * dim + q];
        d += x * x;
      }
      nearest = std::min(nearest, d);
    }
    recomputed += nearest;
  }
  EXPECT_NEAR(best, recomputed, 1e-3 * recomputed);
  EXPECT_FALSE(FitCodebook(scene, dim, 8, 1, 25, 0).ok());  // no run at all

  auto too_few = FitCodebook(std::vector<float>{1, 2, 3, 4}, 2, 3, 1);
  EXPECT_EQ(too_few.status().code(), absl::StatusCode::kInvalidArgument);
  auto ragged = FitCodebook(std::vector<float>{1, 2, 3}, 2, 1, 1);
  EXPECT_EQ(ragged.status().code(), absl::StatusCode::kInvalidArgument);
}

// Codebook words (0, 0) and (1, 0); features (0.2, 0.1), (-0.1, 0.3) -> word 0, (0.9, -0.4) ->
// word 1. Residual sums (0.1, 0.4) and (-0.1, -0.4); signed roots (sqrt 0.1, sqrt 0.4) and
// their negatives; each block to unit length, then the whole by 1 / sqrt(2).
TEST(LocalSpectraTest, VladMatchesAHandComputation) {
  const std::vector<float> codebook = {0, 0, 1, 0};
  const std::vector<float> features = {0.2f, 0.1f, -0.1f, 0.3f, 0.9f, -0.4f};
  const std::vector<float> v = LocalVlad(features, 2, codebook);
  const double a = std::sqrt(0.1), b = std::sqrt(0.4);
  const double n = std::sqrt(a * a + b * b) * std::sqrt(2.0);
  ASSERT_EQ(v.size(), 4u);
  EXPECT_NEAR(v[0], a / n, 1e-6);
  EXPECT_NEAR(v[1], b / n, 1e-6);
  EXPECT_NEAR(v[2], -a / n, 1e-6);
  EXPECT_NEAR(v[3], -b / n, 1e-6);
  EXPECT_NEAR(Norm(v), 1.0, 1e-6);
  // No features: all zero.
  const std::vector<float> none = LocalVlad({}, 2, codebook);
  ASSERT_EQ(none.size(), 4u);
  EXPECT_EQ(Norm(none), 0.0);
}

// The same features, soft assignment with beta = 2 (numpy, independently: weights
// exp(-2 d^2) normalised per feature, e.g. (0.7685, 0.2315) for (0.2, 0.1); residual sums
// (0.21321, 0.28471) and (-0.35987, -0.28471); signed roots; blocks of norm 0.7056 and 0.8029,
// both over the 0.1 floor, to unit length; the whole to unit norm).
TEST(LocalSpectraTest, SoftVladMatchesAnIndependentComputation) {
  const std::vector<float> codebook = {0, 0, 1, 0};
  const std::vector<float> features = {0.2f, 0.1f, -0.1f, 0.3f, 0.9f, -0.4f};
  const std::vector<float> v = LocalVlad(features, 2, codebook, 2.0);
  ASSERT_EQ(v.size(), 4u);
  EXPECT_NEAR(v[0], 0.46270836, 1e-6);
  EXPECT_NEAR(v[1], 0.53469708, 1e-6);
  EXPECT_NEAR(v[2], -0.52834865, 1e-6);
  EXPECT_NEAR(v[3], -0.46994436, 1e-6);
  // A steep beta is the hard assignment.
  const std::vector<float> hard = LocalVlad(features, 2, codebook);
  const std::vector<float> steep = LocalVlad(features, 2, codebook, 1e6);
  for (int q = 0; q < 4; ++q) EXPECT_NEAR(steep[q], hard[q], 1e-6) << q;
  EXPECT_EQ(Norm(LocalVlad({}, 2, codebook, 2.0)), 0.0);
}

// Why soft: a feature midway between two words moves by 1e-6. Hard assignment moves its whole
// residual to the other word; soft moves the VLAD by about as little as the feature. A word
// that holds almost no weight (here e^-400 of it) stays almost zero instead of being scaled up
// to a unit block.
TEST(LocalSpectraTest, SoftVladIsContinuousInTheFeatures) {
  const std::vector<float> codebook = {0, 0, 1, 0, 10, 0};
  const std::vector<float> left = {0.5f - 1e-6f, 0.3f, 0.1f, 0.f};
  const std::vector<float> right = {0.5f + 1e-6f, 0.3f, 0.1f, 0.f};
  auto distance = [](const std::vector<float>& a, const std::vector<float>& b) {
    double s = 0;
    for (std::size_t q = 0; q < a.size(); ++q) s += (a[q] - b[q]) * (a[q] - b[q]);
    return std::sqrt(s);
  };
  EXPECT_GT(distance(LocalVlad(left, 2, codebook), LocalVlad(right, 2, codebook)), 0.3);
  const std::vector<float> soft_left = LocalVlad(left, 2, codebook, 5.0);
  const std::vector<float> soft_right = LocalVlad(right, 2, codebook, 5.0);
  EXPECT_LT(distance(soft_left, soft_right), 1e-4);
  EXPECT_NEAR(Norm(soft_left), 1.0, 1e-6);
  EXPECT_LT(std::abs(soft_left[4]) + std::abs(soft_left[5]), 1e-6);
}

TEST(LocalSpectraTest, ThreePartFusionIsUnitNormAndWeighted) {
  std::vector<float> network(8, 0.f);
  network[1] = 0.6f, network[5] = 0.8f;
  const std::vector<float> polar = {0.6f, 0.8f}, local = {0.f, 1.f, 0.f};
  const std::vector<float> f = FuseDescriptor(network.data(), 8, polar, 2.0, local, 3.0);
  ASSERT_EQ(f.size(), 13u);
  const double s = 1 / std::sqrt(1 + 4 + 9.0);
  EXPECT_NEAR(Norm(f), 1.0, 1e-6);
  EXPECT_NEAR(f[1], 0.6 * s, 1e-6);
  EXPECT_NEAR(f[8], 0.6 * 2 * s, 1e-6);
  EXPECT_NEAR(f[11], 3 * s, 1e-6);
  // An all-zero part weighs nothing: [network, 0, local] / sqrt(1 + 9).
  const std::vector<float> g =
      FuseDescriptor(network.data(), 8, std::vector<float>(2, 0.f), 2.0, local, 3.0);
  EXPECT_NEAR(g[1], 0.6 / std::sqrt(10.0), 1e-6);
  EXPECT_NEAR(Norm(g), 1.0, 1e-6);
}

TEST(LocalSpectraTest, ConfigurationFields) {
  HiTPRConfig c = *NamedConfig("lite");
  EXPECT_EQ(c.ToJson().find("local"), std::string::npos);  // old checkpoints keep their JSON
  auto bad = ApplyOverrides(c, "local_words=8");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("yaw_invariant"), std::string::npos) << bad.status();
  auto on =
      ApplyOverrides(c,
                     "yaw_invariant=2,polar_rings=8,local_words=64,local_rings=5,local_orders=7,"
                     "local_radius_pct=32,local_weight_pct=100");
  ASSERT_TRUE(on.ok()) << on.status();
  EXPECT_EQ(on->local.feature_dim(), 40);
  EXPECT_EQ(on->descriptor_dim(), 256 + 8 * 11 + 64 * 40);
  auto back = HiTPRConfig::FromJson(on->ToJson());
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(*back, *on);
  for (const char* o :
       {"yaw_invariant=2,local_words=-1", "yaw_invariant=2,local_words=1025",
        "yaw_invariant=2,local_words=4,local_rings=0",
        "yaw_invariant=2,local_words=4,local_orders=17",
        "yaw_invariant=2,local_words=4,local_radius_pct=0",
        "yaw_invariant=2,local_words=4,local_weight_pct=0",
        "yaw_invariant=2,local_words=4,local_beta=-1", "yaw_invariant=2,local_beta=1000"}) {
    auto r = ApplyOverrides(c, o);
    ASSERT_FALSE(r.ok()) << o;
    EXPECT_NE(r.status().message().find("local_"), std::string::npos) << r.status();
  }
  // The weight alone needs no new codebook; the rest do.
  auto lighter = ApplyOverrides(*on, "local_weight_pct=50");
  ASSERT_TRUE(lighter.ok());
  EXPECT_TRUE(InferenceOnlyChange(*on, *lighter).ok());
  EXPECT_FALSE(LocalCodebookChange(*on, *lighter));
  EXPECT_TRUE(LocalCodebookChange(*on, *ApplyOverrides(*on, "local_orders=6")));
  EXPECT_TRUE(LocalCodebookChange(*ApplyOverrides(c, "yaw_invariant=2"), *on));
  // Soft assignment: serialised only when on (the hard-assignment JSON is unchanged), and
  // inference only.
  EXPECT_EQ(on->ToJson().find("local_beta"), std::string::npos);
  auto soft = ApplyOverrides(*on, "local_beta=1000");
  ASSERT_TRUE(soft.ok()) << soft.status();
  EXPECT_NE(soft->ToJson().find("\"local_beta\": 1000"), std::string::npos) << soft->ToJson();
  EXPECT_EQ(*HiTPRConfig::FromJson(soft->ToJson()), *soft);
  EXPECT_TRUE(InferenceOnlyChange(*on, *soft).ok());
  EXPECT_FALSE(LocalCodebookChange(*on, *soft));
  EXPECT_EQ(soft->descriptor_dim(), on->descriptor_dim());
}

TEST(LocalSpectraTest, CodebookTravelsInTheCheckpoint) {
  auto plain = ApplyOverrides(*NamedConfig("tiny"), "yaw_invariant=2");
  auto on = ApplyOverrides(*plain, "local_words=4,local_rings=2,local_orders=1");
  ASSERT_TRUE(on.ok()) << on.status();
  internal::HiTPRNet net(*plain);
  // Without a codebook the local fields are refused, naming the way to fit one.
  const absl::Status refused = net->SetInferenceConfig(*on);
  EXPECT_EQ(refused.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(refused.message().find("codebook-from"), std::string::npos) << refused;
  EXPECT_FALSE(net->SetLocalCodebook(*on, std::vector<float>(3, 0.f)).ok());  // wrong size
  std::vector<float> codebook(4 * 4);
  for (std::size_t i = 0; i < codebook.size(); ++i) codebook[i] = 0.1f * i;
  ASSERT_TRUE(net->SetLocalCodebook(*on, codebook).ok());
  const std::string path =
      (std::filesystem::temp_directory_path() / "hitpr_local_codebook_test.pt").string();
  ASSERT_TRUE(internal::SaveCheckpoint(net, path).ok());
  auto loaded = internal::LoadCheckpoint(path);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  EXPECT_EQ(loaded->net->LocalCodebook(), codebook);
  EXPECT_EQ(loaded->version, internal::ModelVersion(net));
  // The codebook is part of the version: another codebook, another version.
  codebook[5] += 1;
  ASSERT_TRUE(net->SetLocalCodebook(*on, codebook).ok());
  EXPECT_NE(loaded->version, internal::ModelVersion(net));
  // The weight changes freely; turning local spectra off on a network with a codebook does not.
  EXPECT_TRUE(loaded->net->SetInferenceConfig(*ApplyOverrides(*on, "local_weight_pct=40")).ok());
  EXPECT_FALSE(loaded->net->SetInferenceConfig(*plain).ok());
  // A checkpoint whose codebook is not finite (consistent with its version: the hash is
  // computed from it) is refused by the extractor, naming the buffer.
  codebook[7] = std::numeric_limits<float>::quiet_NaN();
  ASSERT_TRUE(net->SetLocalCodebook(*on, codebook).ok());
  ASSERT_TRUE(internal::SaveCheckpoint(net, path).ok());
  DescriptorExtractorOptions o;
  o.checkpoint = path;
  o.device = "cpu";
  auto refused_load = DescriptorExtractor::Create(o);
  ASSERT_FALSE(refused_load.ok());
  EXPECT_EQ(refused_load.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(refused_load.status().message().find("local_codebook value 7"), std::string::npos)
      << refused_load.status();
  std::filesystem::remove(path);
}

}  // namespace
}  // namespace hitpr::model
