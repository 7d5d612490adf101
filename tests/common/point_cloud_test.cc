#include "common/point_cloud.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>

#include "common/status.h"

namespace hitpr {
namespace {

TEST(PointCloudTest, AddAndAccess) {
  PointCloud c;
  c.Add(1, 2, 3, 0.5f);
  c.Add(4, 5, 6, 0.25f);
  ASSERT_EQ(c.size(), 2u);
  EXPECT_TRUE(c.has_intensity());
  EXPECT_FLOAT_EQ(c.x(1), 4);
  EXPECT_FLOAT_EQ(c.z(0), 3);
  EXPECT_FLOAT_EQ(c.intensity()[1], 0.25f);
  EXPECT_TRUE(c.Validate().ok());
}

// A cloud handed on (to the batcher, between threads) keeps its points and intensities
// together, and the cloud it came from is an empty, valid cloud that can be filled again.
TEST(PointCloudTest, MovedFromCloudIsEmptyValidAndReusable) {
  PointCloud c;
  for (int i = 0; i < 100; ++i) c.Add(i, 2.f * i, 3.f * i, 0.5f);
  PointCloud moved = std::move(c);
  ASSERT_EQ(moved.size(), 100u);
  EXPECT_FLOAT_EQ(moved.y(99), 198.f);
  EXPECT_EQ(moved.intensity().size(), 100u);
  EXPECT_TRUE(moved.Validate().ok());
  EXPECT_EQ(c.size(), 0u);  // NOLINT(bugprone-use-after-move): the moved-from contract
  EXPECT_TRUE(c.intensity().empty());
  EXPECT_TRUE(c.Validate().ok());
  c.Add(1, 2, 3);
  EXPECT_EQ(c.size(), 1u);
  EXPECT_TRUE(c.Validate().ok()) << "a refilled cloud must not carry stale intensities";
}

TEST(PointCloudTest, ValidateRejectsNonFiniteAndNamesPoint) {
  PointCloud c({0, 0, 0, 1, std::numeric_limits<float>::quiet_NaN(), 1});
  absl::Status s = c.Validate("scan.bin");
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(s.message().find("scan.bin: point 1 has y"), std::string::npos) << s.message();
  PointCloud inf({std::numeric_limits<float>::infinity(), 0, 0});
  EXPECT_FALSE(inf.Validate().ok());
}

TEST(PointCloudTest, ValidateRejectsBadSizes) {
  EXPECT_FALSE(PointCloud(std::vector<float>{1, 2}).Validate().ok());
  EXPECT_FALSE(PointCloud({1, 2, 3}, {1, 2}).Validate().ok());
}

TEST(PointCloudTest, Bounds) {
  PointCloud c({1, -2, 3, -4, 5, 0.5f});
  Bounds b = ComputeBounds(c);
  EXPECT_FLOAT_EQ(b.min[0], -4);
  EXPECT_FLOAT_EQ(b.max[0], 1);
  EXPECT_FLOAT_EQ(b.min[1], -2);
  EXPECT_FLOAT_EQ(b.max[2], 3);
}

absl::StatusOr<int> Half(int v) {
  if (v % 2) return absl::InvalidArgumentError("odd");
  return v / 2;
}
absl::Status UseMacros(int v, int* out) {
  HITPR_ASSIGN_OR_RETURN(int h, Half(v));
  HITPR_RETURN_IF_ERROR(h > 10 ? absl::OutOfRangeError("big") : absl::OkStatus());
  *out = h;
  return absl::OkStatus();
}

TEST(StatusMacrosTest, PropagateErrorsAndValues) {
  int out = 0;
  EXPECT_TRUE(UseMacros(8, &out).ok());
  EXPECT_EQ(out, 4);
  EXPECT_EQ(UseMacros(7, &out).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(UseMacros(40, &out).code(), absl::StatusCode::kOutOfRange);
}

}  // namespace
}  // namespace hitpr
