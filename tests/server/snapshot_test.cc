// Snapshots and restores through MapCore: consistency under ingest, ids, geometry, answers,
// refusals that change nothing (also of a file re-sealed with a valid checksum), retention,
// and maps bound to their model.

#include "server/snapshot.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sqlite3.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <thread>

#include "common/snapshot_file.h"
#include "server/core.h"
#include "tests/server/test_util.h"
#include "tests/test_support.h"

namespace hitpr::server {
namespace {

using ::testing::HasSubstr;
namespace fs = std::filesystem;

CoreOptions Options(const std::string& dir) {
  CoreOptions o;
  o.data_dir = dir;
  o.model = testing::TinyModel();
  return o;
}

MapCore::Deadline Later() { return std::chrono::steady_clock::now() + std::chrono::seconds(60); }

// Model input with a metric scale, so that the place keeps geometry.
PlaceInput Input(uint64_t seed, const std::string& key = "") {
  PlaceInput p;
  p.cloud = CloudInput{testing::ModelInput(seed), false, 30.0, {1, 2, 0}};
  p.session = "s" + std::to_string(seed % 3);
  p.timestamp = static_cast<double>(seed);
  p.idempotency_key = key;
  return p;
}

std::vector<uint64_t> Add(MapCore& core, const std::string& map, uint64_t first, int n) {
  std::vector<PlaceInput> group;
  for (int i = 0; i < n; ++i) group.push_back(Input(first + i, "k" + std::to_string(first + i)));
  auto r = core.AddPlaces(map, std::move(group), Later());
  EXPECT_TRUE(r.ok()) << r.status();
  std::vector<uint64_t> ids;
  for (const auto& a : *r) ids.push_back(a.id);
  return ids;
}

std::vector<uint64_t> TopK(MapCore& core, const std::string& map, uint64_t seed) {
  auto m = core.Query(map, CloudInput{testing::ModelInput(seed), false}, 5, {}, Later());
  EXPECT_TRUE(m.ok()) << m.status();
  std::vector<uint64_t> ids;
  for (const auto& x : *m) ids.push_back(x.place.id);
  return ids;
}

std::string Snapshot(MapCore& core, const std::string& map = "") {
  auto info = core.CreateSnapshot(map);
  EXPECT_TRUE(info.ok()) << info.status();
  auto path = core.SnapshotPath(info->id);
  EXPECT_TRUE(path.ok()) << path.status();
  return *path;
}

TEST(SnapshotTest, RestoreElsewhereKeepsIdsDescriptorsGeometryAndAnswers) {
  const std::string dir = hitpr::testing::TempDir("snap_roundtrip");
  auto a = MapCore::Create(Options(dir + "/a"));
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_TRUE((*a)->CreateMap("city", {}).ok());
  MapSettings hnsw;
  hnsw.index_type = IndexType::kHnsw;
  ASSERT_TRUE((*a)->CreateMap("park", hnsw).ok());
  const auto city = Add(**a, "city", 100, 12);
  Add(**a, "park", 200, 5);
  ASSERT_TRUE((*a)->DeletePlaces("city", {city[3]}, "").ok());
  const std::string file = Snapshot(**a);
  auto listed = (*a)->ListSnapshots();
  ASSERT_EQ(listed->size(), 1u);
  EXPECT_EQ((*listed)[0].places, 16u);
  EXPECT_EQ((*listed)[0].maps, (std::vector<std::string>{"city", "park"}));
  EXPECT_EQ((*listed)[0].model_versions, std::vector<std::string>{(*a)->model_version()});

  // Another server with a map of its own whose ids overlap the snapshot's.
  auto b = MapCore::Create(Options(dir + "/b"));
  ASSERT_TRUE((*b)->CreateMap("mine", {}).ok());
  Add(**b, "mine", 900, 20);
  auto r = (*b)->RestoreSnapshot(file, {}, false);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->maps, (std::vector<std::string>{"city", "park"}));
  EXPECT_EQ(r->places, 16u);
  for (uint64_t id : city) {
    auto pa = (*a)->GetPlace("city", id, true, true);
    auto pb = (*b)->GetPlace("city", id, true, true);
    ASSERT_EQ(pa.ok(), pb.ok()) << id;
    if (!pa.ok()) continue;  // the deleted one is deleted in both
    EXPECT_EQ(pa->descriptor, pb->descriptor);
    EXPECT_FALSE(pb->geometry.empty());
    EXPECT_EQ(pa->geometry, pb->geometry);
    EXPECT_EQ(pa->idempotency_key, pb->idempotency_key);
    EXPECT_EQ(pa->timestamp, pb->timestamp);
  }
  for (uint64_t q : {100, 105, 111, 203}) {
    EXPECT_EQ(TopK(**a, q < 200 ? "city" : "park", q), TopK(**b, q < 200 ? "city" : "park", q))
        << q;
  }
  std::map<std::string, MapInfo> maps;
  for (const MapInfo& m : (*b)->ListMaps()) maps[m.record.name] = m;
  ASSERT_EQ(maps.size(), 3u);
  EXPECT_EQ(maps["park"].record.settings.index_type, IndexType::kHnsw);
  EXPECT_EQ(maps["city"].num_places, 11u);
  EXPECT_EQ(maps["mine"].num_places, 20u);  // its own map is untouched
  ASSERT_TRUE((*b)->CheckConsistency().ok());
  // Idempotency keys came along: re-adding a snapshot place adds nothing.
  std::vector<PlaceInput> again;
  again.push_back(Input(100, "k100"));
  auto dup = (*b)->AddPlaces("city", std::move(again), Later());
  ASSERT_TRUE(dup.ok());
  EXPECT_TRUE((*dup)[0].duplicate);
  EXPECT_EQ((*dup)[0].id, city[0]);
  // After a restart too.
  b->reset();
  b = MapCore::Create(Options(dir + "/b"));
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(TopK(**a, "city", 104), TopK(**b, "city", 104));
}

TEST(SnapshotTest, RefusalsChangeNothing) {
  const std::string dir = hitpr::testing::TempDir("snap_refuse");
  auto a = MapCore::Create(Options(dir + "/a"));
  ASSERT_TRUE((*a)->CreateMap("m", {}).ok());
  const auto ids = Add(**a, "m", 1, 6);
  const std::string file = Snapshot(**a);
  std::string bytes;
  {
    std::ifstream in(file, std::ios::binary);
    bytes.assign(std::istreambuf_iterator<char>(in), {});
  }
  auto write = [&](const std::string& name, const std::string& content) {
    std::ofstream(dir + "/" + name, std::ios::binary) << content;
    return dir + "/" + name;
  };
  std::string flipped = bytes;
  flipped[bytes.size() - 100] ^= 0x5a;
  std::string magic = bytes;
  magic[0] = 'X';
  std::string meta = bytes;
  meta[60] ^= 1;  // in the meta block, also under the checksum
  struct Case {
    std::string name, path;
    absl::StatusCode code;
    std::string message;
  };
  const std::vector<Case> cases = {
      {"truncated", write("t.hps", bytes.substr(0, bytes.size() / 2)),
       absl::StatusCode::kInvalidArgument, "truncated"},
      {"header only", write("h.hps", bytes.substr(0, 56)), absl::StatusCode::kInvalidArgument,
       "truncated"},
      {"a flipped payload byte", write("f.hps", flipped), absl::StatusCode::kDataLoss,
       "SHA-256 does not match"},
      {"a flipped meta byte", write("m.hps", meta), absl::StatusCode::kDataLoss,
       "SHA-256 does not match"},
      {"not a snapshot", write("x.hps", magic), absl::StatusCode::kInvalidArgument,
       "not a hitpr snapshot"},
      {"empty", write("e.hps", ""), absl::StatusCode::kInvalidArgument, "truncated"},
      {"trailing bytes", write("l.hps", bytes + "extra"), absl::StatusCode::kInvalidArgument,
       "its header says"},
  };
  // The target holds "m" with other content: whatever fails must leave it as it is.
  auto b = MapCore::Create(Options(dir + "/b"));
  ASSERT_TRUE((*b)->CreateMap("m", {}).ok());
  Add(**b, "m", 50, 3);
  const auto before = TopK(**b, "m", 50);
  for (const Case& c : cases) {
    auto r = (*b)->RestoreSnapshot(c.path, {}, true);
    EXPECT_EQ(r.status().code(), c.code) << c.name << ": " << r.status();
    EXPECT_THAT(std::string(r.status().message()), HasSubstr(c.message)) << c.name;
  }
  auto exists = (*b)->RestoreSnapshot(file, {}, false);
  EXPECT_EQ(exists.status().code(), absl::StatusCode::kAlreadyExists);
  EXPECT_THAT(std::string(exists.status().message()), HasSubstr("map 'm' exists"));
  auto unknown = (*b)->RestoreSnapshot(file, {"nope"}, true);
  EXPECT_EQ(unknown.status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(TopK(**b, "m", 50), before);
  EXPECT_EQ((*b)->ListMaps()[0].num_places, 3u);
  // No temporary file is left behind.
  for (const auto& e : fs::directory_iterator(dir + "/b/snapshots")) {
    EXPECT_NE(e.path().filename().string().rfind("tmp-", 0), 0u) << e.path();
  }
  // Replace: the snapshot's content.
  auto replaced = (*b)->RestoreSnapshot(file, {"m"}, true);
  ASSERT_TRUE(replaced.ok()) << replaced.status();
  EXPECT_EQ(TopK(**b, "m", 2), TopK(**a, "m", 2));
  EXPECT_EQ((*b)->ListMaps()[0].num_places, ids.size());
  ASSERT_TRUE((*b)->CheckConsistency().ok());
}

// A hostile client can change a snapshot's database and seal it again with a checksum that
// matches: the content checks must refuse it on their own.
TEST(SnapshotTest, AResealedDescriptorFourBytesShortIsRefused) {
  const std::string dir = hitpr::testing::TempDir("snap_short");
  auto a = MapCore::Create(Options(dir + "/a"));
  ASSERT_TRUE((*a)->CreateMap("m", {}).ok());
  Add(**a, "m", 1, 3);
  const std::string file = Snapshot(**a);
  // The header names the schema of the payload it carries.
  {
    std::ifstream in(file, std::ios::binary);
    std::string bytes((std::istreambuf_iterator<char>(in)), {});
    auto h = SnapshotHeader::Decode(bytes, file);
    ASSERT_TRUE(h.ok()) << h.status();
    auto meta = DecodeSnapshotMeta(bytes.substr(kSnapshotHeaderBytes, h->meta_bytes));
    EXPECT_EQ(meta["store_schema"], "3");
  }
  const std::string db = dir + "/payload.db";
  ASSERT_TRUE(UnsealSnapshot(file, db).ok());
  {
    sqlite3* c = nullptr;
    ASSERT_EQ(sqlite3_open(db.c_str(), &c), SQLITE_OK);
    ASSERT_EQ(sqlite3_exec(c,
                           "UPDATE places SET descriptor = substr(descriptor, 1, "
                           "length(descriptor) - 4) WHERE id = (SELECT MIN(id) FROM places)",
                           nullptr, nullptr, nullptr),
              SQLITE_OK);
    sqlite3_close(c);
  }
  SnapshotContents contents;
  contents.places = 3;
  contents.schema_version = "3";
  auto resealer = SnapshotDir::Create(dir + "/reseal", 5);
  ASSERT_TRUE(resealer.ok());
  auto resealed = (*resealer)->Seal(db, contents);
  ASSERT_TRUE(resealed.ok()) << resealed.status();
  auto path = (*resealer)->PathOf(resealed->id);
  ASSERT_TRUE(path.ok());
  auto b = MapCore::Create(Options(dir + "/b"));
  auto r = (*b)->RestoreSnapshot(*path, {}, false);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()), HasSubstr("of different lengths"));
  EXPECT_TRUE((*b)->ListMaps().empty()) << "a refused restore changed the store";
}

TEST(SnapshotTest, SnapshotDuringIngestRestoresWholeGroups) {
  const std::string dir = hitpr::testing::TempDir("snap_ingest");
  auto a = MapCore::Create(Options(dir + "/a"));
  ASSERT_TRUE((*a)->CreateMap("m", {}).ok());
  std::atomic<bool> stop{false};
  std::atomic<int> groups{0};
  std::thread writer([&] {
    for (uint64_t g = 0; !stop; ++g) {
      Add(**a, "m", 1000 + 8 * g, 8);
      ++groups;
    }
  });
  while (groups < 3) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  const std::string file = Snapshot(**a);
  // Queries go on meanwhile, and a second snapshot.
  EXPECT_FALSE(TopK(**a, "m", 1000).empty());
  const std::string file2 = Snapshot(**a, "m");
  stop = true;
  writer.join();
  for (const std::string& f : {file, file2}) {
    auto b = MapCore::Create(Options(dir + "/b" + std::to_string(f == file)));
    auto r = (*b)->RestoreSnapshot(f, {}, false);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_GE(r->places, 24u);
    EXPECT_EQ(r->places % 8, 0u) << "a group of one commit was split";
    ASSERT_TRUE((*b)->CheckConsistency().ok());
  }
}

TEST(SnapshotTest, RetentionAndDeletion) {
  const std::string dir = hitpr::testing::TempDir("snap_keep");
  CoreOptions o = Options(dir);
  o.snapshot_retention = 2;
  // What a snapshot or restore killed midway leaves behind is removed at the next start.
  fs::create_directories(dir + "/snapshots");
  std::ofstream(dir + "/snapshots/tmp-db-1-1") << "half a snapshot";
  std::ofstream(dir + "/snapshots/tmp-upload-1-2") << "half an upload";
  auto core = MapCore::Create(o);
  EXPECT_FALSE(fs::exists(dir + "/snapshots/tmp-db-1-1"));
  EXPECT_FALSE(fs::exists(dir + "/snapshots/tmp-upload-1-2"));
  ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
  std::vector<std::string> ids;
  for (int i = 0; i < 3; ++i) {
    Add(**core, "m", 10 * i, 2);
    ids.push_back((*core)->CreateSnapshot("m")->id);
  }
  auto kept = (*core)->ListSnapshots();
  ASSERT_EQ(kept->size(), 2u);
  EXPECT_EQ((*kept)[0].id, ids[1]);
  EXPECT_EQ((*kept)[1].id, ids[2]);
  EXPECT_EQ((*kept)[1].places, 6u);
  EXPECT_EQ((*core)->SnapshotPath(ids[0]).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ((*core)->SnapshotPath("../hitpr.db").status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ((*core)->SnapshotPath("snap-../../x").status().code(),
            absl::StatusCode::kInvalidArgument);
  ASSERT_TRUE((*core)->DeleteSnapshot(ids[1]).ok());
  EXPECT_EQ((*core)->ListSnapshots()->size(), 1u);
  EXPECT_EQ((*core)->DeleteSnapshot(ids[1]).code(), absl::StatusCode::kNotFound);
  EXPECT_EQ((*core)->CreateSnapshot("nope").status().code(), absl::StatusCode::kNotFound);
}

// Retention in bytes: of the snapshots the count keeps, the newest that fit in the byte budget
// stay; the newest is kept even when it alone is over.
TEST(SnapshotTest, RetentionInBytes) {
  const std::string dir = hitpr::testing::TempDir("snap_bytes");
  uint64_t one = 0;
  {
    auto probe = MapCore::Create(Options(dir + "/probe"));
    ASSERT_TRUE((*probe)->CreateMap("m", {}).ok());
    Add(**probe, "m", 0, 2);
    one = (*probe)->CreateSnapshot("m")->bytes;
  }
  ASSERT_GT(one, 0u);
  CoreOptions o = Options(dir + "/a");
  o.snapshot_retention = 10;
  o.snapshot_retention_bytes = static_cast<int64_t>(2.5 * one);  // two snapshots of this size
  auto core = MapCore::Create(o);
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_TRUE((*core)->CreateMap("m", {}).ok());
  Add(**core, "m", 0, 2);
  std::vector<std::string> ids;
  for (int i = 0; i < 4; ++i) ids.push_back((*core)->CreateSnapshot("m")->id);
  auto kept = (*core)->ListSnapshots();
  ASSERT_EQ(kept->size(), 2u);
  EXPECT_EQ((*kept)[0].id, ids[2]);
  EXPECT_EQ((*kept)[1].id, ids[3]);
  // A budget below one snapshot keeps the newest alone.
  CoreOptions tiny = Options(dir + "/b");
  tiny.snapshot_retention_bytes = 1;
  auto small = MapCore::Create(tiny);
  ASSERT_TRUE((*small)->CreateMap("m", {}).ok());
  Add(**small, "m", 0, 2);
  (*small)->CreateSnapshot("m").IgnoreError();
  const std::string newest = (*small)->CreateSnapshot("m")->id;
  kept = (*small)->ListSnapshots();
  ASSERT_EQ(kept->size(), 1u);
  EXPECT_EQ((*kept)[0].id, newest);
  CoreOptions bad = Options(dir + "/c");
  bad.snapshot_retention_bytes = -1;
  EXPECT_EQ(MapCore::Create(bad).status().code(), absl::StatusCode::kInvalidArgument);
}

// Descriptors of two models are never mixed: a map whose places another model described
// loads unavailable, naming both versions, and the server's other maps serve.
TEST(SnapshotTest, AMapOfAnotherModelIsUnavailableNamingBothVersions) {
  const std::string dir = hitpr::testing::TempDir("snap_model");
  std::string old_version;
  {
    auto core = MapCore::Create(Options(dir));
    ASSERT_TRUE((*core)->CreateMap("old", {}).ok());
    Add(**core, "old", 1, 3);
    old_version = (*core)->model_version();
  }
  CoreOptions o = Options(dir);
  o.model.seed = 2;  // other weights: another version
  auto core = MapCore::Create(o);
  ASSERT_TRUE(core.ok()) << core.status();
  ASSERT_NE((*core)->model_version(), old_version);
  auto q = (*core)->Query("old", CloudInput{testing::ModelInput(1), false}, 1, {}, Later());
  EXPECT_EQ(q.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(q.status().message()), HasSubstr(old_version));
  EXPECT_THAT(std::string(q.status().message()), HasSubstr((*core)->model_version()));
  ASSERT_TRUE((*core)->CreateMap("new", {}).ok());
  Add(**core, "new", 1, 2);
  EXPECT_EQ(TopK(**core, "new", 1).size(), 2u);
  // A snapshot of it is still possible (and restores as unavailable elsewhere).
  EXPECT_TRUE((*core)->CreateSnapshot("old").ok());
}

}  // namespace
}  // namespace hitpr::server
