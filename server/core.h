#pragma once

// The map server's core: maps, places, descriptors and queries, with no gRPC in sight (the
// gRPC service in server/grpc/ is a thin translation layer over it). Owns the store (source of
// truth), one index per map (rebuilt from the store at start-up) and the batcher (which owns
// the model). Thread-safe.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <future>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <set>
#include <shared_mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "common/point_cloud.h"
#include "model/descriptor_extractor.h"
#include "server/batcher.h"
#include "server/change_follower.h"
#include "server/index.h"
#include "server/job_queue.h"
#include "server/map_registry.h"
#include "server/place_cache.h"
#include "server/snapshot.h"
#include "server/store.h"
#include "server/types.h"

namespace hitpr::server {

struct CoreOptions {
  std::string data_dir = "./hitpr-data";
  // The durable store: "sqlite" (data_dir/hitpr.db, the default) or a postgresql:// URL,
  // shared by any number of replicas (docs/replicas.md).
  std::string store = "sqlite";
  model::DescriptorExtractorOptions model;  // the default model: new maps are bound to it
  // Further models this server also loads (configuration `models`): a map whose descriptors
  // come from one of them is served with it, and ReembedMap can move a map to any of them.
  std::vector<model::DescriptorExtractorOptions> extra_models;
  // Re-embedding's pace, places per second (0: as fast as the model goes).
  double reembed_max_rate = 0;
  BatcherOptions batcher;
  Limits limits;
  MapSettings default_map_settings;
  int snapshot_retention = 5;            // snapshots kept in data_dir/snapshots (the newest)
  int64_t snapshot_retention_bytes = 0;  // and at most this many bytes of them (0 = no limit)
  // Prepared place geometry kept across verified queries (server/place_cache.h), MiB.
  int64_t verify_cache_mb = 256;
  // An IVF map ("auto" past 8,192 places, "ivf") keeps the exact float copy of its
  // descriptors in memory up to this many places, then in a file of data_dir/index/ read back
  // with pread (server/index.h, IndexStorage): memory then holds its 8-bit codes. 0: always
  // in memory.
  int64_t index_exact_in_memory_max = 65536;
};

struct RestoreResult {
  std::vector<std::string> maps;  // restored, by name
  uint64_t places = 0;
};

struct AddResult {
  absl::Status status;
  uint64_t id = 0;
  bool duplicate = false;
};

struct MapInfo {
  MapRecord record;
  uint64_t num_places = 0;
  std::string unavailable;    // empty: serving; else why the map cannot be served
  std::string model_version;  // of its descriptors (empty: no model of this server)
  int descriptor_dim = 0;
  int model_points = 0;
  uint64_t sequence = 0;  // CreateMap: the change sequence of its creation (postgres)
};

struct MapStats {
  std::string name;
  uint64_t places = 0;  // in its index
  IndexType index_type = IndexType::kAuto;
  std::string unavailable;      // empty: serving; else why not
  std::string search;           // what answers queries now: exact, ivf or hnsw
  uint64_t stored_bytes = 0;    // the bytes of its places' rows in the store
  uint64_t index_bytes = 0;     // MapIndex::memory_bytes, its place views' index included
  double index_trained_at = 0;  // MapIndex::trained_at (0: exact, never trained)
};

struct CoreStats {
  std::vector<MapStats> maps;
  uint64_t store_file_bytes = 0;  // the database file
  uint64_t store_free_bytes = 0;  // its free pages (reclaimed after deletes)
  BatcherStats batcher;
  std::string model_version;                // the default model's
  std::vector<std::string> model_versions;  // every loaded model, the default first
  struct Model {
    std::string version;
    std::string id;           // for people (model::HiTPRConfig::ShortId)
    std::string config_json;  // the full configuration, as its checkpoint holds it
    int descriptor_dim = 0;
  };
  std::vector<Model> models;    // as model_versions
  std::vector<JobRecord> jobs;  // running ones
  PlaceCache::Stats verify_cache;
  std::string device;
  std::string bev_pipeline;  // the pipeline the model takes BEV-style input in
  double uptime_s = 0;
  // Replicas (a shared store): the change sequence applied here, the newest the store had at
  // the last look, and whether this replica follows the feed.
  bool replica = false;
  StoreKind store = StoreKind::kSqlite;
  uint64_t applied_sequence = 0;
  uint64_t store_sequence = 0;
};

class MapCore {
 public:
  using Deadline = std::chrono::steady_clock::time_point;

  // Opens (or creates) data_dir/hitpr.db, loads the model, rebuilds every map's index.
  static absl::StatusOr<std::unique_ptr<MapCore>> Create(const CoreOptions& options);
  ~MapCore();

  absl::StatusOr<MapInfo> CreateMap(const std::string& name, const MapSettings& settings);
  std::vector<MapInfo> ListMaps() const;
  // OK when `name` is a valid name of a map that serves; else its InvalidArgument, NotFound
  // or FailedPrecondition (unavailable).
  absl::Status CheckMap(const std::string& name) const { return FindMap(name).status(); }
  absl::StatusOr<uint64_t> DeleteMap(const std::string& name, uint64_t* sequence = nullptr);
  // Rebuilds a map's index from the store (admin): the way back for a map loaded as
  // unavailable. With drop_invalid, places whose stored descriptors cannot be indexed
  // (non-finite) are deleted first; returns how many were. With `retrain`, an IVF map's index
  // is trained anew (instead of from its kept training) from the stored descriptors before
  // the map's writers are held off, so that the switch itself trains nothing, as a
  // re-embedding's does; where that training cannot be made (the map changed meanwhile, an
  // invalid row) the switch trains.
  absl::StatusOr<uint64_t> RebuildMap(const std::string& name, bool drop_invalid,
                                      bool retrain = false);

  // Adds one group of places: descriptors for all of them go through the batcher together,
  // then one transaction stores them (durable when this returns), then the index. Per-place
  // results; the call itself fails only for an unknown map or a store failure.
  // `sequence` (when not null) receives the change sequence of the group's commit (postgres;
  // 0 on SQLite), for read-your-writes on another replica (WaitForSequence).
  absl::StatusOr<std::vector<AddResult>> AddPlaces(const std::string& map,
                                                   std::vector<PlaceInput> places,
                                                   Deadline deadline, uint64_t* sequence = nullptr);

  // `k` is validated here (1..limits().max_k), once, for every caller.
  // With verify.enabled, the top verify.k candidates are registered against the query's
  // geometry on the calling thread (bounded by the deadline) and verified ones rank first;
  // verify.k 0: the map's default (its sensor profile's verify_k, else kDefaultK).
  absl::StatusOr<std::vector<Match>> Query(const std::string& map, CloudInput cloud, int64_t k,
                                           const QueryFilter& filter, Deadline deadline,
                                           VerifyRequest verify = {});
  // Where the map's IVF training is kept across restarts (data_dir/index/; KeepTraining).
  std::string TrainingPath(const std::string& map) const;
  absl::StatusOr<std::vector<Match>> QueryByDescriptor(const std::string& map,
                                                       std::vector<float> descriptor, int64_t k,
                                                       const QueryFilter& filter);
  absl::StatusOr<std::vector<float>> ComputeDescriptor(const std::string& map, CloudInput cloud,
                                                       Deadline deadline);
  absl::StatusOr<PlaceRecord> GetPlace(const std::string& map, uint64_t id, bool with_descriptor,
                                       bool with_geometry = false);
  absl::StatusOr<uint64_t> DeletePlaces(const std::string& map, const std::vector<uint64_t>& ids,
                                        const std::string& session, uint64_t* sequence = nullptr);

  // Replicas (docs/replicas.md). WaitForSequence: OK once this server has applied change
  // `sequence` of the store's feed (at once on SQLite, where every acknowledged write is
  // applied before its ack), Unavailable when the deadline (or 30 s) comes first, OutOfRange
  // for a sequence the store has not given out. Ready: SQLite always;
  // postgres once the feed is caught up after start and while the store answers. The listener
  // hears every change of Ready (and its value now, at once).
  absl::Status WaitForSequence(uint64_t sequence, Deadline deadline);
  bool Ready() const { return !follower_ || follower_->ready(); }
  void SetReadinessListener(std::function<void(bool)> listener);

  // Up to `limit` places of `map` (also an unavailable one) with descriptors, in id order,
  // after `after_id`: one page of an export.
  absl::StatusOr<std::vector<PlaceRecord>> ExportPlaces(const std::string& map, uint64_t after_id,
                                                        int limit, bool with_geometry,
                                                        bool with_source = false);

  // Snapshots (docs/lifecycle.md). CreateSnapshot copies every map (or `map` alone) while
  // ingest and queries go on, and keeps the file in data_dir/snapshots.
  absl::StatusOr<SnapshotInfo> CreateSnapshot(const std::string& map);
  absl::StatusOr<std::vector<SnapshotInfo>> ListSnapshots() { return snapshots_->List(); }
  absl::Status DeleteSnapshot(const std::string& id) { return snapshots_->Delete(id); }
  // The file of a kept snapshot, for downloading it.
  absl::StatusOr<std::string> SnapshotPath(const std::string& id) { return snapshots_->PathOf(id); }
  // OK when this server's store can take and restore snapshots; else Unimplemented with what
  // to do instead (the postgres store: the database's own backups).
  absl::Status CheckSnapshotsSupported() const;
  // Where an upload is spooled before RestoreSnapshot (the caller removes it).
  std::string SnapshotUploadPath() { return snapshots_->TempPath("upload"); }
  // Restores `maps` (empty: all) from a snapshot file: checksum and content are checked before
  // anything changes; then one store transaction (all or nothing); then the maps serve. A map
  // that exists is AlreadyExists unless `replace`. Place ids are kept.
  absl::StatusOr<RestoreResult> RestoreSnapshot(const std::string& file,
                                                std::vector<std::string> maps, bool replace);

  // Re-embedding (docs/lifecycle.md): recomputes every descriptor of `map` from its places'
  // model sources with the loaded model `model_version`, in the background. The map answers
  // from its old descriptors until the new index is complete; then one store transaction
  // and the index switch together. Resumes after a restart. FailedPrecondition names the
  // loaded models when `model_version` is not one of them, and counts the places without a
  // model source (added by descriptor). `place_views`, when set, is the map's place views
  // after the job (0 to MapSettings::kMaxPlaceViews, else InvalidArgument): the views are made
  // anew with the descriptors and the settings change at the switch; with it, an empty
  // `model_version` is the map's own model.
  absl::StatusOr<JobInfo> ReembedMap(const std::string& map, std::string model_version,
                                     std::optional<int64_t> place_views = std::nullopt);
  absl::StatusOr<JobInfo> GetJob(uint64_t id);
  absl::StatusOr<std::vector<JobInfo>> ListJobs();
  // The model version a map's descriptors come from (NotFound for an unknown map).
  absl::StatusOr<std::string> MapModelVersion(const std::string& map) const;

  // Disk use (stored bytes per map, file and free bytes) takes a scan of the store: it is
  // measured now with `fresh_usage` (GetStats), else at most every 10 s (metrics scrapes).
  CoreStats Stats(bool fresh_usage = false) const;
  // Checks that store and index hold the same ids for every map (tests, operators).
  absl::Status CheckConsistency();

  const Limits& limits() const { return options_.limits; }
  // What a map created without a pipeline or an index type gets.
  const MapSettings& default_map_settings() const { return options_.default_map_settings; }
  // Of the default model.
  int descriptor_dim() const;
  int model_points() const;  // points per model-input cloud
  std::string model_version() const;

 private:
  absl::Status CheckCurrent(const MapEntry& entry) const;
  explicit MapCore(const CoreOptions& options) : options_(options) {}
  static double UnixNow();                               // seconds since the epoch
  Batcher* FindModel(const std::string& version) const;  // null when not loaded
  std::string LoadedModels() const;                      // for messages: "a (default), b"
  // Builds a map's index from the store; FailedPrecondition with the reason when it cannot.
  // `beside_serving`: another index of the map serves meanwhile (a rebuild, a re-embedding's
  // switch): the new one is staged (MapIndex::BeginBulkAdd), and SwitchTo materialises it
  // once the registry holds it and the old entry is let go.
  // `prepared` (PrepareIndex): the training and lists the new index takes instead of the
  // kept ones.
  absl::StatusOr<std::shared_ptr<MapEntry>> LoadMap(const MapRecord& record, bool drop_invalid,
                                                    uint64_t* dropped = nullptr,
                                                    bool beside_serving = false,
                                                    const MapIndex::Prepared* prepared = nullptr);
  // A new index's training and lists made ahead of its switch (MapIndex::Prepare) from the n
  // rows of `scan`, timed and logged; nullopt (the switch then trains, as before) where it
  // cannot be made, with the reason logged.
  std::optional<MapIndex::Prepared> PrepareIndex(const MapRecord& record, int dim, std::size_t n,
                                                 const MapIndex::RowScan& scan,
                                                 const std::string& why) const;
  // After a staged LoadMap's entry replaced `old` in the registry: lets `old` go (the caller's
  // reference; its index is freed once the queries holding it end), then reads the new
  // index's lists back and keeps its training.
  void SwitchTo(std::shared_ptr<MapEntry>& old, const std::shared_ptr<MapEntry>& fresh);
  // The map's IVF training kept across restarts: data_dir/index/<hash of the name>.training,
  // its map name and model version, then MapIndex::TrainingBytes. LoadKeptTraining hands a
  // matching one to a fresh index before its first Add (a start-up then adds the stored
  // descriptors to the kept centroids instead of training again); KeepTraining writes the
  // current one after an Add that (re)trained. Failures are logged: the index just trains.
  void LoadKeptTraining(MapIndex& index, const std::string& map,
                        const std::string& model_version) const;
  // Where a new index of `map` keeps its exact copy past CoreOptions::index_exact_in_memory_max
  // places: a file of its own in data_dir/index/ (server/index.h, IndexStorage).
  IndexStorage IndexStorageFor(const std::string& map) const;
  void KeepTraining(MapEntry& entry, const std::string& model_version) const;
  // Beside the training: data_dir/index/<hash>.lists, the inverted list of every place
  // (MapIndex::ListAssignmentBytes), written at a clean stop and handed to the index with the
  // training it was made under (a start then adds the stored descriptors to those lists
  // without searching the centroids; a place added since, after a kill, is searched).
  std::string ListsPath(const std::string& map) const;
  void KeepListAssignments(MapEntry& entry) const;
  // `payload` after the map's name and model version, written to `path` atomically, and on a
  // shared store also kept there as `kind` ("training", "lists": Store::PutIndexData), so that
  // a replica joining need not train or search again (PutKept). ReadKept: the payload of
  // `path`, else of the shared store's `kind`, when it is this map's under this model.
  void WriteKept(const std::string& path, const std::string& kind, const MapEntry& entry,
                 const std::string& model_version, const std::string& payload) const;
  void PutKept(const std::string& kind, const MapEntry& entry, const std::string& model_version,
               const std::string& payload) const;
  std::optional<std::string> ReadKept(const std::string& path, const std::string& kind,
                                      const std::string& map,
                                      const std::string& model_version) const;
  absl::StatusOr<std::shared_ptr<MapEntry>> FindMap(const std::string& name) const;  // serving maps
  absl::StatusOr<std::shared_ptr<MapEntry>> FindMapEvenUnavailable(const std::string& name) const;
  // The model input of a request's cloud; `geometry` (when not null) receives its metric
  // copy (pointcloud/geometry.h), empty when the cloud carries no metric scale.
  // `source` (when not null) receives its model source (HPM2 bytes, pointcloud/packed.h).
  // On a 6-DoF map a raw cloud is levelled first (pointcloud/levelling.h): everything is made
  // from the levelled cloud, and `levelling` (when not null) receives the rotation (the
  // identity when the map is 4-DoF, the cloud is model input, or no ground plane was found).
  absl::StatusOr<PointCloud> ModelInput(const MapEntry& map, CloudInput cloud,
                                        PointCloud* geometry = nullptr,
                                        std::string* source = nullptr,
                                        pointcloud::Quaternion* levelling = nullptr) const;
  absl::StatusOr<std::vector<float>> DescribeInput(Batcher& model, PointCloud input,
                                                   Deadline deadline);
  // Registers the query against the stored geometry of the first verify.k matches, fills
  // their verification, and moves verified ones first, by fitness (the others keep their order).
  // `query_levelling`: the query's levelling rotation (ModelInput); relative poses are composed
  // back to the sensors' own frames with it and each place's.
  absl::Status Verify(const MapEntry& map, const PointCloud& query_geometry,
                      const pointcloud::Quaternion& query_levelling, const VerifyRequest& verify,
                      Deadline deadline, std::vector<Match>& matches);
  absl::Status ValidatePlace(const MapEntry& map, const PlaceInput& p) const;
  // AddPlaces, step by step: a place's record (its metadata, sorted attributes, unit
  // quaternion, content hash); its descriptor started (a cloud submitted to the batcher) or
  // taken from the request; the group committed in one transaction, then indexed.
  struct PendingPlace {
    PlaceRecord record;
    std::future<absl::StatusOr<std::vector<float>>> descriptor;  // invalid: given, not computed
    // A map with place views: one per view, nullopt for a view too empty to describe.
    std::vector<std::optional<std::future<absl::StatusOr<std::vector<float>>>>> views;
    bool started = false;
  };
  // Starts the descriptors of the place views (server/place_views.h) of a place whose model
  // source is `source` (packed).
  absl::Status StartViews(const MapEntry& map, const std::string& source, Deadline deadline,
                          PendingPlace& out);
  PlaceRecord RecordOf(const MapEntry& map, PlaceInput& p) const;
  absl::Status StartDescriptor(const MapEntry& map, PlaceInput& p, bool reembedding,
                               Deadline deadline, PendingPlace& out);
  absl::Status CommitAndIndex(MapEntry& map, std::vector<PlaceRecord>& to_store,
                              const std::vector<std::size_t>& where,
                              std::vector<AddResult>& results, uint64_t* sequence);
  // The descriptors of `copies` copies of the cloud's model input turned about z by
  // 360 c / copies degrees (query-time rotation), computed in one go by the batcher.
  absl::StatusOr<std::vector<std::vector<float>>> DescribeTurned(Batcher& model, PointCloud input,
                                                                 int copies, Deadline deadline);
  // With several query vectors (rotated copies) each place keeps its best score; with
  // `with_views` on a map with place views, its views' too (server/place_views.h).
  absl::StatusOr<std::vector<Match>> SearchAndFetch(const MapEntry& map,
                                                    const std::vector<const float*>& queries, int k,
                                                    const QueryFilter& filter,
                                                    bool with_views = true);
  absl::StatusOr<std::vector<std::pair<uint64_t, float>>> SearchAll(
      const MapEntry& map, const std::vector<const float*>& queries, int k,
      const QueryFilter& filter, bool with_views);
  absl::StatusOr<std::vector<Match>> SearchAndFetch(const MapEntry& map, const float* q, int k,
                                                    const QueryFilter& filter,
                                                    bool with_views = true);
  absl::Status ValidateK(int64_t k) const;
  absl::Status ValidateDescriptor(const Batcher& model, std::vector<float>& d) const;

  // Re-embedding (server/reembed.cc): the JobQueue's worker runs queued jobs in turn.
  void StartJobs(const std::vector<JobRecord>& running);
  absl::Status RunJob(const JobRecord& job);  // RunReembed, timed and logged
  void FailJob(const JobRecord& job, const absl::Status& s);
  absl::Status RunReembed(
      const JobRecord& job);  // OK: done, or stopped (resumes at the next start)
  // The model inputs of a page of sources, re-embedded by `model` (waits for queue room).
  absl::StatusOr<std::vector<std::pair<uint64_t, std::vector<float>>>> ReembedPage(
      const JobRecord& job, const MapRecord& map, Batcher& model,
      const std::vector<PlaceRecord>& rows);
  bool ReembedRunning(const std::string& map) const;
  // The store's job capability; Unimplemented with what to do instead where it has none.
  absl::StatusOr<JobStore*> Jobs() const;

  // Replicas: the follower reads the store's change feed; the core applies it to the indexes
  // (its own writes, met again, change nothing). Null on a store without a feed (SQLite).
  void ApplyChanges(const std::vector<Change>& changes);
  void ApplyMapCreated(const Change& c);
  void ApplyMapDeleted(const Change& c);

  CoreOptions options_;
  std::unique_ptr<Store> store_;
  std::vector<std::unique_ptr<Batcher>> models_;  // the default first
  std::unique_ptr<SnapshotDir> snapshots_;
  std::unique_ptr<PlaceCache> place_cache_;
  std::unique_ptr<ChangeFollower> follower_;  // destroyed first: its thread calls ApplyChanges
  mutable std::mutex usage_mu_;
  mutable std::optional<StoreUsage> usage_;
  mutable std::chrono::steady_clock::time_point usage_at_;
  MapRegistry registry_;  // the maps; lock order: a map's write_mu, then the registry
  std::chrono::steady_clock::time_point started_ = std::chrono::steady_clock::now();
  // Background jobs; stopped first in the destructor (its worker uses everything above).
  std::unique_ptr<JobQueue> jobs_;
};

// A ResourceExhausted from the core (the descriptor queue is full) carries the suggested
// retry delay in milliseconds as this payload; the gRPC layer sends it as "retry-after-ms".
inline constexpr char kRetryAfterPayload[] = "type.hitpr.dev/retry-after-ms";
absl::Status WithRetryAfter(absl::Status s, int64_t ms);
int64_t RetryAfterMs(const absl::Status& s);  // 0 when the status carries none

// Map names: 1..128 characters of [A-Za-z0-9_.-].
absl::Status ValidateMapName(const std::string& name);

// Timestamp bounds finite, min <= max.
absl::Status ValidateFilter(const QueryFilter& filter);

// A stable hash of a place's content (cloud or descriptor and metadata), for idempotency.
uint64_t ContentHash(const PlaceInput& p);

}  // namespace hitpr::server
