#pragma once

// grpc.health.v1.Health for hitpr-server, its own rather than gRPC's default service: that one
// answers SERVING from the moment the server starts listening until it is told otherwise, so
// a probe could see SERVING while the model and indexes still load. This one starts at
// NOT_SERVING. Check and Watch know the overall status ("") and "hitpr.v1.MapServer"; any other
// service name is NOT_FOUND (as the health protocol says).

#include <grpcpp/grpcpp.h>

#include <condition_variable>
#include <functional>
#include <mutex>
#include <string>

#include "grpc/health/v1/health.grpc.pb.h"

namespace hitpr::server {

class HealthService final : public grpc::health::v1::Health::Service {
 public:
  void SetServing(bool serving);
  // Ends every Watch (answering NOT_SERVING), so that a drain does not wait for them.
  void Shutdown();

  grpc::Status Check(grpc::ServerContext* ctx, const grpc::health::v1::HealthCheckRequest* req,
                     grpc::health::v1::HealthCheckResponse* resp) override;
  grpc::Status Watch(grpc::ServerContext* ctx, const grpc::health::v1::HealthCheckRequest* req,
                     grpc::ServerWriter<grpc::health::v1::HealthCheckResponse>* writer) override;
  // Watch's loop, with the stream as two callbacks (`write` returns false once the client is
  // gone), so that tests can drive it, e.g. shut down while a write is in flight.
  grpc::Status RunWatch(
      const std::string& service,
      const std::function<bool(const grpc::health::v1::HealthCheckResponse&)>& write,
      const std::function<bool()>& cancelled);

 private:
  std::mutex mu_;
  std::condition_variable cv_;
  bool serving_ = false;
  bool shut_down_ = false;
};

}  // namespace hitpr::server
