#include "pointcloud/registration.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <optional>
#include <random>

#include "absl/strings/str_cat.h"
#include "pointcloud/dataset.h"
#include "pointcloud/geometry.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/synthetic.h"
#include "tests/test_support.h"

namespace hitpr::pointcloud {
namespace {

using ::testing::HasSubstr;

constexpr double kPi = 3.14159265358979323846;

double AngleError(double a, double b) { return std::abs(std::remainder(a - b, 2 * kPi)); }

// A scan of the synthetic street from (x, y, yaw), above the road (what the maps' pipelines
// keep: they remove the ground), as stored geometry.
PointCloud Scan(const SyntheticScene& scene, float x, float y, float yaw, uint64_t seed) {
  LidarOptions lidar;
  lidar.seed = seed;
  PointCloud scan = ScanScene(scene, x, y, yaw, lidar);
  PointCloud above;
  for (std::size_t i = 0; i < scan.size(); ++i) {
    if (scan.z(i) > -1.4f) above.AddFrom(scan, i);
  }
  return MakeGeometry(above);
}

// Ground truth: the query sensor's pose in the place's sensor frame, both poses planar.
struct Planar {
  double x, y, yaw;
};
Planar Relative(Planar place, Planar query) {
  const double dx = query.x - place.x, dy = query.y - place.y;
  const double c = std::cos(place.yaw), s = std::sin(place.yaw);
  return {c * dx + s * dy, -s * dx + c * dy, std::remainder(query.yaw - place.yaw, 2 * kPi)};
}

RegistrationOptions PointToPlane() {
  RegistrationOptions o;
  o.fine_metric = RegistrationOptions::FineMetric::kPointToPlane;
  return o;
}

TEST(RegistrationTest, RecoversAKnownTurnAndShiftOfTheSameCloudExactly) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const PointCloud place = Scan(scene, 40, 0, 0, 1);
  // query = the place's points seen from a sensor turned by 2.2 rad and shifted: q = R^-1 (p - t).
  const double yaw = 2.2, tx = 1.5, ty = -2.0, tz = 0.1;
  PointCloud query;
  for (std::size_t i = 0; i < place.size(); ++i) {
    const double px = place.x(i) - tx, py = place.y(i) - ty;
    query.Add(static_cast<float>(std::cos(yaw) * px + std::sin(yaw) * py),
              static_cast<float>(-std::sin(yaw) * px + std::cos(yaw) * py),
              static_cast<float>(place.z(i) - tz));
  }
  for (const RegistrationOptions& options : {RegistrationOptions{}, PointToPlane()}) {
    auto r = Register(query, place, options);
    ASSERT_TRUE(r.ok()) << r.status();
    SCOPED_TRACE(static_cast<int>(options.fine_metric));
    EXPECT_NEAR(r->translation[0], tx, 0.02);
    EXPECT_NEAR(r->translation[1], ty, 0.02);
    EXPECT_NEAR(r->translation[2], tz, 0.02);
    EXPECT_LT(AngleError(r->yaw, yaw), 0.2 * kPi / 180);
    EXPECT_GT(r->fitness, 0.99);
    EXPECT_LT(r->rmse, 0.02);
    const auto q = r->orientation();
    EXPECT_NEAR(q[0] * q[0] + q[3] * q[3], 1.0, 1e-12);
    EXPECT_NEAR(2 * std::atan2(q[3], q[0]), r->yaw, 1e-9);
  }
}

// A heading between two sectors of the polar grid (6 degrees wide) starts ICP from the peak
// between them, not from a sector's centre up to 3 degrees away: with one ICP iteration per
// stage, the refined starts end nearer the true headings than the bin centres do, summed over
// headings that fall at various places between sector centres (at one heading the two can end
// level, or either ahead by a few thousandths of a degree).
TEST(RegistrationTest, HeadingsAreRefinedBetweenTheBins) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const PointCloud place = Scan(scene, 40, 0, 0, 1);
  double refined_error = 0, centre_error = 0;
  for (double degrees : {2.7, 93.0, -146.8, 47.4, -71.9, 161.2}) {
    const double yaw = degrees * kPi / 180;
    const PointCloud query = Scan(scene, 40, 0, static_cast<float>(yaw), 2);
    RegistrationOptions refined, centres;
    refined.coarse_iterations = centres.coarse_iterations = 1;
    refined.iterations_per_stage = centres.iterations_per_stage = 1;
    centres.refine_headings = false;
    auto a = Register(query, place, refined), b = Register(query, place, centres);
    ASSERT_TRUE(a.ok() && b.ok());
    refined_error += AngleError(a->yaw, yaw);
    centre_error += AngleError(b->yaw, yaw);
    EXPECT_LT(AngleError(a->yaw, yaw), 1.0 * kPi / 180) << degrees;
  }
  EXPECT_LT(refined_error, 0.9 * centre_error);
}

struct Revisit {
  Planar place, query;
};

class RevisitTest : public ::testing::TestWithParam<Revisit> {};

TEST_P(RevisitTest, RecoversTheRelativePoseOfAnotherScanAtAnyHeading) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const Revisit v = GetParam();
  const PointCloud place = Scan(scene, v.place.x, v.place.y, v.place.yaw, 1);
  const PointCloud query = Scan(scene, v.query.x, v.query.y, v.query.yaw, 2);
  for (const RegistrationOptions& options : {RegistrationOptions{}, PointToPlane()}) {
    auto r = Register(query, place, options);
    ASSERT_TRUE(r.ok()) << r.status();
    const Planar truth = Relative(v.place, v.query);
    const int metric = static_cast<int>(options.fine_metric);
    EXPECT_NEAR(r->translation[0], truth.x, 0.3) << metric;
    EXPECT_NEAR(r->translation[1], truth.y, 0.3) << metric;
    EXPECT_LT(AngleError(r->yaw, truth.yaw), 1.0 * kPi / 180)
        << r->yaw << " vs " << truth.yaw << ", metric " << metric;
    EXPECT_GT(r->fitness, 0.6) << metric;
  }
}

// A level query beside a place of the synthetic street (1 m along it, 1 m across), at headings
// within 30 degrees of the place's and of its opposite, every 3 degrees, at 7 places: every one
// registers to its true pose. The translation search once tried every second shift first and
// missed shifts an odd number of cells away in both directions: 61 of 752 such queries (every
// 1.3 degrees) registered 90 or 180 degrees off or metres away, in both driving directions.
TEST(RegistrationTest, AQueryBesideAPlaceRegistersAtEveryHeadingEitherWay) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  int wrong = 0, total = 0;
  for (int i = 1; i < 8; ++i) {
    const Planar place{20.0 + 12 * i, 0, 0};
    const PointCloud p = Scan(scene, place.x, place.y, place.yaw, 100 + i);
    for (double base : {0.0, 180.0}) {
      for (double deg = base - 30; deg <= base + 30; deg += 3) {
        const Planar q{place.x + 1.0, 1.0, deg * kPi / 180};
        auto r = Register(Scan(scene, q.x, q.y, q.yaw, 7), p, RegistrationOptions{});
        ASSERT_TRUE(r.ok()) << r.status();
        const Planar t = Relative(place, q);
        ++total;
        if (AngleError(r->yaw, t.yaw) > 2 * kPi / 180 ||
            std::hypot(r->translation[0] - t.x, r->translation[1] - t.y) > 0.3) {
          ++wrong;
          ADD_FAILURE() << "place " << i << ", heading " << deg << " deg: yaw "
                        << r->yaw * 180 / kPi << " deg, translation (" << r->translation[0] << ", "
                        << r->translation[1] << ") against (" << t.x << ", " << t.y << "), fitness "
                        << r->fitness;
        }
      }
    }
  }
  EXPECT_EQ(wrong, 0) << "of " << total;
}

// Walls sampled on a lattice, seen again through a lattice offset by half a spacing (two
// visits never sample a wall at the same spots): point-to-point pulls each query point towards
// a lattice point up to half a spacing away along the wall, point-to-plane only across the
// wall, so it ends nearer the true pose. Three walls (two parallel, one across) and a few
// posts pin down x, y and yaw; the posts' points have no plane and pull as points.
TEST(RegistrationTest, PointToPlaneAlignsDifferentlySampledWallsBetter) {
  auto scene = [](float offset) {
    PointCloud c;
    const float step = 0.5f;
    for (float u = -20 + offset; u <= 20; u += step) {
      for (float z = 0.2f; z <= 3; z += 0.25f) {  // dense enough that edge rows are planar
        c.Add(u, 6, z);                           // a wall along x, to the left
        c.Add(u * 0.5f + 2, -7, z);               // a shorter one to the right
        c.Add(15, u * 0.3f, z);                   // a wall across, ahead
      }
    }
    for (float z = 0.2f; z <= 3; z += 0.3f) {  // posts
      c.Add(-5, 2, z), c.Add(4, -3, z), c.Add(-12, -4, z);
    }
    return c;
  };
  const PointCloud place = scene(0);
  const PointCloud seen = scene(0.25f);
  const double yaw = 0.35, tx = 1.2, ty = -0.7;
  PointCloud query;  // q = R^-1 (p - t)
  for (std::size_t i = 0; i < seen.size(); ++i) {
    const double px = seen.x(i) - tx, py = seen.y(i) - ty;
    query.Add(static_cast<float>(std::cos(yaw) * px + std::sin(yaw) * py),
              static_cast<float>(-std::sin(yaw) * px + std::cos(yaw) * py), seen.z(i));
  }
  RegistrationOptions point;
  point.voxel = 0.3f;  // every point of the lattice stays a query point
  RegistrationOptions plane = point;
  plane.fine_metric = RegistrationOptions::FineMetric::kPointToPlane;
  auto a = Register(query, place, point), b = Register(query, place, plane);
  ASSERT_TRUE(a.ok() && b.ok());
  auto error = [&](const RegistrationResult& r) {
    return std::hypot(r.translation[0] - tx, r.translation[1] - ty);
  };
  EXPECT_LT(error(*b), 0.05);
  EXPECT_LT(AngleError(b->yaw, yaw), 0.2 * kPi / 180);
  EXPECT_LT(error(*b), error(*a));
}

INSTANTIATE_TEST_SUITE_P(
    Headings, RevisitTest,
    ::testing::Values(Revisit{{40, 0, 0}, {41.5, 0.8, 0.1}},
                      Revisit{{40, 0, 0}, {42.5, -0.5, kPi}},  // driven the other way
                      Revisit{{60, 0, 0}, {58.0, 1.0, kPi / 2 + 0.3}},
                      Revisit{{160, 50, kPi / 2}, {160.5, 47.0, -kPi / 2 + 0.2}}));

// A corridor of two long, plain walls fits as well a few metres along it: the registration says
// so (ambiguity near 1), while a street with buildings and poles pins the pose down.
TEST(RegistrationTest, AmbiguityTellsACorridorFromADistinctPlace) {
  auto corridor = [](float offset) {
    PointCloud c;
    for (float x = -28; x <= 28; x += 0.3f)
      for (float y : {-4.f, 4.f})
        for (float z = 0; z <= 3; z += 0.3f) c.Add(x + offset, y, z);
    return c;
  };
  auto plain = Register(corridor(0.9f), corridor(0));
  ASSERT_TRUE(plain.ok()) << plain.status();
  EXPECT_GT(plain->fitness, 0.9);
  EXPECT_GT(plain->ambiguity, 0.95);
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  auto street = Register(Scan(scene, 41, 0.5, 1.0, 2), Scan(scene, 40, 0, 0, 1));
  ASSERT_TRUE(street.ok()) << street.status();
  EXPECT_GT(street->fitness, 0.6);
  EXPECT_LT(street->ambiguity, 0.8);
}

TEST(RegistrationTest, AnotherPlaceFitsFarWorseThanTheSamePlace) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const PointCloud place = Scan(scene, 40, 0, 0, 1);
  const PointCloud same = Scan(scene, 41, 0.5, 1.0, 2);
  const PointCloud other = Scan(scene, 120, 100, kPi, 3);
  auto right = Register(same, place);
  auto wrong = Register(other, place);
  ASSERT_TRUE(right.ok() && wrong.ok());
  EXPECT_GT(right->fitness, 0.6);
  EXPECT_LT(wrong->fitness, 0.5 * right->fitness) << wrong->fitness << " vs " << right->fitness;
}

// The overlap counted by hand: a query that saw one wall (x 5..15 m at y = 3, z 0..2, points
// every 0.25 m). The place holds that wall, a pole where the query looked (x 10, y 6: inside
// the wall's azimuth sectors and range, 3 m from the wall, so unexplained), a wall behind the
// sensor (y = -3: outside the query's sectors) and points beyond its reach (x 40): covered are
// the first wall and the pole, explained the wall alone.
TEST(RegistrationTest, OverlapCountsThePlacePointsWhereTheQueryLookedAndExplains) {
  PointCloud wall, place;
  int wall_points = 0;
  for (float x = 5; x <= 15.001f; x += 0.25f) {
    for (float z = 0; z <= 2.001f; z += 0.25f) {
      wall.Add(x, 3, z);
      place.Add(x, 3, z);
      ++wall_points;
      place.Add(x, -3, z);  // behind: another azimuth
    }
  }
  const int pole_points = 9;
  for (int i = 0; i < pole_points; ++i) place.Add(10, 6, 0.25f * i);
  for (float z = 0; z <= 2; z += 0.5f) place.Add(40, 3, z);  // beyond the query's range
  int covered = 0;
  const double overlap = internal::Overlap(wall, place, 0, {0, 0, 0}, &covered);
  // The wall's far end lies beyond the query's 95th-percentile range: those few place points
  // are not covered, on either side of the count.
  EXPECT_LE(covered, wall_points + pole_points);
  EXPECT_GE(covered, wall_points * 9 / 10 + pole_points);
  EXPECT_DOUBLE_EQ(overlap, static_cast<double>(covered - pole_points) / covered);
  // The same place moved by a known pose, with the pose given: the same count. Shifted by 2 m
  // instead (the wrong pose), the wall is no longer explained.
  PointCloud moved;
  const double yaw = 0.7, tx = 3, ty = -2;
  for (std::size_t i = 0; i < place.size(); ++i) {
    const float* p = place.point(i);
    moved.Add(static_cast<float>(std::cos(yaw) * p[0] - std::sin(yaw) * p[1] + tx),
              static_cast<float>(std::sin(yaw) * p[0] + std::cos(yaw) * p[1] + ty), p[2]);
  }
  int moved_covered = 0;
  EXPECT_NEAR(internal::Overlap(wall, moved, yaw, {tx, ty, 0}, &moved_covered), overlap, 1e-9);
  EXPECT_EQ(moved_covered, covered);
  EXPECT_LT(internal::Overlap(wall, place, 0, {0, 2, 0}, &covered), 0.2);
}

// A narrow view of a place against the whole place: fitness and overlap are both high; the
// same narrow view registered on another place may fit (its few points land near something),
// but explains little of what that place holds where it looked.
TEST(RegistrationTest, OverlapIsHighForTheSamePlaceSeenNarrowly) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const PointCloud place = Scan(scene, 40, 0, 0, 1);
  const PointCloud full = Scan(scene, 41, 0.5, 0.3, 2);
  PointCloud wedge;  // +-35 degrees of forward
  for (std::size_t i = 0; i < full.size(); ++i) {
    if (std::abs(std::atan2(full.y(i), full.x(i))) <= 35 * kPi / 180) wedge.AddFrom(full, i);
  }
  auto same = Register(wedge, place);
  ASSERT_TRUE(same.ok()) << same.status();
  EXPECT_GT(same->overlap, 0.7);
  EXPECT_GT(same->overlap_points, 30);
  auto whole = Register(full, place);
  ASSERT_TRUE(whole.ok());
  EXPECT_GT(whole->overlap, 0.7);
  auto other = Register(wedge, Scan(scene, 120, 100, kPi, 3));
  ASSERT_TRUE(other.ok());
  EXPECT_LT(other->overlap, same->overlap - 0.2) << other->overlap << " vs " << same->overlap;
}

// view_share is the query's own field of view: of 72 sectors of 5 degrees, all but the longest
// run without a point beyond 1 m; the place does not change it.
TEST(RegistrationTest, TheViewShareIsTheAzimuthTheQueryLookedInto) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const PointCloud place = Scan(scene, 40, 0, 0, 1);
  const PointCloud other = Scan(scene, 120, 100, kPi, 3);
  // Points 20 m out every 3 degrees (1 m apart: one per voxel) over [first, last] degrees.
  auto arc = [](PointCloud* c, int first, int last) {
    for (int a = first; a <= last; a += 3) {
      c->Add(static_cast<float>(20 * std::cos(a * kPi / 180)),
             static_cast<float>(20 * std::sin(a * kPi / 180)), static_cast<float>(a % 7) * 0.3f);
    }
  };
  PointCloud wedge;  // -29..31 (off the sectors' edges): sectors 30-42 of [-180, 180), 13 of 72
  arc(&wedge, -29, 31);
  for (const PointCloud* p : {&place, &other}) {
    auto r = Register(wedge, *p);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_DOUBLE_EQ(r->view_share, 13.0 / 72);
  }
  // Ahead and behind (151..211: sectors 66-71 and 0-6): two gaps of 23 sectors, so 49 of 72.
  PointCloud both = wedge;
  arc(&both, 151, 211);
  auto r = Register(both, place);
  ASSERT_TRUE(r.ok());
  EXPECT_DOUBLE_EQ(r->view_share, 49.0 / 72);
  // Points within 1 m of the sensor do not widen it.
  PointCloud near = wedge;
  for (int a = 0; a < 360; a += 30) {
    near.Add(0.8f * static_cast<float>(std::cos(a * kPi / 180)),
             0.8f * static_cast<float>(std::sin(a * kPi / 180)), 0.2f);
  }
  r = Register(near, place);
  ASSERT_TRUE(r.ok());
  EXPECT_DOUBLE_EQ(r->view_share, 13.0 / 72);
  // A whole scan of the street (empty along the road ahead: the longest gap 110 degrees), and a
  // 70-degree view of it.
  const PointCloud full = Scan(scene, 41, 0.5, 0.3, 2);
  r = Register(full, place);
  ASSERT_TRUE(r.ok());
  EXPECT_DOUBLE_EQ(r->view_share, 50.0 / 72);
  r = Register(CropToFieldOfView(full, 70), place);
  ASSERT_TRUE(r.ok());
  EXPECT_LE(r->view_share, 70.0 / 360 + 1e-9);
  EXPECT_GE(r->view_share, 60.0 / 360);
  // place_view_share is the same measure of the place's own cloud, whatever the query.
  for (const PointCloud* q : {&place, &full}) {
    for (const auto& [p, share] : std::vector<std::pair<const PointCloud*, double>>{
             {&wedge, 13.0 / 72}, {&both, 49.0 / 72}, {&near, 13.0 / 72}}) {
      r = Register(*q, *p);
      ASSERT_TRUE(r.ok()) << r.status();
      EXPECT_DOUBLE_EQ(r->place_view_share, share);
    }
  }
  r = Register(full, place);
  ASSERT_TRUE(r.ok());
  auto as_query = Register(place, other);
  ASSERT_TRUE(as_query.ok());
  EXPECT_DOUBLE_EQ(r->place_view_share, as_query->view_share);
  EXPECT_LT(r->place_view_share, 1);
}

TEST(RegistrationTest, RefusesTooFewPointsAndBadOptions) {
  PointCloud few;
  for (int i = 0; i < 5; ++i) few.Add(static_cast<float>(i), 0, 0);
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const PointCloud place = Scan(scene, 40, 0, 0, 1);
  auto r = Register(few, place);
  ASSERT_FALSE(r.ok());
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("query 5"));
  RegistrationOptions bad;
  bad.inlier_distance = 0;
  EXPECT_EQ(Register(place, place, bad).status().code(), absl::StatusCode::kInvalidArgument);
  for (float f : {-0.1f, 1.5f, std::numeric_limits<float>::quiet_NaN()}) {
    RegistrationOptions o;
    o.fine_min_coarse_fitness = f;
    EXPECT_EQ(Register(place, place, o).status().code(), absl::StatusCode::kInvalidArgument) << f;
    RegistrationOptions planarity = PointToPlane(), radius = PointToPlane();
    planarity.min_planarity = f;
    radius.normal_radius = f > 1 ? -f : f;  // -0.1, -1.5, NaN
    EXPECT_EQ(Register(place, place, planarity).status().code(), absl::StatusCode::kInvalidArgument)
        << f;
    EXPECT_EQ(Register(place, place, radius).status().code(), absl::StatusCode::kInvalidArgument)
        << f;
  }
  for (int iterations : {0, -3}) {
    RegistrationOptions coarse, fine;
    coarse.coarse_iterations = iterations;
    fine.iterations_per_stage = iterations;
    EXPECT_EQ(Register(place, place, coarse).status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_EQ(Register(place, place, fine).status().code(), absl::StatusCode::kInvalidArgument);
  }
}

// The polar grid's arctangent agrees with std::atan2 within 1e-7 rad everywhere, including the
// axes, the octant boundaries, signed zeros and the cut at +-pi.
TEST(RegistrationTest, FastAtan2AgreesWithTheLibraryWithin1e7) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-50, 50);
  double worst = 0;
  for (int i = 0; i < 200000; ++i) {
    const double x = u(rng), y = u(rng);
    worst = std::max(worst, std::abs(internal::FastAtan2(y, x) - std::atan2(y, x)));
  }
  for (double x : {-3.0, -1.0, -0.0, 0.0, 1.0, 3.0}) {
    for (double y : {-3.0, -1.0, -0.0, 0.0, 1.0, 3.0}) {
      if (x == 0 && y == 0) continue;
      worst = std::max(worst, std::abs(internal::FastAtan2(y, x) - std::atan2(y, x)));
    }
  }
  EXPECT_LT(worst, 1e-7);
  EXPECT_EQ(internal::FastAtan2(0.0, -1.0), std::atan2(0.0, -1.0));    // +pi
  EXPECT_EQ(internal::FastAtan2(-0.0, -1.0), std::atan2(-0.0, -1.0));  // -pi
  EXPECT_EQ(internal::FastAtan2(0.0, 0.0), 0.0);
}

// The translation search counts a whole lattice of shifts at once. Those counts must be the
// ones of a lookup per shift, and both the ones computed here from first principles: the query
// points, turned, whose cell (1 m, the grid from -40 to 40 m) after the shift is a cell with a
// place point. Query sizes take each counter width (8, 16 and 32 bits); points lie beyond the
// grid too, and the lattices reach the edge of the search, in 1, 2 and more 16-cell blocks.
TEST(RegistrationTest, TheLatticeOfShiftsCountsWhatEachShiftCounts) {
  std::mt19937 rng(11);
  std::uniform_real_distribution<float> place_xy(-42, 42), query_xy(-60, 60), z(0, 3);
  PointCloud place;
  for (int i = 0; i < 2500; ++i) place.Add(place_xy(rng), place_xy(rng), z(rng));
  struct Case {
    float shift_search;
    int x0, y0, count, step;
  };
  // Reach: shift_search / 1 m + 3 cells (13, or 33).
  const Case cases[] = {{10, -10, -10, 11, 2}, {10, -12, -8, 5, 1}, {10, -13, -13, 27, 1},
                        {10, -13, -13, 14, 2}, {10, 4, -3, 1, 1},   {30, -33, -33, 67, 1},
                        {30, -32, -30, 21, 3}};
  for (const std::size_t n : {100u, 300u, 70000u}) {
    PointCloud query;
    for (std::size_t i = 0; i < n; ++i) query.Add(query_xy(rng), query_xy(rng), z(rng));
    for (const Case& c : cases) {
      if (n > 1000 && c.count > 14) continue;  // time: a reference count per point and shift
      RegistrationOptions options;
      options.shift_search = c.shift_search;
      const float extent = options.max_range + options.shift_search;
      const int size = static_cast<int>(std::ceil(2 * extent));
      std::vector<uint8_t> occupied(static_cast<std::size_t>(size) * size, 0);
      for (std::size_t i = 0; i < place.size(); ++i) {
        const double cx = std::floor((place.x(i) + extent) / 1.0);
        const double cy = std::floor((place.y(i) + extent) / 1.0);
        if (cx >= 0 && cy >= 0 && cx < size && cy < size)
          occupied[static_cast<std::size_t>(cy) * size + static_cast<std::size_t>(cx)] = 1;
      }
      auto prepared = PreparedPlace::Prepare(place, options);
      ASSERT_TRUE(prepared.ok()) << prepared.status();
      for (const double yaw : {0.0, 0.7, -2.9}) {
        std::vector<int> expected;
        const double co = std::cos(yaw), si = std::sin(yaw);
        for (int iy = 0; iy < c.count; ++iy) {
          for (int ix = 0; ix < c.count; ++ix) {
            int hits = 0;
            for (std::size_t i = 0; i < query.size(); ++i) {
              const double x = co * query.x(i) - si * query.y(i) + 0.0;
              const double y = si * query.x(i) + co * query.y(i) + 0.0;
              const double cx = std::floor((x + extent) / 1.0) + c.x0 + ix * c.step;
              const double cy = std::floor((y + extent) / 1.0) + c.y0 + iy * c.step;
              if (cx >= 0 && cy >= 0 && cx < size && cy < size)
                hits +=
                    occupied[static_cast<std::size_t>(cy) * size + static_cast<std::size_t>(cx)];
            }
            expected.push_back(hits);
          }
        }
        const std::string where = absl::StrCat(n, " points, yaw ", yaw, ", lattice at (", c.x0,
                                               ", ", c.y0, ") ", c.count, " x step ", c.step);
        EXPECT_EQ(internal::ShiftCounts(query, *prepared, yaw, c.x0, c.y0, c.count, c.step, true),
                  expected)
            << where;
        EXPECT_EQ(internal::ShiftCounts(query, *prepared, yaw, c.x0, c.y0, c.count, c.step, false),
                  expected)
            << where;
        EXPECT_GT(*std::max_element(expected.begin(), expected.end()), 0) << where;
      }
    }
  }
}

// The fine stages are left out for a candidate whose coarse alignment is hopeless, and only
// for it: a revisit gets exactly the pose and fitness of a registration that always runs them.
TEST(RegistrationTest, AHopelessCandidateSkipsTheFineStagesAndARevisitDoesNot) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const PointCloud place = Scan(scene, 40, 0, 0, 1);
  const PointCloud same = Scan(scene, 41, 0.5, 1.0, 2);
  RegistrationOptions always;
  always.fine_min_coarse_fitness = 0;
  auto right = Register(same, place), right_always = Register(same, place, always);
  ASSERT_TRUE(right.ok() && right_always.ok());
  EXPECT_EQ(right->translation, right_always->translation);
  EXPECT_EQ(right->yaw, right_always->yaw);
  EXPECT_EQ(right->fitness, right_always->fitness);
  EXPECT_EQ(right->iterations, right_always->iterations);
  // A wall of noise has no coarse fit: its fine stages are left out on defaults.
  PointCloud noise;
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-25, 25), h(0, 3);
  for (int i = 0; i < 3000; ++i) noise.Add(u(rng), u(rng), h(rng));
  auto wrong = Register(noise, place), wrong_always = Register(noise, place, always);
  ASSERT_TRUE(wrong.ok() && wrong_always.ok());
  EXPECT_LT(wrong->iterations, wrong_always->iterations);
  // Its fitness is still measured, at the coarse pose with the fine points.
  EXPECT_LT(wrong->fitness, 0.5);
  EXPECT_LT(wrong_always->fitness, 0.5);
}

// The runner-up coarse start (facing more than a quarter turn from the best, within
// fine_runner_up_margin of its coarse fitness) goes through the fine stages too and the
// better fine fitness wins: never a worse fit than the best start's alone. A corridor between
// two walls is its own half-turned image but for a few poles, so there the runner-up runs.
// (Which pose is right is too ambiguous there to count; the real-data test below counts the
// reverse revisits of 00 it gets right.)
TEST(RegistrationTest, TheRunnerUpStartNeverLowersTheFitness) {
  // The corridor in world coordinates: walls at y = +-5 m, 3 m high, and five poles.
  std::vector<std::array<float, 3>> world;
  for (float x = -30; x <= 30; x += 0.3f) {
    for (float z = 0; z <= 3; z += 0.5f) {
      world.push_back({x, 5, z});
      world.push_back({x, -5, z});
    }
  }
  for (const auto& [px, py] :
       std::vector<std::pair<float, float>>{{7, 3}, {-12, -2}, {15, -4}, {-4, 4}, {20, 1.5f}}) {
    for (float z = 0; z <= 3; z += 0.2f) world.push_back({px, py, z});
  }
  // What a sensor at (x, y) facing `yaw` sees, within 25 m.
  auto view = [&](double x, double y, double yaw) {
    PointCloud c;
    const double co = std::cos(yaw), si = std::sin(yaw);
    for (const auto& p : world) {
      const double dx = p[0] - x, dy = p[1] - y;
      if (dx * dx + dy * dy > 25.0 * 25.0) continue;
      c.Add(static_cast<float>(co * dx + si * dy), static_cast<float>(-si * dx + co * dy), p[2]);
    }
    return c;
  };
  const PointCloud place = view(0, 0, 0);
  RegistrationOptions off;
  off.fine_runner_up_margin = -1;
  int pairs = 0, ran = 0;
  for (double ahead : {-6.0, -3.0, 0.0, 3.0, 6.0}) {
    for (double side : {-1.0, 1.0}) {
      for (double yaw : {kPi, kPi - 0.3, 0.2}) {
        const PointCloud query = view(ahead, side, yaw);
        auto on = Register(query, place), without = Register(query, place, off);
        ASSERT_TRUE(on.ok() && without.ok());
        ++pairs;
        EXPECT_GE(on->fitness, without->fitness) << ahead << ", " << side << ", " << yaw;
        EXPECT_GE(on->iterations, without->iterations);
        ran += on->iterations > without->iterations;
      }
    }
  }
  EXPECT_GT(ran, 0);
}

TEST(GeometryTest, RoundTripsWithinTheQuantumAndStaysUnder24KB) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-80.f, 80.f);
  PointCloud big;
  for (int i = 0; i < 100000; ++i) big.Add(u(rng), u(rng), u(rng) / 10);
  const PointCloud g = MakeGeometry(big);
  EXPECT_EQ(g.size(), kMaxGeometryPoints);
  const std::string bytes = EncodeGeometry(g);
  EXPECT_EQ(bytes.size(), 12 + 6 * kMaxGeometryPoints);
  EXPECT_LE(bytes.size(), 24u * 1024);
  auto back = DecodeGeometry(bytes, "geometry");
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_EQ(back->size(), g.size());
  for (std::size_t k = 0; k < g.xyz().size(); ++k) {
    ASSERT_NEAR(back->xyz()[k], g.xyz()[k], kGeometryQuantum / 2 + 1e-4f);
  }
  // Order-independent: the same points in another order give the same bytes.
  PointCloud reversed;
  for (std::size_t i = big.size(); i-- > 0;) reversed.AddFrom(big, i);
  EXPECT_EQ(EncodeGeometry(MakeGeometry(reversed)), bytes);
}

TEST(GeometryTest, DropsPointsOutsideTheInt16Range) {
  PointCloud c;
  c.Add(1, 2, 3);
  c.Add(400, 0, 0);  // beyond 327.67 m
  c.Add(-5, -6, -7);
  auto back = DecodeGeometry(EncodeGeometry(c), "g");
  ASSERT_TRUE(back.ok());
  ASSERT_EQ(back->size(), 2u);
  EXPECT_FLOAT_EQ(back->x(1), -5.f);
}

TEST(GeometryTest, RefusesDamagedBytesNamingWhatIsWrong) {
  PointCloud c;
  for (int i = 0; i < 20; ++i) c.Add(static_cast<float>(i), 0, 0);
  const std::string good = EncodeGeometry(c);
  EXPECT_THAT(std::string(DecodeGeometry("", "place 7").status().message()),
              HasSubstr("place 7: not an HPG1 or HPG2 geometry"));
  std::string magic = good;
  magic[0] = 'X';
  EXPECT_EQ(DecodeGeometry(magic, "g").status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(DecodeGeometry(good.substr(0, good.size() - 1), "g").status().message()),
              HasSubstr("131 bytes for 20 points; expected 132"));
  std::string count = good;
  count[4] = '\xff';
  count[5] = '\xff';
  EXPECT_THAT(std::string(DecodeGeometry(count, "g").status().message()),
              HasSubstr("at most 4000"));
  std::string quantum = good;
  const float nan = std::nanf("");
  std::memcpy(quantum.data() + 8, &nan, 4);
  EXPECT_THAT(std::string(DecodeGeometry(quantum, "g").status().message()), HasSubstr("quantum"));
}

TEST(GeometryTest, DenormalizeInvertsTheSensorScaling) {
  PointCloud metric;
  metric.Add(10, -5, 1);
  metric.Add(-20, 3, -1.5f);
  const PointCloud input = NormalizeAboutSensor(metric, 24.9f);
  Normalization d;
  d.scale = 24.9;
  const PointCloud back = Denormalize(input, d);
  for (std::size_t k = 0; k < 6; ++k) EXPECT_NEAR(back.xyz()[k], metric.xyz()[k], 1e-4);
  // PointNetVLAD's normalisation, as Preprocess reports it, inverts the same way.
  PreprocessOptions o;
  o.num_points = 0;
  o.min_input_points = 1;
  o.min_points_after = 1;
  Normalization applied;
  PointCloud kept;
  auto pnv = Preprocess(metric, o, &kept, &applied);
  ASSERT_TRUE(pnv.ok()) << pnv.status();
  EXPECT_EQ(kept, metric);
  const PointCloud back_pnv = Denormalize(*pnv, applied);
  for (std::size_t k = 0; k < 6; ++k) EXPECT_NEAR(back_pnv.xyz()[k], metric.xyz()[k], 1e-4);
}

}  // namespace
}  // namespace hitpr::pointcloud

namespace hitpr::pointcloud {
namespace {

// A dataset pose as a rigid transform.
Eigen::Isometry3d ToIsometry(const Pose& p) {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() =
      Eigen::Quaterniond(p.orientation[0], p.orientation[1], p.orientation[2], p.orientation[3])
          .toRotationMatrix();
  t.translation() = Eigen::Vector3d(p.position[0], p.position[1], p.position[2]);
  return t;
}

// Real revisits of kitti-bev 06 (the frames from 800 on drive the loop again): every pair's
// relative pose, from geometry made as client and server make it, lies within 0.5 m and 2
// degrees of the ground truth; frames 200 m apart do not fit.
// kitti-bev frames of one sequence as the client sends them (bev-disc model input, back in
// metres) and their ground-truth poses.
struct RealSequence {
  Dataset ds;
  PreprocessOptions options;
  PointCloud Geometry(int i) const {
    auto cloud = ReadFrame(ds, ds.frames[i]);
    EXPECT_TRUE(cloud.ok());
    Normalization n;
    auto input = Preprocess(*cloud, options, nullptr, &n);
    EXPECT_TRUE(input.ok());
    return MakeGeometry(Denormalize(*input, n));
  }
  Eigen::Isometry3d PoseOf(int i) const { return ToIsometry(*ds.frames[i].pose); }
  int size() const { return static_cast<int>(ds.frames.size()); }
};
std::optional<RealSequence> OpenReal(const std::string& data, const std::string& seq) {
  auto ds = OpenDataset(DatasetFormat::kKittiBev, data + "/kitti-bev/" + seq);
  EXPECT_TRUE(ds.ok()) << ds.status();
  auto options = PipelineForInput("bev-disc", CloudFormat::kBevPng);
  EXPECT_TRUE(options.ok());
  if (!ds.ok() || !options.ok()) return std::nullopt;
  return RealSequence{std::move(*ds), *options};
}
double YawOf(const Eigen::Isometry3d& t) { return std::atan2(t.linear()(1, 0), t.linear()(0, 0)); }

// KITTI's own ground truth of the sequence as LiDAR poses (kitti-scans: camera-0 poses and the
// velodyne-to-camera Tr of the recording day). The kitti-bev pose.txt is not the LiDAR's pose:
// a reverse revisit's relative pose from it is off by about 2 m, twice a lever arm of about
// 0.9 m (docs/verification.md, "Ground truth"); it still decides which frames are
// revisits, as the KITTI revisit protocol does.
std::vector<Eigen::Isometry3d> KittiLidarPoses(const std::string& data, const std::string& seq) {
  auto poses = ReadKittiLidarPoses(data + "/kitti-scans/sequences/" + seq + "/poses.txt",
                                   data + "/kitti-scans/velo_to_cam_Tr.txt", seq + " ");
  EXPECT_TRUE(poses.ok()) << poses.status();
  std::vector<Eigen::Isometry3d> out;
  if (!poses.ok()) return out;
  for (const Pose& p : *poses) out.push_back(ToIsometry(p));
  return out;
}

TEST(RegistrationRealDataTest, KittiBevRevisitsOf06RegisterToTheirGroundTruth) {
  HITPR_REQUIRE_SHARED_DATA(data);
  auto seq = OpenReal(data, "06");
  ASSERT_TRUE(seq);
  auto geometry = [&](int i) { return seq->Geometry(i); };
  auto pose = [&](int i) { return seq->PoseOf(i); };
  int pairs = 0, good = 0;
  for (int q = 800; q < seq->size(); q += 20) {
    int nearest = -1;
    double best = 3.0;
    for (int j = 0; j + 100 <= q; ++j) {
      const double d = (pose(j).translation() - pose(q).translation()).head<2>().norm();
      if (d < best) best = d, nearest = j;
    }
    if (nearest < 0) continue;
    ++pairs;
    auto r = Register(geometry(q), geometry(nearest));
    ASSERT_TRUE(r.ok());
    const Eigen::Isometry3d truth = pose(nearest).inverse() * pose(q);
    const double t_err =
        (Eigen::Vector2d(r->translation[0], r->translation[1]) - truth.translation().head<2>())
            .norm();
    const double yaw_err = std::abs(std::remainder(r->yaw - YawOf(truth), 2 * kPi));
    good += t_err < 0.5 && yaw_err < 2 * kPi / 180 && r->fitness > 0.78;
  }
  EXPECT_GE(pairs, 8);
  EXPECT_GE(good, pairs - 1);
  auto far = Register(geometry(400), geometry(0));
  ASSERT_TRUE(far.ok());
  EXPECT_LT(far->fitness, 0.5);
}

// Streets of 00 driven the other way (the nearest frame at least 100 frames earlier, within 10 m,
// faces more than 90 degrees away): the orientation histograms' headings register more of them
// within 2 m and 5 degrees of KITTI's ground truth than the polar grid's alone, whose every
// cell moves with the sensor; and the runner-up start's fine stages more than the best coarse
// start's alone (the half-turned start often fits the street better at the coarse distances).
TEST(RegistrationRealDataTest, ReverseRevisitsOf00NeedTheOrientationHistograms) {
  HITPR_REQUIRE_SHARED_DATA(data);
  auto seq = OpenReal(data, "00");
  ASSERT_TRUE(seq);
  std::vector<Eigen::Isometry3d> poses;
  for (int i = 0; i < seq->size(); ++i) poses.push_back(seq->PoseOf(i));
  const std::vector<Eigen::Isometry3d> lidar = KittiLidarPoses(data, "00");
  ASSERT_EQ(lidar.size(), poses.size());
  RegistrationOptions without, best_start_only;
  without.orientation_hypotheses = 0;
  best_start_only.fine_runner_up_margin = -1;
  int pairs = 0, with_ok = 0, without_ok = 0, best_start_only_ok = 0;
  for (int q = 100; q < seq->size(); ++q) {
    int nearest = -1;
    double best = 10.0;
    for (int j = 0; j + 100 <= q; ++j) {
      const double d = (poses[j].translation() - poses[q].translation()).head<2>().norm();
      if (d < best) best = d, nearest = j;
    }
    if (nearest < 0) continue;
    if (std::abs(YawOf(poses[nearest].inverse() * poses[q])) <= kPi / 2) continue;
    const Eigen::Isometry3d truth = lidar[nearest].inverse() * lidar[q];
    ++pairs;
    const PointCloud query = seq->Geometry(q), place = seq->Geometry(nearest);
    auto success = [&](const RegistrationOptions& o) {
      auto r = Register(query, place, o);
      EXPECT_TRUE(r.ok()) << r.status();
      return r.ok() &&
             (Eigen::Vector2d(r->translation[0], r->translation[1]) - truth.translation().head<2>())
                     .norm() < 2.0 &&
             std::abs(std::remainder(r->yaw - YawOf(truth), 2 * kPi)) < 5 * kPi / 180;
    };
    with_ok += success(RegistrationOptions{});
    without_ok += success(without);
    best_start_only_ok += success(best_start_only);
  }
  EXPECT_GE(pairs, 20);
  EXPECT_GT(with_ok, without_ok + pairs / 10);
  EXPECT_GT(with_ok, best_start_only_ok);
}

}  // namespace
}  // namespace hitpr::pointcloud
