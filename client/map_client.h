#pragma once

// hitpr::client::MapClient: what a robot links to talk to a hitpr map server. Links proto and
// pointcloud only (never torch or server/).
//
// One channel per endpoint, reused: `target` may list several replicas ("h1:50051,h2:50051"),
// and a call that meets UNAVAILABLE goes on with the next one (failover); a single DNS name is
// balanced over all its addresses (gRPC's round_robin). Every call has a deadline
// (options.deadline_ms). Calls are retried with
// exponential backoff and jitter on UNAVAILABLE and on RESOURCE_EXHAUSTED (honouring the
// server's "retry-after-ms" trailer), up to options.max_attempts, never past the deadline.
// AddPlace is retried on UNAVAILABLE only when the place carries an idempotency key (otherwise
// a retry could add it twice); RESOURCE_EXHAUSTED is always safe to retry (rejected before any
// work). Read-your-writes across replicas: the client remembers the newest change sequence of
// its own acknowledged writes and sends it as min_sequence with its reads (unless the request
// sets its own, or options.read_your_writes is off), so a read on another replica waits until
// that replica has the write. Thread-safe: one MapClient can serve many threads.

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <chrono>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "hitpr/v1/hitpr.grpc.pb.h"

namespace hitpr::client {

struct MapClientOptions {
  // host:port, a gRPC target (dns:///name:port), or several comma-separated endpoints.
  std::string target = "127.0.0.1:50051";
  bool read_your_writes = true;
  int64_t deadline_ms = 30'000;  // per call, retries included
  // Snapshot creation, download and restore, which take minutes for large maps.
  int64_t lifecycle_deadline_ms = 3'600'000;
  int max_attempts = 5;
  int64_t initial_backoff_ms = 50;
  int64_t max_backoff_ms = 2'000;
  // TLS: on when `tls` is set or any tls_* file is given. tls_ca: PEM roots that sign the
  // server's certificate (empty: the system roots); tls_cert + tls_key: a client certificate
  // for servers that require mutual TLS; tls_server_name: the name to verify instead of the
  // target's host (e.g. "localhost" when connecting to 127.0.0.1).
  bool tls = false;
  std::string tls_ca, tls_cert, tls_key, tls_server_name;
  // Bearer token sent as 'authorization: Bearer <token>' on every call (never logged).
  std::string token;
};

// The result of an ingest stream.
struct IngestSummary {
  uint64_t sent = 0;
  uint64_t added = 0;
  uint64_t duplicates = 0;
  uint64_t failed = 0;
  std::vector<std::string> failures;  // the first 20 reasons
};

class MapClient {
 public:
  static absl::StatusOr<std::unique_ptr<MapClient>> Create(const MapClientOptions& options);
  // For tests: a client over any stub (e.g. the generated MockMapServerStub).
  static std::unique_ptr<MapClient> CreateWithStub(
      const MapClientOptions& options, std::unique_ptr<v1::MapServer::StubInterface> stub,
      std::shared_ptr<grpc::Channel> channel = nullptr);

  absl::StatusOr<v1::MapInfo> CreateMap(const std::string& name,
                                        const v1::MapSettings& settings = {});
  absl::StatusOr<v1::ListMapsResponse> ListMaps();
  absl::StatusOr<uint64_t> DeleteMap(const std::string& name);
  // Rebuilds a map's index from the store (admin; RebuildMapRequest), within
  // lifecycle_deadline_ms: at a million places a retraining takes minutes. Not retried.
  absl::StatusOr<v1::RebuildMapResponse> RebuildMap(const std::string& name, bool drop_invalid,
                                                    bool retrain);
  absl::StatusOr<v1::AddPlaceResponse> AddPlace(const std::string& map,
                                                const v1::PlaceInput& place);
  absl::StatusOr<v1::QueryPlaceResponse> QueryPlace(const v1::QueryPlaceRequest& request);
  absl::StatusOr<v1::QueryPlaceResponse> QueryByDescriptor(
      const v1::QueryByDescriptorRequest& request);
  absl::StatusOr<v1::ComputeDescriptorResponse> ComputeDescriptor(
      const v1::ComputeDescriptorRequest& request);
  absl::StatusOr<v1::GetPlaceResponse> GetPlace(const std::string& map, uint64_t id,
                                                bool with_descriptor, bool with_geometry = false);
  absl::StatusOr<uint64_t> DeletePlaces(const v1::DeletePlacesRequest& request);
  absl::StatusOr<v1::GetStatsResponse> GetStats();
  // Every place of `map` in id order with its descriptor (and geometry, and model source); a broken
  // stream resumes after the last place received, up to max_attempts times. Admin scope.
  absl::Status ExportPlaces(const std::string& map, bool include_geometry, bool include_source,
                            const std::function<void(const v1::ExportedPlace&)>& on_place);

  // Snapshots (admin scope; docs/lifecycle.md).
  absl::StatusOr<v1::SnapshotInfo> CreateSnapshot(const std::string& map);  // "" = every map
  absl::StatusOr<v1::ListSnapshotsResponse> ListSnapshots();
  absl::Status DeleteSnapshot(const std::string& id);
  // Writes snapshot `id` to `path` (through path + ".part", renamed when complete); an
  // interrupted stream resumes from the bytes already written, up to max_attempts times.
  // `progress(done, total)` after each chunk. Returns the file's size.
  absl::StatusOr<uint64_t> DownloadSnapshot(
      const std::string& id, const std::string& path,
      const std::function<void(uint64_t, uint64_t)>& progress = {});
  // Uploads the snapshot file at `path` and restores `maps` (empty: all) from it.
  absl::StatusOr<v1::RestoreSnapshotResponse> RestoreSnapshot(
      const std::string& path, const std::vector<std::string>& maps, bool replace,
      const std::function<void(uint64_t, uint64_t)>& progress = {});

  // Re-embedding (admin scope): starts a background job, which GetJob follows. `place_views`:
  // the map's place views after it (absent: unchanged; with it, an empty `model_version` is
  // the map's own model).
  absl::StatusOr<v1::Job> ReembedMap(const std::string& map, const std::string& model_version,
                                     std::optional<uint32_t> place_views = std::nullopt);
  absl::StatusOr<v1::Job> GetJob(uint64_t id);
  absl::StatusOr<std::vector<v1::Job>> ListJobs();

  // grpc.health.v1 Check of the whole server: OK only when SERVING.
  absl::Status Health();

  // Streams places to `map`: `next` yields the next place (nullopt at the end); `on_ack` sees
  // every ack as it arrives (in order). At most `window` places are in flight unacknowledged
  // (flow control). When the stream breaks (UNAVAILABLE, the server restarted) it reconnects
  // and resends every unacknowledged place, up to max_attempts times: places need idempotency
  // keys for that, so that nothing is added twice.
  absl::StatusOr<IngestSummary> Ingest(const std::string& map,
                                       const std::function<std::optional<v1::PlaceInput>()>& next,
                                       const std::function<void(const v1::IngestAck&)>& on_ack,
                                       int window = 256);

  const MapClientOptions& options() const { return options_; }
  // The endpoints (one per comma-separated target) and the one calls go to now.
  std::vector<std::string> endpoints() const;
  std::string current_endpoint() const;
  // The newest change sequence of this client's acknowledged writes (0: none, or sqlite).
  uint64_t last_sequence() const { return last_sequence_; }

 private:
  struct Endpoint {
    std::string target;
    std::shared_ptr<grpc::Channel> channel;  // null for a stub-only test client
    std::unique_ptr<v1::MapServer::StubInterface> stub;
  };
  MapClient(const MapClientOptions& options, std::vector<Endpoint> endpoints);
  v1::MapServer::StubInterface* Stub() const { return endpoints_[Current()].stub.get(); }
  grpc::Channel* Channel() const { return endpoints_[Current()].channel.get(); }
  std::size_t Current() const { return current_.load() % endpoints_.size(); }
  // After UNAVAILABLE from endpoint `used`: the next calls go to the next endpoint.
  void Failover(std::size_t used);
  void Saw(uint64_t sequence);  // a write's change sequence
  uint64_t MinSequence(uint64_t requested) const;
  // Runs `call` with retries; `retry_unavailable` false for calls that are not idempotent.
  template <typename Call>
  absl::Status WithRetry(const char* what, bool retry_unavailable, Call call,
                         int64_t deadline_ms = 0);
  void Prepare(grpc::ClientContext* ctx, std::chrono::system_clock::time_point deadline) const;
  // One streaming call that resumes from what the caller already holds, `attempt(ctx,
  // &local)`, retried on UNAVAILABLE with backoff up to max_attempts within the lifecycle
  // deadline; a `local` failure (a bad chunk, a full disk) ends it at once.
  template <typename Attempt>
  absl::Status Resuming(const char* what, Attempt attempt);

  MapClientOptions options_;
  void Authorize(grpc::ClientContext* ctx) const;
  std::vector<Endpoint> endpoints_;
  std::atomic<std::size_t> current_{0};
  std::atomic<uint64_t> last_sequence_{0};
};

// grpc::Status -> absl::Status, keeping the server's code and message.
absl::Status FromGrpc(const grpc::Status& s, const char* what);

}  // namespace hitpr::client
