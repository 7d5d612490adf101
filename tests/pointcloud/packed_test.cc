#include "pointcloud/packed.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <zstd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <random>
#include <set>
#include <tuple>
#include <vector>

#include "pointcloud/io.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/registration.h"
#include "pointcloud/synthetic.h"
#include "tests/test_support.h"

namespace hitpr::pointcloud {
namespace {

using ::testing::HasSubstr;

PointCloud RandomCloud(int n, float extent, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-extent, extent);
  PointCloud c;
  for (int i = 0; i < n; ++i) c.Add(u(rng), u(rng), u(rng) / 10);
  return c;
}

std::vector<std::array<float, 3>> SortedPoints(const PointCloud& c) {
  std::vector<std::array<float, 3>> v(c.size());
  for (std::size_t i = 0; i < c.size(); ++i) v[i] = {c.x(i), c.y(i), c.z(i)};
  std::sort(v.begin(), v.end());
  return v;
}

bool SameBits(const PointCloud& a, const PointCloud& b) {
  return a.size() == b.size() &&
         std::memcmp(a.xyz().data(), b.xyz().data(), a.xyz().size() * sizeof(float)) == 0;
}

TEST(PackedSourceTest, DecodesBitForBitInAnyOrder) {
  for (bool normalized : {false, true}) {
    // Random points in a random order: kept in their order (flag bit 1 clear).
    const PointCloud c = RandomCloud(4096, normalized ? 1.f : 40.f, 2);
    const std::string bytes = PackModelSource(c, normalized);
    EXPECT_EQ(bytes.substr(0, 4), "HPM2");
    EXPECT_EQ(bytes[8] & 2, 0);
    auto back = UnpackModelSource(bytes, "source");
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(back->normalized, normalized);
    EXPECT_TRUE(SameBits(back->cloud, c));
    EXPECT_EQ(PackModelSource(back->cloud, normalized), bytes);
  }
  // -0 and +0, denormals and repeats come back as they were.
  PointCloud odd;
  odd.Add(-0.f, 0.f, 1e-40f);
  odd.Add(0.f, -0.f, 1e-40f);
  odd.Add(0.f, -0.f, 1e-40f);
  auto back = UnpackModelSource(PackModelSource(odd, false), "odd");
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_TRUE(SameBits(back->cloud, odd));
  // HPM1 still decodes, unchanged.
  const PointCloud c = RandomCloud(100, 10, 3);
  auto old = UnpackModelSource(EncodeModelSource(c, false), "old");
  ASSERT_TRUE(old.ok());
  EXPECT_TRUE(SameBits(old->cloud, c));
}

// The voxel-column lattice of the BEV pipelines after their resampling (repeats included):
// stored sorted, its order had back from ResampleToN, bit for bit, and small.
TEST(PackedSourceTest, AResampledLatticePacksSortedAndSmall) {
  for (int distinct : {2500, 9000}) {  // fewer points than the model's 4096 (repeats), and more
    PointCloud cloud;
    std::mt19937_64 rng(4);
    std::set<std::tuple<int, int, int>> used;
    while (static_cast<int>(cloud.size()) < distinct) {
      const int gx = static_cast<int>(rng() % 120) - 60, gy = static_cast<int>(rng() % 120) - 60;
      const int gz = static_cast<int>(rng() % 8);
      if (!used.insert({gx, gy, gz}).second) continue;
      cloud.Add(0.4f * gx + 0.2f, 0.4f * gy + 0.2f, 0.4f * gz + 0.2f);
    }
    const PointCloud resampled = ResampleToN(cloud, 4096);
    const std::string bytes = PackModelSource(resampled, false);
    EXPECT_EQ(bytes[8] & 2, 2) << distinct;
    auto back = UnpackModelSource(bytes, "source");
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_TRUE(SameBits(back->cloud, resampled)) << distinct;
    EXPECT_LT(bytes.size(), 9000u) << distinct;
  }
}

TEST(PackedSourceTest, RefusesDamagedBytesNamingWhatIsWrong) {
  PointCloud c;  // few distinct values per axis: value tables
  for (int i = 0; i < 200; ++i) c.Add(0.4f * (i % 10), 0.4f * ((i / 10) % 10), 0.4f * (i / 100));
  const std::string good = PackModelSource(c, false);
  ASSERT_EQ(good[8] & 4, 0);
  auto message = [](const std::string& bytes) {
    auto r = UnpackModelSource(bytes, "place 9 source");
    EXPECT_EQ(r.status().code(), absl::StatusCode::kDataLoss);
    return std::string(r.status().message());
  };
  EXPECT_THAT(message(""), HasSubstr("place 9 source: not an HPM1 model source"));
  EXPECT_THAT(message(good.substr(0, 12)), HasSubstr("20-byte header"));
  EXPECT_THAT(message(good.substr(0, good.size() - 1)), HasSubstr("the header says"));
  std::string count = good;
  count[4] = static_cast<char>(201);  // the header says 201 points; the block holds 200
  EXPECT_THAT(message(count), HasSubstr("for 201 points"));
  std::string flags = good;
  flags[8] = 8;
  EXPECT_THAT(message(flags), HasSubstr("flags 8"));
  std::string mode = good;
  mode[8] |= 4;  // says float planes; holds tables and indices
  EXPECT_THAT(message(mode), HasSubstr("float planes"));
  std::string tables = good;
  tables[12] = 8;  // fewer table bytes than three counts
  EXPECT_THAT(message(tables), HasSubstr("value tables"));
  std::string block = good;
  block[24] ^= 0x5a;
  EXPECT_FALSE(UnpackModelSource(block, "s").ok());
  // A block whose indices point past their table.
  const std::string tables_part(std::string("\x02\0\0\0", 4) + std::string(8, '\0') +
                                std::string("\x01\0\0\0", 4) + std::string(4, '\0') +
                                std::string("\x01\0\0\0", 4) + std::string(4, '\0'));
  std::string raw =
      tables_part + std::string("\x00\x05\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00", 12);
  std::string frame(ZSTD_compressBound(raw.size()), '\0');
  frame.resize(ZSTD_compress(frame.data(), frame.size(), raw.data(), raw.size(), 1));
  std::string bad = good.substr(0, 20);
  const uint32_t t = static_cast<uint32_t>(tables_part.size()),
                 f = static_cast<uint32_t>(frame.size());
  std::memcpy(bad.data() + 4, "\x02\0\0\0", 4);  // 2 points
  std::memcpy(bad.data() + 8, "\0\0\0\0", 4);
  std::memcpy(bad.data() + 12, &t, 4);
  std::memcpy(bad.data() + 16, &f, 4);
  EXPECT_THAT(message(bad + frame), HasSubstr("names value 5 of a table of 2"));
}

TEST(PackedGeometryTest, RoundTripsAsASortedSetWithTheLevelling) {
  const PointCloud g = MakeGeometry(RandomCloud(100000, 80, 5));
  ASSERT_EQ(g.size(), kMaxGeometryPoints);
  const Quaternion level = {std::cos(0.1), std::sin(0.1), 0, 0};
  for (const Quaternion& q : {kIdentityRotation, level}) {
    const std::string bytes = PackGeometry(g, q);
    EXPECT_EQ(bytes.substr(0, 4), "HPG3");
    // Random points: the worst case stays under the plain layout's 24,012 bytes.
    EXPECT_LT(bytes.size(), 12 + 6 * kMaxGeometryPoints);
    Quaternion got;
    auto back = UnpackGeometry(bytes, "g", &got);
    ASSERT_TRUE(back.ok()) << back.status();
    for (int k = 0; k < 4; ++k) EXPECT_NEAR(got[k], q[k], 1e-7);
    // The same points as the plain layout's, sorted.
    auto plain = DecodeGeometry(EncodeGeometry(g, q), "plain");
    ASSERT_TRUE(plain.ok());
    EXPECT_EQ(SortedPoints(*back), SortedPoints(*plain));
    // Decoded in sorted order.
    std::vector<std::array<float, 3>> in_order(back->size());
    for (std::size_t i = 0; i < back->size(); ++i)
      in_order[i] = {back->x(i), back->y(i), back->z(i)};
    EXPECT_EQ(in_order, SortedPoints(*back));
    // Plain <-> packed conversions keep the points and the rotation.
    auto as_plain = PlainGeometry(bytes, "g");
    ASSERT_TRUE(as_plain.ok());
    EXPECT_EQ(as_plain->substr(0, 4), q == kIdentityRotation ? "HPG1" : "HPG2");
    auto again = PackedGeometry(*as_plain, "g");
    ASSERT_TRUE(again.ok());
    EXPECT_EQ(*again, bytes);
  }
  // Empty geometry round trips.
  auto none = UnpackGeometry(PackGeometry(PointCloud()), "g");
  ASSERT_TRUE(none.ok());
  EXPECT_EQ(none->size(), 0u);
}

TEST(PackedGeometryTest, RefusesDamagedBytes) {
  const std::string good = PackGeometry(RandomCloud(50, 10, 6));
  auto code = [](const std::string& bytes) { return UnpackGeometry(bytes, "g").status().code(); };
  EXPECT_EQ(code(good.substr(0, 10)), absl::StatusCode::kDataLoss);
  EXPECT_EQ(code(good.substr(0, good.size() - 2)), absl::StatusCode::kDataLoss);
  std::string count = good;
  count[5] = 0x40;  // 16,000+ points
  EXPECT_THAT(std::string(UnpackGeometry(count, "g").status().message()), HasSubstr("at most"));
  std::string flags = good;
  flags[12] = 1;  // a levelling rotation that is not there
  EXPECT_EQ(code(flags), absl::StatusCode::kDataLoss);
  EXPECT_EQ(PlainGeometry("junk", "g").status().code(), absl::StatusCode::kDataLoss);
  EXPECT_EQ(PackedGeometry("junk", "g").status().code(), absl::StatusCode::kDataLoss);
}

// HPG3 keeps a geometry's points sorted, not in the order MakeGeometry gave them: registration
// against either order gives the same pose.
TEST(PackedGeometryTest, RegistrationDoesNotDependOnThePointOrder) {
  SyntheticScene scene = MakeStreetScene(SceneOptions{});
  auto scan = [&](float x, float yaw, uint64_t seed) {
    LidarOptions lidar;
    lidar.seed = seed;
    PointCloud s = ScanScene(scene, x, 0, yaw, lidar), above;
    for (std::size_t i = 0; i < s.size(); ++i)
      if (s.z(i) > -1.4f) above.AddFrom(s, i);
    return MakeGeometry(above);
  };
  const PointCloud place = scan(40, 0, 1), query = scan(41.5f, 0.4f, 2);
  auto sorted = UnpackGeometry(PackGeometry(place), "g");
  auto plain = DecodeGeometry(EncodeGeometry(place), "g");
  ASSERT_TRUE(sorted.ok() && plain.ok());
  auto a = Register(query, *plain);
  auto b = Register(query, *sorted);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_NEAR(a->yaw, b->yaw, 1e-4);
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(a->translation[k], b->translation[k], 1e-3);
  EXPECT_NEAR(a->fitness, b->fitness, 1e-3);
}

// Real scans through the pipelines a map uses: what a place's model source and geometry cost.
TEST(PackedRealDataTest, KittiScansPackUnderTheirPlainSize) {
  HITPR_REQUIRE_SHARED_DATA(data);
  for (const char* name : {"bev-disc", "pnv"}) {
    auto pipeline = NamedPipeline(name);
    ASSERT_TRUE(pipeline.ok());
    std::size_t source = 0, geometry = 0, count = 0;
    for (const char* id : {"000000", "000005", "000095", "000199"}) {
      auto cloud = ReadCloud(data + "/kitti-scans/sequences/00/velodyne/" + id + ".bin");
      ASSERT_TRUE(cloud.ok()) << cloud.status();
      PointCloud metric, resampled;
      auto input = Preprocess(*cloud, *pipeline, &metric, nullptr, &resampled);
      ASSERT_TRUE(input.ok()) << input.status();
      const std::string s = PackModelSource(resampled, false);
      auto back = UnpackModelSource(s, id);
      ASSERT_TRUE(back.ok());
      EXPECT_TRUE(SameBits(back->cloud, PointCloud(std::vector<float>(resampled.xyz().begin(),
                                                                      resampled.xyz().end()))));
      source += s.size();
      geometry += PackGeometry(MakeGeometry(metric)).size();
      ++count;
    }
    std::printf("%s: model source %.0f B, geometry %.0f B per scan (HPM1 49,164 B)\n", name,
                static_cast<double>(source) / count, static_cast<double>(geometry) / count);
    // The lattice of bev-disc packs to a sixteenth; the voxel centroids of pnv, mostly distinct
    // floats kept bit for bit, hardly at all.
    EXPECT_LT(source / count, std::string(name) == "bev-disc" ? 49164u / 16 : 49164u);
  }
}

}  // namespace
}  // namespace hitpr::pointcloud
