// Re-embedding a map with another model (docs/lifecycle.md): a re-embedded map answers like a map
// freshly ingested with the new model, it serves and takes places during the job, a restart
// resumes the job, and what cannot be re-embedded is refused with the reason.

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <thread>

#include "pointcloud/packed.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/synthetic.h"
#include "server/core.h"
#include "server/place_views.h"
#include "tests/server/test_util.h"
#include "tests/test_support.h"

namespace hitpr::server {
namespace {

using ::testing::HasSubstr;

model::DescriptorExtractorOptions Model(uint64_t seed) {
  model::DescriptorExtractorOptions m = testing::TinyModel();
  m.seed = seed;
  return m;
}

CoreOptions Options(const std::string& dir, uint64_t default_seed,
                    std::vector<uint64_t> extra_seeds = {}) {
  CoreOptions o;
  o.data_dir = dir;
  o.model = Model(default_seed);
  for (uint64_t s : extra_seeds) o.extra_models.push_back(Model(s));
  return o;
}

std::string VersionOf(uint64_t seed) {
  auto e = model::DescriptorExtractor::Create(Model(seed));
  return e.ok() ? (*e)->model_version() : "";
}

MapCore::Deadline Later() { return std::chrono::steady_clock::now() + std::chrono::seconds(120); }

// A raw metric scan (the map's pnv pipeline makes the model input) or a client's model input.
PlaceInput Place(uint64_t i) {
  PlaceInput p;
  if (i % 3 == 0) {
    p.cloud = CloudInput{testing::ModelInput(1000 + i), false};
  } else {
    std::mt19937_64 rng(i);
    std::uniform_real_distribution<float> u(-30.f, 30.f), h(-1.5f, 2.f);
    PointCloud c;
    for (int k = 0; k < 3000; ++k) c.Add(u(rng), u(rng), h(rng));
    p.cloud = CloudInput{std::move(c), true};
  }
  p.session = "s";
  p.timestamp = static_cast<double>(i);
  p.idempotency_key = "k" + std::to_string(i);
  return p;
}

void Ingest(MapCore& core, const std::string& map, uint64_t from, uint64_t to) {
  std::vector<PlaceInput> group;
  for (uint64_t i = from; i < to; ++i) group.push_back(Place(i));
  auto r = core.AddPlaces(map, std::move(group), Later());
  ASSERT_TRUE(r.ok()) << r.status();
  for (const AddResult& a : *r) ASSERT_TRUE(a.status.ok()) << a.status;
}

// Places 0..n-1 ingested into map "m" of a new server whose default model is model 2: what
// a map re-embedded with model 2 must answer like. Null (and a failure) when that fails.
std::unique_ptr<MapCore> FreshlyIngested(const std::string& dir, uint64_t n) {
  auto core = MapCore::Create(Options(dir, 2));
  EXPECT_TRUE(core.ok()) << core.status();
  if (!core.ok() || !(*core)->CreateMap("m", {}).ok()) return nullptr;
  Ingest(**core, "m", 0, n);
  return std::move(*core);
}

JobInfo WaitDone(MapCore& core, uint64_t id, int seconds = 120) {
  JobInfo j;
  for (int i = 0; i < seconds * 50; ++i) {
    auto g = core.GetJob(id);
    EXPECT_TRUE(g.ok()) << g.status();
    if (!g.ok()) return j;
    j = *g;
    if (j.record.state != JobState::kRunning) return j;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ADD_FAILURE() << "job " << id << " still running after " << seconds << " s";
  return j;
}

// The top 5 of `queries` in `map`: ids and scores.
std::vector<std::vector<std::pair<uint64_t, float>>> TopK(MapCore& core, const std::string& map,
                                                          uint64_t queries) {
  std::vector<std::vector<std::pair<uint64_t, float>>> out;
  for (uint64_t q = 0; q < queries; ++q) {
    PlaceInput p = Place(q * 7 + 1);
    auto m = core.Query(map, std::move(*p.cloud), 5, {}, Later());
    EXPECT_TRUE(m.ok()) << m.status();
    if (!m.ok()) return out;
    std::vector<std::pair<uint64_t, float>> row;
    for (const Match& match : *m) row.emplace_back(match.place.id, match.score);
    out.push_back(row);
  }
  return out;
}

void ExpectSameAnswers(MapCore& a, const std::string& map_a, MapCore& b, const std::string& map_b,
                       uint64_t places) {
  const auto ta = TopK(a, map_a, 6), tb = TopK(b, map_b, 6);
  ASSERT_EQ(ta.size(), tb.size());
  for (std::size_t q = 0; q < ta.size(); ++q) {
    ASSERT_EQ(ta[q].size(), tb[q].size());
    for (std::size_t r = 0; r < ta[q].size(); ++r) {
      EXPECT_EQ(ta[q][r].first, tb[q][r].first) << "query " << q << " rank " << r;
      EXPECT_NEAR(ta[q][r].second, tb[q][r].second, 1e-5) << "query " << q << " rank " << r;
    }
  }
  // And every stored descriptor is the fresh one (to float rounding of another batch).
  for (uint64_t id = 1; id <= places; ++id) {
    auto pa = a.GetPlace(map_a, id, true);
    auto pb = b.GetPlace(map_b, id, true);
    ASSERT_TRUE(pa.ok() && pb.ok()) << id;
    EXPECT_EQ(pa->model_version, pb->model_version);
    ASSERT_EQ(pa->descriptor.size(), pb->descriptor.size());
    double worst = 0;
    for (std::size_t k = 0; k < pa->descriptor.size(); ++k)
      worst = std::max(worst, std::fabs(double(pa->descriptor[k]) - pb->descriptor[k]));
    EXPECT_LT(worst, 1e-5) << "place " << id;
  }
}

TEST(ReembedTest, AReembeddedMapAnswersLikeAFreshIngestWithTheNewModel) {
  const std::string dir = hitpr::testing::TempDir("reembed_exact");
  const std::string a = VersionOf(1), b = VersionOf(2);
  ASSERT_NE(a, b);
  auto core = MapCore::Create(Options(dir + "/one", 1, {2}));
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
  Ingest(**core, "m", 0, 45);
  EXPECT_EQ(*(*core)->MapModelVersion("m"), a);
  const auto before = TopK(**core, "m", 6);
  auto job = (*core)->ReembedMap("m", b);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->record.total, 45u);
  const JobInfo done = WaitDone(**core, job->record.id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  EXPECT_EQ(done.record.done, 45u);
  EXPECT_EQ(*(*core)->MapModelVersion("m"), b);
  EXPECT_TRUE((*core)->CheckConsistency().ok());
  // Another model answers otherwise: the test could tell a map that was not re-embedded.
  EXPECT_NE(before, TopK(**core, "m", 6));

  // The same places freshly ingested by a server whose model is the new one.
  const auto fresh = FreshlyIngested(dir + "/two", 45);
  ASSERT_NE(fresh, nullptr);
  ExpectSameAnswers(**core, "m", *fresh, "m", 45);

  // After a restart the map is served with its new model (the default is still the old one).
  core->reset();
  core = MapCore::Create(Options(dir + "/one", 1, {2}));
  ASSERT_TRUE(core.ok()) << core.status();
  EXPECT_EQ(*(*core)->MapModelVersion("m"), b);
  ExpectSameAnswers(**core, "m", *fresh, "m", 45);
}

// A map with place views: the job makes each place's views anew with the new model, from the
// same source, so that the map answers (through its views too) like a fresh ingest.
TEST(ReembedTest, AMapWithPlaceViewsGetsItsViewsAnew) {
  const std::string dir = hitpr::testing::TempDir("reembed_views");
  MapSettings views;
  views.pipeline = Pipeline::kBevDisc;
  views.place_views = 8;
  auto core = MapCore::Create(Options(dir + "/one", 1, {2}));
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_TRUE((*core)->CreateMap("v", views).ok());
  Ingest(**core, "v", 0, 12);
  auto job = (*core)->ReembedMap("v", VersionOf(2));
  ASSERT_TRUE(job.ok()) << job.status();
  const JobInfo done = WaitDone(**core, job->record.id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  EXPECT_TRUE((*core)->CheckConsistency().ok());
  auto fresh = MapCore::Create(Options(dir + "/two", 2));
  ASSERT_TRUE(fresh.ok()) << fresh.status();
  ASSERT_TRUE((*fresh)->CreateMap("v", views).ok());
  Ingest(**fresh, "v", 0, 12);
  ExpectSameAnswers(**core, "v", **fresh, "v", 12);
  // A place's own view under the new model finds it through the re-embedded views (score 1).
  auto page = (*fresh)->ExportPlaces("v", 0, 12, false, true);
  ASSERT_TRUE(page.ok());
  auto pipeline = pointcloud::NamedPipeline("bev-disc");
  pipeline->num_points = 256;  // the tiny model's
  int checked = 0;
  for (const PlaceRecord& p : *page) {
    auto src = pointcloud::UnpackModelSource(p.source, "source");
    ASSERT_TRUE(src.ok()) << src.status();
    auto inputs = PlaceViewInputs(*src, *pipeline, 8, 9);
    if (!inputs[3]) continue;
    auto d = (*fresh)->ComputeDescriptor("v", CloudInput{*inputs[3], false}, Later());
    ASSERT_TRUE(d.ok()) << d.status();
    auto hits = (*core)->QueryByDescriptor("v", *d, 1, {});
    ASSERT_TRUE(hits.ok());
    EXPECT_EQ((*hits)[0].place.id, p.id);
    EXPECT_NEAR((*hits)[0].score, 1.f, 1e-5);
    ++checked;
  }
  EXPECT_GE(checked, 6);
}

// Place views turned on for a map made without them, then off again, by re-embedding with
// the map's own model: each time the map answers as one created with those views, its settings
// say so, and a restart keeps them; the job records the views it sets.
TEST(ReembedTest, PlaceViewsAreTurnedOnAndOffWithTheMapsOwnModel) {
  const std::string dir = hitpr::testing::TempDir("reembed_views_on");
  MapSettings plain, views;
  plain.pipeline = views.pipeline = Pipeline::kBevDisc;
  views.place_views = 8;
  auto core = MapCore::Create(Options(dir + "/one", 1));
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_TRUE((*core)->CreateMap("m", plain).ok());
  Ingest(**core, "m", 0, 12);
  // The same places in a map made with views, on another server (the same place ids).
  auto made = MapCore::Create(Options(dir + "/two", 1));
  ASSERT_TRUE(made.ok()) << made.status();
  ASSERT_TRUE((*made)->CreateMap("m", views).ok());
  Ingest(**made, "m", 0, 12);
  for (int64_t bad : {int64_t{-1}, int64_t{9}, int64_t{4000000000}}) {
    auto refused = (*core)->ReembedMap("m", "", bad);
    EXPECT_EQ(refused.status().code(), absl::StatusCode::kInvalidArgument) << bad;
    EXPECT_THAT(refused.status().message(), HasSubstr("place_views")) << bad;
  }
  // Without place views nothing names the model.
  EXPECT_EQ((*core)->ReembedMap("m", "").status().code(), absl::StatusCode::kInvalidArgument);
  auto views_of = [](MapCore& c, const std::string& map) {
    for (const MapInfo& m : c.ListMaps())
      if (m.record.name == map) return m.record.settings.place_views;
    return -1;
  };
  // Each place's fourth view as a query: the score of the place it was cut from.
  auto view_scores = [](MapCore& c, const std::string& map) {
    std::vector<float> out;
    auto page = c.ExportPlaces(map, 0, 12, false, true);
    EXPECT_TRUE(page.ok());
    if (!page.ok()) return out;
    auto pipeline = pointcloud::NamedPipeline("bev-disc");
    pipeline->num_points = 256;  // the tiny model's
    for (const PlaceRecord& p : *page) {
      auto src = pointcloud::UnpackModelSource(p.source, "source");
      EXPECT_TRUE(src.ok()) << src.status();
      if (!src.ok()) return out;
      auto inputs = PlaceViewInputs(*src, *pipeline, 8, 9);
      if (!inputs[3]) continue;
      auto d = c.ComputeDescriptor(map, CloudInput{*inputs[3], false}, Later());
      EXPECT_TRUE(d.ok()) << d.status();
      if (!d.ok()) return out;
      auto hits = c.QueryByDescriptor(map, *d, 12, {});
      EXPECT_TRUE(hits.ok());
      if (!hits.ok()) return out;
      float score = -2.f;
      for (const Match& m : *hits)
        if (m.place.id == p.id) score = m.score;
      out.push_back(score);
    }
    return out;
  };
  auto all_near_one = [](const std::vector<float>& scores) {
    int n = 0;
    for (float s : scores) n += std::fabs(s - 1.f) < 1e-5f;
    return n;
  };
  const auto before = view_scores(**core, "m");
  ASSERT_GE(before.size(), 6u);
  EXPECT_EQ(all_near_one(before), 0);
  auto job = (*core)->ReembedMap("m", "", 8);
  ASSERT_TRUE(job.ok()) << job.status();
  EXPECT_EQ(job->record.model_version, VersionOf(1));
  EXPECT_EQ(job->record.place_views, 8);
  JobInfo done = WaitDone(**core, job->record.id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  EXPECT_TRUE((*core)->CheckConsistency().ok());
  EXPECT_EQ(views_of(**core, "m"), 8);
  ExpectSameAnswers(**core, "m", **made, "m", 12);
  const auto on = view_scores(**core, "m");
  EXPECT_EQ(all_near_one(on), static_cast<int>(on.size()));
  EXPECT_EQ(on.size(), before.size());
  // Kept across a restart: the settings, the views, the job's record.
  core->reset();
  core = MapCore::Create(Options(dir + "/one", 1));
  ASSERT_TRUE(core.ok()) << core.status();
  EXPECT_EQ(views_of(**core, "m"), 8);
  EXPECT_EQ(all_near_one(view_scores(**core, "m")), static_cast<int>(on.size()));
  auto again = (*core)->GetJob(job->record.id);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->record.place_views, 8);
  // Off again: the map answers as the one made without views.
  auto off = (*core)->ReembedMap("m", VersionOf(1), 0);
  ASSERT_TRUE(off.ok()) << off.status();
  done = WaitDone(**core, off->record.id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  EXPECT_EQ(views_of(**core, "m"), 0);
  EXPECT_EQ(all_near_one(view_scores(**core, "m")), 0);
  EXPECT_TRUE((*core)->CheckConsistency().ok());
  // A plain re-embedding keeps the map's views as they are.
  auto keep = (*made)->ReembedMap("m", VersionOf(1));
  ASSERT_TRUE(keep.ok()) << keep.status();
  EXPECT_EQ(keep->record.place_views, -1);
  done = WaitDone(**made, keep->record.id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  EXPECT_EQ(views_of(**made, "m"), 8);
  EXPECT_EQ(all_near_one(view_scores(**made, "m")), static_cast<int>(on.size()));
}

// An IVF map: the job trains the new index from its staged descriptors before its switch
// (MapIndex::Prepare), so the index it switches to was trained before the job's one store
// transaction (its finished_at), not in the switch with the writers held off; the map then
// answers as a fresh ingest with the new model (every list probed: the answers are exact),
// also after a restart. A rebuild that retrains trains anew, a plain one keeps the training.
TEST(ReembedTest, AnIvfMapsNewIndexIsTrainedBeforeItsSwitch) {
  const std::string dir = hitpr::testing::TempDir("reembed_ivf");
  const std::string b = VersionOf(2);
  MapSettings ivf;
  ivf.index_type = IndexType::kIvf;
  ivf.ivf_nlist = 8;
  ivf.ivf_nprobe = 8;
  constexpr uint64_t kPlaces = 1100;  // IVF from 1,024 places
  auto ingest = [&](MapCore& core) {
    ASSERT_TRUE(core.CreateMap("m", ivf).ok());
    for (uint64_t from = 0; from < kPlaces; from += 100) {
      std::vector<PlaceInput> group;
      for (uint64_t i = from; i < from + 100; ++i) {
        PlaceInput p;
        p.cloud = CloudInput{testing::ModelInput(5000 + i), false};
        p.session = "s";
        p.timestamp = static_cast<double>(i);
        group.push_back(std::move(p));
      }
      auto r = core.AddPlaces("m", std::move(group), Later());
      ASSERT_TRUE(r.ok()) << r.status();
      for (const AddResult& a : *r) ASSERT_TRUE(a.status.ok()) << a.status;
    }
  };
  auto stats = [](MapCore& core) {
    for (const MapStats& m : core.Stats().maps) {
      if (m.name == "m") return m;
    }
    return MapStats{};
  };
  auto core = MapCore::Create(Options(dir + "/one", 1, {2}));
  ASSERT_TRUE(core.ok()) << core.status();
  ingest(**core);
  ASSERT_EQ(stats(**core).search, "ivf");
  auto job = (*core)->ReembedMap("m", b);
  ASSERT_TRUE(job.ok()) << job.status();
  const JobInfo done = WaitDone(**core, job->record.id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  const MapStats after = stats(**core);
  EXPECT_EQ(after.search, "ivf");
  EXPECT_GT(after.index_trained_at, job->record.created_at);
  EXPECT_LT(after.index_trained_at, done.record.finished_at);  // trained before the switch
  EXPECT_TRUE((*core)->CheckConsistency().ok());

  auto fresh = MapCore::Create(Options(dir + "/two", 2));
  ASSERT_TRUE(fresh.ok()) << fresh.status();
  ingest(**fresh);
  ExpectSameAnswers(**core, "m", **fresh, "m", kPlaces);

  // A rebuild keeps the training; one that retrains makes a new one, before the switch.
  ASSERT_TRUE((*core)->RebuildMap("m", false).ok());
  EXPECT_EQ(stats(**core).index_trained_at, after.index_trained_at);
  ASSERT_TRUE((*core)->RebuildMap("m", false, /*retrain=*/true).ok());
  const MapStats retrained = stats(**core);
  EXPECT_GT(retrained.index_trained_at, after.index_trained_at);
  EXPECT_EQ(retrained.search, "ivf");
  ExpectSameAnswers(**core, "m", **fresh, "m", kPlaces);

  // After a restart: the new model's training kept, the same answers.
  core->reset();
  core = MapCore::Create(Options(dir + "/one", 1, {2}));
  ASSERT_TRUE(core.ok()) << core.status();
  EXPECT_EQ(*(*core)->MapModelVersion("m"), b);
  EXPECT_EQ(stats(**core).index_trained_at, retrained.index_trained_at);
  ExpectSameAnswers(**core, "m", **fresh, "m", kPlaces);
}

TEST(ReembedTest, TheMapServesAndTakesPlacesDuringTheJob) {
  const std::string dir = hitpr::testing::TempDir("reembed_live");
  const std::string a = VersionOf(1), b = VersionOf(2);
  CoreOptions o = Options(dir + "/one", 1, {2});
  o.reembed_max_rate = 40;  // 60 places: about 1.5 s
  auto core = MapCore::Create(o);
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
  Ingest(**core, "m", 0, 60);
  auto job = (*core)->ReembedMap("m", b);
  ASSERT_TRUE(job.ok()) << job.status();
  // A second job for the same map is refused.
  EXPECT_EQ((*core)->ReembedMap("m", b).status().code(), absl::StatusCode::kAlreadyExists);
  // Meanwhile: queries answer with the old model, clouds are accepted, descriptors wait.
  EXPECT_EQ(*(*core)->MapModelVersion("m"), a);
  EXPECT_EQ(TopK(**core, "m", 2).size(), 2u);
  Ingest(**core, "m", 60, 64);
  PlaceInput by_descriptor;
  by_descriptor.descriptor.assign(64, 0.125f);
  auto refused = (*core)->AddPlaces("m", {by_descriptor}, Later());
  ASSERT_TRUE(refused.ok());
  EXPECT_EQ((*refused)[0].status.code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string((*refused)[0].status.message()), HasSubstr("re-embedded"));
  auto running = (*core)->GetJob(job->record.id);
  ASSERT_TRUE(running.ok());
  EXPECT_EQ(running->record.state, JobState::kRunning);
  EXPECT_LT(running->record.done, 64u);
  const JobInfo done = WaitDone(**core, job->record.id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  EXPECT_EQ(done.record.done, 64u);  // the places ingested meanwhile too
  EXPECT_TRUE((*core)->CheckConsistency().ok());

  const auto fresh = FreshlyIngested(dir + "/two", 64);
  ASSERT_NE(fresh, nullptr);
  ExpectSameAnswers(**core, "m", *fresh, "m", 64);
}

TEST(ReembedTest, AStoppedJobResumesAtTheNextStart) {
  const std::string dir = hitpr::testing::TempDir("reembed_resume");
  const std::string b = VersionOf(2);
  CoreOptions o = Options(dir + "/one", 1, {2});
  o.reembed_max_rate = 50;
  uint64_t id = 0;
  {
    auto core = MapCore::Create(o);
    ASSERT_TRUE(core.ok()) << core.status();
    ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
    Ingest(**core, "m", 0, 300);
    auto job = (*core)->ReembedMap("m", b);
    ASSERT_TRUE(job.ok()) << job.status();
    id = job->record.id;
    for (int i = 0; i < 500; ++i) {
      auto j = (*core)->GetJob(id);
      ASSERT_TRUE(j.ok());
      if (j->record.done >= 128) break;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }  // the server stops mid-job
  o.reembed_max_rate = 0;
  auto core = MapCore::Create(o);
  ASSERT_TRUE(core.ok()) << core.status();
  auto stopped = (*core)->GetJob(id);
  ASSERT_TRUE(stopped.ok());
  EXPECT_GE(stopped->record.done, 128u);
  EXPECT_LT(stopped->record.done, 300u);
  const JobInfo done = WaitDone(**core, id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  EXPECT_EQ(done.record.done, 300u);
  const auto fresh = FreshlyIngested(dir + "/two", 300);
  ASSERT_NE(fresh, nullptr);
  ExpectSameAnswers(**core, "m", *fresh, "m", 300);
}

TEST(ReembedTest, AMapOfAModelNotLoadedWaitsAndReembeddingBringsItBack) {
  const std::string dir = hitpr::testing::TempDir("reembed_unloaded");
  const std::string a = VersionOf(1), b = VersionOf(2);
  {
    auto core = MapCore::Create(Options(dir, 1));
    ASSERT_TRUE(core.ok());
    ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
    Ingest(**core, "m", 0, 20);
  }
  {  // The new model is the default and the old one is loaded too: served with the old one.
    auto core = MapCore::Create(Options(dir, 2, {1}));
    ASSERT_TRUE(core.ok()) << core.status();
    EXPECT_EQ(*(*core)->MapModelVersion("m"), a);
    EXPECT_EQ(TopK(**core, "m", 1).size(), 1u);
  }
  auto core = MapCore::Create(Options(dir, 2));  // the old model is gone
  ASSERT_TRUE(core.ok()) << core.status();
  auto q = (*core)->Query("m", std::move(*Place(1).cloud), 1, {}, Later());
  EXPECT_EQ(q.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(q.status().message()), HasSubstr(a));
  EXPECT_THAT(std::string(q.status().message()), HasSubstr(b));
  auto job = (*core)->ReembedMap("m", b);
  ASSERT_TRUE(job.ok()) << job.status();
  const JobInfo done = WaitDone(**core, job->record.id);
  ASSERT_EQ(done.record.state, JobState::kDone) << done.record.error;
  EXPECT_EQ(TopK(**core, "m", 1).size(), 1u);
  EXPECT_EQ(*(*core)->MapModelVersion("m"), b);
}

TEST(ReembedTest, WhatCannotBeReembeddedIsRefusedWithTheReason) {
  const std::string dir = hitpr::testing::TempDir("reembed_refused");
  auto core = MapCore::Create(Options(dir, 1, {2}));
  ASSERT_TRUE(core.ok());
  ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
  EXPECT_THAT(std::string((*core)->ReembedMap("m", VersionOf(2)).status().message()),
              HasSubstr("has no places to re-embed"));
  Ingest(**core, "m", 0, 5);
  auto unknown = (*core)->ReembedMap("m", "paper-0123456789abcdef");
  EXPECT_EQ(unknown.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(unknown.status().message()), HasSubstr(VersionOf(2)));
  EXPECT_EQ((*core)->ReembedMap("m", "").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ((*core)->ReembedMap("nope", VersionOf(2)).status().code(), absl::StatusCode::kNotFound);
  // A place given by descriptor has no model source.
  PlaceInput d;
  d.descriptor.assign(64, 0.125f);
  ASSERT_TRUE((*core)->AddPlaces("m", {d}, Later()).ok());
  auto missing = (*core)->ReembedMap("m", VersionOf(2));
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(missing.status().message()), HasSubstr("1 of the 6 places"));
  // So has every place of a map that keeps none.
  MapSettings off;
  off.store_source = false;
  ASSERT_TRUE((*core)->CreateMap("lean", off).ok());
  Ingest(**core, "lean", 0, 3);
  EXPECT_THAT(std::string((*core)->ReembedMap("lean", VersionOf(2)).status().message()),
              HasSubstr("3 of the 3 places"));
  EXPECT_EQ((*core)->GetJob(999).status().code(), absl::StatusCode::kNotFound);
  auto jobs = (*core)->ListJobs();
  ASSERT_TRUE(jobs.ok());
  EXPECT_TRUE(jobs->empty());
}

}  // namespace
}  // namespace hitpr::server
