#include "server/store.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "tests/test_support.h"

namespace hitpr::server {
namespace {

using ::testing::HasSubstr;

PlaceRecord Place(const std::string& map, const std::string& key, uint64_t hash, float v) {
  PlaceRecord p;
  p.map = map;
  p.session = "s1";
  p.timestamp = 12.5;
  p.pose = PoseData{{1, 2, 3}, {1, 0, 0, 0}};
  p.attributes = {{"a", "b"}, {"k", std::string("v\0w", 3)}};
  p.model_version = "tiny-1";
  p.idempotency_key = key;
  p.content_hash = hash;
  p.descriptor = {v, 1 - v, 0.5f};
  return p;
}

TEST(StoreTest, MapsAndPlacesRoundTripAcrossReopen) {
  const std::string dir = hitpr::testing::TempDir("store");
  {
    auto store = Store::Create({dir + "/h.db"});
    ASSERT_TRUE(store.ok()) << store.status();
    MapSettings s;
    s.index_type = "ivf";
    s.ivf_nprobe = 7;
    ASSERT_TRUE((*store)->CreateMap({"m", s, 100.0}).ok());
    EXPECT_EQ((*store)->CreateMap({"m", s, 1.0}).code(), absl::StatusCode::kAlreadyExists);
    std::vector<PlaceRecord> places = {Place("m", "k1", 5, 0.1f), Place("m", "", 6, 0.2f)};
    auto r = (*store)->InsertPlaces(places);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ((*r)[0].id, 1u);
    EXPECT_EQ((*r)[1].id, 2u);
  }
  auto store = Store::Create({dir + "/h.db"});
  ASSERT_TRUE(store.ok());
  auto maps = (*store)->ListMaps();
  ASSERT_EQ(maps->size(), 1u);
  EXPECT_EQ((*maps)[0].settings.index_type, "ivf");
  EXPECT_EQ((*maps)[0].settings.ivf_nprobe, 7);
  EXPECT_DOUBLE_EQ((*maps)[0].created_at, 100.0);
  auto p = (*store)->GetPlace("m", 1, true);
  ASSERT_TRUE(p.ok());
  EXPECT_EQ(p->session, "s1");
  EXPECT_EQ(p->attributes[1].second, std::string("v\0w", 3));
  EXPECT_DOUBLE_EQ(p->pose->position[2], 3);
  EXPECT_EQ(p->descriptor, (std::vector<float>{0.1f, 0.9f, 0.5f}));
  EXPECT_EQ(p->idempotency_key, "k1");
  EXPECT_EQ((*store)->GetPlace("other", 1, false).status().code(), absl::StatusCode::kNotFound);
}

TEST(StoreTest, IdempotencyKeysAndIdsNeverReused) {
  const std::string dir = hitpr::testing::TempDir("store_idem");
  auto store = Store::Create({dir + "/h.db"});
  ASSERT_TRUE((*store)->CreateMap({"m", {}, 1}).ok());
  std::vector<PlaceRecord> a = {Place("m", "k", 1, 0.1f)};
  auto r1 = (*store)->InsertPlaces(a);
  std::vector<PlaceRecord> b = {Place("m", "k", 1, 0.1f), Place("m", "k", 2, 0.3f),
                                Place("m", "new", 3, 0.4f), Place("m", "new", 3, 0.4f)};
  auto r2 = (*store)->InsertPlaces(b);
  ASSERT_TRUE(r2.ok());
  EXPECT_TRUE((*r2)[0].duplicate);
  EXPECT_EQ((*r2)[0].id, (*r1)[0].id);
  EXPECT_THAT(std::string((*r2)[1].status.message()), HasSubstr("other content"));
  EXPECT_FALSE((*r2)[2].duplicate);
  EXPECT_TRUE((*r2)[3].duplicate);  // a repeat inside the same group
  EXPECT_EQ((*r2)[3].id, (*r2)[2].id);
  EXPECT_EQ(*(*store)->CountPlaces("m"), 2u);
  auto deleted = (*store)->DeletePlaces("m", {(*r2)[2].id, 999}, "");
  EXPECT_EQ(deleted->size(), 1u);
  std::vector<PlaceRecord> c = {Place("m", "", 4, 0.5f)};
  auto r3 = (*store)->InsertPlaces(c);
  EXPECT_GT((*r3)[0].id, (*r2)[2].id);  // AUTOINCREMENT: a deleted id is not reused
  auto by_session = (*store)->DeletePlaces("m", {}, "s1");
  EXPECT_EQ(by_session->size(), 2u);
  EXPECT_EQ(*(*store)->DeleteMap("m"), 0u);
  EXPECT_EQ((*store)->DeleteMap("m").status().code(), absl::StatusCode::kNotFound);
}

TEST(StoreTest, SettingsEncoding) {
  MapSettings s;
  s.pipeline = "bev";
  s.hnsw_m = 48;
  s.pca_dim = 64;
  auto back = DecodeSettings(EncodeSettings(s));
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->pipeline, "bev");
  EXPECT_EQ(back->hnsw_m, 48);
  EXPECT_EQ(back->pca_dim, 64);
  EXPECT_FALSE(DecodeSettings("hnsw_m=x").ok());
}

}  // namespace
}  // namespace hitpr::server
