#include "server/core.h"

#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "pointcloud/preprocess.h"
#include "tests/server/test_util.h"
#include "tests/test_support.h"

namespace hitpr::server {
namespace {

CoreOptions Options(const std::string& dir) {
  CoreOptions o;
  o.data_dir = dir;
  o.model = testing::TinyModel();
  return o;
}

// Random sequences of adds (clouds and descriptors, with and without keys), deletes by id and
// by session, and restarts: after every step the store and every index hold the same ids,
// and a descriptor query finds each live place as its own nearest neighbour.
TEST(CoreTest, StoreAndIndexAgreeAfterRandomAddsDeletesAndRestarts) {
  const std::string dir = hitpr::testing::TempDir("core_random");
  std::mt19937_64 rng(42);
  auto core = MapCore::Create(Options(dir));
  ASSERT_TRUE(core.ok()) << core.status();
  MapSettings hnsw;
  hnsw.index_type = "hnsw";
  ASSERT_TRUE((*core)->CreateMap("flat", {}).ok());
  ASSERT_TRUE((*core)->CreateMap("graph", hnsw).ok());
  std::vector<std::pair<std::string, uint64_t>> live;
  const auto deadline = [] { return std::chrono::steady_clock::now() + std::chrono::seconds(60); };
  for (int step = 0; step < 40; ++step) {
    const int op = static_cast<int>(rng() % 10);
    const std::string map = rng() % 2 ? "flat" : "graph";
    if (op < 6) {
      std::vector<PlaceInput> group;
      const int n = 1 + static_cast<int>(rng() % 6);
      for (int i = 0; i < n; ++i) {
        PlaceInput p;
        if (rng() % 3) {
          p.cloud = CloudInput{testing::ModelInput(rng()), false};
        } else {
          p.descriptor.resize(64);
          for (float& v : p.descriptor) v = static_cast<float>(rng() % 1000) / 1000.f - 0.5f;
        }
        p.session = "s" + std::to_string(rng() % 3);
        p.timestamp = step;
        if (rng() % 2) p.idempotency_key = "k" + std::to_string(rng() % 50);
        group.push_back(std::move(p));
      }
      auto r = (*core)->AddPlaces(map, std::move(group), deadline());
      ASSERT_TRUE(r.ok()) << r.status();
      for (const auto& a : *r)
        if (a.status.ok() && !a.duplicate) live.push_back({map, a.id});
    } else if (op < 8 && !live.empty()) {
      const std::size_t i = rng() % live.size();
      auto n = (*core)->DeletePlaces(live[i].first, {live[i].second}, "");
      ASSERT_TRUE(n.ok());
      EXPECT_EQ(*n, 1u);
      live.erase(live.begin() + static_cast<std::ptrdiff_t>(i));
    } else if (op == 8) {
      const std::string session = "s" + std::to_string(rng() % 3);
      ASSERT_TRUE((*core)->DeletePlaces(map, {}, session).ok());
      std::vector<std::pair<std::string, uint64_t>> kept;
      for (const auto& [m, id] : live) {
        auto p = (*core)->GetPlace(m, id, false);
        if (p.ok()) kept.push_back({m, id});
      }
      live = kept;
    } else {
      core->reset();
      core = MapCore::Create(Options(dir));
      ASSERT_TRUE(core.ok()) << core.status();
    }
    ASSERT_TRUE((*core)->CheckConsistency().ok()) << "step " << step << ": " << (*core)->CheckConsistency();
  }
  uint64_t total = 0;
  for (const auto& m : (*core)->ListMaps()) total += m.num_places;
  EXPECT_EQ(total, live.size());
  for (const auto& [map, id] : live) {
    auto p = (*core)->GetPlace(map, id, true);
    ASSERT_TRUE(p.ok());
    auto m = (*core)->QueryByDescriptor(map, p->descriptor, 1, {});
    ASSERT_TRUE(m.ok());
    ASSERT_EQ(m->size(), 1u);
    EXPECT_NEAR((*m)[0].score, 1.f, 1e-5);
  }
}

// Query-time rotation: with query_rotations = 4 a query turned by 90 degrees is embedded as
// four copies, one of which is the stored cloud again, so the stored place comes back with a
// score of 1; without rotations the same query scores lower.
TEST(CoreTest, QueryRotationsFindATurnedRevisit) {
  auto turned = testing::ModelInput(7);
  pointcloud::RotateAboutZ(turned, M_PI / 2);
  const auto deadline = [] { return std::chrono::steady_clock::now() + std::chrono::seconds(60); };
  float score[2] = {0, 0};
  for (int rotations : {1, 4}) {
    const std::string dir = hitpr::testing::TempDir("core_rot" + std::to_string(rotations));
    CoreOptions o = Options(dir);
    o.model.query_rotations = rotations;
    auto core = MapCore::Create(o);
    ASSERT_TRUE(core.ok()) << core.status();
    ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
    std::vector<PlaceInput> group;
    for (uint64_t seed = 1; seed <= 10; ++seed) {
      PlaceInput p;
      p.cloud = CloudInput{testing::ModelInput(seed), false};
      group.push_back(std::move(p));
    }
    auto added = (*core)->AddPlaces("m", std::move(group), deadline());
    ASSERT_TRUE(added.ok()) << added.status();
    const uint64_t target = (*added)[6].id;  // seed 7
    auto m = (*core)->Query("m", CloudInput{turned, false}, 10, {}, deadline());
    ASSERT_TRUE(m.ok()) << m.status();
    ASSERT_EQ(m->size(), 10u);
    for (std::size_t i = 1; i < m->size(); ++i) EXPECT_GE((*m)[i - 1].score, (*m)[i].score);
    for (const auto& match : *m)
      if (match.place.id == target) score[rotations == 4] = match.score;
    if (rotations == 4) {
      EXPECT_EQ((*m)[0].place.id, target);
      EXPECT_NEAR((*m)[0].score, 1.f, 1e-4);
    }
  }
  // Random-initialised descriptors are all close together, so compare distances 1 - score.
  std::printf("1 - score of the turned revisit: %.3g without, %.3g with 4 query rotations\n",
              1 - score[0], 1 - score[1]);
  EXPECT_LT(1 - score[1], 0.1 * (1 - score[0]));
}

}  // namespace
}  // namespace hitpr::server
