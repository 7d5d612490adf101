#pragma once

// The gRPC front end: translates hitpr.v1 messages to the core's types and back, maps
// absl::Status codes to gRPC codes, and runs the server (health checking and reflection on).
// Proto types stop here.

#include <atomic>
#include <memory>
#include <string>

#include <grpcpp/grpcpp.h>

#include "absl/status/statusor.h"
#include "hitpr/v1/hitpr.grpc.pb.h"
#include "server/auth.h"
#include "server/core.h"
#include "server/grpc/decode.h"

namespace httplib {
class Server;
}

namespace hitpr::server {

// The single place where absl codes become gRPC codes (same numbering, by definition).
grpc::Status ToGrpcStatus(const absl::Status& s);


class MapService final : public v1::MapServer::Service {
 public:
  explicit MapService(double slow_request_ms = 1000) : slow_ms_(slow_request_ms) {}
  // Until a core is set every RPC answers UNAVAILABLE (the server is starting).
  void SetCore(MapCore* core) { core_.store(core); }
  void StartDraining() { draining_.store(true); }
  void set_slow_request_ms(double ms) { slow_ms_ = ms; }
  // Bearer tokens: null or empty = every call is admitted (no authorisation).
  void SetTokens(std::shared_ptr<const TokenTable> tokens) { std::atomic_store(&tokens_, std::move(tokens)); }
  std::size_t token_count() const {
    auto t = std::atomic_load(&tokens_);
    return t ? t->size() : 0;
  }
  MapCore* core() const { return core_.load(); }

  grpc::Status CreateMap(grpc::ServerContext*, const v1::CreateMapRequest*, v1::CreateMapResponse*) override;
  grpc::Status ListMaps(grpc::ServerContext*, const v1::ListMapsRequest*, v1::ListMapsResponse*) override;
  grpc::Status DeleteMap(grpc::ServerContext*, const v1::DeleteMapRequest*, v1::DeleteMapResponse*) override;
  grpc::Status AddPlace(grpc::ServerContext*, const v1::AddPlaceRequest*, v1::AddPlaceResponse*) override;
  grpc::Status IngestPlaces(grpc::ServerContext*,
                            grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>*) override;
  grpc::Status QueryPlace(grpc::ServerContext*, const v1::QueryPlaceRequest*, v1::QueryPlaceResponse*) override;
  grpc::Status QueryByDescriptor(grpc::ServerContext*, const v1::QueryByDescriptorRequest*,
                                 v1::QueryPlaceResponse*) override;
  grpc::Status ComputeDescriptor(grpc::ServerContext*, const v1::ComputeDescriptorRequest*,
                                 v1::ComputeDescriptorResponse*) override;
  grpc::Status GetPlace(grpc::ServerContext*, const v1::GetPlaceRequest*, v1::GetPlaceResponse*) override;
  grpc::Status DeletePlaces(grpc::ServerContext*, const v1::DeletePlacesRequest*,
                            v1::DeletePlacesResponse*) override;
  grpc::Status GetStats(grpc::ServerContext*, const v1::GetStatsRequest*, v1::GetStatsResponse*) override;

 private:
  template <typename Fn>
  grpc::Status Handle(const char* rpc, grpc::ServerContext* ctx, Fn fn);
  // UNAUTHENTICATED / PERMISSION_DENIED before anything else runs when tokens are set.
  absl::Status Admit(const char* rpc, const grpc::ServerContext* ctx) const;
  std::shared_ptr<const TokenTable> tokens_;
  std::atomic<MapCore*> core_{nullptr};
  std::atomic<bool> draining_{false};
  double slow_ms_;
};

struct ServerConfig {
  std::string listen = "127.0.0.1:50051";
  // Prometheus text format at http://<metrics_listen>/metrics; empty = off; port 0 = any.
  std::string metrics_listen;  // hitpr-server defaults to 127.0.0.1:9464
  // TLS: PEM files; with tls_client_ca every client must present a certificate it signed.
  std::string tls_cert, tls_key, tls_client_ca;
  // Bearer tokens (see server/auth.h): a file, and/or entries inline (env HITPR_TOKENS).
  std::string tokens_file, tokens;
  int64_t max_message_bytes = 16 << 20;
  double slow_request_ms = 1000;
  double drain_timeout_s = 30;
  CoreOptions core;
};

// A running server: listening as soon as Start returns (health NOT_SERVING), the core loaded
// in the background (health SERVING once loaded; a load failure is reported by WaitReady).
class HitprServer {
 public:
  static absl::StatusOr<std::unique_ptr<HitprServer>> Start(const ServerConfig& config);
  ~HitprServer();  // Shutdown() if still running

  int port() const { return port_; }
  int metrics_port() const { return metrics_port_; }  // 0 when metrics are off
  // Blocks until the core is loaded (OK) or failed to load.
  absl::Status WaitReady();
  // Health NOT_SERVING, refuse new RPCs, let in-flight ones finish (up to the drain timeout),
  // then close the store.
  void Shutdown();
  MapCore* core() { return core_.get(); }

 private:
  HitprServer() = default;
  absl::Status StartMetrics();
  ServerConfig config_;
  MapService service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<MapCore> core_;
  std::thread loader_;
  absl::Status load_status_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool loaded_ = false;
  bool shut_down_ = false;
  int port_ = 0;
  int metrics_port_ = 0;
  std::unique_ptr<httplib::Server> metrics_http_;
  std::thread metrics_thread_;
};

}  // namespace hitpr::server
