#pragma once

// What hitpr-server runs with (gRPC-free, so that configuration parsing does not pull in
// gRPC): filled by server/config.cc from defaults, YAML, environment and flags.

#include <cstdint>
#include <string>

#include "server/core.h"

namespace hitpr::server {

struct ServerConfig {
  std::string listen = "127.0.0.1:50051";
  // Prometheus text format at http://<metrics_listen>/metrics; empty = off; port 0 = any.
  std::string metrics_listen;  // hitpr-server defaults to 127.0.0.1:9464
  // TLS: PEM files; with tls_client_ca every client must present a certificate it signed.
  std::string tls_cert, tls_key, tls_client_ca;
  // Bearer tokens (see server/auth.h): a file, and/or entries inline (env HITPR_TOKENS). A
  // configured source that yields no token is an error; none configured = no authorisation.
  std::string tokens_file, tokens;
  int64_t max_message_bytes = 16 << 20;
  double slow_request_ms = 1000;
  double drain_timeout_s = 30;
  CoreOptions core;
};

}  // namespace hitpr::server
