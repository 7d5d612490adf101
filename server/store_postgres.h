#pragma once

// The shared store: PostgreSQL through libpq, for any number of hitpr-server replicas over one
// (replicated) database (docs/replicas.md). Every write is one transaction that takes the next
// change sequence under a row lock (so sequences are gap-free and in commit order), records
// what it changed in hitpr_changes, and NOTIFYs hitpr_changes; replicas follow that feed
// (ChangesAfter, WaitForChange). Idempotency keys are a unique index; a lost connection is
// UNAVAILABLE (nothing is acknowledged that did not commit) and the next call reconnects.
// Tables are prefixed hitpr_, so the database may hold other things too.
// Not on this backend: the snapshot and job capabilities (snapshots() and jobs() are null;
// the database's own backups take snapshots' place, and re-embedding is not offered here).

#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "server/store.h"

typedef struct pg_conn PGconn;

namespace hitpr::server {

class PostgresStore final : public Store {
 public:
  // Connects (retrying for up to `wait_s` seconds while the database is not reachable yet)
  // and migrates the schema (one replica at a time, under an advisory lock).
  static absl::StatusOr<std::unique_ptr<PostgresStore>> Open(const StoreOptions& options,
                                                             double wait_s = 30);
  ~PostgresStore() override;

  StoreKind kind() const override { return StoreKind::kPostgres; }
  std::string Describe() const override;
  bool shared() const override { return true; }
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
  absl::StatusOr<StoreUsage> Usage() override;
  absl::StatusOr<uint64_t> CountWithoutSource(const std::string& map) override;

  absl::StatusOr<uint64_t> LastSequence() override;
  absl::StatusOr<std::vector<Change>> ChangesAfter(uint64_t after, int max_transactions) override;
  absl::StatusOr<uint64_t> ReportApplied(const std::string& replica, uint64_t applied,
                                         std::chrono::seconds expiry) override;
  absl::Status WaitForChange(std::chrono::milliseconds timeout) override;
  absl::Status PutIndexData(const std::string& map, const std::string& kind,
                            const std::string& bytes) override;
  absl::StatusOr<std::optional<std::string>> GetIndexData(const std::string& map,
                                                          const std::string& kind) override;

 private:
  class Session;  // one connection and its calls (store_postgres.cc)
  explicit PostgresStore(std::string url);
  absl::Status Migrate();
  std::string url_;
  std::mutex mu_;  // main_: every call but WaitForChange
  std::unique_ptr<Session> main_;
  std::mutex listen_mu_;  // listen_: LISTEN hitpr_changes
  std::unique_ptr<Session> listen_;
};

}  // namespace hitpr::server
