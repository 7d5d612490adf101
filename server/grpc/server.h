#pragma once

// The server runner: reads and checks the configuration's files (tokens, TLS), takes the data
// directory's lock, listens (port reuse off), starts metrics, and loads the core in the
// background. Every refusal happens in Start, before anything listens, with a message that
// names the input, the line and what was expected.

#include <grpcpp/grpcpp.h>

#include <condition_variable>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "absl/status/statusor.h"
#include "server/grpc/health.h"
#include "server/grpc/service.h"
#include "server/server_config.h"

namespace httplib {
class Server;
}

namespace hitpr::server {

// An exclusive lock on a data directory: flock(2) on DIR/hitpr.lock, which records the
// holder's pid. The kernel drops it when the process ends however it ends (kill -9 too), so
// it never goes stale; a second holder is refused with the first one's pid.
class DataDirLock {
 public:
  static absl::StatusOr<std::unique_ptr<DataDirLock>> Acquire(const std::string& data_dir);
  ~DataDirLock();
  DataDirLock(const DataDirLock&) = delete;
  DataDirLock& operator=(const DataDirLock&) = delete;

 private:
  DataDirLock() = default;
  int fd_ = -1;
};

// A running server: listening as soon as Start returns (health NOT_SERVING), the core loaded
// in the background (health SERVING once loaded; a load failure is reported by WaitReady).
class HitprServer {
 public:
  // InvalidArgument / NotFound for a bad configuration (its files), FailedPrecondition when
  // the data directory is held by another process, Unavailable when the address is taken.
  static absl::StatusOr<std::unique_ptr<HitprServer>> Start(const ServerConfig& config);
  ~HitprServer();  // Shutdown() if still running

  int port() const { return port_; }
  int metrics_port() const { return metrics_port_; }  // 0 when metrics are off
  // Blocks until the core is loaded (OK) or failed to load.
  absl::Status WaitReady();
  // Health NOT_SERVING, refuse new RPCs, let in-flight ones finish (up to the drain timeout),
  // then close the store. Safe to call on a server that never started listening.
  void Shutdown();
  MapCore* core() { return core_.get(); }

 private:
  HitprServer() = default;
  absl::Status StartMetrics();
  ServerConfig config_;
  MapService service_;
  std::unique_ptr<DataDirLock> lock_;
  HealthService health_;  // outlives server_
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
