#pragma once

// The durable store's interface by capability (places and the change feed, snapshots, jobs),
// shared types and row codecs. The backends are server/store_sqlite.h and
// server/store_postgres.h; server/store_factory.h opens one from options.

#include <chrono>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "server/types.h"

namespace hitpr::server {

struct StoreOptions {
  std::string path;  // SQLite: the database file; its directory must exist
  std::string url;   // postgresql://user[:password]@host[:port]/db[?...]: the postgres backend
};

struct InsertResult {
  absl::Status status;  // per place: OK, or InvalidArgument for a key reused with other content
  uint64_t id = 0;
  bool duplicate = false;
};

// What a snapshot database holds (SnapshotStore::WriteSnapshot, InspectSnapshot).
struct SnapshotContents {
  struct Map {
    MapRecord record;
    uint64_t places = 0;
  };
  std::vector<Map> maps;
  uint64_t places = 0;
  std::vector<std::string> model_versions;  // distinct, of its places' descriptors
  std::string schema_version;               // of the snapshot database's tables ("2", "3")
};

enum class JobKind { kReembed };
enum class JobState { kRunning, kDone, kFailed };
// The names in the store's jobs table and on the wire: "reembed"; "running", "done", "failed".
const char* JobKindName(JobKind kind);
const char* JobStateName(JobState state);
// DataLoss naming the text for a name this build does not know (a damaged or newer store).
absl::StatusOr<JobKind> ParseJobKind(absl::string_view name);
absl::StatusOr<JobState> ParseJobState(absl::string_view name);

// A background job: recorded in the store, so that it resumes after a restart (kRunning) and
// its outcome stays readable.
struct JobRecord {
  uint64_t id = 0;
  JobKind kind = JobKind::kReembed;
  std::string map;
  std::string model_version;  // the model it re-embeds with
  int place_views = -1;       // the map's place views after the job; -1: unchanged
  JobState state = JobState::kRunning;
  uint64_t done = 0;       // places re-embedded so far
  uint64_t total = 0;      // places when it started (ingest meanwhile adds more)
  double created_at = 0;   // unix seconds
  double finished_at = 0;  // 0 while running
  std::string error;       // why it failed
};

// Disk use: the database file, its free pages, and the bytes of each map's rows.
struct StoreUsage {
  uint64_t file_bytes = 0;
  uint64_t free_bytes = 0;
  std::map<std::string, uint64_t> map_bytes;
};

// One entry of the change feed (store = postgres): what a transaction changed, so that every
// replica over the same database applies it to its in-memory indexes. Sequences are gap-free
// and in commit order (each writing transaction takes the next one under a row lock).
struct Change {
  enum class Kind { kPlaceAdded = 1, kPlaceDeleted = 2, kMapCreated = 3, kMapDeleted = 4 };
  uint64_t sequence = 0;
  Kind kind = Kind::kPlaceAdded;
  std::string map;
  uint64_t incarnation = 0;  // of the map (MapRecord::incarnation)
  uint64_t place_id = 0;     // place kinds
  // kPlaceAdded: the place (with descriptor), nullopt when it is deleted since. kMapCreated:
  // the map, nullopt when it is deleted since.
  std::optional<PlaceRecord> place;
  std::optional<MapRecord> map_record;
};

enum class StoreKind { kSqlite, kPostgres };
const char* StoreKindName(StoreKind kind);  // "sqlite", "postgres"

// Capability: consistent copies of the maps into a SQLite snapshot database, and restores
// from one (docs/lifecycle.md). SQLite has it; PostgreSQL does not (the database's own
// backups do that).
class SnapshotStore {
 public:
  virtual ~SnapshotStore() = default;
  // Writes a consistent copy of the maps (all, or only `map`: NotFound when it does not
  // exist) to a new SQLite database at `path`, so that ingest and queries go on meanwhile.
  // The copy is not fsynced: the caller seals it (server/snapshot.h).
  virtual absl::StatusOr<SnapshotContents> WriteSnapshot(const std::string& path,
                                                         const std::string& map) = 0;
  // Copies `maps` (ids, descriptors, geometry, settings) from an inspected snapshot database
  // into the store in one transaction: all or nothing, also across kill -9. A map that exists
  // is AlreadyExists unless `replace`, which deletes it in the same transaction.
  virtual absl::Status RestoreSnapshot(const std::string& path,
                                       const std::vector<std::string>& maps, bool replace) = 0;
};

// Checks a snapshot database without changing it: SQLite's quick_check, the tables of its
// schema (2 or 3) exactly, and every row: a positive id, a map, sources of existing places,
// and a descriptor of `descriptor_dim` floats (0: of 1 to 16,384 floats, the same length for
// every place of one map and model version). Any backend's server may inspect a snapshot.
absl::StatusOr<SnapshotContents> InspectSnapshot(const std::string& path, int descriptor_dim);

// Capability: background jobs (kind "reembed"), recorded in the store so that they resume
// after a restart, and the staging of a re-embedding's descriptors. SQLite has it.
class JobStore {
 public:
  virtual ~JobStore() = default;
  // CreateJob assigns the id; GetJob is NotFound for an unknown one. FailJob records the
  // error and drops what the job had staged.
  virtual absl::StatusOr<JobRecord> CreateJob(const JobRecord& job) = 0;
  virtual absl::StatusOr<JobRecord> GetJob(uint64_t id) = 0;
  virtual absl::StatusOr<std::vector<JobRecord>> ListJobs() = 0;
  virtual absl::Status FailJob(uint64_t id, const std::string& error, double now) = 0;
  // Re-embedding (it reads its pages with Store::ListPlaces). StageDescriptors keeps a page
  // of new descriptors and the job's progress in one transaction (rows of places deleted
  // meanwhile are skipped); LastStagedId is where a resumed job goes on. CompleteReembed
  // replaces every descriptor of the map with its staged one and records the new model
  // version, in one transaction (FailedPrecondition, changing nothing, when a place has
  // none); returns the places.
  virtual absl::Status StageDescriptors(
      const JobRecord& job, const std::vector<std::pair<uint64_t, std::vector<float>>>& rows,
      uint64_t done) = 0;
  virtual absl::StatusOr<uint64_t> LastStagedId(uint64_t job) = 0;
  // What a job has staged, in id order: up to `limit` rows after `after_id`; and how many
  // rows (a re-embedding trains its new index from them before its switch).
  virtual absl::StatusOr<std::vector<std::pair<uint64_t, std::vector<float>>>> ListStaged(
      const JobRecord& job, uint64_t after_id, int limit) = 0;
  virtual absl::StatusOr<uint64_t> CountStaged(const JobRecord& job) = 0;
  virtual absl::StatusOr<uint64_t> CompleteReembed(const JobRecord& job, double now) = 0;
};

// The durable store: the source of truth for maps, places and model sources, with the change
// feed where several servers share it. Two backends: SQLite (server/store_sqlite.h, one
// server's own file, the default, with snapshots and jobs) and PostgreSQL
// (server/store_postgres.h, shared by any number of replicas, with a change feed); OpenStore
// (server/store_factory.h) opens either. A backend offers the capabilities it has through
// snapshots() and jobs(). Every write is durable when it returns. Thread-safe.
//
// `sequence` out-parameters receive the change sequence of the write's transaction (postgres;
// 0 on SQLite, whose single server applies its writes before it acknowledges them).
class Store {
 public:
  virtual ~Store() = default;

  virtual StoreKind kind() const = 0;
  // For logs: the file, or the URL without its password.
  virtual std::string Describe() const = 0;
  // Several servers share this store and follow its change feed (postgres).
  virtual bool shared() const { return false; }
  // The capabilities: null where the backend has none.
  virtual SnapshotStore* snapshots() { return nullptr; }
  virtual JobStore* jobs() { return nullptr; }

  // AlreadyExists if present. Returns the map's incarnation (postgres: the sequence of its
  // creation; SQLite: 0), which tells a re-created map from the one deleted before it.
  virtual absl::StatusOr<uint64_t> CreateMap(const MapRecord& map) = 0;
  virtual absl::StatusOr<std::vector<MapRecord>> ListMaps() = 0;
  // Deletes the map and all its places; returns the number of places deleted.
  virtual absl::StatusOr<uint64_t> DeleteMap(const std::string& name,
                                             uint64_t* sequence = nullptr) = 0;

  // Looks up an idempotency key; nullopt when unused.
  virtual absl::StatusOr<std::optional<std::pair<uint64_t, uint64_t>>> FindKey(
      const std::string& map, const std::string& key) = 0;  // -> (id, content_hash)

  // Inserts all places of one group in one transaction and commits it (durable on return).
  // Each place's id is assigned here (ids are never reused). A place whose idempotency key
  // already exists is a duplicate (same content hash: its original id) or an error (other
  // content); either way the rest of the group is stored. The store alone decides what a
  // duplicate is.
  virtual absl::StatusOr<std::vector<InsertResult>> InsertPlaces(std::vector<PlaceRecord>& places,
                                                                 uint64_t* sequence = nullptr) = 0;

  // NotFound when the place does not exist in that map.
  virtual absl::StatusOr<PlaceRecord> GetPlace(const std::string& map, uint64_t id,
                                               bool with_descriptor,
                                               bool with_geometry = false) = 0;
  virtual absl::StatusOr<std::vector<PlaceRecord>> GetPlaces(const std::string& map,
                                                             const std::vector<uint64_t>& ids) = 0;
  // The stored geometry (HPG3 bytes, or HPG1 / HPG2 of older places) of each id, in order; empty
  // where a place has none (or was deleted meanwhile).
  virtual absl::StatusOr<std::vector<std::string>> GetGeometries(
      const std::string& map, const std::vector<uint64_t>& ids) = 0;

  // Deletes by ids and/or session; returns the ids actually deleted.
  virtual absl::StatusOr<std::vector<uint64_t>> DeletePlaces(const std::string& map,
                                                             const std::vector<uint64_t>& ids,
                                                             const std::string& session,
                                                             uint64_t* sequence = nullptr) = 0;

  // Calls `fn` for every place of `map` (with descriptor), in id order.
  virtual absl::Status ForEachPlace(const std::string& map,
                                    const std::function<void(const PlaceRecord&)>& fn) = 0;

  virtual absl::StatusOr<uint64_t> CountPlaces(const std::string& map) = 0;
  // Places of `map` stored without a model source (added by descriptor): a re-embedding
  // cannot recompute them.
  virtual absl::StatusOr<uint64_t> CountWithoutSource(const std::string& map) = 0;
  // Up to `limit` places with ids above `after_id`, in id order, with descriptors (and
  // geometry, and model sources): a page of an export or of a re-embedding job, so that
  // writers wait for one page at most.
  virtual absl::StatusOr<std::vector<PlaceRecord>> ListPlaces(const std::string& map,
                                                              uint64_t after_id, int limit,
                                                              bool with_geometry,
                                                              bool with_source = false) = 0;
  virtual absl::StatusOr<StoreUsage> Usage() = 0;

  // The change feed (shared stores; SQLite has none: 0 and nothing). LastSequence is the
  // newest committed sequence; ChangesAfter gives every change of the transactions
  // after + 1 .. after + max_transactions, in sequence order, which the caller keeps at or below
  // LastSequence (a higher sequence may still be committing: it would be missed);
  // WaitForChange returns when another transaction commits (or after `timeout`).
  virtual absl::StatusOr<uint64_t> LastSequence() { return uint64_t{0}; }
  virtual absl::StatusOr<std::vector<Change>> ChangesAfter(uint64_t /*after*/,
                                                           int /*max_transactions*/) {
    return std::vector<Change>{};
  }
  virtual absl::Status WaitForChange(std::chrono::milliseconds /*timeout*/) {
    return absl::OkStatus();
  }
  // Replicas say what they applied: `replica` (unique to the process) has applied every change
  // up to `applied`. Replicas not heard from within `expiry` are forgotten; the changes every
  // remaining one has applied are deleted, so the feed stays bounded; returns how many rows
  // went. A ChangesAfter below what was deleted is then FailedPrecondition (the replica must
  // restart and load the tables). SQLite: no feed, nothing to do.
  virtual absl::StatusOr<uint64_t> ReportApplied(const std::string& /*replica*/,
                                                 uint64_t /*applied*/,
                                                 std::chrono::seconds /*expiry*/) {
    return uint64_t{0};
  }

  // A map's index data kept with a shared store (postgres), so that a server without its own
  // copy, a replica joining, need not make it again: `kind` "training" (its IVF training) or
  // "lists" (its places' inverted lists), as MapCore writes them (the map's name and model
  // version, then MapIndex's bytes; it checks them when reading). Put replaces; Get is nullopt
  // where none is kept; both go with the map. SQLite (a server's own file, whose data_dir
  // keeps them): nothing is kept.
  virtual absl::Status PutIndexData(const std::string& /*map*/, const std::string& /*kind*/,
                                    const std::string& /*bytes*/) {
    return absl::OkStatus();
  }
  virtual absl::StatusOr<std::optional<std::string>> GetIndexData(const std::string& /*map*/,
                                                                  const std::string& /*kind*/) {
    return std::optional<std::string>();
  }
};

// Settings <-> the text stored in the maps table ("key=value;..."), validated.
std::string EncodeSettings(const MapSettings& s);
absl::StatusOr<MapSettings> DecodeSettings(const std::string& text);

// Attributes <-> their stored blob: for each pair, u32 key length, key, u32 value length, value.
std::string EncodeAttributes(const Attributes& a);
Attributes DecodeAttributes(const std::string& blob);

// InsertPlaces' result for a place whose idempotency key `existing` = (id, content hash)
// already holds: a duplicate with the same content, InvalidArgument with other content.
InsertResult KeyAlreadyUsed(const PlaceRecord& p, std::pair<uint64_t, uint64_t> existing);

// A store URL for logs: the password replaced by ***.
std::string RedactUrl(const std::string& url);

}  // namespace hitpr::server
