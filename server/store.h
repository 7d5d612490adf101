#pragma once

// The durable store, source of truth for maps and places: one SQLite database in WAL mode
// with synchronous=FULL, so that a committed transaction survives kill -9 and power loss.
// Thread-safe: one connection behind a mutex (SQLite serialises writers anyway).

#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/types.h"

struct sqlite3;

namespace hitpr::server {

struct StoreOptions {
  std::string path;  // database file; its directory must exist
};

struct InsertResult {
  absl::Status status;  // per place: OK, or InvalidArgument for a key reused with other content
  uint64_t id = 0;
  bool duplicate = false;
};

// What a snapshot database holds (Store::WriteSnapshot, Store::InspectSnapshot).
struct SnapshotContents {
  struct Map {
    MapRecord record;
    uint64_t places = 0;
  };
  std::vector<Map> maps;
  uint64_t places = 0;
  std::vector<std::string> model_versions;  // distinct, of its places' descriptors
};

// A background job (kind "reembed"): recorded in the store, so that it resumes after a
// restart (state "running") and its outcome stays readable.
struct JobRecord {
  uint64_t id = 0;
  std::string kind;
  std::string map;
  std::string model_version;  // the model it re-embeds with
  std::string state;          // running, done, failed
  uint64_t done = 0;          // places re-embedded so far
  uint64_t total = 0;         // places when it started (ingest meanwhile adds more)
  double created_at = 0;      // unix seconds
  double finished_at = 0;     // 0 while running
  std::string error;          // why it failed
};

// Disk use: the database file, its free pages, and the bytes of each map's rows.
struct StoreUsage {
  uint64_t file_bytes = 0;
  uint64_t free_bytes = 0;
  std::map<std::string, uint64_t> map_bytes;
};

class Store {
 public:
  static absl::StatusOr<std::unique_ptr<Store>> Create(const StoreOptions& options);
  ~Store();

  absl::Status CreateMap(const MapRecord& map);  // AlreadyExists if present
  absl::StatusOr<std::vector<MapRecord>> ListMaps();
  // Deletes the map and all its places; returns the number of places deleted.
  absl::StatusOr<uint64_t> DeleteMap(const std::string& name);

  // Looks up an idempotency key; nullopt when unused.
  absl::StatusOr<std::optional<std::pair<uint64_t, uint64_t>>> FindKey(
      const std::string& map, const std::string& key);  // -> (id, content_hash)

  // Inserts all places of one group in one transaction and commits it (durable on return).
  // Each place's id is assigned here (ids are never reused). A place whose idempotency key
  // already exists is a duplicate (same content hash: its original id) or an error (other
  // content); either way the rest of the group is stored.
  absl::StatusOr<std::vector<InsertResult>> InsertPlaces(std::vector<PlaceRecord>& places);

  // NotFound when the place does not exist in that map.
  absl::StatusOr<PlaceRecord> GetPlace(const std::string& map, uint64_t id, bool with_descriptor,
                                       bool with_geometry = false);
  absl::StatusOr<std::vector<PlaceRecord>> GetPlaces(const std::string& map,
                                                     const std::vector<uint64_t>& ids);
  // The stored geometry (HPG1 bytes) of each id, in order; empty where a place has none (or
  // was deleted meanwhile).
  absl::StatusOr<std::vector<std::string>> GetGeometries(const std::string& map,
                                                         const std::vector<uint64_t>& ids);

  // Deletes by ids and/or session; returns the ids actually deleted.
  absl::StatusOr<std::vector<uint64_t>> DeletePlaces(const std::string& map,
                                                     const std::vector<uint64_t>& ids,
                                                     const std::string& session);

  // Calls `fn` for every place of `map` (with descriptor), in id order.
  absl::Status ForEachPlace(const std::string& map,
                            const std::function<void(const PlaceRecord&)>& fn);

  absl::StatusOr<uint64_t> CountPlaces(const std::string& map);
  // Up to `limit` places with ids above `after_id`, in id order, with descriptors (and
  // geometry, and model sources): a page of an export or of a re-embedding job, so that
  // writers wait for one page at most.
  absl::StatusOr<std::vector<PlaceRecord>> ListPlaces(const std::string& map, uint64_t after_id,
                                                      int limit, bool with_geometry,
                                                      bool with_source = false);

  // Writes a consistent copy of the maps (all, or only `map`: NotFound when it does not
  // exist) to a new SQLite database at `path`, on a connection of its own, so that ingest and
  // queries go on meanwhile. The copy is not fsynced: the caller seals it (server/snapshot.h).
  absl::StatusOr<SnapshotContents> WriteSnapshot(const std::string& path, const std::string& map);
  // Checks a snapshot database without changing it: SQLite's quick_check, the tables of its
  // schema (2 or 3) exactly, and every row (descriptor of `descriptor_dim` floats, or of any
  // size up to 16,384 floats with 0; positive id; a map; sources of existing places).
  static absl::StatusOr<SnapshotContents> InspectSnapshot(const std::string& path,
                                                          int descriptor_dim);
  // Copies `maps` (ids, descriptors, geometry, settings) from an inspected snapshot database
  // into the store in one transaction: all or nothing, also across kill -9. A map that exists
  // is AlreadyExists unless `replace`, which deletes it in the same transaction.
  absl::Status RestoreSnapshot(const std::string& path, const std::vector<std::string>& maps,
                               bool replace);
  absl::StatusOr<StoreUsage> Usage();

  // Jobs. CreateJob assigns the id; GetJob is NotFound for an unknown one. FailJob records
  // the error and drops what the job had staged.
  absl::StatusOr<JobRecord> CreateJob(const JobRecord& job);
  absl::StatusOr<JobRecord> GetJob(uint64_t id);
  absl::StatusOr<std::vector<JobRecord>> ListJobs();
  absl::Status FailJob(uint64_t id, const std::string& error, double now);
  // Re-embedding (it reads its pages with ListPlaces). StageDescriptors keeps a page of new
  // descriptors and the job's progress in one transaction (rows of places deleted meanwhile
  // are skipped); LastStagedId is where a resumed job goes on. CompleteReembed replaces every
  // descriptor of the map with its staged one and records the new model version, in one
  // transaction (FailedPrecondition, changing nothing, when a place has none); returns the
  // places.
  absl::StatusOr<uint64_t> CountWithoutSource(const std::string& map);
  absl::Status StageDescriptors(const JobRecord& job,
                                const std::vector<std::pair<uint64_t, std::vector<float>>>& rows,
                                uint64_t done);
  absl::StatusOr<uint64_t> LastStagedId(uint64_t job);
  absl::StatusOr<uint64_t> CompleteReembed(const JobRecord& job, double now);

 private:
  Store(sqlite3* db, std::string path) : db_(db), path_(std::move(path)) {}
  absl::Status Exec(const char* sql);
  absl::Status Migrate();  // to schema 3, at open
  absl::StatusOr<bool> HasColumn(const char* table, const char* column);
  absl::StatusOr<bool> HasTable(const char* schema, const char* table);
  // meta.next_place_id, inside a write transaction.
  absl::StatusOr<uint64_t> NextPlaceId();
  absl::Status SetNextPlaceId(uint64_t next);
  void ReclaimSpace();    // incremental vacuum after deletes (mu_ held)
  absl::Status Commit();  // COMMIT, timed into the store-commit histogram
  sqlite3* db_;
  std::string path_;
  std::mutex mu_;
};

// Settings <-> the text stored in the maps table ("key=value;..."), validated.
std::string EncodeSettings(const MapSettings& s);
absl::StatusOr<MapSettings> DecodeSettings(const std::string& text);

}  // namespace hitpr::server
