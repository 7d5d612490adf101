// The polar spectrum (model/polar_spectrum.h): values from a hand computation, invariance under
// any turn, continuity across ring boundaries, the fusion with the network's descriptor, and
// the configuration fields that switch it on.

#include "model/polar_spectrum.h"

#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "model/config.h"
#include "pointcloud/preprocess.h"

namespace hitpr::model {
namespace {

PointCloud Cloud(const std::vector<std::array<float, 3>>& points) {
  PointCloud c;
  for (const auto& p : points) c.Add(p[0], p[1], p[2]);
  return c;
}

double Norm(const std::vector<float>& v) {
  double s = 0;
  for (float x : v) s += static_cast<double>(x) * x;
  return std::sqrt(s);
}

// Two points at range 0.3, azimuths 0 and 90 degrees, heights 1 and 0.5; 2 rings (centres 0.25
// and 0.75: each point gives 0.9 of its height to ring 0 and 0.1 to ring 1), orders 0..2.
//   ring 0: c_0 = 0.9 + 0.45 = 1.35, c_1 = 0.9 - 0.45i (|.| = sqrt(1.0125)), c_2 = 0.9 - 0.45
//   ring 1: a tenth of those: 0.15, sqrt(0.0125), 0.05
// A point below zero height and one at the sensor add nothing to k >= 1; the one below zero
// adds nothing at all; the one at the sensor (height 0.2) adds 0.2 to ring 0's c_0.
TEST(PolarSpectrumTest, MatchesAHandComputation) {
  const PointCloud cloud =
      Cloud({{0.3f, 0.f, 1.f}, {0.f, 0.3f, 0.5f}, {0.5f, 0.1f, -0.4f}, {0.f, 0.f, 0.2f}});
  const std::vector<double> magnitudes = {1.55, std::sqrt(1.0125), 0.45,
                                          0.15, std::sqrt(0.0125), 0.05};
  std::vector<double> expected;
  double norm = 0;
  for (double m : magnitudes) expected.push_back(std::sqrt(m)), norm += m;
  const std::vector<float> s = PolarSpectrum(cloud, 2, 2);
  ASSERT_EQ(s.size(), 6u);
  for (int q = 0; q < 6; ++q) EXPECT_NEAR(s[q], expected[q] / std::sqrt(norm), 1e-6) << q;
}

PointCloud RandomScene(int n, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1.f, 1.f), h(0.f, 0.2f);
  PointCloud c;
  while (static_cast<int>(c.size()) < n) {
    const float x = u(rng), y = u(rng);
    if (x * x + y * y < 1.f) c.Add(x, y, h(rng));
  }
  return c;
}

TEST(PolarSpectrumTest, AnyTurnLeavesItUnchanged) {
  const PointCloud scene = RandomScene(4096, 7);
  const std::vector<float> upright = PolarSpectrum(scene, 8, 10);
  EXPECT_NEAR(Norm(upright), 1.0, 1e-6);
  for (double yaw : {0.001, 0.1047, 1.0, 2.5, -3.0}) {  // 0.1047: not a multiple of anything
    PointCloud turned = scene;
    pointcloud::RotateAboutZ(turned, yaw);
    const std::vector<float> t = PolarSpectrum(turned, 8, 10);
    double worst = 0;
    for (std::size_t q = 0; q < t.size(); ++q)
      worst = std::max(worst, static_cast<double>(std::abs(t[q] - upright[q])));
    EXPECT_LT(worst, 2e-6) << yaw;
  }
  // A translation changes it: the spectrum is about the sensor (the check can fail).
  PointCloud shifted = scene;
  auto xyz = shifted.mutable_xyz();
  for (std::size_t i = 0; i < shifted.size(); ++i) xyz[3 * i] += 0.1f;
  const std::vector<float> s = PolarSpectrum(shifted, 8, 10);
  double moved = 0;
  for (std::size_t q = 0; q < s.size(); ++q) moved += std::abs(s[q] - upright[q]);
  EXPECT_GT(moved, 0.05);
}

// A point moving across the boundary between two rings moves the spectrum by as little as it
// moved, not by a jump: its height is shared linearly between the two nearest ring centres.
TEST(PolarSpectrumTest, ContinuousAcrossRingBoundaries) {
  PointCloud base = RandomScene(500, 3);
  const int rings = 4;  // centres 0.125, 0.375, ...: the boundary of hard rings would be 0.25
  auto with_point_at = [&](float r) {
    PointCloud c = base;
    c.Add(r * 0.6f, r * 0.8f, 0.5f);  // a tall point, heavier than the rest
    return PolarSpectrum(c, rings, 6);
  };
  const std::vector<float> a = with_point_at(0.2499f), b = with_point_at(0.2501f);
  double diff = 0;
  for (std::size_t q = 0; q < a.size(); ++q) diff += std::abs(a[q] - b[q]);
  EXPECT_LT(diff, 2e-3);
  // ... while moving it by a ring changes it (the check can fail).
  const std::vector<float> c = with_point_at(0.5f);
  double far = 0;
  for (std::size_t q = 0; q < a.size(); ++q) far += std::abs(a[q] - c[q]);
  EXPECT_GT(far, 20 * diff);
}

TEST(PolarSpectrumTest, FusionIsUnitNormAndWeighted) {
  const PointCloud scene = RandomScene(1000, 5);
  std::vector<float> network(16, 0.f);
  network[3] = 0.6f, network[7] = -0.8f;  // unit norm
  const double w = 2.0;
  const std::vector<float> fused = FuseWithPolarSpectrum(network.data(), 16, scene, 3, 4, w);
  ASSERT_EQ(fused.size(), 16u + 15u);
  EXPECT_NEAR(Norm(fused), 1.0, 1e-6);
  EXPECT_NEAR(fused[3], 0.6 / std::sqrt(5.0), 1e-6);
  EXPECT_NEAR(fused[7], -0.8 / std::sqrt(5.0), 1e-6);
  const std::vector<float> spectrum = PolarSpectrum(scene, 3, 4);
  for (int q = 0; q < 15; ++q) EXPECT_NEAR(fused[16 + q], spectrum[q] * w / std::sqrt(5.0), 1e-6);
  // A cloud with no height has no spectrum: the network's descriptor stays as it was.
  const PointCloud flat = Cloud({{0.1f, 0.2f, 0.f}, {0.3f, -0.2f, -0.1f}});
  const std::vector<float> plain = FuseWithPolarSpectrum(network.data(), 16, flat, 3, 4, w);
  EXPECT_FLOAT_EQ(plain[3], 0.6f);
  EXPECT_FLOAT_EQ(plain[7], -0.8f);
  for (int q = 0; q < 15; ++q) EXPECT_EQ(plain[16 + q], 0.f);
}

TEST(PolarSpectrumTest, ConfigurationFields) {
  HiTPRConfig c = *NamedConfig("lite");
  const std::string plain_json = c.ToJson();
  EXPECT_EQ(plain_json.find("polar"), std::string::npos);  // old checkpoints keep their JSON
  EXPECT_EQ(c.descriptor_dim(), 256);
  // Needs a yaw-invariant variant.
  auto bad = ApplyOverrides(c, "polar_rings=8");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("yaw_invariant"), std::string::npos) << bad.status();
  auto polar =
      ApplyOverrides(c, "yaw_invariant=2,polar_rings=8,polar_orders=10,polar_weight_pct=200");
  ASSERT_TRUE(polar.ok()) << polar.status();
  EXPECT_EQ(polar->descriptor_dim(), 256 + 8 * 11);
  auto back = HiTPRConfig::FromJson(polar->ToJson());
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(*back, *polar);
  EXPECT_DOUBLE_EQ(back->polar.weight, 2.0);
  for (const char* o : {"yaw_invariant=2,polar_rings=65", "yaw_invariant=2,polar_rings=-1",
                        "yaw_invariant=2,polar_rings=4,polar_orders=65",
                        "yaw_invariant=2,polar_rings=4,polar_weight_pct=0"}) {
    auto r = ApplyOverrides(c, o);
    ASSERT_FALSE(r.ok()) << o;
    EXPECT_NE(r.status().message().find("polar_"), std::string::npos) << r.status();
  }
  // Overrides on an overridden configuration keep the name a valid override list.
  auto twice = ApplyOverrides(*ApplyOverrides(c, "yaw_invariant=2"), "polar_rings=4");
  ASSERT_TRUE(twice.ok()) << twice.status();
  EXPECT_EQ(twice->name, "lite+yaw_invariant=2,polar_rings=4");
  // A trained network takes the polar fields and query_rotations, nothing else.
  EXPECT_TRUE(InferenceOnlyChange(*ApplyOverrides(c, "yaw_invariant=2"), *twice).ok());
  auto wider = ApplyOverrides(*twice, "d_global=128");
  ASSERT_TRUE(wider.ok());
  const absl::Status s = InferenceOnlyChange(*twice, *wider);
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("d_global"), std::string::npos) << s;
}

}  // namespace
}  // namespace hitpr::model
