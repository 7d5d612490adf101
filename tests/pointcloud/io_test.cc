#include "pointcloud/io.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>

#include "absl/strings/str_cat.h"
#include "common/strings.h"
#include "tests/test_support.h"

namespace hitpr::pointcloud {
namespace {

using ::testing::HasSubstr;

PointCloud SmallCloud(bool intensity) {
  PointCloud c;
  for (int i = 0; i < 5; ++i) {
    if (intensity) {
      c.Add(0.1f * i, -2.5f + i, 3.25f * i, 0.01f * i);
    } else {
      c.Add(0.1f * i, -2.5f + i, 3.25f * i);
    }
  }
  return c;
}

std::string Floats(std::initializer_list<float> v) {
  std::string s(v.size() * 4, '\0');
  std::memcpy(s.data(), v.begin(), s.size());
  return s;
}

TEST(KittiBinTest, RoundTripExact) {
  PointCloud c = SmallCloud(true);
  auto parsed = ParseKittiBin(SerializeKittiBin(c), "mem");
  ASSERT_TRUE(parsed.ok()) << parsed.status();
  EXPECT_EQ(*parsed, c);
}

TEST(KittiBinTest, ParsesRecordsInOrder) {
  auto c = ParseKittiBin(Floats({1, 2, 3, 0.5f, -4, -5, -6, 0.25f}), "mem");
  ASSERT_TRUE(c.ok());
  ASSERT_EQ(c->size(), 2u);
  EXPECT_FLOAT_EQ(c->y(1), -5);
  EXPECT_FLOAT_EQ(c->intensity()[0], 0.5f);
}

TEST(KittiBinTest, RejectsTruncatedEmptyAndNonFinite) {
  std::string bytes = Floats({1, 2, 3, 0.5f, 4, 5, 6, 0.5f});
  auto truncated = ParseKittiBin(bytes.substr(0, 30), "scan.bin");
  EXPECT_EQ(truncated.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(truncated.status().message()), HasSubstr("scan.bin: 30 bytes"));
  EXPECT_THAT(std::string(truncated.status().message()), HasSubstr("after byte 16"));
  EXPECT_FALSE(ParseKittiBin("", "e.bin").ok());
  auto nan = ParseKittiBin(Floats({1, 2, 3, 0, 4, std::nanf(""), 6, 0}), "n.bin");
  EXPECT_THAT(std::string(nan.status().message()), HasSubstr("point 1 has y"));
  auto inf = ParseKittiBin(Floats({std::numeric_limits<float>::infinity(), 2, 3, 0}), "i.bin");
  EXPECT_FALSE(inf.ok());
}

TEST(PnvBinTest, RoundTripAndSize) {
  PointCloud c;
  for (std::size_t i = 0; i < kPnvPoints; ++i) c.Add(i / 4096.f, -0.5f, 0.25f);
  auto bytes = SerializePnvBin(c);
  ASSERT_TRUE(bytes.ok());
  EXPECT_EQ(bytes->size(), 98304u);
  auto back = ParsePnvBin(*bytes, "pnv.bin");
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(*back, c);
  EXPECT_THAT(std::string(ParsePnvBin(bytes->substr(8), "p.bin").status().message()),
              HasSubstr("exactly 98304 bytes"));
  PointCloud small = SmallCloud(false);
  EXPECT_FALSE(SerializePnvBin(small).ok());
  std::string bad = *bytes;
  const double nan = std::nan("");
  std::memcpy(bad.data() + 8 * 7, &nan, 8);
  EXPECT_THAT(std::string(ParsePnvBin(bad, "p.bin").status().message()), HasSubstr("point 2"));
}

TEST(DetectFormatTest, ByExtensionAndContent) {
  const std::string dir = hitpr::testing::TempDir("detect");
  PointCloud pnv;
  for (std::size_t i = 0; i < kPnvPoints; ++i) pnv.Add(0.1f, -0.2f, 0.3f);
  ASSERT_TRUE(WriteCloud(pnv, dir + "/a.bin").ok());
  EXPECT_EQ(*DetectFormat(dir + "/a.bin"), CloudFormat::kPnvBin);
  // A metric KITTI scan of exactly 6144 points has the same byte size as a PNV submap.
  PointCloud kitti;
  for (int i = 0; i < 6144; ++i) kitti.Add(20.f + i, 5, -1.7f, 0.3f);
  ASSERT_TRUE(WriteCloud(kitti, dir + "/b.bin").ok());
  EXPECT_EQ(std::filesystem::file_size(dir + "/b.bin"), kPnvFileBytes);
  EXPECT_EQ(*DetectFormat(dir + "/b.bin"), CloudFormat::kKittiBin);
  EXPECT_EQ(*DetectFormat(dir + "/c.PCD"), CloudFormat::kPcd);
  EXPECT_FALSE(DetectFormat(dir + "/c.xyz").ok());
  EXPECT_EQ(ReadCloud(dir + "/missing.bin").status().code(), absl::StatusCode::kNotFound);
}

TEST(PcdTest, AsciiAndBinaryRoundTrip) {
  for (bool intensity : {false, true}) {
    PointCloud c = SmallCloud(intensity);
    for (bool binary : {false, true}) {
      auto back = ParsePcd(SerializePcd(c, binary), "mem.pcd");
      ASSERT_TRUE(back.ok()) << back.status();
      EXPECT_EQ(*back, c) << "binary=" << binary << " intensity=" << intensity;
    }
  }
}

// Builds a binary PCD with fields in a scrambled order, mixed types and a padding field.
std::string ScrambledBinaryPcd(int points, int declared) {
  std::string header = absl::StrCat(
      "# test\nVERSION .7\nFIELDS intensity _ z x y\nSIZE 2 1 8 4 4\nTYPE U U F F F\n"
      "COUNT 1 3 1 1 1\nWIDTH ",
      declared, "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS ", declared, "\nDATA binary\n");
  std::string body;
  for (int i = 0; i < points; ++i) {
    uint16_t in = static_cast<uint16_t>(100 + i);
    uint8_t pad[3] = {9, 9, 9};
    double z = -1.5 * i;
    float x = 2.f * i, y = 0.5f + i;
    body.append(reinterpret_cast<char*>(&in), 2);
    body.append(reinterpret_cast<char*>(pad), 3);
    body.append(reinterpret_cast<char*>(&z), 8);
    body.append(reinterpret_cast<char*>(&x), 4);
    body.append(reinterpret_cast<char*>(&y), 4);
  }
  return header + body;
}

TEST(PcdTest, AnyFieldOrderAndTypes) {
  auto c = ParsePcd(ScrambledBinaryPcd(3, 3), "s.pcd");
  ASSERT_TRUE(c.ok()) << c.status();
  ASSERT_EQ(c->size(), 3u);
  EXPECT_FLOAT_EQ(c->x(2), 4.f);
  EXPECT_FLOAT_EQ(c->y(2), 2.5f);
  EXPECT_FLOAT_EQ(c->z(2), -3.f);
  EXPECT_FLOAT_EQ(c->intensity()[1], 101.f);
  const std::string ascii =
      "VERSION 0.7\nFIELDS rgb z y x\nSIZE 4 4 4 4\nTYPE U F F F\nCOUNT 1 1 1 1\nWIDTH 2\n"
      "HEIGHT 1\nPOINTS 2\nDATA ascii\n7 1 2 3\n7 4 5 6\n";
  auto a = ParsePcd(ascii, "a.pcd");
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_FALSE(a->has_intensity());
  EXPECT_FLOAT_EQ(a->x(1), 6.f);
  EXPECT_FLOAT_EQ(a->z(0), 1.f);
}

TEST(PcdTest, HeaderLiesAndTruncation) {
  auto truncated = ParsePcd(ScrambledBinaryPcd(3, 4), "t.pcd");
  EXPECT_EQ(truncated.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(truncated.status().message()), HasSubstr("truncated"));
  const std::string base =
      "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\n";
  auto lies = ParsePcd(base + "POINTS 2\nDATA ascii\n1 2 3\n4 5 6\n", "l.pcd");
  EXPECT_THAT(std::string(lies.status().message()), HasSubstr("POINTS 2 does not equal"));
  auto short_ascii = ParsePcd(base + "POINTS 3\nDATA ascii\n1 2 3\n4 5 6\n", "s.pcd");
  EXPECT_THAT(std::string(short_ascii.status().message()), HasSubstr("holds 2"));
  auto wide = ParsePcd(base + "POINTS 3\nDATA ascii\n1 2 3\n4 5 6 7\n1 1 1\n", "w.pcd");
  EXPECT_THAT(std::string(wide.status().message()), HasSubstr("data line 2"));
}

TEST(PcdTest, BadHeaders) {
  auto missing_z = ParsePcd(
      "FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 2\n", "m.pcd");
  EXPECT_THAT(std::string(missing_z.status().message()), HasSubstr("x, y and z are required"));
  auto bad_type = ParsePcd(
      "FIELDS x y z\nSIZE 4 4 4\nTYPE F F X\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n", "t.pcd");
  EXPECT_THAT(std::string(bad_type.status().message()), HasSubstr("TYPE 'X'"));
  auto bad_size = ParsePcd(
      "FIELDS x y z\nSIZE 4 4 3\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n", "s.pcd");
  EXPECT_THAT(std::string(bad_size.status().message()), HasSubstr("SIZE '3'"));
  auto counts = ParsePcd("FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nDATA ascii\n", "c.pcd");
  EXPECT_THAT(std::string(counts.status().message()), HasSubstr("3 FIELDS but 2 SIZE"));
  auto compressed = ParsePcd(
      "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA binary_compressed\n", "z.pcd");
  EXPECT_EQ(compressed.status().code(), absl::StatusCode::kUnimplemented);
  EXPECT_THAT(std::string(compressed.status().message()), HasSubstr("binary_compressed"));
  EXPECT_FALSE(ParsePcd("hello world\n", "junk.pcd").ok());
  EXPECT_FALSE(ParsePcd("", "empty.pcd").ok());
  auto zero = ParsePcd("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 0\nDATA ascii\n", "0.pcd");
  EXPECT_THAT(std::string(zero.status().message()), HasSubstr("0 points"));
}

TEST(PcdTest, NoReturnPointsSkippedOtherNonFiniteRejected) {
  const std::string head =
      "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 3\nHEIGHT 1\nPOINTS 3\nDATA ascii\n";
  auto c = ParsePcd(head + "1 2 3\nnan nan nan\n4 5 6\n", "n.pcd");
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->size(), 2u);
  auto partial = ParsePcd(head + "1 2 3\nnan 1 1\n4 5 6\n", "p.pcd");
  EXPECT_THAT(std::string(partial.status().message()), HasSubstr("point 1"));
  auto inf = ParsePcd(head + "1 2 3\n1 inf 1\n4 5 6\n", "i.pcd");
  EXPECT_FALSE(inf.ok());
  PointCloud bin;
  bin.Add(1, 2, 3);
  bin.Add(std::nanf(""), std::nanf(""), std::nanf(""));
  auto b = ParsePcd(SerializePcd(bin, true), "b.pcd");
  ASSERT_TRUE(b.ok());
  EXPECT_EQ(b->size(), 1u);
  PointCloud all_nan({std::nanf(""), std::nanf(""), std::nanf("")});
  EXPECT_FALSE(ParsePcd(SerializePcd(all_nan, true), "a.pcd").ok());
}

TEST(WriteCloudTest, FormatsByExtension) {
  const std::string dir = hitpr::testing::TempDir("write");
  PointCloud c = SmallCloud(true);
  ASSERT_TRUE(WriteCloud(c, dir + "/c.pcd").ok());
  ASSERT_TRUE(WriteCloud(c, dir + "/c.bin").ok());
  EXPECT_EQ(*ReadCloud(dir + "/c.pcd"), c);
  EXPECT_EQ(*ReadCloud(dir + "/c.bin"), c);
  EXPECT_FALSE(WriteCloud(c, dir + "/c.txt").ok());
}

TEST(RealDataTest, SharedFilesParse) {
  HITPR_REQUIRE_SHARED_DATA(data);
  const std::string scan = data + "/kitti-scans/sequences/00/velodyne/000000.bin";
  auto kitti = ReadCloud(scan);
  ASSERT_TRUE(kitti.ok()) << kitti.status();
  EXPECT_EQ(kitti->size(), std::filesystem::file_size(scan) / 16);
  auto ascii = ReadCloud(data + "/pcd/64line.pcd");
  ASSERT_TRUE(ascii.ok()) << ascii.status();
  EXPECT_EQ(ascii->size(), 120776u);  // the header's POINTS; the file has no NaN rows
  EXPECT_TRUE(ascii->has_intensity());
  for (const char* f : {"16line.pcd", "16line_1.pcd", "16line_2.pcd"}) {
    auto vlp = ReadCloud(data + "/pcd/" + f);
    ASSERT_TRUE(vlp.ok()) << vlp.status();
    // 32,000 beams fired; the no-return ones (NaN) are dropped.
    EXPECT_GT(vlp->size(), 20000u);
    EXPECT_LE(vlp->size(), 32000u);
    EXPECT_TRUE(vlp->Validate().ok());
  }
}

}  // namespace
}  // namespace hitpr::pointcloud
