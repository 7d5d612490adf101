#pragma once

// The gRPC front end: translates hitpr.v1 messages to the core's types and back and maps
// absl::Status codes to gRPC codes (server/grpc/server.h runs it; ingest.h holds the ingest
// stream). Proto types stop here.

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "hitpr/v1/hitpr.grpc.pb.h"
#include "server/auth.h"
#include "server/core.h"
#include "server/grpc/decode.h"

namespace hitpr::server {

// The single place where absl codes become gRPC codes (same numbering, by definition); the
// message is escaped to printable ASCII.
grpc::Status ToGrpcStatus(const absl::Status& s);

class MapService final : public v1::MapServer::Service {
 public:
  explicit MapService(double slow_request_ms = 1000) : slow_ms_(slow_request_ms) {}
  // Until a core is set every RPC answers UNAVAILABLE (the server is starting).
  void SetCore(MapCore* core) { core_.store(core); }
  void StartDraining() { draining_.store(true); }
  void set_slow_request_ms(double ms) { slow_ms_ = ms; }
  // Requests (and ingest messages) above this many bytes get RESOURCE_EXHAUSTED from the
  // handler, so that they are counted and logged; the transport's own limit sits above it
  // (server.cc) and bounds the memory a request can take. 0 = no check here.
  void set_max_message_bytes(int64_t bytes) { max_message_bytes_ = bytes; }
  // Bearer tokens: null or empty = every call is admitted (no authorisation).
  void SetTokens(std::shared_ptr<const TokenTable> tokens) {
    std::atomic_store(&tokens_, std::move(tokens));
  }
  std::size_t token_count() const {
    auto t = std::atomic_load(&tokens_);
    return t ? t->size() : 0;
  }
  MapCore* core() const { return core_.load(); }

  grpc::Status CreateMap(grpc::ServerContext*, const v1::CreateMapRequest*,
                         v1::CreateMapResponse*) override;
  grpc::Status ListMaps(grpc::ServerContext*, const v1::ListMapsRequest*,
                        v1::ListMapsResponse*) override;
  grpc::Status DeleteMap(grpc::ServerContext*, const v1::DeleteMapRequest*,
                         v1::DeleteMapResponse*) override;
  grpc::Status RebuildMap(grpc::ServerContext*, const v1::RebuildMapRequest*,
                          v1::RebuildMapResponse*) override;
  grpc::Status AddPlace(grpc::ServerContext*, const v1::AddPlaceRequest*,
                        v1::AddPlaceResponse*) override;
  grpc::Status IngestPlaces(
      grpc::ServerContext*,
      grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>*) override;
  grpc::Status QueryPlace(grpc::ServerContext*, const v1::QueryPlaceRequest*,
                          v1::QueryPlaceResponse*) override;
  grpc::Status QueryByDescriptor(grpc::ServerContext*, const v1::QueryByDescriptorRequest*,
                                 v1::QueryPlaceResponse*) override;
  grpc::Status ComputeDescriptor(grpc::ServerContext*, const v1::ComputeDescriptorRequest*,
                                 v1::ComputeDescriptorResponse*) override;
  grpc::Status GetPlace(grpc::ServerContext*, const v1::GetPlaceRequest*,
                        v1::GetPlaceResponse*) override;
  grpc::Status DeletePlaces(grpc::ServerContext*, const v1::DeletePlacesRequest*,
                            v1::DeletePlacesResponse*) override;
  grpc::Status GetStats(grpc::ServerContext*, const v1::GetStatsRequest*,
                        v1::GetStatsResponse*) override;
  grpc::Status ExportPlaces(grpc::ServerContext*, const v1::ExportPlacesRequest*,
                            grpc::ServerWriter<v1::ExportedPlace>*) override;
  grpc::Status CreateSnapshot(grpc::ServerContext*, const v1::CreateSnapshotRequest*,
                              v1::CreateSnapshotResponse*) override;
  grpc::Status ListSnapshots(grpc::ServerContext*, const v1::ListSnapshotsRequest*,
                             v1::ListSnapshotsResponse*) override;
  grpc::Status DeleteSnapshot(grpc::ServerContext*, const v1::DeleteSnapshotRequest*,
                              v1::DeleteSnapshotResponse*) override;
  grpc::Status DownloadSnapshot(grpc::ServerContext*, const v1::DownloadSnapshotRequest*,
                                grpc::ServerWriter<v1::SnapshotChunk>*) override;
  grpc::Status RestoreSnapshot(grpc::ServerContext*,
                               grpc::ServerReader<v1::RestoreSnapshotRequest>*,
                               v1::RestoreSnapshotResponse*) override;
  grpc::Status ReembedMap(grpc::ServerContext*, const v1::ReembedMapRequest*,
                          v1::ReembedMapResponse*) override;
  grpc::Status GetJob(grpc::ServerContext*, const v1::GetJobRequest*, v1::GetJobResponse*) override;
  grpc::Status ListJobs(grpc::ServerContext*, const v1::ListJobsRequest*,
                        v1::ListJobsResponse*) override;

 private:
  // How an RPC answers: one response (its initial metadata can still carry a retry hint when
  // it fails), or a stream of them (the metadata may be gone with the first message: the
  // hint goes in the trailers only).
  enum class Responses { kOne, kStream };
  template <typename Fn>
  grpc::Status Handle(const char* rpc, grpc::ServerContext* ctx,
                      const google::protobuf::Message* req, Fn fn,
                      Responses responses = Responses::kOne);
  // UNAUTHENTICATED / PERMISSION_DENIED before anything else runs when tokens are set.
  absl::Status Admit(const char* rpc, const grpc::ServerContext* ctx) const;
  std::shared_ptr<const TokenTable> tokens_;
  std::atomic<MapCore*> core_{nullptr};
  std::atomic<bool> draining_{false};
  double slow_ms_;
  int64_t max_message_bytes_ = 0;
};

}  // namespace hitpr::server
