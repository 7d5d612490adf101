#include "common/point_cloud2.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <limits>

namespace hitpr {
namespace {

using ::testing::HasSubstr;

// Byte writers independent of the decoder: each value placed at its offset, in the chosen
// byte order, one byte at a time.
template <typename T>
void Put(std::string* buf, std::size_t at, T value, bool big_endian) {
  unsigned char b[sizeof(T)];
  std::memcpy(b, &value, sizeof(T));  // this host is little-endian (x86, arm)
  for (std::size_t k = 0; k < sizeof(T); ++k) {
    (*buf)[at + k] = static_cast<char>(big_endian ? b[sizeof(T) - 1 - k] : b[k]);
  }
}

// The Ouster ROS driver's point (48 bytes): x y z float32 at 0/4/8, 4 bytes padding,
// intensity float32 at 16, t uint32 at 20, reflectivity uint16 at 24, ring uint16 at 26,
// ambient uint16 at 28, range uint32 at 32, padding to 48. An organised cloud: height rows,
// width columns, NaN where no return came back.
struct OusterCloud {
  std::string data;
  PointCloud2View view;
};

OusterCloud MakeOuster(uint32_t height, uint32_t width, bool big_endian, uint32_t row_pad = 0) {
  OusterCloud c;
  c.view.height = height;
  c.view.width = width;
  c.view.point_step = 48;
  c.view.row_step = width * 48 + row_pad;
  c.view.is_bigendian = big_endian;
  c.view.is_dense = false;
  c.view.fields = {{"x", 0, 7, 1},          {"y", 4, 7, 1},        {"z", 8, 7, 1},
                   {"intensity", 16, 7, 1}, {"t", 20, 6, 1},       {"reflectivity", 24, 4, 1},
                   {"ring", 26, 4, 1},      {"ambient", 28, 4, 1}, {"range", 32, 6, 1}};
  c.data.assign(std::size_t{c.view.row_step} * height, '\x7f');
  for (uint32_t r = 0; r < height; ++r) {
    for (uint32_t k = 0; k < width; ++k) {
      const std::size_t at = std::size_t{r} * c.view.row_step + std::size_t{k} * 48;
      const bool missing = (r * width + k) % 5 == 3;  // every fifth point: no return
      const float nan = std::numeric_limits<float>::quiet_NaN();
      Put<float>(&c.data, at, missing ? nan : 1.5f * k, big_endian);
      Put<float>(&c.data, at + 4, missing ? nan : -0.25f * r, big_endian);
      Put<float>(&c.data, at + 8, missing ? nan : 0.125f * (k + r), big_endian);
      Put<float>(&c.data, at + 16, static_cast<float>(10 * k + r), big_endian);
      Put<uint32_t>(&c.data, at + 20, 1000u * k, big_endian);
      Put<uint16_t>(&c.data, at + 24, static_cast<uint16_t>(7 * k), big_endian);
      Put<uint16_t>(&c.data, at + 26, static_cast<uint16_t>(r), big_endian);
      Put<uint16_t>(&c.data, at + 28, 3, big_endian);
      Put<uint32_t>(&c.data, at + 32, 5000u + k, big_endian);
    }
  }
  c.view.data = c.data;
  return c;
}

// The expected points, computed from the generator's formulas rather than from the bytes.
PointCloud ExpectedOuster(uint32_t height, uint32_t width) {
  PointCloud e;
  for (uint32_t r = 0; r < height; ++r) {
    for (uint32_t k = 0; k < width; ++k) {
      if ((r * width + k) % 5 == 3) continue;
      e.Add(1.5f * k, -0.25f * r, 0.125f * (k + r), static_cast<float>(10 * k + r));
    }
  }
  return e;
}

TEST(PointCloud2Test, OusterLayoutDecodesPointForPointAndDropsNaNs) {
  for (const bool big : {false, true}) {
    OusterCloud c = MakeOuster(4, 10, big);
    PointCloud2Stats stats;
    auto cloud = DecodePointCloud2(c.view, {}, &stats);
    ASSERT_TRUE(cloud.ok()) << cloud.status();
    EXPECT_EQ(*cloud, ExpectedOuster(4, 10)) << (big ? "big-endian" : "little-endian");
    EXPECT_EQ(stats.points, 40u);
    EXPECT_EQ(stats.non_finite, 8u);  // indices 3, 8, ..., 38
    EXPECT_EQ(stats.intensity_field, "intensity");
  }
}

TEST(PointCloud2Test, RowPaddingIsSkipped) {
  OusterCloud c = MakeOuster(3, 7, false, /*row_pad=*/13);
  auto cloud = DecodePointCloud2(c.view, {});
  ASSERT_TRUE(cloud.ok()) << cloud.status();
  EXPECT_EQ(*cloud, ExpectedOuster(3, 7));
}

TEST(PointCloud2Test, Float64CoordinatesAndIntegerIntensities) {
  // x y z float64, reflectivity uint16, no "intensity": reflectivity is read.
  PointCloud2View v;
  v.width = 3;
  v.point_step = 26;
  v.row_step = 78;
  v.fields = {{"x", 0, 8, 1}, {"y", 8, 8, 1}, {"z", 16, 8, 1}, {"reflectivity", 24, 4, 1}};
  std::string data(78, '\0');
  for (int i = 0; i < 3; ++i) {
    Put<double>(&data, 26 * i, 100000.125 + i, false);
    Put<double>(&data, 26 * i + 8, -2.5 * i, false);
    Put<double>(&data, 26 * i + 16, 1e-3, false);
    Put<uint16_t>(&data, 26 * i + 24, static_cast<uint16_t>(65535 - i), false);
  }
  v.data = data;
  PointCloud2Stats stats;
  auto cloud = DecodePointCloud2(v, {}, &stats);
  ASSERT_TRUE(cloud.ok()) << cloud.status();
  ASSERT_EQ(cloud->size(), 3u);
  EXPECT_EQ(cloud->x(2), static_cast<float>(100002.125));
  EXPECT_EQ(cloud->y(1), -2.5f);
  EXPECT_EQ(cloud->intensity()[1], 65534.f);
  EXPECT_EQ(stats.intensity_field, "reflectivity");
}

TEST(PointCloud2Test, WithoutIntensityOrWhenNotWanted) {
  OusterCloud c = MakeOuster(2, 5, false);
  PointCloud2Options o;
  o.intensity = false;
  auto cloud = DecodePointCloud2(c.view, o);
  ASSERT_TRUE(cloud.ok());
  EXPECT_FALSE(cloud->has_intensity());
  EXPECT_EQ(cloud->size(), 8u);
}

TEST(PointCloud2Test, EncodeRoundTrips) {
  PointCloud in;
  in.Add(1, 2, 3, 4);
  in.Add(-5, 6.5f, 7, 0);
  std::string storage;
  PointCloud2View v = EncodePointCloud2(in, &storage);
  EXPECT_EQ(v.point_step, 16u);
  EXPECT_EQ(storage.size(), 32u);
  auto out = DecodePointCloud2(v, {});
  ASSERT_TRUE(out.ok());
  EXPECT_EQ(*out, in);
}

// Each lie is refused with a message naming the field and what was expected.
TEST(PointCloud2Test, LayoutsThatLieAreRefusedNamingTheField) {
  struct Case {
    const char* name;
    void (*mutate)(PointCloud2View*);
    const char* expect;
  };
  const Case cases[] = {
      {"field past point_step", [](PointCloud2View* v) { v->fields[8].offset = 46; },
       "cloud.fields[8] 'range': bytes 46..50 end past point_step 48"},
      {"overlap", [](PointCloud2View* v) { v->fields[3].offset = 10; },
       "cloud.fields[3] 'intensity': offset 10 overlaps 'z' (bytes 8..12)"},
      {"unknown datatype", [](PointCloud2View* v) { v->fields[5].datatype = 9; },
       "cloud.fields[5] 'reflectivity'.datatype: 9; expected 1..8"},
      {"count 0", [](PointCloud2View* v) { v->fields[4].count = 0; },
       "cloud.fields[4] 't'.count: 0"},
      {"x as uint16", [](PointCloud2View* v) { v->fields[0].datatype = 4; },
       "cloud.fields[0] 'x': datatype 4 count 1; expected FLOAT32 (7) or FLOAT64 (8)"},
      {"no z", [](PointCloud2View* v) { v->fields[2].name = "zz"; },
       "cloud.fields: no field named 'z'"},
      {"two x", [](PointCloud2View* v) { v->fields[6].name = "x"; },
       "cloud.fields[6] 'x': a second field named 'x'"},
      {"short data", [](PointCloud2View* v) { v->data.remove_suffix(1); },
       "cloud.data: 959 bytes; expected row_step x height = 480 x 2 = 960"},
      {"row_step too small", [](PointCloud2View* v) { v->row_step = 479; },
       "cloud.row_step: 479; expected at least width x point_step = 10 x 48 = 480"},
      {"point_step 0", [](PointCloud2View* v) { v->point_step = 0; }, "cloud.point_step: 0"},
      {"no points", [](PointCloud2View* v) { v->width = 0; }, "no points (height 2 x width 0)"},
      {"huge",
       [](PointCloud2View* v) {
         v->height = 1u << 31;
         v->width = 1u << 31;
       },
       "points (height 2147483648 x width 2147483648); at most 10000000"},
  };
  for (const Case& k : cases) {
    OusterCloud c = MakeOuster(2, 10, false);
    k.mutate(&c.view);
    auto cloud = DecodePointCloud2(c.view, {});
    ASSERT_FALSE(cloud.ok()) << k.name;
    EXPECT_EQ(cloud.status().code(), absl::StatusCode::kInvalidArgument) << k.name;
    EXPECT_THAT(std::string(cloud.status().message()), HasSubstr(k.expect)) << k.name;
  }
}

TEST(PointCloud2Test, AllNaNIsRefused) {
  PointCloud2View v;
  v.width = 2;
  v.point_step = 12;
  v.row_step = 24;
  v.fields = {{"x", 0, 7, 1}, {"y", 4, 7, 1}, {"z", 8, 7, 1}};
  std::string data(24, '\0');
  const float nan = std::numeric_limits<float>::quiet_NaN();
  Put<float>(&data, 0, nan, false);
  Put<float>(&data, 16, std::numeric_limits<float>::infinity(), false);
  v.data = data;
  auto cloud = DecodePointCloud2(v, {});
  ASSERT_FALSE(cloud.ok());
  EXPECT_THAT(std::string(cloud.status().message()), HasSubstr("all 2 points are NaN or infinite"));
}

}  // namespace
}  // namespace hitpr
