#include "server/grpc/health.h"

#include <chrono>

namespace hitpr::server {

namespace {

using grpc::health::v1::HealthCheckResponse;

bool Known(const std::string& service) {
  return service.empty() || service == "hitpr.v1.MapServer";
}

}  // namespace

void HealthService::SetServing(bool serving) {
  {
    std::lock_guard<std::mutex> lock(mu_);
    serving_ = serving && !shut_down_;
  }
  cv_.notify_all();
}

void HealthService::Shutdown() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    shut_down_ = true;
    serving_ = false;
  }
  cv_.notify_all();
}

grpc::Status HealthService::Check(grpc::ServerContext*,
                                  const grpc::health::v1::HealthCheckRequest* req,
                                  HealthCheckResponse* resp) {
  if (!Known(req->service())) {
    return grpc::Status(grpc::StatusCode::NOT_FOUND,
                        "unknown service '" + req->service().substr(0, 64) + "'");
  }
  std::lock_guard<std::mutex> lock(mu_);
  resp->set_status(serving_ ? HealthCheckResponse::SERVING : HealthCheckResponse::NOT_SERVING);
  return grpc::Status::OK;
}

grpc::Status HealthService::Watch(grpc::ServerContext* ctx,
                                  const grpc::health::v1::HealthCheckRequest* req,
                                  grpc::ServerWriter<HealthCheckResponse>* writer) {
  return RunWatch(
      req->service(), [writer](const HealthCheckResponse& r) { return writer->Write(r); },
      [ctx] { return ctx->IsCancelled(); });
}

grpc::Status HealthService::RunWatch(const std::string& service,
                                     const std::function<bool(const HealthCheckResponse&)>& write,
                                     const std::function<bool()>& cancelled) {
  HealthCheckResponse resp;
  const bool known = Known(service);
  if (!known) {
    // The protocol: an unknown service is watched as SERVICE_UNKNOWN, not refused.
    resp.set_status(HealthCheckResponse::SERVICE_UNKNOWN);
    write(resp);
  }
  std::unique_lock<std::mutex> lock(mu_);
  bool first = true, last = false;
  for (;;) {
    if (known && (first || serving_ != last)) {
      last = serving_;
      first = false;
      resp.set_status(last ? HealthCheckResponse::SERVING : HealthCheckResponse::NOT_SERVING);
      lock.unlock();
      const bool ok = write(resp);
      lock.lock();
      if (!ok) return grpc::Status::OK;  // the client went away
      // Look again before ending: a Shutdown while this write was in flight changed the
      // status, and the watcher must see that NOT_SERVING before the stream ends.
      continue;
    }
    if (shut_down_) return grpc::Status::OK;
    // Woken by a change; every 200 ms it also looks whether the client cancelled.
    cv_.wait_for(lock, std::chrono::milliseconds(200));
    if (cancelled()) return grpc::Status::CANCELLED;
  }
}

}  // namespace hitpr::server
