#include "pointcloud/bev.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>

#include "common/strings.h"
#include "pointcloud/io.h"
#include "tests/test_support.h"

namespace hitpr::pointcloud {
namespace {

using ::testing::HasSubstr;

BevRasterOptions NoCuts() {
  BevRasterOptions o;
  o.crop_xy = 1e6f;
  o.crop_z = 1e6f;
  o.min_z = -1e9f;
  return o;
}

// Hostile coordinates (found by fuzz/fuzz_preprocess: 1e32 overflowed the index cast).
TEST(BevTest, FloorIndexClampsHugeAndNanCoordinates) {
  EXPECT_EQ(FloorIndex(-0.1, 0.4), -1);
  EXPECT_EQ(FloorIndex(0.8, 0.4), 2);
  EXPECT_EQ(FloorIndex(1e32, 0.4), int64_t{1} << 40);
  EXPECT_EQ(FloorIndex(-4.6e32, 0.4), -(int64_t{1} << 40));
  EXPECT_EQ(FloorIndex(std::nan(""), 0.4), -(int64_t{1} << 40));
}

TEST(BevTest, GridGeometryMatchesKittiBevFrames) {
  BevGridOptions g;
  EXPECT_EQ(g.half(), 75);
  EXPECT_EQ(g.size(), 151);
}

TEST(BevTest, RasterisesPointsToDocumentedPixels) {
  PointCloud c;
  c.Add(1.0f, -0.5f, 0.1f);    // row 75 - trunc(2.5) = 73, col 75 - trunc(-1.25) = 76
  c.Add(-0.1f, 0.1f, 0.1f);    // row 75 - trunc(-0.25) = 75, col 75
  c.Add(0.3f, -0.3f, 0.1f);    // the sensor's column spans (-0.4, 0.4) m: row 75, col 75
  c.Add(-0.45f, 0.45f, 0.1f);  // row 76, col 74
  auto img = RasterizeBev(c, NoCuts());
  ASSERT_TRUE(img.ok());
  EXPECT_EQ(img->rows, 151);
  EXPECT_EQ(img->at(73, 76), 1);
  // Two points in the sensor's column, in two voxels (x < 0 and x > 0): two voxels counted.
  EXPECT_EQ(img->at(75, 75), 2);
  EXPECT_EQ(img->at(76, 74), 1);
  EXPECT_EQ(img->occupied(), 3u);
}

TEST(BevTest, ColumnIndexTruncatesAndColumnCentreInvertsIt) {
  EXPECT_EQ(ColumnIndex(0.39, 0.4), 0);
  EXPECT_EQ(ColumnIndex(-0.39, 0.4), 0);
  EXPECT_EQ(ColumnIndex(0.41, 0.4), 1);
  EXPECT_EQ(ColumnIndex(-0.41, 0.4), -1);
  EXPECT_EQ(ColumnIndex(-1e30, 0.4), -(int64_t{1} << 40));
  EXPECT_EQ(ColumnIndex(std::nan(""), 0.4), -(int64_t{1} << 40));
  EXPECT_FLOAT_EQ(ColumnCentre(0, 0.4f), 0.f);
  EXPECT_FLOAT_EQ(ColumnCentre(1, 0.4f), 0.6f);    // [0.4, 0.8)
  EXPECT_FLOAT_EQ(ColumnCentre(-1, 0.4f), -0.6f);  // (-0.8, -0.4]
  EXPECT_FLOAT_EQ(ColumnCentre(-62, 0.4f), -25.0f);
  for (int64_t k = -80; k <= 80; ++k) EXPECT_EQ(ColumnIndex(ColumnCentre(k, 0.4f), 0.4), k);
}

TEST(BevTest, CountsVoxelsNotPointsAndSaturates) {
  PointCloud c;
  // Two points in the same voxel count once; 15 voxels stacked saturate at 10.
  c.Add(5.05f, 5.05f, 0.05f);
  c.Add(5.1f, 5.1f, 0.1f);
  for (int i = 0; i < 15; ++i) c.Add(-5.1f, 3.1f, 0.4f * i + 0.1f);
  auto img = RasterizeBev(c, NoCuts());
  ASSERT_TRUE(img.ok());
  EXPECT_EQ(img->at(75 - 12, 75 - 12), 1);
  EXPECT_EQ(img->at(75 + 12, 75 - 7), 10);  // x = -5.1: row 75 - trunc(-12.75)
}

TEST(BevTest, CropsHeightCutAndMinCount) {
  PointCloud c;
  c.Add(1, 1, -1.5f);  // below the default height cut of -1.2 m
  c.Add(2, 2, 0.f);
  c.Add(26, 0, 0.f);  // outside the default 25 m crop
  auto img = RasterizeBev(c, BevRasterOptions{});
  ASSERT_TRUE(img.ok());
  EXPECT_EQ(img->occupied(), 1u);
  BevRasterOptions o = NoCuts();
  o.min_count_exclusive = 1;
  auto cleared = RasterizeBev(c, o);
  EXPECT_EQ(cleared->occupied(), 0u);
}

TEST(BevTest, LiftThenRasteriseReproducesCounts) {
  BevGridOptions g;
  BevImage img;
  img.rows = img.cols = g.size();
  img.counts.assign(static_cast<std::size_t>(g.size()) * g.size(), 0);
  img.counts[40 * 151 + 90] = 3;
  img.counts[100 * 151 + 20] = 10;
  img.counts[75 * 151 + 75] = 1;
  PointCloud lifted = LiftBev(img, g);
  EXPECT_EQ(lifted.size(), 14u);
  // Row 40 is x in [14, 14.4) m, column 90 is y in (-6.4, -6] m; the sensor's pixel is at 0.
  EXPECT_FLOAT_EQ(lifted.x(0), 14.2f);
  EXPECT_FLOAT_EQ(lifted.y(0), -6.2f);
  EXPECT_FLOAT_EQ(lifted.x(3), 0.f);
  EXPECT_FLOAT_EQ(lifted.y(3), 0.f);
  auto again = RasterizeBev(lifted, BevRasterOptions{});
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->counts, img.counts);
}

TEST(BevTest, PngRoundTripOfCounts) {
  BevGridOptions g;
  BevImage img;
  img.rows = img.cols = 151;
  img.counts.resize(151 * 151);
  for (std::size_t i = 0; i < img.counts.size(); ++i) img.counts[i] = i % 11;
  auto png = EncodeBevPng(img, g);
  ASSERT_TRUE(png.ok());
  auto back = DecodeBevPng(*png, "mem.png", g);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->counts, img.counts);
  auto gray = DecodeGray8Png(*png, "mem.png");
  EXPECT_EQ(gray->pixels[1], 26);  // 1 voxel -> round(25.5)
  EXPECT_EQ(gray->pixels[10], 255);
}

TEST(BevTest, RejectsBadImages) {
  BevGridOptions g;
  EXPECT_THAT(std::string(DecodeBevPng("not a png", "x.png", g).status().message()),
              HasSubstr("x.png: not a readable PNG"));
  Gray8 rect{4, 6, std::vector<uint8_t>(24, 0)};
  auto png = EncodeGray8Png(rect);
  ASSERT_TRUE(png.ok());
  EXPECT_THAT(std::string(DecodeBevPng(*png, "r.png", g).status().message()), HasSubstr("4 x 6"));
  BevGridOptions bad;
  bad.cell = 0;
  EXPECT_FALSE(bad.Validate().ok());
}

TEST(BevTest, IoUExact) {
  BevImage a{2, 2, {1, 1, 0, 0}}, b{2, 2, {0, 3, 2, 0}};
  EXPECT_DOUBLE_EQ(*OccupancyIoU(a, b), 1.0 / 3.0);
  BevImage c{1, 2, {1, 1}};
  EXPECT_FALSE(OccupancyIoU(a, c).ok());
}

// The BEV-compatible pipeline against the real frames: each raw KITTI scan of
// ../shared/data/kitti-scans rasterised with the default options, compared with the kitti-bev
// PNG of the same frame number. Measured: mean IoU 0.896, min 0.857 over the 15 scans (0.523
// and 0.497 with floor in place of trunc: the sensor's row and column one cell wide).
TEST(BevRealDataTest, RawScansAgreeWithKittiBevFrames) {
  HITPR_REQUIRE_SHARED_DATA(data);
  const char* ids[] = {"000000", "000001", "000002", "000003", "000004",
                       "000005", "000006", "000007", "000008", "000009",
                       "000015", "000094", "000095", "000198", "000199"};
  double sum = 0, worst = 1;
  BevRasterOptions options;
  for (const char* id : ids) {
    auto scan = ReadCloud(data + "/kitti-scans/sequences/00/velodyne/" + id + ".bin");
    ASSERT_TRUE(scan.ok()) << scan.status();
    auto bytes = ReadFileToString(data + "/kitti-bev/00/imgs/" + id + ".png");
    ASSERT_TRUE(bytes.ok());
    auto frame = DecodeBevPng(*bytes, id, options.grid);
    ASSERT_TRUE(frame.ok());
    auto mine = RasterizeBev(*scan, options);
    ASSERT_TRUE(mine.ok());
    const double iou = *OccupancyIoU(*mine, *frame);
    sum += iou;
    worst = std::min(worst, iou);
    // A scan must agree with its own frame better than with a frame 94 scans away.
    if (std::string(id) == "000000") {
      auto far = ReadFileToString(data + "/kitti-bev/00/imgs/000094.png");
      auto far_frame = DecodeBevPng(*far, "000094", options.grid);
      EXPECT_GT(iou, *OccupancyIoU(*mine, *far_frame) + 0.2);
    }
  }
  EXPECT_GE(sum / 15, 0.88);
  EXPECT_GE(worst, 0.84);
}

TEST(BevRealDataTest, LiftedFrameRasterisesBackToItself) {
  HITPR_REQUIRE_SHARED_DATA(data);
  auto bytes = ReadFileToString(data + "/kitti-bev/06/imgs/000100.png");
  ASSERT_TRUE(bytes.ok());
  BevGridOptions g;
  auto frame = DecodeBevPng(*bytes, "06/000100", g);
  ASSERT_TRUE(frame.ok());
  EXPECT_GT(frame->occupied(), 500u);
  BevRasterOptions wide;  // the frame's outermost lifted centres lie on the 25 m boundary
  wide.crop_xy = 30.f;
  auto again = RasterizeBev(LiftBev(*frame, g), wide);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->counts, frame->counts);
}

}  // namespace
}  // namespace hitpr::pointcloud
