#include "server/core.h"

#include <gtest/gtest.h>

#include <cmath>
#include <condition_variable>
#include <filesystem>
#include <mutex>
#include <random>
#include <thread>

#include "absl/time/clock.h"
#include "common/strings.h"
#include "pointcloud/preprocess.h"
#include "server/job_queue.h"
#include "server/map_registry.h"
#include "server/store.h"
#include "server/store_factory.h"
#include "tests/server/poisoned_model.h"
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
  hnsw.index_type = IndexType::kHnsw;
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
    ASSERT_TRUE((*core)->CheckConsistency().ok())
        << "step " << step << ": " << (*core)->CheckConsistency();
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
  EXPECT_LT(1 - score[1], 0.1 * (1 - score[0]));
}

using testing::UnitDescriptor;

// A store whose map "bad" holds a row that cannot be indexed (a NaN descriptor, as older
// versions could store): start-up serves the other maps, "bad" answers FAILED_PRECONDITION
// with the reason, GetStats shows it, and RebuildMap(drop_invalid) brings it back.
TEST(CoreTest, APoisonedMapLoadsAsUnavailableAndCanBeRepaired) {
  const std::string dir = hitpr::testing::TempDir("core_poison");
  const std::string version =
      (*model::DescriptorExtractor::Create(testing::TinyModel()))->model_version();
  {
    auto store = OpenStore({dir + "/hitpr.db", ""});
    ASSERT_TRUE(store.ok()) << store.status();
    for (const char* name : {"good", "bad", "worse"})
      ASSERT_TRUE((*store)->CreateMap({name, {}, 1.0}).ok());
    for (const char* name : {"good", "bad", "worse"}) {
      std::vector<PlaceRecord> rows;
      for (uint64_t i = 0; i < 5; ++i) {
        PlaceRecord p;
        p.map = name;
        p.model_version = version;
        p.descriptor = UnitDescriptor(i);
        if (std::string(name) != "good" && i == 2) p.descriptor[10] = std::nanf("");
        rows.push_back(p);
      }
      ASSERT_TRUE((*store)->InsertPlaces(rows).ok());
    }
  }
  auto core = MapCore::Create(Options(dir));
  ASSERT_TRUE(core.ok()) << "one map's content must not stop start-up: " << core.status();
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  auto good = (*core)->QueryByDescriptor("good", UnitDescriptor(3), 1, {});
  ASSERT_TRUE(good.ok()) << good.status();
  EXPECT_NEAR((*good)[0].score, 1.f, 1e-5);
  auto bad = (*core)->QueryByDescriptor("bad", UnitDescriptor(3), 1, {});
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_NE(std::string(bad.status().message())
                .find("map 'bad' is unavailable: 1 stored places have non-finite "
                      "descriptors (first: place "),
            std::string::npos)
      << bad.status();
  PlaceInput p;
  p.descriptor = UnitDescriptor(9);
  EXPECT_EQ((*core)->AddPlaces("bad", {p}, deadline).status().code(),
            absl::StatusCode::kFailedPrecondition);
  const CoreStats stats = (*core)->Stats();
  ASSERT_EQ(stats.maps.size(), 3u);
  for (const MapStats& m : stats.maps) EXPECT_EQ(m.unavailable.empty(), m.name == "good") << m.name;
  EXPECT_TRUE((*core)->CheckConsistency().ok());
  // Repair without a restart: without drop_invalid the rebuild still cannot index it.
  EXPECT_EQ((*core)->RebuildMap("bad", false).status().code(),
            absl::StatusCode::kFailedPrecondition);
  auto dropped = (*core)->RebuildMap("bad", true);
  ASSERT_TRUE(dropped.ok()) << dropped.status();
  EXPECT_EQ(*dropped, 1u);
  auto repaired = (*core)->QueryByDescriptor("bad", UnitDescriptor(3), 5, {});
  ASSERT_TRUE(repaired.ok()) << repaired.status();
  EXPECT_EQ(repaired->size(), 4u);
  EXPECT_NEAR((*repaired)[0].score, 1.f, 1e-5);
  // An unavailable map can be deleted.
  auto deleted = (*core)->DeleteMap("worse");
  ASSERT_TRUE(deleted.ok()) << deleted.status();
  EXPECT_EQ(*deleted, 5u);
  EXPECT_EQ((*core)->ListMaps().size(), 2u);
  EXPECT_TRUE((*core)->CheckConsistency().ok());
}

// A model that outputs NaN: the request fails with INTERNAL, nothing is stored or indexed.
TEST(CoreTest, ANonFiniteDescriptorIsNeverStored) {
  const std::string dir = hitpr::testing::TempDir("core_nan_model");
  ASSERT_TRUE(testing::WriteNanModel(dir + "/nan.pt"));
  CoreOptions o = Options(dir + "/data");
  o.model.checkpoint = dir + "/nan.pt";
  auto core = MapCore::Create(o);
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  PlaceInput p;
  p.cloud = CloudInput{testing::ModelInput(1), false};
  auto r = (*core)->AddPlaces("m", {p}, deadline);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ((*r)[0].status.code(), absl::StatusCode::kInternal);
  EXPECT_NE(std::string((*r)[0].status.message()).find("non-finite descriptor"), std::string::npos);
  EXPECT_EQ((*core)->ListMaps()[0].num_places, 0u);
  auto q = (*core)->Query("m", CloudInput{testing::ModelInput(1), false}, 1, {}, deadline);
  EXPECT_EQ(q.status().code(), absl::StatusCode::kInternal);
  auto d = (*core)->ComputeDescriptor("m", CloudInput{testing::ModelInput(1), false}, deadline);
  EXPECT_EQ(d.status().code(), absl::StatusCode::kInternal);
}

// IVF training that FAISS refuses (more lists than places to train on) is the index's
// problem: every valid place is stored and indexed, and search stays exact.
TEST(CoreTest, AFailedIvfTrainingKeepsEveryPlaceAndExactSearch) {
  const std::string dir = hitpr::testing::TempDir("core_ivf_fail");
  auto core = MapCore::Create(Options(dir));
  ASSERT_TRUE(core.ok()) << core.status();
  MapSettings ivf;
  ivf.index_type = IndexType::kIvf;
  ivf.ivf_nlist = 4096;  // k-means needs at least 4096 training points; 1,100 are there
  ASSERT_TRUE((*core)->CreateMap("m", ivf).ok());
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  std::vector<uint64_t> ids;
  for (int group = 0; group < 11; ++group) {
    std::vector<PlaceInput> places;
    for (int i = 0; i < 100; ++i) {
      PlaceInput p;
      p.descriptor = UnitDescriptor(100 * group + i);
      places.push_back(std::move(p));
    }
    auto r = (*core)->AddPlaces("m", std::move(places), deadline);
    ASSERT_TRUE(r.ok()) << "group " << group << ": " << r.status();
    for (const auto& a : *r) {
      ASSERT_TRUE(a.status.ok()) << a.status;
      ids.push_back(a.id);
    }
  }
  EXPECT_EQ((*core)->ListMaps()[0].num_places, 1100u);
  EXPECT_TRUE((*core)->CheckConsistency().ok());
  for (int i : {0, 517, 1099}) {
    auto m = (*core)->QueryByDescriptor("m", UnitDescriptor(i), 1, {});
    ASSERT_TRUE(m.ok()) << m.status();
    EXPECT_EQ((*m)[0].place.id, ids[i]);
  }
}

// Map "m": IVF probing 2 lists (few: another training would answer differently), 1,500 places
// of UnitDescriptor(0..1499), ids 1..1500.
void MakeIvfMapOf1500(MapCore& core) {
  MapSettings ivf;
  ivf.index_type = IndexType::kIvf;
  ivf.ivf_nprobe = 2;
  ASSERT_TRUE(core.CreateMap("m", ivf).ok());
  std::vector<PlaceInput> places;
  for (int i = 0; i < 1500; ++i) {
    PlaceInput p;
    p.descriptor = UnitDescriptor(i);
    places.push_back(std::move(p));
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  ASSERT_TRUE(core.AddPlaces("m", std::move(places), deadline).ok());
}

// A restart reuses the map's kept IVF training: the index is not trained again (the same
// training time in the stats), answers as before, and deleting the map deletes the file.
TEST(CoreTest, ARestartKeepsTheIvfTrainingAndAnswersAsBefore) {
  const std::string dir = hitpr::testing::TempDir("core_ivf_keep");
  auto core = MapCore::Create(Options(dir));
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_NO_FATAL_FAILURE(MakeIvfMapOf1500(**core));
  auto trained_at = [](MapCore& c) {
    for (const MapStats& s : c.Stats().maps) return s.index_trained_at;
    return 0.0;
  };
  const double before = trained_at(**core);
  ASSERT_GT(before, 0);
  std::vector<std::vector<Match>> answers;
  for (int i = 0; i < 40; ++i) {
    auto m = (*core)->QueryByDescriptor("m", UnitDescriptor(5000 + i), 5, {});
    ASSERT_TRUE(m.ok()) << m.status();
    answers.push_back(*m);
  }
  const std::string kept = (*core)->TrainingPath("m");
  EXPECT_TRUE(std::filesystem::exists(kept)) << kept;
  core->reset();
  absl::SleepFor(absl::Milliseconds(20));
  core = MapCore::Create(Options(dir));
  ASSERT_TRUE(core.ok()) << core.status();
  EXPECT_EQ(trained_at(**core), before);  // loaded, not trained again
  for (int i = 0; i < 40; ++i) {
    auto m = (*core)->QueryByDescriptor("m", UnitDescriptor(5000 + i), 5, {});
    ASSERT_TRUE(m.ok());
    ASSERT_EQ(m->size(), answers[i].size());
    for (std::size_t r = 0; r < m->size(); ++r) {
      EXPECT_EQ((*m)[r].place.id, answers[i][r].place.id) << "query " << i << " rank " << r;
    }
  }
  // A damaged file is ignored (logged): the index trains again and serves.
  ASSERT_TRUE(WriteStringToFile(kept, "HPT1 damaged").ok());
  core->reset();
  core = MapCore::Create(Options(dir));
  ASSERT_TRUE(core.ok()) << core.status();
  EXPECT_GT(trained_at(**core), before);
  EXPECT_TRUE((*core)->QueryByDescriptor("m", UnitDescriptor(1), 1, {}).ok());
  ASSERT_TRUE((*core)->DeleteMap("m").ok());
  EXPECT_FALSE(std::filesystem::exists(kept));
}

// Past CoreOptions::index_exact_in_memory_max places an IVF map keeps its exact copy in a file
// of data_dir/index/: it answers as before a restart, which makes the file again from the
// store (a stale one of a crashed process is removed), and deleting the map removes it.
TEST(CoreTest, AnIvfMapPastTheThresholdKeepsItsExactCopyInAFile) {
  const std::string dir = hitpr::testing::TempDir("core_exact_file");
  CoreOptions options = Options(dir);
  options.index_exact_in_memory_max = 1000;
  auto vector_files = [&] {
    int n = 0;
    for (const auto& e : std::filesystem::directory_iterator(dir + "/index"))
      n += e.path().extension() == ".vectors";
    return n;
  };
  auto core = MapCore::Create(options);
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_NO_FATAL_FAILURE(MakeIvfMapOf1500(**core));
  EXPECT_EQ(vector_files(), 1);
  std::vector<std::vector<Match>> answers;
  for (int i = 0; i < 40; ++i) {
    auto m = (*core)->QueryByDescriptor("m", UnitDescriptor(i * 37), 5, {});
    ASSERT_TRUE(m.ok()) << m.status();
    ASSERT_EQ((*m)[0].place.id, static_cast<uint64_t>(i * 37 + 1));  // its own place, exactly
    answers.push_back(*m);
  }
  // A rebuild beside the serving index stages the new one's lists in a file, switches, reads
  // them back: the same answers, one exact copy's file left, no staging file.
  auto same_answers = [&](const std::string& after) {
    EXPECT_EQ(vector_files(), 1) << after;
    for (const auto& e : std::filesystem::directory_iterator(dir + "/index"))
      EXPECT_NE(e.path().extension(), ".staged") << after << ": " << e.path();
    for (int i = 0; i < 40; ++i) {
      auto m = (*core)->QueryByDescriptor("m", UnitDescriptor(i * 37), 5, {});
      ASSERT_TRUE(m.ok()) << after << ": " << m.status();
      ASSERT_EQ(m->size(), answers[i].size()) << after;
      for (std::size_t r = 0; r < m->size(); ++r) {
        EXPECT_EQ((*m)[r].place.id, answers[i][r].place.id)
            << after << ": query " << i << " rank " << r;
      }
    }
  };
  ASSERT_TRUE((*core)->RebuildMap("m", false).ok());
  same_answers("the rebuild");
  // A snapshot restored over the serving map builds beside it the same way.
  auto snapshot = (*core)->CreateSnapshot("m");
  ASSERT_TRUE(snapshot.ok()) << snapshot.status();
  auto snapshot_file = (*core)->SnapshotPath(snapshot->id);
  ASSERT_TRUE(snapshot_file.ok()) << snapshot_file.status();
  auto restored = (*core)->RestoreSnapshot(*snapshot_file, {"m"}, /*replace=*/true);
  ASSERT_TRUE(restored.ok()) << restored.status();
  EXPECT_EQ(restored->places, 1500u);
  same_answers("the restore");
  core->reset();
  EXPECT_EQ(vector_files(), 0);  // removed with the index
  int lists = 0;                 // the places' lists, kept at the stop for the next start
  for (const auto& e : std::filesystem::directory_iterator(dir + "/index"))
    lists += e.path().extension() == ".lists";
  EXPECT_EQ(lists, 1);
  ASSERT_TRUE(WriteStringToFile(dir + "/index/0123.99.0.vectors", "stale").ok());
  core = MapCore::Create(options);
  ASSERT_TRUE(core.ok()) << core.status();
  EXPECT_EQ(vector_files(), 1);  // the stale one gone, the map's made again
  for (int i = 0; i < 40; ++i) {
    auto m = (*core)->QueryByDescriptor("m", UnitDescriptor(i * 37), 5, {});
    ASSERT_TRUE(m.ok());
    ASSERT_EQ(m->size(), answers[i].size());
    for (std::size_t r = 0; r < m->size(); ++r) {
      EXPECT_EQ((*m)[r].place.id, answers[i][r].place.id) << "query " << i << " rank " << r;
      EXPECT_FLOAT_EQ((*m)[r].score, answers[i][r].score);
    }
  }
  ASSERT_TRUE((*core)->DeletePlaces("m", {38}, "").ok());
  auto m = (*core)->QueryByDescriptor("m", UnitDescriptor(37), 1, {});
  ASSERT_TRUE(m.ok());
  EXPECT_NE((*m)[0].place.id, 38u);
  ASSERT_TRUE((*core)->DeleteMap("m").ok());
  EXPECT_EQ(vector_files(), 0);
}

// The map table on its own: one slot per name, Update's callback decides under the lock, a
// null slot removes the map, PutAll switches several maps at once and retires what it replaces.
TEST(MapRegistryTest, UpdateDecidesUnderTheLockAndPutAllRetiresWhatItReplaces) {
  MapRegistry registry;
  auto make = [](const std::string& name) {
    auto e = std::make_shared<MapEntry>();
    e->record.name = name;
    return e;
  };
  auto a = make("a");
  EXPECT_EQ(registry.Get("a"), nullptr);
  ASSERT_TRUE(registry
                  .Update("a",
                          [&](MapRegistry::Entry& slot) {
                            EXPECT_EQ(slot, nullptr);
                            slot = a;
                            return absl::OkStatus();
                          })
                  .ok());
  EXPECT_EQ(registry.Get("a"), a);
  EXPECT_EQ(a->state(), MapState::kServing);
  // A refusal leaves the slot as it was, and its status comes back.
  EXPECT_EQ(registry
                .Update("a",
                        [&](MapRegistry::Entry& slot) {
                          return slot ? absl::AlreadyExistsError("exists") : absl::OkStatus();
                        })
                .code(),
            absl::StatusCode::kAlreadyExists);
  EXPECT_EQ(registry.Get("a"), a);
  auto a2 = make("a"), b = make("b");
  registry.PutAll({a2, b});
  EXPECT_EQ(registry.Get("a"), a2);
  EXPECT_TRUE(a->retired);
  EXPECT_EQ(a->state(), MapState::kRetired);
  EXPECT_FALSE(a2->retired);
  ASSERT_EQ(registry.All().size(), 2u);
  EXPECT_EQ(registry.All()[0]->record.name, "a");
  ASSERT_TRUE(registry
                  .Update("b",
                          [&](MapRegistry::Entry& slot) {
                            slot = nullptr;
                            return absl::OkStatus();
                          })
                  .ok());
  EXPECT_EQ(registry.Get("b"), nullptr);
  EXPECT_EQ(registry.All().size(), 1u);
  // The state and its reason.
  a2->unavailable = "no model";
  EXPECT_EQ(a2->state(), MapState::kUnavailable);
  a2->restoring = true;
  EXPECT_EQ(a2->state(), MapState::kRestoring);
  EXPECT_STREQ(MapStateName(MapState::kUnavailable), "unavailable");
  EXPECT_NE(make("c")->generation, make("c")->generation);
}

// The job queue on its own: one job per map at a time (refused with the job named), jobs run in
// turn on one worker, a failure is recorded, a queued job reads as running, Stop waits.
TEST(JobQueueTest, OneJobPerMapRunInTurnFailuresRecorded) {
  std::mutex mu;
  std::condition_variable cv;
  bool release = false;
  std::vector<uint64_t> ran, failed;
  JobQueue queue(
      [&](const JobRecord& job) {
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] { return release; });
        ran.push_back(job.id);
        return job.id == 2 ? absl::InternalError("boom") : absl::OkStatus();
      },
      [&](const JobRecord& job, const absl::Status& s) {
        std::lock_guard<std::mutex> lock(mu);
        EXPECT_EQ(s.message(), "boom");
        failed.push_back(job.id);
      });
  uint64_t next = 1;
  auto create = [&](const std::string& map) {
    return [&, map]() -> absl::StatusOr<JobRecord> {
      JobRecord j;
      j.id = next++;
      j.map = map;
      j.state = JobState::kDone;  // as the store may say before the switch
      return j;
    };
  };
  auto a = queue.Submit("a", create("a"));
  ASSERT_TRUE(a.ok());
  auto again = queue.Submit("a", create("a"));
  EXPECT_EQ(again.status().code(), absl::StatusCode::kAlreadyExists);
  EXPECT_NE(std::string(again.status().message()).find("by job 1"), std::string::npos);
  EXPECT_EQ(next, 2u) << "a refused job was recorded";
  ASSERT_TRUE(queue.Submit("b", create("b")).ok());
  EXPECT_TRUE(queue.Busy("a"));
  EXPECT_EQ(queue.Live(*a).record.state, JobState::kRunning);
  queue.SetRate(1, 12.5);
  EXPECT_DOUBLE_EQ(queue.Live(*a).places_per_s, 12.5);
  {
    std::lock_guard<std::mutex> lock(mu);
    release = true;
  }
  cv.notify_all();
  for (int i = 0; i < 500 && (queue.Busy("a") || queue.Busy("b")); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  EXPECT_FALSE(queue.Busy("a"));
  EXPECT_FALSE(queue.Busy("b"));
  queue.Stop();
  EXPECT_TRUE(queue.stopping());
  std::lock_guard<std::mutex> lock(mu);
  EXPECT_EQ(ran, (std::vector<uint64_t>{1, 2}));
  EXPECT_EQ(failed, (std::vector<uint64_t>{2}));
  // Once done, the store's word stands.
  EXPECT_EQ(queue.Live(*a).record.state, JobState::kDone);
}

}  // namespace
}  // namespace hitpr::server
