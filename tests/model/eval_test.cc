#include <gtest/gtest.h>

#include <cmath>

#include "common/point_cloud.h"
#include "model/eval/kitti_revisit.h"

namespace hitpr::model::eval {
namespace {

// A hand-made drive: frames 0..9 every 20 m along x, then frames 10..14 revisit the places of
// frames 0..4 (1 m away), so each revisit has exactly one true match. exclude = 5.
TEST(RevisitTest, HandMadeCase) {
  std::vector<std::array<double, 3>> pos;
  for (int i = 0; i < 10; ++i) pos.push_back({20.0 * i, 0, 0});
  for (int i = 0; i < 5; ++i) pos.push_back({20.0 * i + 1, 0, 0});  // revisits of 0..4
  // 1-d descriptors: revisits 10, 11, 12 look like their place; 13 looks like frame 7; 14 like 9.
  std::vector<float> d(15);
  for (int i = 0; i < 10; ++i) d[i] = static_cast<float>(i);
  d[10] = 0.1f;
  d[11] = 1.1f;
  d[12] = 2.1f;
  d[13] = 7.f;   // database 0..8; ranks 7, 6, 8, 5, 4, 3: its place (3) comes 6th
  d[14] = 8.9f;  // database 0..9; ranks 9, 8, 7, 6, 5, 4: its place (4) comes 6th
  RevisitOptions o;
  o.exclude = 5;
  o.max_n = 6;
  RevisitResult r = EvaluateRevisit(pos, d, 1, o);
  EXPECT_EQ(r.frames, 15);
  // Queries: frames 10..14 (frames 5..9 have no earlier frame within 10 m).
  EXPECT_EQ(r.queries, 5);
  EXPECT_DOUBLE_EQ(r.recall_at[0], 3.0 / 5);
  EXPECT_DOUBLE_EQ(r.recall_at[4], 3.0 / 5);
  EXPECT_DOUBLE_EQ(r.recall_at[5], 5.0 / 5);
  EXPECT_EQ(r.one_percent_n, 1);
  EXPECT_DOUBLE_EQ(r.recall_one_percent, 3.0 / 5);
}

// Query-time rotation: each query has two descriptor copies; the best copy decides. Frame 3
// revisits frame 0, and only its second copy looks like it.
TEST(RevisitTest, QueryCopiesKeepTheBestDistance) {
  std::vector<std::array<double, 3>> pos = {{0, 0, 0}, {20, 0, 0}, {40, 0, 0}, {1, 0, 0}};
  const std::vector<float> db = {0.f, 5.f, 9.f, 4.f};
  std::vector<float> q;
  for (float v : db) {  // copy 0 = database descriptor
    q.push_back(v);
    q.push_back(v);
  }
  q[3 * 2 + 1] = 0.2f;  // frame 3, copy 1: near frame 0
  RevisitOptions o;
  o.exclude = 2;  // the database of frame 3 is frames 0 and 1
  o.max_n = 2;
  RevisitResult one = EvaluateRevisit(pos, db, db, 1, o, 1);
  EXPECT_EQ(one.queries, 1);
  EXPECT_DOUBLE_EQ(one.recall_at[0], 0.0);  // 4 is nearest to frame 1 (5)
  RevisitResult two = EvaluateRevisit(pos, q, db, 1, o, 2);
  EXPECT_DOUBLE_EQ(two.recall_at[0], 1.0);
}

// Reverse revisits: the hand-made drive's revisits 10, 12 and 14 face the other way; only they
// are queries, and the recall is theirs (10 and 12 are found, 14 comes 6th).
TEST(RevisitTest, ReverseOnlyKeepsTheQueriesFacingTheOtherWay) {
  std::vector<std::array<double, 3>> pos;
  for (int i = 0; i < 10; ++i) pos.push_back({20.0 * i, 0, 0});
  for (int i = 0; i < 5; ++i) pos.push_back({20.0 * i + 1, 0, 0});
  std::vector<float> d(15);
  for (int i = 0; i < 10; ++i) d[i] = static_cast<float>(i);
  d[10] = 0.1f;
  d[11] = 1.1f;
  d[12] = 2.1f;
  d[13] = 7.f;
  d[14] = 8.9f;
  RevisitOptions o;
  o.exclude = 5;
  o.max_n = 6;
  for (int i = 0; i < 15; ++i) {
    // Headings: along +x, the revisits 10, 12, 14 turned by 180 deg, 11 by 80 deg (not reverse).
    const double yaw = i == 10 || i == 12 || i == 14 ? M_PI : i == 11 ? 80 * M_PI / 180 : 0.0;
    o.reverse_orientations.push_back({std::cos(yaw / 2), 0, 0, std::sin(yaw / 2)});
  }
  RevisitResult r = EvaluateRevisit(pos, d, 1, o);
  EXPECT_EQ(r.queries, 3);
  EXPECT_DOUBLE_EQ(r.recall_at[0], 2.0 / 3);
  EXPECT_DOUBLE_EQ(r.recall_at[5], 3.0 / 3);
}

TEST(RevisitTest, DatabaseExcludesRecentFrames) {
  // Standing still: every frame is within 10 m of every other, but only frames at least
  // `exclude` earlier count, so the first `exclude` frames are no queries.
  std::vector<std::array<double, 3>> pos(250, {0, 0, 0});
  std::vector<float> d(250, 1.f);
  RevisitResult r = EvaluateRevisit(pos, d, 1, RevisitOptions{});
  EXPECT_EQ(r.queries, 150);
  EXPECT_DOUBLE_EQ(r.recall_at[0], 1.0);
  EXPECT_EQ(r.one_percent_n, 3);  // round(250 / 100)
}

}  // namespace
}  // namespace hitpr::model::eval

#include "model/eval/scan_context.h"

namespace hitpr::model::eval {
namespace {

// The BEVPlace split: a fixed database (frames 0..4 here), queries only from database + 200
// on, a true match within 5 m, recall@1% over the database size.
TEST(RevisitTest, BevPlaceSplit) {
  std::vector<std::array<double, 3>> pos;
  std::vector<float> d;
  for (int i = 0; i < 5; ++i) {  // database: every 100 m
    pos.push_back({100.0 * i, 0, 0});
    d.push_back(static_cast<float>(i));
  }
  for (int i = 5; i < 205; ++i) {  // the gap: revisits of the database, but never queries
    pos.push_back({0.0, 0, 0});
    d.push_back(0.f);
  }
  // Queries: 205 and 206 revisit places 1 and 2 within 5 m (206 looks like place 3); 207 is
  // 6 m from place 4 (no true match: not a query); 208 revisits place 0 4 m away.
  const double qx[] = {101, 202, 406, 4};
  const float qd[] = {1.f, 3.f, 4.f, 0.f};
  for (int i = 0; i < 4; ++i) {
    pos.push_back({qx[i], 0, 0});
    d.push_back(qd[i]);
  }
  RevisitOptions o = BevPlaceProtocol(5);
  EXPECT_EQ(o.radius, 5.0);
  EXPECT_EQ(DatabaseSize(o, 204), 0);
  EXPECT_EQ(DatabaseSize(o, 205), 5);
  o.max_n = 2;
  RevisitResult r = EvaluateRevisit(pos, d, 1, o);
  EXPECT_EQ(r.queries, 3);        // 205, 206, 208; the gap frames and 207 are not queries
  EXPECT_EQ(r.one_percent_n, 1);  // 1 % of 5 database frames, at least 1
  EXPECT_NEAR(r.recall_at[0], 2.0 / 3, 1e-12);
  EXPECT_NEAR(r.recall_at[1], 1.0, 1e-12);  // 206: place 3 first, then its place 2
  EXPECT_EQ(BevPlaceDatabaseFrames("00"), 3000);
  EXPECT_EQ(BevPlaceDatabaseFrames("02"), 3400);
  EXPECT_EQ(BevPlaceDatabaseFrames("06"), 600);
  EXPECT_EQ(BevPlaceDatabaseFrames("07"), 0);
}

// F1max by hand: five queries (exclude = 2), their top-1 and its descriptor distance.
TEST(F1MaxTest, HandMadeCase) {
  // Frames 0..2 at 0, 100, 200 m; queries 3..7.
  std::vector<std::array<double, 3>> pos = {{0, 0, 0},   {100, 0, 0}, {200, 0, 0}, {1, 0, 0},
                                            {101, 0, 0}, {150, 0, 0}, {210, 0, 0}, {500, 0, 0}};
  // 3: revisit of 0, top-1 0 (TP) at 0.1; 4: revisit of 1, top-1 2 (100 m, FP) at 0.2;
  // 5: no revisit (50 m from 1), top-1 1 (50 m: FP) at 0.3; 6: 10 m from 2 (no revisit, top-1 2
  // between 3 and 20 m: neither) at 0.4; 7: no revisit, top-1 0 (FP) at 0.5.
  std::vector<std::pair<int, double>> top1 = {{-1, 0},  {-1, 0},  {-1, 0},  {0, 0.1},
                                              {2, 0.2}, {1, 0.3}, {2, 0.4}, {0, 0.5}};
  F1Options o;
  o.exclude = 2;
  F1Result r = EvaluateF1Max(pos, top1, o);
  // Frame 2's database is frame 0 only (2 - exclude = 0): it has no true revisit, and its
  // top-1 of -1 keeps it out.
  EXPECT_EQ(r.queries, 5);
  EXPECT_EQ(r.revisits, 2);  // 3 and 4
  ASSERT_EQ(r.curve.size(), 5u);
  // t = 0.1: TP 1, FP 0, FN 1 (query 4 undetected): P 1, R 0.5, F1 2/3.
  EXPECT_NEAR(r.curve[0].precision, 1.0, 1e-12);
  EXPECT_NEAR(r.curve[0].recall, 0.5, 1e-12);
  // t = 0.2: TP 1, FP 1, FN 0 (4 detected, wrong): P 0.5, R 1, F1 2/3.
  EXPECT_NEAR(r.curve[1].precision, 0.5, 1e-12);
  EXPECT_NEAR(r.curve[1].recall, 1.0, 1e-12);
  // t = 0.5: TP 1, FP 3: P 0.25, R 1.
  EXPECT_NEAR(r.curve[4].precision, 0.25, 1e-12);
  EXPECT_NEAR(r.f1max, 2.0 / 3, 1e-12);
  EXPECT_NEAR(r.threshold, 0.1, 1e-12);  // the first threshold that reaches it
  // Top1ByDescriptor: 1-d descriptors, nearest among frames <= q - exclude.
  std::vector<float> d = {0.f, 10.f, 20.f, 0.5f, 19.f};
  auto t = Top1ByDescriptor(d, d, 1, 2);
  EXPECT_EQ(t[1].first, -1);
  EXPECT_EQ(t[3].first, 0);
  EXPECT_NEAR(t[3].second, 0.25, 1e-6);
  EXPECT_EQ(t[4].first, 2);
  EXPECT_NEAR(t[4].second, 1.0, 1e-6);
}

TEST(ScanContextTest, BinsAndRotationInvariantDistance) {
  PointCloud c;
  c.Add(1.0f, 0.1f, 2.0f);    // ring 0, sector just past pi -> 30
  c.Add(1.0f, 0.1f, 1.0f);    // same bin, lower: max kept
  c.Add(-20.f, 0.01f, 0.5f);  // ring 13, sector 59
  c.Add(40.f, 0, 3.f);        // beyond 30 m: dropped
  ScanContext sc = MakeScanContext(c);
  EXPECT_FLOAT_EQ(sc.bins[0 * 60 + 30], 2.f);
  EXPECT_FLOAT_EQ(sc.bins[13 * 60 + 59], 0.5f);
  float total = 0;
  for (float v : sc.bins) total += v;
  EXPECT_FLOAT_EQ(total, 2.5f);
  // A cloud rotated by exactly 6 sectors (36 degrees) has distance 0 to the original.
  PointCloud a, b;
  for (int i = 0; i < 200; ++i) {
    const double r = 2 + (i * 7 % 25), th = (i * 0.37);
    const double th2 = th + 2 * M_PI * 6 / 60;
    a.Add(r * std::cos(th), r * std::sin(th), 0.1f * (i % 13));
    b.Add(r * std::cos(th2), r * std::sin(th2), 0.1f * (i % 13));
  }
  EXPECT_NEAR(ScanContextDistance(MakeScanContext(a), MakeScanContext(b)), 0.0, 0.05);
  PointCloud other;
  for (int i = 0; i < 200; ++i) other.Add((i % 17) - 8.f, (i % 5) * 3.f, 0.3f * (i % 7));
  EXPECT_GT(ScanContextDistance(MakeScanContext(a), MakeScanContext(other)), 0.2);
}

}  // namespace
}  // namespace hitpr::model::eval

#include <cstring>

#include "common/npy.h"

namespace hitpr::model::eval {
namespace {

TEST(NpyTest, HeaderAndDataLayout) {
  const std::string npy = EncodeNpy({1.f, 2.f, 3.f, 4.f, 5.f, 6.f}, 3, 2);
  ASSERT_EQ(npy.substr(0, 6), "\x93NUMPY");
  EXPECT_EQ(npy[6], '\x01');
  uint16_t len;
  std::memcpy(&len, npy.data() + 8, 2);
  EXPECT_EQ((10 + len) % 64, 0);
  const std::string header = npy.substr(10, len);
  EXPECT_NE(header.find("'descr': '<f4'"), std::string::npos);
  EXPECT_NE(header.find("'shape': (3, 2)"), std::string::npos);
  EXPECT_EQ(header.back(), '\n');
  ASSERT_EQ(npy.size(), 10u + len + 24u);
  float last;
  std::memcpy(&last, npy.data() + npy.size() - 4, 4);
  EXPECT_EQ(last, 6.f);
}

TEST(NpyTest, DecodeRoundTripsAndRefusesOtherForms) {
  const std::string npy = EncodeNpy({1.f, 2.f, 3.f, 4.f, 5.f, 6.f}, 3, 2);
  auto m = DecodeNpy(npy, "d.npy");
  ASSERT_TRUE(m.ok()) << m.status();
  EXPECT_EQ(m->rows, 3);
  EXPECT_EQ(m->cols, 2);
  EXPECT_EQ(m->values, (std::vector<float>{1.f, 2.f, 3.f, 4.f, 5.f, 6.f}));
  auto expect_error = [](const std::string& bytes, const std::string& field) {
    auto r = DecodeNpy(bytes, "d.npy");
    ASSERT_FALSE(r.ok()) << field;
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(r.status().message().find("d.npy: "), std::string::npos);
    EXPECT_NE(r.status().message().find(field), std::string::npos) << r.status().message();
  };
  expect_error("hello", "magic");
  expect_error(npy.substr(0, npy.size() - 1), "data bytes");
  expect_error(npy + "xxxx", "data bytes");
  // The file with its first `from` replaced by `to`.
  auto with = [&](const std::string& from, const std::string& to) {
    std::string s = npy;
    return s.replace(s.find(from), from.size(), to);
  };
  expect_error(with("<f4", "<f8"), "descr");
  expect_error(with("False", "True "), "fortran_order");
  expect_error(with("(3, 2)", "(3,  )"), "shape");
  expect_error(with("(3, 2)", "(9999999999, 2)"), "out of range");
  std::string v2 = npy;
  v2[6] = 2;
  expect_error(v2, "version");
}

}  // namespace
}  // namespace hitpr::model::eval

#include "model/eval/plot.h"
#include "pointcloud/bev.h"

namespace hitpr::model::eval {
namespace {

TEST(PlotTest, WritesADecodablePngWithTheLines) {
  std::vector<double> a, b;
  for (int i = 0; i < 25; ++i) {
    a.push_back(80 + 0.5 * i);
    b.push_back(60 + i);
  }
  auto png = PlotRecallPng({{"hitpr", a}, {"scan context", b}}, "RECALL@N 06");
  ASSERT_TRUE(png.ok()) << png.status();
  auto gray = pointcloud::DecodeGray8Png(*png, "plot");
  ASSERT_TRUE(gray.ok()) << gray.status();
  EXPECT_EQ(gray->cols, 800);
  EXPECT_EQ(gray->rows, 520);
  std::size_t dark = 0;
  for (uint8_t p : gray->pixels) dark += p < 200;
  EXPECT_GT(dark, 2000u);  // axes, grid labels, two thick lines and the legend
}

// A curve against training steps: the x axis spans 0..x_max; a point at x_max lands on the
// right edge of the plot area, not clipped at 100.
TEST(PlotTest, CurvesSpanTheirXRange) {
  Curve c{"RECALL@1", {0, 300, 600}, {50, 50, 50}};
  auto png = PlotCurvesPng({c}, "VALIDATION", "STEP", "RECALL %", 600);
  ASSERT_TRUE(png.ok()) << png.status();
  auto gray = pointcloud::DecodeGray8Png(*png, "plot");
  ASSERT_TRUE(gray.ok());
  // Row of y = 50 %: bottom 460 - 410 * 0.5 = 255; the line reaches x = 780 (the right edge).
  auto dark = [&](int row, int col) {
    return gray->pixels[static_cast<std::size_t>(row) * gray->cols + col] < 200;
  };
  EXPECT_TRUE(dark(255, 770));
  auto clipped = PlotCurvesPng({c}, "VALIDATION", "STEP", "RECALL %");  // x_max 100: 300, 600 clip
  ASSERT_TRUE(clipped.ok());
  EXPECT_FALSE(PlotCurvesPng({c}, "T", "X", "Y", 0).ok());
}

}  // namespace
}  // namespace hitpr::model::eval
