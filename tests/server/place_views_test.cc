// Place views (server/place_views.h): what a map with them stores, searches, keeps across a
// restart, deletes, exports and imports.

#include "server/place_views.h"

#include <gtest/gtest.h>

#include <cmath>

#include "pointcloud/packed.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/synthetic.h"
#include "server/core.h"
#include "server/index.h"
#include "tests/server/test_util.h"
#include "tests/test_support.h"

namespace hitpr::server {
namespace {

class PlaceViewsTest : public ::testing::Test {
 protected:
  PlaceViewsTest() : scene_(pointcloud::MakeStreetScene({})) {}

  PointCloud Scan(float x, uint64_t seed) const {
    pointcloud::LidarOptions lidar;
    lidar.seed = seed;
    return pointcloud::ScanScene(scene_, x, 0.f, 0.f, lidar);
  }
  static MapCore::Deadline Later() { return testing::Later(); }
  std::unique_ptr<MapCore> Open(const std::string& dir) { return testing::OpenTinyCore(dir); }
  std::vector<uint64_t> AddDrive(MapCore& core, const std::string& map) {
    std::vector<PlaceInput> group;
    for (int i = 0; i < 6; ++i) {
      PlaceInput p;
      p.cloud = CloudInput{Scan(20.f + 12 * i, 100 + i), true};
      group.push_back(std::move(p));
    }
    return testing::AddAll(core, map, std::move(group));
  }
  // The descriptor of view `v` of a place, computed here from its exported model source with
  // the public pieces (PlaceViewInputs, the model through ComputeDescriptor).
  std::vector<float> ViewDescriptor(MapCore& core, const std::string& map, uint64_t id, int v) {
    auto page = core.ExportPlaces(map, id - 1, 1, false, true);
    EXPECT_TRUE(page.ok() && page->size() == 1u);
    auto src = pointcloud::UnpackModelSource((*page)[0].source, "source");
    EXPECT_TRUE(src.ok()) << src.status();
    auto pipeline = pointcloud::NamedPipeline("bev-disc");
    pipeline->num_points = 256;  // the tiny model's
    auto views = PlaceViewInputs(*src, *pipeline, 8, 9);
    EXPECT_TRUE(views[v].has_value());
    auto d = core.ComputeDescriptor(map, CloudInput{*views[v], false}, Later());
    EXPECT_TRUE(d.ok()) << d.status();
    return *d;
  }

  pointcloud::SyntheticScene scene_;
};

TEST(PlaceViewsLayoutTest, StoredRowsCarryTheDescriptorThenItsViews) {
  EXPECT_EQ(StoredViews(64, 64, 8), 0);
  EXPECT_EQ(StoredViews(64 * 9, 64, 8), 8);
  EXPECT_EQ(StoredViews(64 * 9, 64, 0), -1);
  EXPECT_EQ(StoredViews(65, 64, 8), -1);
  EXPECT_EQ(PlaceOfView(ViewId(41, 7)), 41u);
  EXPECT_NE(ViewId(41, 7), ViewId(42, 0));
  std::vector<float> d = {1, 0};
  const std::vector<float> stored =
      StoredDescriptor(d, {std::vector<float>{0, 1}, std::nullopt, std::vector<float>{0.6f, 0.8f}});
  EXPECT_EQ(stored, (std::vector<float>{1, 0, 0, 1, 0, 0, 0.6f, 0.8f}));
  std::vector<float> cut = stored;
  DropViews(cut, 2, 3);
  EXPECT_EQ(cut, d);
  // Rows into two indexes: the zero view is left out.
  MapSettings flat;
  flat.index_type = IndexType::kFlat;
  auto index = MapIndex::Create(2, flat), views = MapIndex::Create(2, flat);
  ASSERT_TRUE(index.ok() && views.ok());
  IndexRows rows(2, 3);
  EXPECT_TRUE(rows.Add(5, stored, {}));
  EXPECT_TRUE(rows.Add(6, {0, 1}, {}));  // a descriptor alone
  EXPECT_FALSE(rows.Add(7, {1, 0, 0}, {}));
  ASSERT_TRUE(rows.AddTo(**index, views->get()).ok());
  EXPECT_EQ((*index)->size(), 2u);
  EXPECT_EQ((*views)->Ids(), (std::vector<uint64_t>{ViewId(5, 0), ViewId(5, 2)}));
  const float q[2] = {0.6f, 0.8f};
  auto hits = SearchViews(**views, q, 1, 3, {});
  ASSERT_TRUE(hits.ok());
  ASSERT_EQ(hits->size(), 1u);
  EXPECT_EQ((*hits)[0].first, 5u);
  EXPECT_NEAR((*hits)[0].second, 1.f, 1e-6);
  EXPECT_EQ(MergeBest({{1, 0.2f}, {2, 0.5f}, {1, 0.7f}, {3, 0.5f}}, 2),
            (std::vector<std::pair<uint64_t, float>>{{1, 0.7f}, {2, 0.5f}}));
}

TEST_F(PlaceViewsTest, EachPlaceIsFoundByItsOwnViewsAcrossARestartUntilDeleted) {
  const std::string dir = hitpr::testing::TempDir("place_views");
  auto core = Open(dir);
  MapSettings with, without;
  with.pipeline = without.pipeline = Pipeline::kBevDisc;
  with.place_views = 8;
  MapSettings too_many = with;
  too_many.place_views = MapSettings::kMaxPlaceViews + 1;
  EXPECT_EQ(core->CreateMap("bad", too_many).status().code(), absl::StatusCode::kInvalidArgument);
  ASSERT_TRUE(core->CreateMap("views", with).ok());
  ASSERT_TRUE(core->CreateMap("plain", without).ok());
  const std::vector<uint64_t> ids = AddDrive(*core, "views");
  const std::vector<uint64_t> plain_ids = AddDrive(*core, "plain");
  // The API shows each place's descriptor alone, the same as without views.
  for (std::size_t i = 0; i < ids.size(); ++i) {
    auto a = core->GetPlace("views", ids[i], true), b = core->GetPlace("plain", plain_ids[i], true);
    ASSERT_TRUE(a.ok() && b.ok());
    ASSERT_EQ(a->descriptor.size(), 64u);
    for (std::size_t k = 0; k < 64; ++k) EXPECT_NEAR(a->descriptor[k], b->descriptor[k], 1e-5);
  }
  auto exported = core->ExportPlaces("views", 0, 100, false, true);
  ASSERT_TRUE(exported.ok());
  for (const PlaceRecord& p : *exported) EXPECT_EQ(p.descriptor.size(), 64u);
  // A place's own view, as a query, finds it with the view's score (1 to float precision),
  // where the map without views scores no place that high.
  auto check = [&](MapCore& c, const std::string& map, uint64_t id, int v, bool expect_found) {
    const std::vector<float> d = ViewDescriptor(c, map, id, v);
    auto hits = c.QueryByDescriptor(map, d, 3, {});
    ASSERT_TRUE(hits.ok()) << hits.status();
    ASSERT_FALSE(hits->empty());
    if (expect_found) {
      EXPECT_EQ((*hits)[0].place.id, id) << "view " << v;
      EXPECT_NEAR((*hits)[0].score, 1.f, 1e-6) << "view " << v;
    } else {
      for (const Match& m : *hits) EXPECT_NE(m.place.id, id);
    }
  };
  for (int v : {0, 3, 6}) check(*core, "views", ids[2], v, true);
  {
    auto hits =
        core->QueryByDescriptor("plain", ViewDescriptor(*core, "plain", plain_ids[2], 3), 1, {});
    ASSERT_TRUE(hits.ok());
    EXPECT_LT((*hits)[0].score, 1.f - 1e-5f);
  }
  // A whole scan looks at places whole: the map with views answers it as the map without them.
  // A narrow view (a 90-degree wedge of it) is answered by the views too: every place scores
  // at least what it scores without them, and some more.
  auto scores = [&](const std::string& map, const std::vector<uint64_t>& of, const PointCloud& c) {
    auto m = core->Query(map, CloudInput{c, true}, 6, {}, Later());
    EXPECT_TRUE(m.ok()) << m.status();
    std::vector<float> out(of.size(), -2.f);
    if (!m.ok()) return out;
    for (const Match& match : *m)
      for (std::size_t i = 0; i < of.size(); ++i)
        if (match.place.id == of[i]) out[i] = match.score;
    return out;
  };
  const PointCloud whole = Scan(20.f + 12 * 2 + 1.f, 7);
  const auto whole_views = scores("views", ids, whole),
             whole_plain = scores("plain", plain_ids, whole);
  for (std::size_t i = 0; i < ids.size(); ++i) EXPECT_NEAR(whole_views[i], whole_plain[i], 1e-5);
  const PointCloud wedge = pointcloud::CropToFieldOfView(whole, 90);
  const auto wedge_views = scores("views", ids, wedge),
             wedge_plain = scores("plain", plain_ids, wedge);
  int higher = 0;
  for (std::size_t i = 0; i < ids.size(); ++i) {
    EXPECT_GE(wedge_views[i], wedge_plain[i] - 1e-5f) << "place " << i;
    higher += wedge_views[i] > wedge_plain[i] + 1e-6f;
  }
  EXPECT_GT(higher, 0);
  // Kept in the store: a restart searches the same views.
  core.reset();
  core = Open(dir);
  bool listed = false;
  for (const MapInfo& m : core->ListMaps())
    if (m.record.name == "views") listed = m.record.settings.place_views == 8;
  EXPECT_TRUE(listed);
  check(*core, "views", ids[4], 5, true);
  // An import (descriptor and source, as `hitpr map import` sends) makes the views anew.
  ASSERT_TRUE(core->CreateMap("copy", with).ok());
  std::vector<uint64_t> copy_ids;
  {
    auto page = core->ExportPlaces("views", 0, 100, false, true);
    ASSERT_TRUE(page.ok());
    std::vector<PlaceInput> group;
    for (const PlaceRecord& p : *page) {
      PlaceInput in;
      in.descriptor = p.descriptor;
      in.source = p.source;
      group.push_back(std::move(in));
    }
    auto added = core->AddPlaces("copy", std::move(group), Later());
    ASSERT_TRUE(added.ok()) << added.status();
    for (const auto& r : *added) {
      ASSERT_TRUE(r.status.ok()) << r.status;
      copy_ids.push_back(r.id);
    }
    check(*core, "copy", copy_ids[1], 7, true);
  }
  // Deleted with its place.
  auto deleted = core->DeletePlaces("views", {ids[4]}, "");
  ASSERT_TRUE(deleted.ok());
  const std::vector<float> gone = ViewDescriptor(*core, "copy", copy_ids[4], 5);
  auto hits = core->QueryByDescriptor("views", gone, 6, {});
  ASSERT_TRUE(hits.ok());
  for (const Match& m : *hits) EXPECT_NE(m.place.id, ids[4]);
  // Its memory counts the views' index: the same places with 8 views take about 9 times the
  // bytes of the map without them (each view one more row of the descriptor's size).
  uint64_t with_bytes = 0, plain_bytes = 0;
  for (const MapStats& m : core->Stats(false).maps) {
    if (m.name == "copy") with_bytes = m.index_bytes;
    if (m.name == "plain") plain_bytes = m.index_bytes;
  }
  ASSERT_GT(plain_bytes, 0u);
  EXPECT_GT(with_bytes, 6 * plain_bytes);
}

// A group of places whose views outnumber the batcher's queue is added whole: the group waits
// for what it started before it starts more.
TEST_F(PlaceViewsTest, AGroupLargerThanTheQueueIsAddedWhole) {
  CoreOptions o;
  o.data_dir = hitpr::testing::TempDir("place_views_queue");
  o.model = testing::TinyModel();
  o.batcher.max_queue_requests = 20;  // two places' clouds (1 + 8 each), not three
  auto core = MapCore::Create(o);
  ASSERT_TRUE(core.ok()) << core.status();
  MapSettings with;
  with.pipeline = Pipeline::kBevDisc;
  with.place_views = 8;
  ASSERT_TRUE((*core)->CreateMap("views", with).ok());
  EXPECT_EQ(AddDrive(**core, "views").size(), 6u);  // 54 clouds through a queue of 20
}

}  // namespace
}  // namespace hitpr::server
