#include "server/store.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sqlite3.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <thread>

#include "absl/strings/str_cat.h"
#include "server/snapshot.h"
#include "server/store_factory.h"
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
    auto store = OpenStore({dir + "/h.db", ""});
    ASSERT_TRUE(store.ok()) << store.status();
    MapSettings s;
    s.index_type = IndexType::kIvf;
    s.ivf_nprobe = 7;
    ASSERT_TRUE((*store)->CreateMap({"m", s, 100.0}).ok());
    EXPECT_EQ((*store)->CreateMap({"m", s, 1.0}).status().code(), absl::StatusCode::kAlreadyExists);
    std::vector<PlaceRecord> places = {Place("m", "k1", 5, 0.1f), Place("m", "", 6, 0.2f)};
    auto r = (*store)->InsertPlaces(places);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ((*r)[0].id, 1u);
    EXPECT_EQ((*r)[1].id, 2u);
  }
  auto store = OpenStore({dir + "/h.db", ""});
  ASSERT_TRUE(store.ok());
  auto maps = (*store)->ListMaps();
  ASSERT_EQ(maps->size(), 1u);
  EXPECT_EQ((*maps)[0].settings.index_type, IndexType::kIvf);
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
  auto store = OpenStore({dir + "/h.db", ""});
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
  EXPECT_GT((*r3)[0].id, (*r2)[2].id);  // meta.next_place_id: a deleted id is not reused
  auto by_session = (*store)->DeletePlaces("m", {}, "s1");
  EXPECT_EQ(by_session->size(), 2u);
  EXPECT_EQ(*(*store)->DeleteMap("m"), 0u);
  EXPECT_EQ((*store)->DeleteMap("m").status().code(), absl::StatusCode::kNotFound);
}

TEST(StoreTest, SettingsEncoding) {
  MapSettings s;
  s.pipeline = Pipeline::kBev;
  s.hnsw_m = 48;
  s.pca_dim = 64;
  auto back = DecodeSettings(EncodeSettings(s));
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->pipeline, Pipeline::kBev);
  EXPECT_EQ(back->hnsw_m, 48);
  EXPECT_EQ(back->pca_dim, 64);
  EXPECT_FALSE(DecodeSettings("hnsw_m=x").ok());
  // The verification thresholds round-trip; a map written before one of them existed gets its
  // default.
  s.verify_min_fitness = 0.7;
  s.verify_max_ambiguity = 0.85;
  s.verify_min_overlap = 0.65;
  back = DecodeSettings(EncodeSettings(s));
  ASSERT_TRUE(back.ok());
  EXPECT_DOUBLE_EQ(back->verify_min_fitness, 0.7);
  EXPECT_DOUBLE_EQ(back->verify_max_ambiguity, 0.85);
  EXPECT_DOUBLE_EQ(back->verify_min_overlap, 0.65);
  auto old = DecodeSettings("pipeline=bev;verify_min_fitness=0.8;verify_max_rmse=0.3");
  ASSERT_TRUE(old.ok());
  EXPECT_DOUBLE_EQ(old->verify_max_ambiguity, MapSettings::kDefaultVerifyMaxAmbiguity);
  EXPECT_DOUBLE_EQ(old->verify_min_overlap, MapSettings::kDefaultVerifyMinOverlap);
  EXPECT_FALSE(DecodeSettings("verify_max_ambiguity=nan").ok());
  // The sensor profile round-trips; a map without one has none; an unknown one is damage.
  EXPECT_EQ(old->sensor, "");
  s.sensor = "ouster64";
  back = DecodeSettings(EncodeSettings(s));
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->sensor, "ouster64");
  auto damaged = DecodeSettings("pipeline=bev-disc;sensor=ouster65");
  EXPECT_EQ(damaged.status().code(), absl::StatusCode::kDataLoss);
  // 6-degree verification round-trips; a 4-degree map's text has no such field (maps written
  // before it existed are 4-degree maps).
  EXPECT_EQ(old->verify_dof, 4);
  EXPECT_THAT(EncodeSettings(s), ::testing::Not(::testing::HasSubstr("verify_dof")));
  s.verify_dof = 6;
  back = DecodeSettings(EncodeSettings(s));
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->verify_dof, 6);
  EXPECT_EQ(DecodeSettings("pipeline=pnv;verify_dof=5").status().code(),
            absl::StatusCode::kDataLoss);
}

// A schema-1 store (global AUTOINCREMENT ids, before snapshots) as the first servers wrote it.
void WriteSchemaOneStore(const std::string& path) {
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &db), SQLITE_OK);
  const char* sql =
      "PRAGMA journal_mode=WAL;"
      "CREATE TABLE maps(name TEXT PRIMARY KEY, settings TEXT NOT NULL, created_at REAL NOT NULL);"
      "CREATE TABLE places(id INTEGER PRIMARY KEY AUTOINCREMENT, map TEXT NOT NULL REFERENCES "
      "maps(name) ON DELETE CASCADE, session TEXT NOT NULL, timestamp REAL NOT NULL, has_pose "
      "INTEGER "
      "NOT NULL, px REAL, py REAL, pz REAL, qw REAL, qx REAL, qy REAL, qz REAL, attributes BLOB "
      "NOT NULL, "
      "model_version TEXT NOT NULL, idem_key TEXT, content_hash INTEGER NOT NULL, descriptor BLOB "
      "NOT "
      "NULL, geometry BLOB);"
      "CREATE UNIQUE INDEX places_idem ON places(map, idem_key) WHERE idem_key IS NOT NULL;"
      "INSERT INTO maps VALUES('a', 'pipeline=pnv;index_type=flat', 1), ('b', 'pipeline=bev', 2);"
      "INSERT INTO places(map, session, timestamp, has_pose, px, py, pz, qw, qx, qy, qz, "
      "attributes, "
      "model_version, idem_key, content_hash, descriptor, geometry) VALUES"
      "('a', 's', 1, 1, 1, 2, 3, 1, 0, 0, 0, x'', 'v1', 'k1', 11, x'0000803f000000000000003f', "
      "NULL),"
      "('b', 's', 2, 0, NULL, NULL, NULL, NULL, NULL, NULL, NULL, x'', 'v1', NULL, 12, "
      "x'000000000000803f0000003f', x'0102'),"
      "('a', 's', 3, 0, NULL, NULL, NULL, NULL, NULL, NULL, NULL, x'', 'v1', 'k3', 13, "
      "x'0000003f0000003f0000003f', NULL);"
      "DELETE FROM places WHERE id = 3;";  // the largest id given out is 3, the largest left 2
  char* err = nullptr;
  ASSERT_EQ(sqlite3_exec(db, sql, nullptr, nullptr, &err), SQLITE_OK) << (err ? err : "");
  sqlite3_close(db);
}

TEST(StoreTest, MigratesSchemaOneKeepingIdsAndNeverReusingOne) {
  const std::string dir = hitpr::testing::TempDir("store_migrate");
  WriteSchemaOneStore(dir + "/h.db");
  {
    auto store = OpenStore({dir + "/h.db", ""});
    ASSERT_TRUE(store.ok()) << store.status();
    auto a = (*store)->GetPlace("a", 1, true);
    ASSERT_TRUE(a.ok()) << a.status();
    EXPECT_EQ(a->idempotency_key, "k1");
    EXPECT_EQ(a->descriptor, (std::vector<float>{1, 0, 0.5f}));
    ASSERT_TRUE(a->pose.has_value());
    EXPECT_EQ(a->pose->position[2], 3);
    auto b = (*store)->GetPlace("b", 2, false, true);
    ASSERT_TRUE(b.ok()) << b.status();
    EXPECT_EQ(b->geometry, std::string("\x01\x02", 2));
    EXPECT_EQ((*store)->GetPlace("a", 2, false).status().code(), absl::StatusCode::kNotFound);
    // Idempotency survives the migration; the next fresh id is after every id ever given out.
    std::vector<PlaceRecord> again = {Place("a", "k1", 11, 0.1f), Place("a", "", 14, 0.2f)};
    auto r = (*store)->InsertPlaces(again);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_TRUE((*r)[0].duplicate);
    EXPECT_EQ((*r)[0].id, 1u);
    EXPECT_EQ((*r)[1].id, 4u);
  }
  // Reopening a migrated store changes nothing.
  auto store = OpenStore({dir + "/h.db", ""});
  ASSERT_TRUE(store.ok()) << store.status();
  EXPECT_EQ(*(*store)->CountPlaces("a"), 2u);
  std::vector<PlaceRecord> next = {Place("b", "", 15, 0.3f)};
  EXPECT_EQ((*(*store)->InsertPlaces(next))[0].id, 5u);
}

PlaceRecord BigPlace(const std::string& map, int i) {
  PlaceRecord p = Place(map, "key" + std::to_string(i), 1000 + i, 0.01f * i);
  p.geometry.assign(4096, static_cast<char>(i));
  return p;
}

TEST(StoreTest, SnapshotIsConsistentWhileWritersGoOn) {
  const std::string dir = hitpr::testing::TempDir("store_snap");
  auto store = OpenStore({dir + "/h.db", ""});
  ASSERT_TRUE(store.ok());
  ASSERT_TRUE((*store)->CreateMap({"m", {}, 1}).ok());
  ASSERT_TRUE((*store)->CreateMap({"other", {}, 2}).ok());
  // Groups of 10 commit together: a consistent copy holds whole groups only.
  std::atomic<bool> stop{false};
  std::atomic<int> groups{0};
  std::thread writer([&] {
    for (int g = 0; !stop; ++g) {
      std::vector<PlaceRecord> group;
      for (int i = 0; i < 10; ++i) group.push_back(BigPlace(g % 2 ? "m" : "other", 10 * g + i));
      ASSERT_TRUE((*store)->InsertPlaces(group).ok());
      ++groups;
    }
  });
  while (groups < 20) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  auto all = (*store)->snapshots()->WriteSnapshot(dir + "/all.db", "");
  auto one = (*store)->snapshots()->WriteSnapshot(dir + "/one.db", "m");
  stop = true;
  writer.join();
  ASSERT_TRUE(all.ok()) << all.status();
  ASSERT_TRUE(one.ok()) << one.status();
  EXPECT_EQ(all->maps.size(), 2u);
  EXPECT_GE(all->places, 200u);
  EXPECT_EQ(all->places % 10, 0u) << "a group was copied in part";
  ASSERT_EQ(one->maps.size(), 1u);
  EXPECT_EQ(one->maps[0].record.name, "m");
  EXPECT_EQ(one->places % 10, 0u);
  EXPECT_EQ(one->model_versions, std::vector<std::string>{"tiny-1"});
  auto inspected = InspectSnapshot(dir + "/all.db", 3);
  ASSERT_TRUE(inspected.ok()) << inspected.status();
  EXPECT_EQ(inspected->places, all->places);
  // The wrong descriptor size is refused, naming a place.
  auto wrong_dim = InspectSnapshot(dir + "/all.db", 4);
  EXPECT_EQ(wrong_dim.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(wrong_dim.status().message()), HasSubstr("is not 4 float32 values"));
  // One descriptor 4 bytes short is refused also where any length is accepted (a restore of
  // a map of a model this server does not load): it could never be found.
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir + "/one.db").c_str(), &db), SQLITE_OK);
    ASSERT_EQ(sqlite3_exec(db,
                           "UPDATE places SET descriptor = substr(descriptor, 1, "
                           "length(descriptor) - 4) WHERE id = (SELECT MIN(id) FROM places)",
                           nullptr, nullptr, nullptr),
              SQLITE_OK);
    sqlite3_close(db);
  }
  auto uneven = InspectSnapshot(dir + "/one.db", 0);
  EXPECT_EQ(uneven.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(
      std::string(uneven.status().message()),
      HasSubstr("map 'm' holds descriptors of model 'tiny-1' of different lengths (2 to 3"));
  EXPECT_EQ((*store)->snapshots()->WriteSnapshot(dir + "/none.db", "nope").status().code(),
            absl::StatusCode::kNotFound);
}

// Schema 2 (before model sources) to 3: tables are added, rows stay; a schema-2 snapshot
// still restores (its places have no sources); sources go with their places.
TEST(StoreTest, SchemaTwoStoresAndSnapshotsCarryOver) {
  const std::string dir = hitpr::testing::TempDir("store_v2");
  {
    auto store = OpenStore({dir + "/h.db", ""});
    ASSERT_TRUE(store.ok());
    ASSERT_TRUE((*store)->CreateMap({"m", {}, 1}).ok());
    std::vector<PlaceRecord> places;
    for (int i = 0; i < 4; ++i) places.push_back(BigPlace("m", i));
    places[1].source = "HPM1-test-bytes";
    ASSERT_TRUE((*store)->InsertPlaces(places).ok());
    ASSERT_TRUE((*store)->snapshots()->WriteSnapshot(dir + "/v3.db", "").ok());
    EXPECT_EQ(*(*store)->CountWithoutSource("m"), 3u);
    auto listed = (*store)->ListPlaces("m", 0, 10, false, true);
    ASSERT_TRUE(listed.ok());
    EXPECT_EQ((*listed)[1].source, "HPM1-test-bytes");
    EXPECT_TRUE((*listed)[0].source.empty());
    // A deleted place takes its source with it.
    ASSERT_TRUE((*store)->DeletePlaces("m", {(*listed)[1].id}, "").ok());
    EXPECT_EQ(*(*store)->CountWithoutSource("m"), 3u);
  }
  for (const std::string& file : {dir + "/h.db", dir + "/v3.db"}) {  // make both schema 2
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open(file.c_str(), &db), SQLITE_OK);
    sqlite3_stmt* count = nullptr;
    ASSERT_EQ(sqlite3_prepare_v2(db, "SELECT COUNT(*) FROM sources", -1, &count, nullptr),
              SQLITE_OK);
    ASSERT_EQ(sqlite3_step(count), SQLITE_ROW);
    // The store's source went with its deleted place; the snapshot (taken before) kept it.
    EXPECT_EQ(sqlite3_column_int(count, 0), file == dir + "/h.db" ? 0 : 1) << file;
    sqlite3_finalize(count);
    const std::string sql =
        std::string(
            "DROP TABLE sources; UPDATE meta SET value = '2' WHERE key = 'schema_version';") +
        (file == dir + "/h.db" ? "DROP TABLE staged; DROP TABLE jobs;" : "");
    char* err = nullptr;
    ASSERT_EQ(sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &err), SQLITE_OK) << err;
    sqlite3_close(db);
  }
  auto store = OpenStore({dir + "/h.db", ""});
  ASSERT_TRUE(store.ok()) << store.status();
  EXPECT_EQ(*(*store)->CountPlaces("m"), 3u);
  EXPECT_EQ(*(*store)->CountWithoutSource("m"), 3u);
  EXPECT_EQ((*store)->kind(), StoreKind::kSqlite);
  ASSERT_NE((*store)->jobs(), nullptr);
  EXPECT_TRUE((*store)->jobs()->ListJobs().ok());
  auto inspected = InspectSnapshot(dir + "/v3.db", 3);
  ASSERT_TRUE(inspected.ok()) << inspected.status();
  EXPECT_EQ(inspected->places, 4u);
  auto other = OpenStore({dir + "/other.db", ""});
  ASSERT_TRUE((*other)->snapshots()->RestoreSnapshot(dir + "/v3.db", {"m"}, false).ok());
  EXPECT_EQ(*(*other)->CountPlaces("m"), 4u);
  EXPECT_EQ(*(*other)->CountWithoutSource("m"), 4u);
}

// A jobs table from before jobs could set a map's place views gains the column (-1 for the
// jobs it holds), and a job's place views round-trip.
TEST(StoreTest, AnOlderJobsTableGainsThePlaceViewsColumn) {
  const std::string dir = hitpr::testing::TempDir("store_jobs_columns");
  {
    auto store = OpenStore({dir + "/s.db", ""});
    ASSERT_TRUE(store.ok()) << store.status();
  }
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open((dir + "/s.db").c_str(), &db), SQLITE_OK);
  char* err = nullptr;
  ASSERT_EQ(sqlite3_exec(db,
                         "DROP TABLE staged; DROP TABLE jobs; CREATE TABLE jobs(id INTEGER PRIMARY "
                         "KEY, kind TEXT NOT NULL, map TEXT NOT NULL, model_version TEXT NOT NULL, "
                         "state TEXT NOT NULL, done INTEGER NOT NULL, total INTEGER NOT NULL, "
                         "created_at REAL NOT NULL, finished_at REAL NOT NULL, error TEXT NOT "
                         "NULL) STRICT; INSERT INTO jobs VALUES(1, 'reembed', 'm', 'v', 'done', 3, "
                         "3, 1.0, 2.0, '');",
                         nullptr, nullptr, &err),
            SQLITE_OK)
      << err;
  sqlite3_close(db);
  auto store = OpenStore({dir + "/s.db", ""});
  ASSERT_TRUE(store.ok()) << store.status();
  auto old = (*store)->jobs()->GetJob(1);
  ASSERT_TRUE(old.ok()) << old.status();
  EXPECT_EQ(old->place_views, -1);
  EXPECT_EQ(old->done, 3u);
  JobRecord j;
  j.map = "m";
  j.model_version = "v";
  j.place_views = 8;
  auto created = (*store)->jobs()->CreateJob(j);
  ASSERT_TRUE(created.ok()) << created.status();
  auto back = (*store)->jobs()->GetJob(created->id);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->place_views, 8);
}

TEST(StoreTest, RestoreKeepsIdsBesideOtherMapsAndIsAllOrNothing) {
  const std::string dir = hitpr::testing::TempDir("store_restore");
  auto src = OpenStore({dir + "/src.db", ""});
  ASSERT_TRUE((*src)->CreateMap({"m", {}, 1}).ok());
  std::vector<PlaceRecord> places;
  for (int i = 0; i < 5; ++i) places.push_back(BigPlace("m", i));
  ASSERT_TRUE((*src)->InsertPlaces(places).ok());
  ASSERT_TRUE((*src)->snapshots()->WriteSnapshot(dir + "/snap.db", "").ok());
  // The target has its own map whose ids (1..5) are the snapshot's too.
  auto dst = OpenStore({dir + "/dst.db", ""});
  ASSERT_TRUE((*dst)->CreateMap({"mine", {}, 1}).ok());
  std::vector<PlaceRecord> mine;
  for (int i = 0; i < 7; ++i) mine.push_back(Place("mine", "", i, 0.5f));
  ASSERT_TRUE((*dst)->InsertPlaces(mine).ok());
  ASSERT_TRUE((*dst)->snapshots()->RestoreSnapshot(dir + "/snap.db", {"m"}, false).ok());
  for (int i = 0; i < 5; ++i) {
    auto p = (*dst)->GetPlace("m", places[i].id, true, true);
    ASSERT_TRUE(p.ok()) << p.status();
    EXPECT_EQ(p->descriptor, places[i].descriptor);
    EXPECT_EQ(p->geometry, places[i].geometry);
    EXPECT_EQ(p->idempotency_key, places[i].idempotency_key);
  }
  EXPECT_EQ(*(*dst)->CountPlaces("mine"), 7u);
  // Again without replace: refused, nothing changed; with replace: the same content.
  auto again = (*dst)->snapshots()->RestoreSnapshot(dir + "/snap.db", {"m"}, false);
  EXPECT_EQ(again.code(), absl::StatusCode::kAlreadyExists);
  ASSERT_TRUE((*dst)->DeletePlaces("m", {places[0].id}, "").ok());
  ASSERT_TRUE((*dst)->snapshots()->RestoreSnapshot(dir + "/snap.db", {"m"}, true).ok());
  EXPECT_EQ(*(*dst)->CountPlaces("m"), 5u);
  // Fresh ids continue after the largest id of both.
  std::vector<PlaceRecord> fresh = {Place("m", "", 99, 0.7f)};
  EXPECT_EQ((*(*dst)->InsertPlaces(fresh))[0].id, 8u);
}

TEST(StoreTest, InspectRefusesDatabasesThatAreNotSnapshots) {
  const std::string dir = hitpr::testing::TempDir("store_inspect");
  {
    std::ofstream junk(dir + "/junk.db", std::ios::binary);
    junk << std::string(8192, 'x');
  }
  auto junk = InspectSnapshot(dir + "/junk.db", 3);
  EXPECT_FALSE(junk.ok());
  EXPECT_THAT(std::string(junk.status().message()), HasSubstr("junk.db"));
  // A database with tables of another shape (e.g. a view where a table belongs).
  sqlite3* db = nullptr;
  ASSERT_EQ(sqlite3_open((dir + "/other.db").c_str(), &db), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(db, "CREATE TABLE maps(name TEXT); CREATE VIEW places AS SELECT 1 AS id;",
                         nullptr, nullptr, nullptr),
            SQLITE_OK);
  sqlite3_close(db);
  auto other = InspectSnapshot(dir + "/other.db", 3);
  EXPECT_EQ(other.status().code(), absl::StatusCode::kDataLoss) << other.status();
  EXPECT_THAT(std::string(other.status().message()), HasSubstr("is not hitpr schema 2"));
}

TEST(StoreTest, DiskFullDuringASnapshotFailsThatSnapshotOnly) {
  const std::string dir = hitpr::testing::TempDir("store_full");
  auto store = OpenStore({dir + "/h.db", ""});
  ASSERT_TRUE((*store)->CreateMap({"m", {}, 1}).ok());
  std::vector<PlaceRecord> places;
  for (int i = 0; i < 100; ++i) places.push_back(BigPlace("m", i));
  ASSERT_TRUE((*store)->InsertPlaces(places).ok());
  // A file-size limit below the snapshot's size stands for a full disk (EFBIG like ENOSPC).
  signal(SIGXFSZ, SIG_IGN);
  rlimit old{};
  ASSERT_EQ(getrlimit(RLIMIT_FSIZE, &old), 0);
  rlimit tight = old;
  tight.rlim_cur = 64 * 1024;
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &tight), 0);
  auto full = (*store)->snapshots()->WriteSnapshot(dir + "/snap.db", "");
  ASSERT_EQ(setrlimit(RLIMIT_FSIZE, &old), 0);
  ASSERT_FALSE(full.ok());
  EXPECT_TRUE(full.status().code() == absl::StatusCode::kResourceExhausted ||
              full.status().code() == absl::StatusCode::kUnavailable)
      << full.status();
  EXPECT_FALSE(std::filesystem::exists(dir + "/snap.db"));
  // The store goes on: writes, and the next snapshot.
  std::vector<PlaceRecord> more = {BigPlace("m", 500)};
  ASSERT_TRUE((*store)->InsertPlaces(more).ok());
  auto ok = (*store)->snapshots()->WriteSnapshot(dir + "/snap.db", "");
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ(ok->places, 101u);
}

// kill -9 at any moment of a restore: afterwards the map is there with every place, or not
// at all.
TEST(StoreTest, SigkillDuringARestoreLeavesAllOrNothing) {
  const std::string dir = hitpr::testing::TempDir("store_kill");
  {
    auto src = OpenStore({dir + "/src.db", ""});
    ASSERT_TRUE((*src)->CreateMap({"m", {}, 1}).ok());
    for (int g = 0; g < 20; ++g) {
      std::vector<PlaceRecord> group;
      for (int i = 0; i < 100; ++i) group.push_back(BigPlace("m", 100 * g + i));
      ASSERT_TRUE((*src)->InsertPlaces(group).ok());
    }
    ASSERT_TRUE((*src)->snapshots()->WriteSnapshot(dir + "/snap.db", "").ok());
  }
  int whole = 0, none = 0;
  for (int delay_ms : {0, 5, 20, 40, 80, 160, 400}) {
    const std::string target = absl::StrCat(dir, "/dst", delay_ms, ".db");
    { ASSERT_TRUE(OpenStore({target, ""}).ok()); }
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      auto dst = OpenStore({target, ""});
      const bool ok =
          dst.ok() && (*dst)->snapshots()->RestoreSnapshot(dir + "/snap.db", {"m"}, false).ok();
      _exit(ok ? 0 : 1);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms));
    kill(pid, SIGKILL);
    int status = 0;
    waitpid(pid, &status, 0);
    auto dst = OpenStore({target, ""});
    ASSERT_TRUE(dst.ok()) << dst.status();
    auto maps = (*dst)->ListMaps();
    ASSERT_TRUE(maps.ok());
    const uint64_t n = *(*dst)->CountPlaces("m");
    if (maps->empty()) {
      EXPECT_EQ(n, 0u) << "after " << delay_ms << " ms";
      ++none;
    } else {
      EXPECT_EQ(n, 2000u) << "after " << delay_ms << " ms: a partial restore";
      ++whole;
    }
  }
  EXPECT_EQ(whole + none, 7);
}

// kill -9 at any moment of a snapshot: the store is untouched, the next start removes the
// half-written files, and every snapshot that is listed is whole (its checksum verifies).
TEST(StoreTest, SigkillDuringASnapshotLeavesTheStoreAndOnlyWholeSnapshots) {
  const std::string dir = hitpr::testing::TempDir("store_snapkill");
  {
    auto store = OpenStore({dir + "/h.db", ""});
    ASSERT_TRUE((*store)->CreateMap({"m", {}, 1}).ok());
    for (int g = 0; g < 20; ++g) {
      std::vector<PlaceRecord> group;
      for (int i = 0; i < 100; ++i) group.push_back(BigPlace("m", 100 * g + i));
      ASSERT_TRUE((*store)->InsertPlaces(group).ok());
    }
  }
  int sealed = 0;
  for (int delay_ms : {0, 5, 20, 40, 80, 160, 400}) {
    const pid_t pid = fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      auto store = OpenStore({dir + "/h.db", ""});
      auto snaps = SnapshotDir::Create(dir + "/snapshots", 100);
      if (!store.ok() || !snaps.ok()) _exit(1);
      const std::string db = (*snaps)->TempPath("db");
      auto contents = (*store)->snapshots()->WriteSnapshot(db, "");
      const bool ok = contents.ok() && (*snaps)->Seal(db, *contents).ok();
      std::filesystem::remove(db);
      _exit(ok ? 0 : 1);
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(delay_ms));
    kill(pid, SIGKILL);
    int status = 0;
    waitpid(pid, &status, 0);
  }
  auto snaps = SnapshotDir::Create(dir + "/snapshots", 100);
  ASSERT_TRUE(snaps.ok());
  for (const auto& e : std::filesystem::directory_iterator(dir + "/snapshots")) {
    EXPECT_NE(e.path().filename().string().rfind("tmp-", 0), 0u)
        << e.path() << " survived the start";
  }
  auto listed = (*snaps)->List();
  ASSERT_TRUE(listed.ok());
  for (const SnapshotInfo& info : *listed) {
    auto path = (*snaps)->PathOf(info.id);
    ASSERT_TRUE(path.ok());
    auto whole = UnsealSnapshot(*path, dir + "/check.db");
    EXPECT_TRUE(whole.ok()) << info.id << ": " << whole.status();
    EXPECT_EQ(info.places, 2000u);
    ++sealed;
  }
  auto store = OpenStore({dir + "/h.db", ""});
  ASSERT_TRUE(store.ok()) << store.status();
  EXPECT_EQ(*(*store)->CountPlaces("m"), 2000u);
}

// Job kinds and states are enums inside the server, names in the jobs table: a name this build
// does not know (a damaged or newer store) is DataLoss naming it, never a job in a made-up state.
TEST(StoreTest, JobStatesRoundTripAndAnUnknownOneIsRefused) {
  const std::string dir = hitpr::testing::TempDir("store_jobs");
  auto store = OpenStore({dir + "/h.db", ""});
  ASSERT_TRUE(store.ok()) << store.status();
  JobStore* jobs = (*store)->jobs();
  ASSERT_NE(jobs, nullptr);
  JobRecord job;
  job.map = "m";
  job.model_version = "v";
  job.state = JobState::kRunning;
  auto created = jobs->CreateJob(job);
  ASSERT_TRUE(created.ok()) << created.status();
  ASSERT_TRUE(jobs->FailJob(created->id, "boom", 1.0).ok());
  auto failed = jobs->GetJob(created->id);
  ASSERT_TRUE(failed.ok());
  EXPECT_EQ(failed->state, JobState::kFailed);
  EXPECT_EQ(failed->kind, JobKind::kReembed);
  EXPECT_STREQ(JobStateName(failed->state), "failed");
  for (JobState st : {JobState::kRunning, JobState::kDone, JobState::kFailed}) {
    auto parsed = ParseJobState(JobStateName(st));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, st);
  }
  store->reset();
  {
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir + "/h.db").c_str(), &db), SQLITE_OK);
    ASSERT_EQ(sqlite3_exec(db, "UPDATE jobs SET state = 'paused'", nullptr, nullptr, nullptr),
              SQLITE_OK);
    sqlite3_close(db);
  }
  auto reopened = OpenStore({dir + "/h.db", ""});
  ASSERT_TRUE(reopened.ok());
  auto listed = (*reopened)->jobs()->ListJobs();
  EXPECT_EQ(listed.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_THAT(std::string(listed.status().message()), HasSubstr("job state 'paused' is unknown"));
}

}  // namespace
}  // namespace hitpr::server
