// Levelling a tilted scan by its ground plane, the quaternion helpers it rests on, the
// composition of a levelled registration back to the sensors' frames, and the levelled
// geometry (HPG2).

#include "pointcloud/levelling.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <random>

#include "pointcloud/geometry.h"
#include "pointcloud/synthetic.h"

namespace hitpr::pointcloud {
namespace {

using ::testing::HasSubstr;
constexpr double kDeg = M_PI / 180;

// Row-major 3x3 matrices, written out independently of the quaternion code.
using Mat = std::array<double, 9>;
Mat MatMul(const Mat& a, const Mat& b) {
  Mat c{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      for (int k = 0; k < 3; ++k) c[3 * i + j] += a[3 * i + k] * b[3 * k + j];
  return c;
}
Mat Rx(double a) { return {1, 0, 0, 0, std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a)}; }
Mat Ry(double a) { return {std::cos(a), 0, std::sin(a), 0, 1, 0, -std::sin(a), 0, std::cos(a)}; }
Mat Rz(double a) { return {std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a), 0, 0, 0, 1}; }
std::array<double, 3> Apply(const Mat& m, const std::array<double, 3>& v) {
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}
// The angle of the rotation between two unit quaternions (radians).
double AngleBetween(const Quaternion& a, const Quaternion& b) {
  const double d = std::fabs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]);
  return 2 * std::acos(std::min(1.0, d));
}

TEST(LevellingTest, QuaternionsAgreeWithRotationMatrices) {
  const double roll = 0.3, pitch = -0.4, yaw = 2.5;
  const Quaternion q = FromRollPitchYaw(roll, pitch, yaw);
  const Mat m = MatMul(Rz(yaw), MatMul(Ry(pitch), Rx(roll)));
  for (const std::array<double, 3>& v : {std::array<double, 3>{1, 0, 0}, {0, 1, 0}, {0.3, -2, 5}}) {
    const auto a = RotateVector(q, v), b = Apply(m, v);
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(a[k], b[k], 1e-12);
  }
  const auto rpy = RollPitchYaw(q);
  EXPECT_NEAR(rpy[0], roll, 1e-12);
  EXPECT_NEAR(rpy[1], pitch, 1e-12);
  EXPECT_NEAR(rpy[2], yaw, 1e-12);
  // q q^-1 = 1, and a product is the composition.
  const Quaternion one = Multiply(q, Conjugate(q));
  EXPECT_NEAR(one[0], 1, 1e-12);
  const Quaternion p = FromRollPitchYaw(-0.2, 0.1, -1.0);
  const auto ab = RotateVector(Multiply(q, p), {1, 2, 3});
  const auto a_b = RotateVector(q, RotateVector(p, {1, 2, 3}));
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(ab[k], a_b[k], 1e-12);
}

class LevelScanTest : public ::testing::Test {
 protected:
  LevelScanTest() : scene_(MakeStreetScene({})) {}
  // A scan from (x, y) by a sensor whose orientation in the level frame is `tilt` (roll and
  // pitch): the level scan's points written in the tilted sensor's frame.
  PointCloud TiltedScan(float x, float y, float yaw, const Quaternion& tilt) const {
    return Rotated(ScanScene(scene_, x, y, yaw, LidarOptions{}), Conjugate(tilt));
  }
  SyntheticScene scene_;
};

TEST_F(LevelScanTest, ATiltedScanIsLevelledUpToAYawAndTheGroundLiesBelowAtTheSensorHeight) {
  for (const auto& [roll, pitch] :
       {std::pair{0.0, 0.0}, {12.0, -20.0}, {-25.0, 8.0}, {3.0, 30.0}}) {
    const Quaternion tilt = FromRollPitchYaw(roll * kDeg, pitch * kDeg, 0);
    const PointCloud scan = TiltedScan(40, 0, 0.2f, tilt);
    auto l = EstimateLevelling(scan);
    ASSERT_TRUE(l.ok()) << l.status() << " roll " << roll << " pitch " << pitch;
    // Levelling undoes the tilt up to a turn about the vertical: L tilt^-1 has no roll or pitch.
    const auto rpy = RollPitchYaw(Multiply(l->rotation, Conjugate(tilt)));
    EXPECT_LT(std::fabs(rpy[0]), 0.3 * kDeg) << "roll " << roll << " pitch " << pitch;
    EXPECT_LT(std::fabs(rpy[1]), 0.3 * kDeg) << "roll " << roll << " pitch " << pitch;
    EXPECT_NEAR(l->tilt_deg, AngleBetween(tilt, kIdentityRotation) / kDeg, 0.3);
    EXPECT_NEAR(l->sensor_height, LidarOptions{}.sensor_height, 0.05);
    // The levelled scan's ground is at z = -sensor height everywhere.
    const PointCloud levelled = Rotated(scan, l->rotation);
    int ground = 0;
    for (std::size_t i = 0; i < levelled.size(); ++i)
      if (std::fabs(levelled.z(i) + LidarOptions{}.sensor_height) < 0.05) ++ground;
    EXPECT_GT(ground, static_cast<int>(levelled.size() / 5));
  }
}

TEST_F(LevelScanTest, TheSameForAnyPointOrder) {
  const PointCloud scan = TiltedScan(60, 0, 0, FromRollPitchYaw(0.2, 0.1, 0));
  std::vector<std::size_t> order(scan.size());
  for (std::size_t i = 0; i < order.size(); ++i) order[i] = i;
  std::shuffle(order.begin(), order.end(), std::mt19937(3));
  PointCloud shuffled;
  for (std::size_t i : order) shuffled.AddFrom(scan, i);
  auto a = EstimateLevelling(scan), b = EstimateLevelling(shuffled);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->rotation, b->rotation);
}

TEST(LevellingTest, NoGroundBelowTheSensorIsNotFoundWithTheReason) {
  PointCloud wall, ceiling, few;
  for (int i = 0; i < 40; ++i)
    for (int j = 0; j < 40; ++j) {
      wall.Add(5, 0.2f * i - 4, 0.1f * j - 1.5f);     // vertical: no near-level normal
      ceiling.Add(0.2f * i - 4, 0.2f * j - 4, 2.5f);  // level, but above the sensor
      few.Add(0.2f * i - 4, 0.2f * j - 4, 2.5f + 0.01f * i);
    }
  EXPECT_EQ(EstimateLevelling(wall).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(EstimateLevelling(ceiling).status().code(), absl::StatusCode::kNotFound);
  // A plane that holds too small a share of the scan is no ground either.
  for (int i = 0; i < 30; ++i) few.Add(0.3f * i - 4, 1, -1.7f);
  LevellingOptions o;
  o.min_inlier_share = 0.5f;
  auto l = EstimateLevelling(few, o);
  ASSERT_FALSE(l.ok());
  EXPECT_THAT(std::string(l.status().message()), HasSubstr("levelling:"));
}

TEST(LevellingTest, ALevelledRegistrationComposesBackToTheSensorsFrames) {
  // Two tilted sensors in the world; their levellings remove the tilt; what a 4-degree
  // registration of the levelled scans finds, composed back, is the true relative pose.
  const Quaternion place = FromRollPitchYaw(0.15, -0.25, 0.7);
  const Quaternion query = FromRollPitchYaw(-0.3, 0.1, 2.9);
  const std::array<double, 3> place_at{10, 5, 1.2}, query_at{12.5, 3, 1.6};
  // A levelling of a sensor of orientation R takes its frame to the world's turned about z:
  // here L = Rz(-yaw of R) R (any yaw would do).
  auto levelling = [](const Quaternion& r) {
    return Multiply(Conjugate(YawRotation(RollPitchYaw(r)[2])), r);
  };
  const Quaternion lp = levelling(place), lq = levelling(query);
  // The truth: p_place = place^-1 query p_query + place^-1 (query_at - place_at).
  const Quaternion truth = Multiply(Conjugate(place), query);
  const std::array<double, 3> d{query_at[0] - place_at[0], query_at[1] - place_at[1],
                                query_at[2] - place_at[2]};
  const auto truth_t = RotateVector(Conjugate(place), d);
  // What the registration sees in the levelled frames: lp truth lq^-1, a pure yaw.
  const Quaternion lev = Multiply(lp, Multiply(truth, Conjugate(lq)));
  const auto rpy = RollPitchYaw(lev);
  ASSERT_NEAR(rpy[0], 0, 1e-9);
  ASSERT_NEAR(rpy[1], 0, 1e-9);
  const RigidTransform t = ComposeLevelled(rpy[2], RotateVector(lp, truth_t), lp, lq);
  EXPECT_LT(AngleBetween(t.rotation, truth), 1e-9);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(t.translation[k], truth_t[k], 1e-9);
  // With identities it is the registration's own 4-degree pose.
  const RigidTransform flat = ComposeLevelled(0.4, {1, 2, 3}, kIdentityRotation, kIdentityRotation);
  EXPECT_LT(AngleBetween(flat.rotation, YawRotation(0.4)), 1e-12);
  EXPECT_EQ(flat.translation, (std::array<double, 3>{1, 2, 3}));
}

TEST(LevellingTest, LevelledGeometryKeepsItsRotationAndLevelOnesStayHpg1) {
  PointCloud c;
  for (int i = 0; i < 20; ++i) c.Add(static_cast<float>(i), 0.5f, -1.7f);
  const std::string level = EncodeGeometry(c);
  EXPECT_EQ(level.substr(0, 4), "HPG1");
  Quaternion got = FromRollPitchYaw(1, 1, 1);
  ASSERT_TRUE(DecodeGeometry(level, "g", &got).ok());
  EXPECT_EQ(got, kIdentityRotation);
  const Quaternion q = FromRollPitchYaw(0.2, -0.1, 0);
  const std::string tilted = EncodeGeometry(c, q);
  EXPECT_EQ(tilted.substr(0, 4), "HPG2");
  EXPECT_EQ(tilted.size(), level.size() + 16);
  auto back = DecodeGeometry(tilted, "g", &got);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->xyz(), DecodeGeometry(level, "g")->xyz());
  EXPECT_LT(AngleBetween(got, q), 1e-6);
  // A damaged rotation or a short blob is data loss, named.
  std::string bad = tilted;
  const float two = 2;
  std::memcpy(bad.data() + 12, &two, 4);
  EXPECT_THAT(std::string(DecodeGeometry(bad, "place 3").status().message()),
              HasSubstr("place 3: levelling rotation of norm"));
  EXPECT_EQ(DecodeGeometry(tilted.substr(0, 20), "g").status().code(), absl::StatusCode::kDataLoss);
}

}  // namespace
}  // namespace hitpr::pointcloud
