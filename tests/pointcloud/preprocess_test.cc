#include "pointcloud/preprocess.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <map>
#include <random>
#include <set>
#include <tuple>

#include "pointcloud/dataset.h"
#include "pointcloud/synthetic.h"
#include "tests/test_support.h"

namespace hitpr::pointcloud {
namespace {

using ::testing::HasSubstr;

PointCloud Shuffled(const PointCloud& c, uint64_t seed) {
  std::vector<std::size_t> idx(c.size());
  for (std::size_t i = 0; i < idx.size(); ++i) idx[i] = i;
  std::mt19937_64 rng(seed);
  std::shuffle(idx.begin(), idx.end(), rng);
  PointCloud out;
  for (std::size_t i : idx) out.AddFrom(c, i);
  return out;
}

std::multiset<std::tuple<float, float, float>> AsSet(const PointCloud& c) {
  std::multiset<std::tuple<float, float, float>> s;
  for (std::size_t i = 0; i < c.size(); ++i) s.insert({c.x(i), c.y(i), c.z(i)});
  return s;
}

PointCloud RandomCloud(std::size_t n, uint64_t seed, float scale = 10.f) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-scale, scale);
  PointCloud c;
  for (std::size_t i = 0; i < n; ++i) c.Add(u(rng), u(rng), u(rng));
  return c;
}

TEST(ValidateCloudTest, TooFewPointsNamesTheNumbers) {
  PointCloud c = RandomCloud(12, 1);
  absl::Status s = ValidateCloud(c, 33, "cloud");
  EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(s.message(), "cloud has 12 points; at least 33 are needed");
  EXPECT_TRUE(ValidateCloud(c, 12).ok());
}

TEST(CropTest, RangeAndBoxExact) {
  PointCloud c({1, 0, 5, 3, 4, 0, 0, 10, -1, 0.5f, 0.5f, 0.5f});
  PointCloud r = CropRange(c, 2.f, 6.f);  // ranges 1, 5, 10, 0.707
  ASSERT_EQ(r.size(), 1u);
  EXPECT_FLOAT_EQ(r.x(0), 3);
  PointCloud b = CropBox(c, {0, 0, 0}, {3, 4, 5});
  EXPECT_EQ(b.size(), 3u);  // (1,0,5), (3,4,0), (0.5,0.5,0.5); inclusive bounds
}

// The forward wedge: the points within +-fov/2 of +x, in order, with their other fields.
TEST(CropTest, FieldOfViewKeepsTheForwardWedgeInOrder) {
  PointCloud c;
  const int degrees[] = {0, 34, 36, -34, -36, 90, 180, -120, 59};
  for (int i = 0; i < 9; ++i) {
    const double a = degrees[i] * 3.14159265358979323846 / 180;
    c.Add(static_cast<float>(10 * std::cos(a)), static_cast<float>(10 * std::sin(a)), 0.5f * i,
          static_cast<float>(i));
  }
  const PointCloud wedge = CropToFieldOfView(c, 70);
  ASSERT_EQ(wedge.size(), 3u);  // 0, 34, -34 degrees
  EXPECT_FLOAT_EQ(wedge.intensity()[0], 0);
  EXPECT_FLOAT_EQ(wedge.intensity()[1], 1);
  EXPECT_FLOAT_EQ(wedge.intensity()[2], 3);
  EXPECT_FLOAT_EQ(wedge.z(2), 1.5f);
  EXPECT_EQ(CropToFieldOfView(c, 120).size(), 6u);  // and 36, -36, 59
  EXPECT_EQ(CropToFieldOfView(c, 360).size(), 9u);
  EXPECT_EQ(CropToFieldOfView(PointCloud(), 70).size(), 0u);
}

// Place views: view v holds the points within +-fov/2 of heading 360 v / views, turned so that
// that heading is forward, resampled to n; a view with too few points is nullopt.
TEST(CropTest, PlaceViewsAreTheWedgesAboutEvenlySpacedHeadingsTurnedForward) {
  PointCloud c;
  // Points at 10 m, every 10 degrees (none on a wedge's edge, 45 + 90 v), intensity = degrees.
  for (int deg = 0; deg < 360; deg += 10) {
    const double a = deg * 3.14159265358979323846 / 180;
    c.Add(static_cast<float>(10 * std::cos(a)), static_cast<float>(10 * std::sin(a)), 1.f,
          static_cast<float>(deg));
  }
  const auto views = PlaceViewClouds(c, 4, 90, 12, 3);
  ASSERT_EQ(views.size(), 4u);
  for (int v = 0; v < 4; ++v) {
    ASSERT_TRUE(views[v].has_value());
    ASSERT_EQ(views[v]->size(), 12u);  // 9 points within +-45 degrees, 3 of them repeated
    std::set<int> seen;
    for (std::size_t i = 0; i < views[v]->size(); ++i) {
      const int deg = static_cast<int>(views[v]->intensity()[i]);
      seen.insert(deg);
      // Its heading relative to the view's, and where it lies now: turned by -90 v.
      const double rel = std::remainder(deg - 90.0 * v, 360.0);
      EXPECT_LE(std::abs(rel), 45) << "view " << v << " has the point at " << deg;
      const float* p = views[v]->point(i);
      EXPECT_NEAR(std::atan2(p[1], p[0]) * 180 / 3.14159265358979323846, rel, 1e-3);
      EXPECT_NEAR(std::hypot(p[0], p[1]), 10, 1e-4);
      EXPECT_FLOAT_EQ(p[2], 1.f);
    }
    EXPECT_EQ(seen.size(), 9u) << "view " << v;
  }
  // Too few points in a direction: that view is missing, the others are not.
  PointCloud half;
  for (std::size_t i = 0; i < c.size(); ++i)
    if (c.x(i) > 0) half.AddFrom(c, i);
  const auto some = PlaceViewClouds(half, 4, 90, 12, 3);
  EXPECT_TRUE(some[0].has_value());
  EXPECT_FALSE(some[2].has_value());  // facing -x: nothing there
}

// A sloped road plane z = 0.05 x - 1.7 with noise, plus a box of "building" points.
PointCloud RoadAndBox(uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-20.f, 20.f);
  std::normal_distribution<float> n(0.f, 0.02f);
  PointCloud c;
  for (int i = 0; i < 4000; ++i) {
    const float x = u(rng), y = u(rng);
    c.Add(x, y, 0.05f * x - 1.7f + n(rng));
  }
  for (int i = 0; i < 1000; ++i) {
    c.Add(10.f + 0.05f * u(rng), 5.f + 0.05f * u(rng), 0.1f * (u(rng) + 20.f) / 4.f);
  }
  return c;
}

TEST(GroundTest, FitsSlopedPlaneAndKeepsObjects) {
  PointCloud c = RoadAndBox(3);
  auto plane = FitGroundPlane(c, GroundOptions{});
  ASSERT_TRUE(plane.ok()) << plane.status();
  // Expected normal of z - 0.05 x + 1.7 = 0, normalised.
  const double nn = std::sqrt(1 + 0.05 * 0.05);
  EXPECT_NEAR(plane->normal[0], -0.05 / nn, 2e-3);
  EXPECT_NEAR(plane->normal[1], 0.0, 2e-3);
  EXPECT_NEAR(plane->d, 1.7 / nn, 1e-2);
  PointCloud kept = RemoveGround(c, GroundOptions{});
  // All 1000 box points are well above the road (z >= 0); almost no road point survives.
  EXPECT_GE(kept.size(), 1000u);
  EXPECT_LE(kept.size(), 1010u);
  EXPECT_EQ(AsSet(RemoveGround(Shuffled(c, 9), GroundOptions{})), AsSet(kept));
}

TEST(GroundTest, RejectsSteepPlanesAndTinyClouds) {
  // A vertical wall only: no near-horizontal plane exists.
  PointCloud wall;
  for (int i = 0; i < 100; ++i) wall.Add(5.f, 0.1f * i, 0.05f * (i % 37));
  EXPECT_EQ(FitGroundPlane(wall, GroundOptions{}).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(RemoveGround(wall, GroundOptions{}).size(), wall.size());
  EXPECT_FALSE(FitGroundPlane(PointCloud({1, 2, 3}), GroundOptions{}).ok());
}

TEST(VoxelTest, CentroidsExactAndOrderFree) {
  PointCloud c({0.1f, 0.1f, 0.1f, 0.3f, 0.3f, 0.3f, 1.5f, 0.2f, 0.2f}, {1.f, 3.f, 5.f});
  PointCloud v = VoxelDownsample(c, 1.0f);
  ASSERT_EQ(v.size(), 2u);
  EXPECT_FLOAT_EQ(v.x(0), 0.2f);
  EXPECT_FLOAT_EQ(v.intensity()[0], 2.f);
  EXPECT_FLOAT_EQ(v.x(1), 1.5f);
  PointCloud big = RandomCloud(5000, 4);
  EXPECT_EQ(VoxelDownsample(big, 2.f), VoxelDownsample(Shuffled(big, 5), 2.f));
  // Negative coordinates fall into their own voxels (floor, not truncation).
  PointCloud neg({-0.1f, 0, 0, 0.1f, 0, 0});
  EXPECT_EQ(VoxelDownsample(neg, 1.f).size(), 2u);
}

// The grouping by one sort against a map from voxel index to its points, built independently.
TEST(VoxelTest, GroupsEqualAMapOfVoxelIndices) {
  PointCloud c = RandomCloud(3000, 11);
  for (int i = 0; i < 40; ++i) c.Add(2.f * (i % 7) - 6.f, -2.f * (i % 5), 4.f);  // on voxel edges
  const float voxel = 2.f;  // about 3 points per voxel
  std::map<std::array<int64_t, 3>, std::vector<uint32_t>> expected;
  for (std::size_t i = 0; i < c.size(); ++i) {
    std::array<int64_t, 3> key;
    for (int k = 0; k < 3; ++k)
      key[k] = static_cast<int64_t>(std::floor(double{c.point(i)[k]} / double{voxel}));
    expected[key].push_back(static_cast<uint32_t>(i));
  }
  const VoxelGroups g = GroupByVoxel(c, voxel);
  ASSERT_EQ(g.size(), expected.size());
  ASSERT_EQ(g.order.size(), c.size());
  EXPECT_EQ(g.starts.front(), 0u);
  EXPECT_EQ(g.starts.back(), c.size());
  std::size_t v = 0;
  for (const auto& [key, members] : expected) {
    const std::vector<uint32_t> got(g.order.begin() + g.starts[v],
                                    g.order.begin() + g.starts[v + 1]);
    EXPECT_EQ(got, members) << "voxel " << v;
    ++v;
  }
  EXPECT_EQ(GroupByVoxel(PointCloud(), voxel).size(), 0u);
}

TEST(ResampleTest, DownsamplesToASubsetDeterministically) {
  PointCloud c = RandomCloud(10000, 6);
  PointCloud r = ResampleToN(c, 4096);
  ASSERT_EQ(r.size(), 4096u);
  auto all = AsSet(c);
  auto picked = AsSet(r);
  EXPECT_EQ(picked.size(), 4096u);
  for (const auto& p : picked) EXPECT_TRUE(all.count(p));
  EXPECT_EQ(ResampleToN(c, 4096), r);
  EXPECT_EQ(ResampleToN(Shuffled(c, 7), 4096), r);  // identical sequence, not just set
  // The subsample is spatially unbiased: its centroid is close to the full one (~0).
  double mx = 0;
  for (std::size_t i = 0; i < r.size(); ++i) mx += r.x(i);
  EXPECT_NEAR(mx / r.size(), 0.0, 0.5);
}

TEST(ResampleTest, PadsByRepetition) {
  PointCloud c = RandomCloud(1000, 8);
  PointCloud r = ResampleToN(c, 4096);
  ASSERT_EQ(r.size(), 4096u);
  auto picked = AsSet(r);
  auto all = AsSet(c);
  std::set<std::tuple<float, float, float>> distinct(picked.begin(), picked.end());
  EXPECT_EQ(distinct.size(), 1000u);  // every input point is kept
  for (const auto& p : distinct) EXPECT_TRUE(all.count(p));
  EXPECT_EQ(ResampleToN(Shuffled(c, 2), 4096), r);
  EXPECT_EQ(ResampleToN(PointCloud(), 10).size(), 0u);
}

// The turned copy's points, turned back, rounded to 0.1 mm: what a turn should leave alone.
std::multiset<std::tuple<long, long, long>> TurnedBack(PointCloud c, double yaw) {
  RotateAboutZ(c, -yaw);
  std::multiset<std::tuple<long, long, long>> s;
  for (std::size_t i = 0; i < c.size(); ++i)
    s.insert({std::lround(c.x(i) * 1e4), std::lround(c.y(i) * 1e4), std::lround(c.z(i) * 1e4)});
  return s;
}

// A BEV lattice is full of points the rank hash cannot tell apart (a point and its mirror
// images: the same range, the same height). Cutting or repeating inside such a run by
// coordinates kept other points in every heading (a sixth of kitti-bev 06's frames kept or
// repeated a different point when turned); runs are taken whole, so a turned lattice keeps and
// repeats the same points, whether the cut falls inside a run or points are repeated.
TEST(ResampleTest, ATurnedLatticeKeepsAndRepeatsTheSamePoints) {
  // Pixel centres of a 0.4 m grid about the sensor, as kitti-bev's (a lattice point on an axis
  // would lie exactly on a 1 cm range boundary, which float rounding can move it across).
  PointCloud lattice;
  for (int i = -50; i < 50; ++i) {
    for (int j = -50; j < 50; ++j) {
      const int a = 2 * i + 1, b = 2 * j + 1;  // twice the centre, in pixels
      if (a * a + b * b > 100 * 100) continue;
      // A height that the lattice's symmetries keep, so that mirror images tie.
      lattice.Add(0.2f * static_cast<float>(a), 0.2f * static_cast<float>(b),
                  0.5f * static_cast<float>((a * a + b * b) % 3));
    }
  }
  const std::size_t m = lattice.size();
  for (std::size_t n : {m - 1037, m - 37, m + 555, 3 * m + 11}) {
    const PointCloud plain = ResampleToN(lattice, n);
    ASSERT_EQ(plain.size(), n);
    const auto expected = TurnedBack(plain, 0);
    for (double yaw : {0.3, 1.7, 4.0}) {
      PointCloud turned = lattice;
      RotateAboutZ(turned, yaw);
      const PointCloud r = ResampleToN(turned, n);
      ASSERT_EQ(r.size(), n);
      EXPECT_EQ(TurnedBack(r, yaw), expected) << "n " << n << " yaw " << yaw;
    }
  }
}

// The same through the whole kitti-bev pipeline (disc crop, resampling to 4096 points) on real
// frames of 06, each turned by a random yaw: the same points, turned.
TEST(ResampleRealDataTest, TurnedKittiBevFramesKeepTheSamePoints) {
  HITPR_REQUIRE_SHARED_DATA(data);
  auto ds = OpenDataset(DatasetFormat::kKittiBev, data + "/kitti-bev/06");
  ASSERT_TRUE(ds.ok()) << ds.status();
  auto pipeline = PipelineForInput("bev-disc", ds->cloud_format);
  ASSERT_TRUE(pipeline.ok()) << pipeline.status();
  pipeline->num_points = 4096;
  std::mt19937_64 rng(7);
  int frames = 0;
  for (std::size_t f = 0; f < ds->frames.size(); f += 5, ++frames) {
    auto cloud = ReadFrame(*ds, ds->frames[f]);
    ASSERT_TRUE(cloud.ok()) << cloud.status();
    const double yaw = std::uniform_real_distribution<double>(0, 2 * M_PI)(rng);
    PointCloud turned = *cloud;
    RotateAboutZ(turned, yaw);
    auto a = Preprocess(*cloud, *pipeline);
    auto b = Preprocess(turned, *pipeline);
    ASSERT_TRUE(a.ok() && b.ok());
    // The bev pipeline scales by 1 / 24.9 m about the sensor: compare in its units.
    EXPECT_EQ(TurnedBack(*b, yaw), TurnedBack(*a, 0)) << "frame " << f;
  }
  EXPECT_GE(frames, 200);
}

TEST(NormalizeTest, CentreScaleAndClip) {
  // Four points on a square of radius 2 around (10, 10, 10): after normalisation the mean
  // radius is 0.5 and the centroid is 0.
  PointCloud c({12, 10, 10, 8, 10, 10, 10, 12, 10, 10, 8, 10});
  PointCloud n = NormalizePnv(c);
  EXPECT_FLOAT_EQ(n.x(0), 0.5f);
  EXPECT_FLOAT_EQ(n.x(1), -0.5f);
  EXPECT_FLOAT_EQ(n.y(2), 0.5f);
  EXPECT_FLOAT_EQ(n.z(3), 0.f);
  // One far outlier: scaled beyond 1 and clipped.
  PointCloud o({0, 0, 0, 0, 0, 0, 0, 0, 0, 100, 0, 0});
  PointCloud on = NormalizePnv(o);
  for (float v : on.xyz()) {
    EXPECT_LE(v, 1.f);
    EXPECT_GE(v, -1.f);
  }
  EXPECT_FLOAT_EQ(on.x(3), 1.f);
}

TEST(PipelineTest, PnvOnASyntheticScan) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  PointCloud scan = ScanScene(scene, 30, 0, 0.3f, LidarOptions{});
  ASSERT_GT(scan.size(), 10000u);
  auto options = NamedPipeline("pnv");
  ASSERT_TRUE(options.ok());
  auto out = Preprocess(scan, *options);
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->size(), 4096u);
  double cx = 0, r = 0;
  for (std::size_t i = 0; i < out->size(); ++i) {
    cx += out->x(i);
    r += std::sqrt(out->x(i) * out->x(i) + out->y(i) * out->y(i) + out->z(i) * out->z(i));
  }
  EXPECT_NEAR(cx / 4096, 0.0, 0.05);
  EXPECT_NEAR(r / 4096, 0.5, 0.05);  // clipping shrinks it slightly
  // Deterministic and independent of the input order.
  EXPECT_EQ(*Preprocess(scan, *options), *out);
  EXPECT_EQ(*Preprocess(Shuffled(scan, 3), *options), *out);
}

TEST(PipelineTest, BevOnASyntheticScanAndLiftedForm) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  PointCloud scan = ScanScene(scene, 60, 0, 0.f, LidarOptions{});
  auto options = NamedPipeline("bev");
  ASSERT_TRUE(options.ok());
  auto out = Preprocess(scan, *options);
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->size(), 4096u);
  auto lifted = PipelineForInput("bev", CloudFormat::kBevPng);
  EXPECT_FALSE(lifted->bev);
}

TEST(PipelineTest, ErrorsNameTheNumbers) {
  auto options = NamedPipeline("pnv");
  auto few = Preprocess(RandomCloud(10, 1), *options);
  EXPECT_THAT(std::string(few.status().message()), HasSubstr("has 10 points; at least 33"));
  // All points inside the vehicle radius: nothing left after the range crop.
  auto cropped = Preprocess(RandomCloud(100, 1, 1.f), *options);
  EXPECT_THAT(std::string(cropped.status().message()), HasSubstr("0 points left"));
  EXPECT_FALSE(NamedPipeline("fancy").ok());
  PreprocessOptions bad;
  bad.voxel = true;
  bad.voxel_size = -1;
  EXPECT_THAT(std::string(Preprocess(RandomCloud(100, 1), bad).status().message()),
              HasSubstr("voxel_size"));
  PointCloud nan = RandomCloud(100, 1);
  nan.mutable_xyz()[5] = std::nanf("");
  EXPECT_FALSE(Preprocess(nan, *options).ok());
}

}  // namespace
}  // namespace hitpr::pointcloud

namespace hitpr::pointcloud {
namespace {

TEST(RotateTest, AboutZByAQuarterTurn) {
  PointCloud c({1, 0, 5, 0, 2, -1});
  RotateAboutZ(c, M_PI / 2);
  EXPECT_NEAR(c.x(0), 0, 1e-6);
  EXPECT_NEAR(c.y(0), 1, 1e-6);
  EXPECT_FLOAT_EQ(c.z(0), 5);
  EXPECT_NEAR(c.x(1), -2, 1e-6);
  EXPECT_NEAR(c.y(1), 0, 1e-6);
}

}  // namespace
}  // namespace hitpr::pointcloud
