#pragma once

// The embedded store (the default): one SQLite database in WAL mode with synchronous=FULL, so
// that a committed transaction survives kill -9 and power loss. One server owns the file.
// Thread-safe: one connection behind a mutex (SQLite serialises writers anyway).

#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "server/store.h"

struct sqlite3;

namespace hitpr::server {

// Every capability: places, snapshots and jobs.
class SqliteStore final : public Store, public SnapshotStore, public JobStore {
 public:
  static absl::StatusOr<std::unique_ptr<SqliteStore>> Open(const StoreOptions& options);
  ~SqliteStore() override;

  StoreKind kind() const override { return StoreKind::kSqlite; }
  std::string Describe() const override { return path_; }
  SnapshotStore* snapshots() override { return this; }
  JobStore* jobs() override { return this; }
  absl::StatusOr<uint64_t> CreateMap(const MapRecord& map) override;
  absl::StatusOr<std::vector<MapRecord>> ListMaps() override;
  absl::StatusOr<uint64_t> DeleteMap(const std::string& name,
                                     uint64_t* sequence = nullptr) override;
  absl::StatusOr<std::optional<std::pair<uint64_t, uint64_t>>> FindKey(
      const std::string& map, const std::string& key) override;
  absl::StatusOr<std::vector<InsertResult>> InsertPlaces(std::vector<PlaceRecord>& places,
                                                         uint64_t* sequence = nullptr) override;
  absl::StatusOr<PlaceRecord> GetPlace(const std::string& map, uint64_t id, bool with_descriptor,
                                       bool with_geometry = false) override;
  absl::StatusOr<std::vector<PlaceRecord>> GetPlaces(const std::string& map,
                                                     const std::vector<uint64_t>& ids) override;
  absl::StatusOr<std::vector<std::string>> GetGeometries(const std::string& map,
                                                         const std::vector<uint64_t>& ids) override;
  absl::StatusOr<std::vector<uint64_t>> DeletePlaces(const std::string& map,
                                                     const std::vector<uint64_t>& ids,
                                                     const std::string& session,
                                                     uint64_t* sequence = nullptr) override;
  absl::Status ForEachPlace(const std::string& map,
                            const std::function<void(const PlaceRecord&)>& fn) override;
  absl::StatusOr<uint64_t> CountPlaces(const std::string& map) override;
  absl::StatusOr<std::vector<PlaceRecord>> ListPlaces(const std::string& map, uint64_t after_id,
                                                      int limit, bool with_geometry,
                                                      bool with_source = false) override;
  absl::StatusOr<SnapshotContents> WriteSnapshot(const std::string& path,
                                                 const std::string& map) override;
  absl::Status RestoreSnapshot(const std::string& path, const std::vector<std::string>& maps,
                               bool replace) override;
  absl::StatusOr<StoreUsage> Usage() override;
  absl::StatusOr<JobRecord> CreateJob(const JobRecord& job) override;
  absl::StatusOr<JobRecord> GetJob(uint64_t id) override;
  absl::StatusOr<std::vector<JobRecord>> ListJobs() override;
  absl::Status FailJob(uint64_t id, const std::string& error, double now) override;
  absl::StatusOr<uint64_t> CountWithoutSource(const std::string& map) override;
  absl::Status StageDescriptors(const JobRecord& job,
                                const std::vector<std::pair<uint64_t, std::vector<float>>>& rows,
                                uint64_t done) override;
  absl::StatusOr<uint64_t> LastStagedId(uint64_t job) override;
  absl::StatusOr<std::vector<std::pair<uint64_t, std::vector<float>>>> ListStaged(
      const JobRecord& job, uint64_t after_id, int limit) override;
  absl::StatusOr<uint64_t> CountStaged(const JobRecord& job) override;
  absl::StatusOr<uint64_t> CompleteReembed(const JobRecord& job, double now) override;

 private:
  SqliteStore(sqlite3* db, std::string path) : db_(db), path_(std::move(path)) {}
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

}  // namespace hitpr::server
