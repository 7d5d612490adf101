// The postgres store and replicas over it (docs/replicas.md), against a real PostgreSQL started by
// the test (postgres_fixture.h). Skips only when PostgreSQL is not installed.

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <map>
#include <mutex>
#include <random>
#include <set>
#include <thread>

#include "server/change_follower.h"
#include "server/core.h"
#include "server/store.h"
#include "server/store_factory.h"
#include "tests/server/postgres_fixture.h"
#include "tests/server/test_util.h"
#include "tests/test_support.h"

namespace hitpr::server {
namespace {

using Clock = std::chrono::steady_clock;

#define HITPR_START_POSTGRES(pg, name)           \
  testing::TestPostgres pg(name);                \
  if (testing::TestPostgres::BinDir().empty()) { \
    GTEST_SKIP() << pg.error();                  \
  }                                              \
  ASSERT_TRUE(pg.ok()) << pg.error()

std::vector<float> Unit(uint64_t seed, int dim = 64) { return testing::UnitDescriptor(seed, dim); }

PlaceRecord Record(const std::string& map, uint64_t seed, const std::string& key = "") {
  PlaceRecord p;
  p.map = map;
  p.session = seed % 2 ? "odd" : "even";
  p.timestamp = 1700000000.123456789 + static_cast<double>(seed);
  PoseData pose;
  pose.position = {1.5 * seed, -2.25, 0.125};
  pose.orientation = {0.5, 0.5, 0.5, 0.5};
  p.pose = pose;
  p.attributes = {{"frame", std::to_string(seed)}, {"robot", "r\x01\xff"}};
  p.model_version = "m-1";
  p.idempotency_key = key;
  p.content_hash = 0xfedcba9876543210ULL + seed;  // above INT64_MAX: stored bit for bit
  p.descriptor = Unit(seed);
  p.geometry = std::string("HPG1geometry\0bytes", 18) + std::to_string(seed);
  p.source = std::string("HPM1source\0", 11) + std::to_string(seed);
  return p;
}

TEST(PostgresStoreTest, KeepsPlacesKeysDeletesAndAGapFreeChangeFeed) {
  HITPR_START_POSTGRES(pg, "store");
  auto opened = OpenStore({"", pg.url()});
  ASSERT_TRUE(opened.ok()) << opened.status();
  Store& store = **opened;
  EXPECT_TRUE(store.shared());
  EXPECT_EQ(store.Describe().find("s3cret"), std::string::npos) << store.Describe();
  EXPECT_NE(store.Describe().find("***"), std::string::npos) << store.Describe();

  MapRecord m{"m", MapSettings{}, 1234.5};
  m.settings.index_type = IndexType::kHnsw;
  auto inc = store.CreateMap(m);
  ASSERT_TRUE(inc.ok()) << inc.status();
  EXPECT_EQ(*inc, 1u);  // the first change of a new store
  EXPECT_EQ(store.CreateMap(m).status().code(), absl::StatusCode::kAlreadyExists);

  std::vector<PlaceRecord> group = {Record("m", 1, "a"), Record("m", 2), Record("m", 3, "a"),
                                    Record("m", 1, "a")};
  group[2].content_hash = 7;  // key "a" with other content
  uint64_t seq = 0;
  auto r = store.InsertPlaces(group, &seq);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(seq, 2u);  // the failed CreateMap gave its sequence back
  ASSERT_EQ(r->size(), 4u);
  EXPECT_TRUE((*r)[0].status.ok());
  EXPECT_FALSE((*r)[0].duplicate);
  EXPECT_TRUE((*r)[1].status.ok());
  EXPECT_EQ((*r)[2].status.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE((*r)[3].duplicate);
  EXPECT_EQ((*r)[3].id, (*r)[0].id);
  const uint64_t a = (*r)[0].id, b = (*r)[1].id;
  EXPECT_LT(a, b);

  // Every field back bit for bit.
  auto got = store.GetPlace("m", a, true, true);
  ASSERT_TRUE(got.ok()) << got.status();
  const PlaceRecord want = Record("m", 1, "a");
  EXPECT_EQ(got->session, want.session);
  EXPECT_EQ(got->timestamp, want.timestamp);
  ASSERT_TRUE(got->pose.has_value());
  EXPECT_EQ(got->pose->position, want.pose->position);
  EXPECT_EQ(got->pose->orientation, want.pose->orientation);
  EXPECT_EQ(got->attributes, want.attributes);
  EXPECT_EQ(got->model_version, "m-1");
  EXPECT_EQ(got->idempotency_key, "a");
  EXPECT_EQ(got->content_hash, want.content_hash);
  EXPECT_EQ(got->descriptor, want.descriptor);
  EXPECT_EQ(got->geometry, want.geometry);
  auto page = store.ListPlaces("m", 0, 10, true, true);
  ASSERT_TRUE(page.ok());
  ASSERT_EQ(page->size(), 2u);
  EXPECT_EQ((*page)[0].source, want.source);
  EXPECT_EQ((*page)[1].id, b);
  auto key = store.FindKey("m", "a");
  ASSERT_TRUE(key.ok() && key->has_value());
  EXPECT_EQ((*key)->first, a);
  EXPECT_EQ(store.GetPlace("m", 999, false).status().code(), absl::StatusCode::kNotFound);
  auto maps = store.ListMaps();
  ASSERT_TRUE(maps.ok());
  ASSERT_EQ(maps->size(), 1u);
  EXPECT_EQ((*maps)[0].settings.index_type, IndexType::kHnsw);
  EXPECT_EQ((*maps)[0].incarnation, 1u);
  EXPECT_EQ((*maps)[0].created_at, 1234.5);

  // A place of a map that does not exist is NOT_FOUND and takes nothing with it.
  std::vector<PlaceRecord> orphan = {Record("nope", 9)};
  EXPECT_EQ(store.InsertPlaces(orphan).status().code(), absl::StatusCode::kNotFound);

  uint64_t del_seq = 0;
  auto deleted = store.DeletePlaces("m", {}, "even", &del_seq);  // place b (seed 2)
  ASSERT_TRUE(deleted.ok()) << deleted.status();
  EXPECT_EQ(*deleted, std::vector<uint64_t>{b});
  EXPECT_EQ(*store.CountPlaces("m"), 1u);

  // The feed: sequences 1 (map), 2 (two places), 3 (one delete), each change once.
  auto last = store.LastSequence();
  ASSERT_TRUE(last.ok());
  EXPECT_EQ(*last, del_seq);
  auto changes = store.ChangesAfter(0, static_cast<int>(*last));
  ASSERT_TRUE(changes.ok()) << changes.status();
  ASSERT_EQ(changes->size(), 4u);
  EXPECT_EQ((*changes)[0].kind, Change::Kind::kMapCreated);
  ASSERT_TRUE((*changes)[0].map_record.has_value());
  EXPECT_EQ((*changes)[0].map_record->settings.index_type, IndexType::kHnsw);
  EXPECT_EQ((*changes)[1].kind, Change::Kind::kPlaceAdded);
  EXPECT_EQ((*changes)[1].sequence, 2u);
  EXPECT_EQ((*changes)[1].place_id, a);
  ASSERT_TRUE((*changes)[1].place.has_value());
  EXPECT_EQ((*changes)[1].place->descriptor, want.descriptor);
  EXPECT_EQ((*changes)[2].place_id, b);
  EXPECT_FALSE((*changes)[2].place.has_value());  // deleted since
  EXPECT_EQ((*changes)[3].kind, Change::Kind::kPlaceDeleted);
  EXPECT_EQ((*changes)[3].place_id, b);
  auto later = store.ChangesAfter(2, 1);
  ASSERT_TRUE(later.ok());
  ASSERT_EQ(later->size(), 1u);
  EXPECT_EQ((*later)[0].sequence, 3u);

  uint64_t map_seq = 0;
  auto n = store.DeleteMap("m", &map_seq);
  ASSERT_TRUE(n.ok()) << n.status();
  EXPECT_EQ(*n, 1u);
  EXPECT_EQ(store.DeleteMap("m").status().code(), absl::StatusCode::kNotFound);
  auto gone = store.ChangesAfter(map_seq - 1, 1);
  ASSERT_TRUE(gone.ok());
  ASSERT_EQ(gone->size(), 1u);
  EXPECT_EQ((*gone)[0].kind, Change::Kind::kMapDeleted);
  EXPECT_EQ((*gone)[0].incarnation, 1u);
  // Not on this backend: the capabilities are absent, not faked.
  EXPECT_EQ(store.kind(), StoreKind::kPostgres);
  EXPECT_EQ(store.snapshots(), nullptr);
  EXPECT_EQ(store.jobs(), nullptr);

  // Reopening migrates nothing and keeps the counters.
  opened->reset();
  auto again = OpenStore({"", pg.url()});
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(*(*again)->LastSequence(), map_seq);
}

// Two stores (two replicas) writing at once: every sequence taken once, in commit order, each
// place's change once, and one idempotency key gives one place across both.
TEST(PostgresStoreTest, ConcurrentReplicasWriteGapFreeSequencesAndShareKeys) {
  HITPR_START_POSTGRES(pg, "concurrent");
  auto s1 = OpenStore({"", pg.url()});
  auto s2 = OpenStore({"", pg.url()});
  ASSERT_TRUE(s1.ok() && s2.ok());
  ASSERT_TRUE((*s1)->CreateMap({"m", MapSettings{}, 1}).ok());
  std::map<std::string, std::set<uint64_t>> ids_by_key;
  std::mutex mu;
  std::atomic<int> failures{0};
  auto writer = [&](Store* store, int who) {
    for (int i = 0; i < 40; ++i) {
      // Keys k0..k39 from both writers: each key must end as one place.
      std::vector<PlaceRecord> g = {Record("m", i, "k" + std::to_string(i)),
                                    Record("m", 1000 * (who + 1) + i)};
      auto r = store->InsertPlaces(g);
      if (!r.ok()) {
        ++failures;
        continue;
      }
      std::lock_guard<std::mutex> lock(mu);
      ids_by_key["k" + std::to_string(i)].insert((*r)[0].id);
    }
  };
  std::thread t1(writer, s1->get(), 0), t2(writer, s2->get(), 1);
  t1.join();
  t2.join();
  EXPECT_EQ(failures.load(), 0);
  for (const auto& [k, ids] : ids_by_key) EXPECT_EQ(ids.size(), 1u) << k;
  EXPECT_EQ(*(*s1)->CountPlaces("m"), 40u + 80u);
  auto last = (*s2)->LastSequence();
  ASSERT_TRUE(last.ok());
  EXPECT_EQ(*last, 1u + 80u);  // the map, then one sequence per group
  auto changes = (*s2)->ChangesAfter(1, static_cast<int>(*last));
  ASSERT_TRUE(changes.ok());
  std::set<uint64_t> seqs, places;
  for (const Change& c : *changes) {
    seqs.insert(c.sequence);
    EXPECT_TRUE(places.insert(c.place_id).second) << "place " << c.place_id << " twice";
  }
  EXPECT_EQ(seqs.size(), 80u);
  EXPECT_EQ(*seqs.begin(), 2u);
  EXPECT_EQ(*seqs.rbegin(), 81u);
  EXPECT_EQ(places.size(), 120u);
}

CoreOptions ReplicaOptions(const std::string& dir, const std::string& url) {
  CoreOptions o;
  o.data_dir = dir;
  o.store = url;
  o.model = testing::TinyModel();
  return o;
}

std::vector<PlaceInput> ByDescriptor(int from, int n, int dim, const std::string& prefix = "p") {
  std::vector<PlaceInput> out;
  for (int i = from; i < from + n; ++i) {
    PlaceInput p;
    p.descriptor = Unit(static_cast<uint64_t>(i), dim);
    p.session = "s";
    p.timestamp = i;
    p.idempotency_key = prefix + std::to_string(i);
    out.push_back(std::move(p));
  }
  return out;
}

MapCore::Deadline In(double s) {
  return Clock::now() + std::chrono::milliseconds(static_cast<int64_t>(s * 1000));
}

bool WaitFor(const std::function<bool()>& cond, double seconds) {
  const auto until = In(seconds);
  while (Clock::now() < until) {
    if (cond()) return true;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return cond();
}

uint64_t Places(const MapCore& core, const std::string& map) {
  for (const MapInfo& m : core.ListMaps())
    if (m.record.name == map) return m.num_places;
  return 0;
}

// The follower alone, over a real feed: it hands over each change once, in sequence order,
// answers read-your-writes, refuses a sequence no write took, and is ready once caught up.
TEST(ChangeFollowerTest, HandsOverTheFeedInOrderAndWaitsForSequences) {
  HITPR_START_POSTGRES(pg, "follower");
  auto opened = OpenStore({"", pg.url()});
  ASSERT_TRUE(opened.ok()) << opened.status();
  Store& store = **opened;
  MapRecord before;
  before.name = "before";
  ASSERT_TRUE(store.CreateMap(before).ok());  // committed before the follower: not its change
  std::mutex mu;
  std::vector<uint64_t> seen;
  auto follower = ChangeFollower::Create(store, [&](const std::vector<Change>& changes) {
    std::lock_guard<std::mutex> lock(mu);
    for (const Change& c : changes) seen.push_back(c.sequence);
  });
  ASSERT_TRUE(follower.ok()) << follower.status();
  EXPECT_FALSE((*follower)->ready());
  std::vector<bool> heard;
  (*follower)->SetReadinessListener([&](bool r) {
    std::lock_guard<std::mutex> lock(mu);
    heard.push_back(r);
  });
  const uint64_t start = (*follower)->applied_sequence();
  (*follower)->Start();
  MapRecord m;
  m.name = "m";
  auto created = store.CreateMap(m);
  ASSERT_TRUE(created.ok());
  std::vector<PlaceRecord> group = {Record("m", 1, "k1"), Record("m", 2, "k2")};
  uint64_t seq = 0;
  ASSERT_TRUE(store.InsertPlaces(group, &seq).ok());
  ASSERT_GT(seq, start);
  EXPECT_TRUE((*follower)->WaitForSequence(seq, Clock::now() + std::chrono::seconds(10)).ok());
  EXPECT_GE((*follower)->applied_sequence(), seq);
  EXPECT_EQ(
      (*follower)->WaitForSequence(seq + 1000, Clock::now() + std::chrono::seconds(10)).code(),
      absl::StatusCode::kOutOfRange);
  ASSERT_TRUE(WaitFor([&] { return (*follower)->ready(); }, 10));
  // ready() flips before the listener is called with it (both inside SetReady): wait for the
  // call too, or the check below races it.
  WaitFor(
      [&] {
        std::lock_guard<std::mutex> lock(mu);
        return !heard.empty() && heard.back();
      },
      10);
  std::lock_guard<std::mutex> lock(mu);
  ASSERT_FALSE(seen.empty());
  EXPECT_GT(seen.front(), start) << "a change committed before the follower was handed over";
  EXPECT_TRUE(std::is_sorted(seen.begin(), seen.end()));
  EXPECT_EQ(seen.back(), seq);
  ASSERT_FALSE(heard.empty());
  EXPECT_FALSE(heard.front());  // the listener hears the state at once, then each change
  EXPECT_TRUE(heard.back());
}

// The change feed stays bounded: the changes every replica has applied are deleted; a replica
// not heard from within the expiry is forgotten (it no longer holds the feed back); one that
// finds the feed pruned past it refuses to go on (FailedPrecondition, NOT_SERVING) instead of
// skipping what it missed.
TEST(ChangeFollowerTest, TheFeedIsPrunedBelowEveryLiveReplica) {
  HITPR_START_POSTGRES(pg, "prune");
  auto opened = OpenStore({"", pg.url()});
  ASSERT_TRUE(opened.ok()) << opened.status();
  Store& store = **opened;
  MapRecord m;
  m.name = "m";
  ASSERT_TRUE(store.CreateMap(m).ok());
  uint64_t last = 0;
  for (uint64_t i = 1; i <= 10; ++i) {
    std::vector<PlaceRecord> one = {Record("m", i)};
    ASSERT_TRUE(store.InsertPlaces(one, &last).ok());
  }
  ASSERT_EQ(last, 11u);  // one map, ten inserts: gap-free
  // Two replicas, at 4 and 8: changes 1..4 go, 5.. stay.
  ASSERT_EQ(*store.ReportApplied("a", 4, std::chrono::seconds(3600)), 4u);
  EXPECT_EQ(*store.ReportApplied("b", 8, std::chrono::seconds(3600)), 0u);  // a holds it at 4
  auto kept = store.ChangesAfter(4, 100);
  ASSERT_TRUE(kept.ok()) << kept.status();
  ASSERT_EQ(kept->size(), 7u);
  EXPECT_EQ(kept->front().sequence, 5u);
  auto gone = store.ChangesAfter(3, 100);
  EXPECT_EQ(gone.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(
      std::string(gone.status().message()),
      ::testing::HasSubstr("the change feed is kept from change 5 on, and this replica has applied "
                           "up to 3 only"));
  // a goes silent: after the expiry only b counts, and the feed is kept after 8.
  std::this_thread::sleep_for(std::chrono::milliseconds(1200));
  EXPECT_EQ(*store.ReportApplied("b", 8, std::chrono::seconds(1)), 4u);
  EXPECT_EQ(store.ChangesAfter(8, 100)->size(), 3u);
  EXPECT_EQ(store.ChangesAfter(4, 100).status().code(), absl::StatusCode::kFailedPrecondition);

  // A live follower registers at once and holds the feed from where it starts.
  std::atomic<int> applied{0};
  auto follower = ChangeFollower::Create(
      store, [&](const std::vector<Change>& c) { applied += static_cast<int>(c.size()); },
      std::chrono::seconds(3600), std::chrono::milliseconds(50));
  ASSERT_TRUE(follower.ok()) << follower.status();
  EXPECT_EQ((*follower)->applied_sequence(), 11u);
  (*follower)->Start();
  ASSERT_TRUE(WaitFor([&] { return (*follower)->ready(); }, 10));
  // New writes reach it and, reported, are pruned once b has them too.
  std::vector<PlaceRecord> more = {Record("m", 20)};
  ASSERT_TRUE(store.InsertPlaces(more, &last).ok());
  EXPECT_TRUE((*follower)->WaitForSequence(last, Clock::now() + std::chrono::seconds(10)).ok());
  EXPECT_EQ(applied.load(), 1);
  ASSERT_TRUE(store.ReportApplied("b", last, std::chrono::seconds(3600)).ok());
  ASSERT_TRUE(WaitFor(
      [&] {
        return store.ChangesAfter(last - 1, 10).status().code() ==
               absl::StatusCode::kFailedPrecondition;
      },
      10))
      << "the follower's reports did not let the feed go below change " << last;

  // A follower silent past the expiry (made, not started) is forgotten; the feed is pruned past
  // it; started then, it stays NOT_SERVING and applies nothing rather than skip the changes.
  std::atomic<int> late_applied{0};
  auto late = ChangeFollower::Create(
      store, [&](const std::vector<Change>& c) { late_applied += static_cast<int>(c.size()); },
      std::chrono::seconds(3600), std::chrono::milliseconds(50));
  ASSERT_TRUE(late.ok());
  const uint64_t late_start = (*late)->applied_sequence();
  std::vector<PlaceRecord> after = {Record("m", 21)};
  ASSERT_TRUE(store.InsertPlaces(after, &last).ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(1200));
  follower->reset();  // the first follower stops reporting too
  ASSERT_TRUE(store.ReportApplied("b", last, std::chrono::seconds(1)).ok());
  ASSERT_EQ(store.ChangesAfter(late_start, 10).status().code(),
            absl::StatusCode::kFailedPrecondition);
  (*late)->Start();
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  EXPECT_FALSE((*late)->ready());
  EXPECT_EQ((*late)->applied_sequence(), late_start);
  EXPECT_EQ(late_applied.load(), 0);
}

// Two servers over one PostgreSQL: each write on one is seen by the other once it has applied
// the write's sequence; map creation, deletion and re-creation, place deletes; both indexes
// end equal to the store.
TEST(ReplicaTest, TwoReplicasServeTheSameMapsWithReadYourWrites) {
  HITPR_START_POSTGRES(pg, "replicas");
  const std::string dir = hitpr::testing::TempDir("replicas");
  auto a = MapCore::Create(ReplicaOptions(dir + "/a", pg.url()));
  ASSERT_TRUE(a.ok()) << a.status();
  auto b = MapCore::Create(ReplicaOptions(dir + "/b", pg.url()));
  ASSERT_TRUE(b.ok()) << b.status();
  MapCore& A = **a;
  MapCore& B = **b;
  ASSERT_TRUE(WaitFor([&] { return A.Ready() && B.Ready(); }, 10));
  const int dim = A.descriptor_dim();

  auto info = A.CreateMap("m", MapSettings{});
  ASSERT_TRUE(info.ok()) << info.status();
  ASSERT_GT(info->sequence, 0u);
  ASSERT_TRUE(B.WaitForSequence(info->sequence, In(5)).ok());
  ASSERT_TRUE(B.CheckMap("m").ok());
  EXPECT_EQ(B.CreateMap("m", MapSettings{}).status().code(), absl::StatusCode::kAlreadyExists);

  uint64_t seq = 0;
  auto added = A.AddPlaces("m", ByDescriptor(0, 30, dim), In(10), &seq);
  ASSERT_TRUE(added.ok()) << added.status();
  ASSERT_GT(seq, info->sequence);
  // Read-your-writes on the other replica: with min_sequence the query sees every place.
  ASSERT_TRUE(B.WaitForSequence(seq, In(5)).ok());
  for (int i = 0; i < 30; ++i) {
    auto m = B.QueryByDescriptor("m", Unit(i, dim), 1, QueryFilter{});
    ASSERT_TRUE(m.ok()) << m.status();
    ASSERT_EQ(m->size(), 1u);
    EXPECT_EQ((*m)[0].place.id, (*added)[i].id) << i;
  }
  // The same keys again through B: duplicates, nothing added twice.
  auto again = B.AddPlaces("m", ByDescriptor(0, 30, dim), In(10));
  ASSERT_TRUE(again.ok());
  for (int i = 0; i < 30; ++i) {
    EXPECT_TRUE((*again)[i].duplicate) << i;
    EXPECT_EQ((*again)[i].id, (*added)[i].id);
  }
  // A delete on B reaches A's index.
  uint64_t del_seq = 0;
  auto n = B.DeletePlaces("m", {(*added)[0].id, (*added)[1].id}, "", &del_seq);
  ASSERT_TRUE(n.ok());
  EXPECT_EQ(*n, 2u);
  ASSERT_TRUE(A.WaitForSequence(del_seq, In(5)).ok());
  EXPECT_EQ(Places(A, "m"), 28u);
  EXPECT_EQ(Places(B, "m"), 28u);
  EXPECT_TRUE(A.CheckConsistency().ok()) << A.CheckConsistency();
  EXPECT_TRUE(B.CheckConsistency().ok()) << B.CheckConsistency();

  // Deleted on A, re-created on B with other settings: A ends with B's new, empty map.
  uint64_t drop_seq = 0;
  ASSERT_TRUE(A.DeleteMap("m", &drop_seq).ok());
  ASSERT_TRUE(B.WaitForSequence(drop_seq, In(5)).ok());
  EXPECT_EQ(B.CheckMap("m").code(), absl::StatusCode::kNotFound);
  MapSettings flat;
  flat.index_type = IndexType::kFlat;
  auto re = B.CreateMap("m", flat);
  ASSERT_TRUE(re.ok()) << re.status();
  ASSERT_TRUE(A.WaitForSequence(re->sequence, In(5)).ok());
  ASSERT_TRUE(A.CheckMap("m").ok());
  EXPECT_EQ(Places(A, "m"), 0u);
  for (const MapInfo& m : A.ListMaps()) EXPECT_EQ(m.record.settings.index_type, IndexType::kFlat);

  // A sequence no write has taken is the client's error, answered at once, not waited for.
  const auto t0 = Clock::now();
  EXPECT_EQ(A.WaitForSequence(re->sequence + 1000, In(3600)).code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(A.WaitForSequence(UINT64_MAX, In(3600)).code(), absl::StatusCode::kOutOfRange);
  EXPECT_LT(Clock::now() - t0, std::chrono::seconds(2));
  const CoreStats st = A.Stats();
  EXPECT_TRUE(st.replica);
  EXPECT_EQ(st.applied_sequence, re->sequence);

  // Snapshots and jobs are capabilities this store lacks: refused with what to do instead.
  EXPECT_EQ(A.CheckSnapshotsSupported().code(), absl::StatusCode::kUnimplemented);
  auto snap = A.CreateSnapshot("");
  EXPECT_EQ(snap.status().code(), absl::StatusCode::kUnimplemented);
  EXPECT_NE(std::string(snap.status().message()).find("pg_dump"), std::string::npos);
  EXPECT_EQ(A.RestoreSnapshot(dir + "/none.hps", {}, false).status().code(),
            absl::StatusCode::kUnimplemented);
  EXPECT_EQ(A.ReembedMap("m", A.model_version()).status().code(), absl::StatusCode::kUnimplemented);
  auto jobs = A.ListJobs();
  ASSERT_TRUE(jobs.ok());
  EXPECT_TRUE(jobs->empty());
  EXPECT_EQ(A.GetJob(1).status().code(), absl::StatusCode::kNotFound);
}

// A replica started after the others have written catches up before it says it is ready.
TEST(ReplicaTest, ALateReplicaCatchesUpBeforeItIsReady) {
  HITPR_START_POSTGRES(pg, "late");
  const std::string dir = hitpr::testing::TempDir("replica_late");
  auto a = MapCore::Create(ReplicaOptions(dir + "/a", pg.url()));
  ASSERT_TRUE(a.ok()) << a.status();
  const int dim = (*a)->descriptor_dim();
  ASSERT_TRUE((*a)->CreateMap("m", MapSettings{}).ok());
  uint64_t seq = 0;
  for (int g = 0; g < 5; ++g) {
    ASSERT_TRUE((*a)->AddPlaces("m", ByDescriptor(g * 40, 40, dim), In(10), &seq).ok());
  }
  ASSERT_TRUE((*a)->DeletePlaces("m", {}, "s", nullptr).ok());  // everything, then more
  ASSERT_TRUE((*a)->AddPlaces("m", ByDescriptor(500, 25, dim), In(10), &seq).ok());
  auto b = MapCore::Create(ReplicaOptions(dir + "/b", pg.url()));
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_TRUE(WaitFor([&] { return (*b)->Ready(); }, 10));
  EXPECT_GE((*b)->Stats().applied_sequence, seq);
  EXPECT_EQ(Places(**b, "m"), 25u);
  EXPECT_TRUE((*b)->CheckConsistency().ok()) << (*b)->CheckConsistency();
}

// A replica joining with an empty data_dir takes a map's IVF training and its places' lists
// from the store instead of training (and searching the centroids) again: the same training
// time, the same answers. The store keeps one of each per map, replaced by the next, gone with
// the map; damaged bytes there are ignored and the joining replica trains.
TEST(ReplicaTest, AJoiningReplicaTakesTheIvfTrainingFromTheStore) {
  HITPR_START_POSTGRES(pg, "join");
  const std::string dir = hitpr::testing::TempDir("replica_join");
  auto a = MapCore::Create(ReplicaOptions(dir + "/a", pg.url()));
  ASSERT_TRUE(a.ok()) << a.status();
  MapCore& A = **a;
  const int dim = A.descriptor_dim();
  MapSettings ivf;
  ivf.index_type = IndexType::kIvf;
  ivf.ivf_nprobe = 2;
  ASSERT_TRUE(A.CreateMap("m", ivf).ok());
  uint64_t seq = 0;
  ASSERT_TRUE(A.AddPlaces("m", ByDescriptor(0, 1500, dim), In(60), &seq).ok());
  auto trained_at = [](MapCore& c) {
    for (const MapStats& st : c.Stats().maps) return st.index_trained_at;
    return 0.0;
  };
  const double trained = trained_at(A);
  ASSERT_GT(trained, 0);
  auto answers = [&](MapCore& c) {
    std::vector<std::vector<uint64_t>> out;
    for (int i = 0; i < 40; ++i) {
      auto m = c.QueryByDescriptor("m", Unit(5000 + i, dim), 5, QueryFilter{});
      EXPECT_TRUE(m.ok()) << m.status();
      out.emplace_back();
      if (m.ok())
        for (const Match& x : *m) out.back().push_back(x.place.id);
    }
    return out;
  };
  const auto before = answers(A);
  auto opened = OpenStore({"", pg.url()});
  ASSERT_TRUE(opened.ok()) << opened.status();
  Store& store = **opened;
  for (const char* kind : {"training", "lists"}) {
    auto kept = store.GetIndexData("m", kind);
    ASSERT_TRUE(kept.ok()) << kept.status();
    EXPECT_TRUE(kept->has_value()) << kind;
  }
  auto b = MapCore::Create(ReplicaOptions(dir + "/b", pg.url()));
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_TRUE(WaitFor([&] { return (*b)->Ready(); }, 30));
  EXPECT_EQ(trained_at(**b), trained) << "the joining replica trained again";
  EXPECT_EQ(answers(**b), before);
  b->reset();
  // Damaged bytes in the store: a replica joining then trains, and serves.
  ASSERT_TRUE(store.PutIndexData("m", "training", "damaged").ok());
  auto replaced = store.GetIndexData("m", "training");
  ASSERT_TRUE(replaced.ok() && replaced->has_value());
  EXPECT_EQ(**replaced, "damaged");
  auto c = MapCore::Create(ReplicaOptions(dir + "/c", pg.url()));
  ASSERT_TRUE(c.ok()) << c.status();
  ASSERT_TRUE(WaitFor([&] { return (*c)->Ready(); }, 30));
  EXPECT_GT(trained_at(**c), trained);
  EXPECT_EQ(Places(**c, "m"), 1500u);
  c->reset();
  // Gone with the map.
  ASSERT_TRUE(A.DeleteMap("m").ok());
  for (const char* kind : {"training", "lists"}) {
    auto kept = store.GetIndexData("m", kind);
    ASSERT_TRUE(kept.ok()) << kept.status();
    EXPECT_FALSE(kept->has_value()) << kind;
  }
  EXPECT_FALSE(store.PutIndexData("m", "training", "x").ok()) << "kept for a map that is gone";
}

// PostgreSQL stops under load: replicas go not-ready, writes fail as UNAVAILABLE (never
// acknowledged), and once it is back they are ready again with every acknowledged place.
TEST(ReplicaTest, AStoreRestartMakesReplicasNotReadyAndLosesNothingAcknowledged) {
  HITPR_START_POSTGRES(pg, "restart");
  const std::string dir = hitpr::testing::TempDir("replica_restart");
  auto a = MapCore::Create(ReplicaOptions(dir + "/a", pg.url()));
  auto b = MapCore::Create(ReplicaOptions(dir + "/b", pg.url()));
  ASSERT_TRUE(a.ok() && b.ok());
  MapCore& A = **a;
  MapCore& B = **b;
  const int dim = A.descriptor_dim();
  ASSERT_TRUE(A.CreateMap("m", MapSettings{}).ok());
  std::atomic<bool> stop{false};
  std::mutex mu;
  std::set<uint64_t> acked;
  std::atomic<int> refused{0};
  std::thread writer([&] {
    for (int i = 0; !stop; ++i) {
      auto r = A.AddPlaces("m", ByDescriptor(i * 4, 4, dim), In(5));
      if (!r.ok()) {
        EXPECT_EQ(r.status().code(), absl::StatusCode::kUnavailable) << r.status();
        ++refused;
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
        continue;
      }
      std::lock_guard<std::mutex> lock(mu);
      for (const AddResult& x : *r)
        if (x.status.ok()) acked.insert(x.id);
    }
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  ASSERT_TRUE(pg.Stop());
  EXPECT_TRUE(WaitFor([&] { return !A.Ready() && !B.Ready(); }, 10));
  // A write the replica cannot have seen yet, with the store down: it waits until the
  // deadline, then says UNAVAILABLE.
  EXPECT_EQ(B.WaitForSequence(B.Stats().applied_sequence + 1, In(0.3)).code(),
            absl::StatusCode::kUnavailable);
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  ASSERT_TRUE(pg.Start());
  EXPECT_TRUE(WaitFor([&] { return A.Ready() && B.Ready(); }, 20));
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  stop = true;
  writer.join();
  EXPECT_GT(refused.load(), 0) << "no write met the stopped store";
  ASSERT_FALSE(acked.empty());
  auto last = B.Stats();
  uint64_t seq = 0;
  ASSERT_TRUE(A.AddPlaces("m", ByDescriptor(100000, 1, dim), In(5), &seq).ok());
  ASSERT_TRUE(B.WaitForSequence(seq, In(10)).ok());
  (void)last;
  for (uint64_t id : acked) {
    EXPECT_TRUE(A.GetPlace("m", id, false).ok()) << "acknowledged place " << id << " lost";
  }
  EXPECT_EQ(Places(A, "m"), Places(B, "m"));
  EXPECT_TRUE(A.CheckConsistency().ok()) << A.CheckConsistency();
  EXPECT_TRUE(B.CheckConsistency().ok()) << B.CheckConsistency();
}

}  // namespace
}  // namespace hitpr::server
