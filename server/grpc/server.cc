#include "server/grpc/server.h"

#include <fcntl.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/health_check_service_interface.h>
#include <httplib.h>
#include <spdlog/spdlog.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <limits>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "common/status.h"
#include "common/strings.h"
#include "server/core_metrics.h"
#include "server/grpc/interceptor.h"

namespace hitpr::server {

namespace {

using Clock = std::chrono::steady_clock;

// A configured file's text; a missing or unreadable file is a configuration error naming the
// setting and the path.
absl::StatusOr<std::string> ReadConfiguredFile(const char* setting, const std::string& path) {
  auto text = ReadFileToString(path);
  if (!text.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat(setting, " ", path, ": ", text.status().message()));
  }
  return text;
}

absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> Credentials(const ServerConfig& config) {
  if (config.tls_cert.empty() && config.tls_key.empty() && config.tls_client_ca.empty()) {
    return grpc::InsecureServerCredentials();
  }
  if (config.tls_cert.empty() || config.tls_key.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("tls_cert and tls_key: both are needed for TLS (got ",
                     config.tls_cert.empty() ? "no tls_cert" : "no tls_key", ")"));
  }
  HITPR_ASSIGN_OR_RETURN(std::string cert, ReadConfiguredFile("tls_cert", config.tls_cert));
  HITPR_ASSIGN_OR_RETURN(std::string key, ReadConfiguredFile("tls_key", config.tls_key));
  if (cert.find("-----BEGIN CERTIFICATE-----") == std::string::npos) {
    return absl::InvalidArgumentError(
        absl::StrCat("tls_cert ", config.tls_cert,
                     ": no PEM certificate in it (expected -----BEGIN CERTIFICATE-----)"));
  }
  if (key.find("PRIVATE KEY-----") == std::string::npos) {
    return absl::InvalidArgumentError(
        absl::StrCat("tls_key ", config.tls_key,
                     ": no PEM private key in it (expected -----BEGIN ... PRIVATE KEY-----)"));
  }
  grpc::SslServerCredentialsOptions ssl;
  ssl.pem_key_cert_pairs.push_back({key, cert});
  if (!config.tls_client_ca.empty()) {
    HITPR_ASSIGN_OR_RETURN(std::string ca,
                           ReadConfiguredFile("tls_client_ca", config.tls_client_ca));
    if (ca.find("-----BEGIN CERTIFICATE-----") == std::string::npos) {
      return absl::InvalidArgumentError(
          absl::StrCat("tls_client_ca ", config.tls_client_ca,
                       ": no PEM certificate in it (expected -----BEGIN CERTIFICATE-----)"));
    }
    ssl.pem_root_certs = ca;
    ssl.client_certificate_request = GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
  }
  return grpc::SslServerCredentials(ssl);
}

// Tokens from the file and the inline setting. A configured source without a token is an
// error (an empty file must not silently turn authorisation off).
absl::StatusOr<std::shared_ptr<const TokenTable>> Tokens(const ServerConfig& config) {
  std::vector<std::pair<std::string, std::string>> sources;
  if (!config.tokens_file.empty()) {
    HITPR_ASSIGN_OR_RETURN(std::string text, ReadConfiguredFile("tokens_file", config.tokens_file));
    sources.emplace_back(std::move(text), config.tokens_file);
  }
  if (!config.tokens.empty()) sources.emplace_back(config.tokens, "tokens (HITPR_TOKENS)");
  if (sources.empty()) return std::shared_ptr<const TokenTable>();
  HITPR_ASSIGN_OR_RETURN(TokenTable table, TokenTable::Parse(sources));
  if (table.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(config.tokens_file.empty() ? "tokens (HITPR_TOKENS)" : config.tokens_file,
                     ": no token in it; expected lines 'NAME SCOPE TOKEN' (configure no token "
                     "source at all to run "
                     "without authorisation)"));
  }
  return std::make_shared<const TokenTable>(std::move(table));
}

}  // namespace

absl::StatusOr<std::unique_ptr<DataDirLock>> DataDirLock::Acquire(const std::string& data_dir) {
  std::error_code ec;
  std::filesystem::create_directories(data_dir, ec);
  if (ec)
    return absl::FailedPreconditionError(absl::StrCat("data_dir ", data_dir, ": ", ec.message()));
  const std::string path = data_dir + "/hitpr.lock";
  std::unique_ptr<DataDirLock> lock(new DataDirLock());
  lock->fd_ = ::open(path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock->fd_ < 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("data_dir lock ", path, ": ", std::strerror(errno)));
  }
  if (::flock(lock->fd_, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    char buf[64] = {0};
    const ssize_t n = ::pread(lock->fd_, buf, sizeof(buf) - 1, 0);
    std::string holder =
        n > 0 ? std::string(absl::StripAsciiWhitespace(absl::string_view(buf, n))) : "?";
    if (err == EWOULDBLOCK) {
      return absl::FailedPreconditionError(
          absl::StrCat("data_dir ", data_dir, " is in use by another hitpr-server (pid ", holder,
                       ", lock ", path, "); one server per data directory"));
    }
    return absl::FailedPreconditionError(
        absl::StrCat("data_dir lock ", path, ": ", std::strerror(err)));
  }
  const std::string pid = absl::StrCat(::getpid(), "\n");
  if (::ftruncate(lock->fd_, 0) != 0 ||
      ::pwrite(lock->fd_, pid.data(), pid.size(), 0) != static_cast<ssize_t>(pid.size())) {
    return absl::FailedPreconditionError(
        absl::StrCat("data_dir lock ", path, ": cannot record the pid: ", std::strerror(errno)));
  }
  return lock;
}

DataDirLock::~DataDirLock() {
  if (fd_ >= 0) ::close(fd_);  // releases the flock
}

absl::StatusOr<std::unique_ptr<HitprServer>> HitprServer::Start(const ServerConfig& config) {
  std::unique_ptr<HitprServer> s(new HitprServer());
  s->config_ = config;
  s->service_.set_slow_request_ms(config.slow_request_ms);
  // Everything the configuration names is read and checked before anything listens.
  HITPR_ASSIGN_OR_RETURN(auto tokens, Tokens(config));
  HITPR_ASSIGN_OR_RETURN(auto creds, Credentials(config));
  if (const std::string& ckpt = config.core.model.checkpoint; !ckpt.empty()) {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(ckpt, ec)) {
      return absl::InvalidArgumentError(
          absl::StrCat("model ", ckpt,
                       ": no such file; expected a checkpoint written by "
                       "hitpr-model train"));
    }
  }
  HITPR_ASSIGN_OR_RETURN(s->lock_, DataDirLock::Acquire(config.core.data_dir));
  s->service_.SetTokens(tokens);
  if (tokens) {
    spdlog::info("authorisation on: {} bearer tokens", tokens->size());
  } else {
    spdlog::warn(
        "authorisation off: no token source is configured (tokens_file, HITPR_TOKENS), so every "
        "client "
        "that reaches {} may read, write and delete",
        config.listen);
  }
  // Our own health service (server/grpc/health.h): NOT_SERVING from the first moment.
  grpc::EnableDefaultHealthCheckService(false);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  grpc::ServerBuilder builder;
  // gRPC turns SO_REUSEPORT on by default on Linux, which lets a second process bind the same
  // port and take a share of the connections: off, so a second bind fails.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.AddListeningPort(config.listen, creds, &s->port_);
  // The configured limit is enforced by the handlers (so that such requests are answered and
  // counted like any other); the transport refuses, uncounted, only what is beyond twice that
  // (at least 4 MiB more), which bounds what one request can make the server buffer.
  const int64_t hard_limit = std::min<int64_t>(
      std::numeric_limits<int>::max(),
      std::max(2 * config.max_message_bytes, config.max_message_bytes + (4 << 20)));
  builder.SetMaxReceiveMessageSize(static_cast<int>(hard_limit));
  s->service_.set_max_message_bytes(config.max_message_bytes);
  builder.SetMaxSendMessageSize(static_cast<int>(config.max_message_bytes));
  builder.RegisterService(&s->service_);
  builder.RegisterService(&s->health_);
  std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> interceptors;
  interceptors.push_back(std::make_unique<RequestMetricsInterceptorFactory>());
  builder.experimental().SetInterceptorCreators(std::move(interceptors));
  s->server_ = builder.BuildAndStart();
  if (!s->server_ || s->port_ == 0) {
    s->server_.reset();
    return absl::UnavailableError(
        absl::StrCat("listen ", config.listen,
                     ": cannot bind (the address is in use, or not an address of this host)"));
  }
  spdlog::info("listening on {} (port {}, {}); loading", config.listen, s->port_,
               config.tls_cert.empty() ? "plaintext"
                                       : (config.tls_client_ca.empty() ? "TLS" : "mutual TLS"));
  if (!config.metrics_listen.empty()) HITPR_RETURN_IF_ERROR(s->StartMetrics());
  HitprServer* raw = s.get();
  s->loader_ = std::thread([raw] {
    const auto t0 = Clock::now();
    auto core = MapCore::Create(raw->config_.core);
    std::lock_guard<std::mutex> lock(raw->mu_);
    if (core.ok()) {
      raw->core_ = std::move(*core);
      if (!raw->shut_down_) {
        raw->service_.SetCore(raw->core_.get());
        // SERVING once the core is ready: at once on sqlite; a replica once it has caught up
        // with the store's change feed, and again after the store comes back.
        // (HealthService ignores SERVING after its Shutdown.)
        raw->core_->SetReadinessListener([raw](bool ready) { raw->health_.SetServing(ready); });
      }
      spdlog::info("ready in {:.2f} s: SERVING",
                   std::chrono::duration<double>(Clock::now() - t0).count());
    } else {
      raw->load_status_ = core.status();
      spdlog::error("start-up failed: {}", std::string(core.status().message()));
    }
    raw->loaded_ = true;
    raw->cv_.notify_all();
  });
  return s;
}

absl::Status HitprServer::WaitReady() {
  std::unique_lock<std::mutex> lock(mu_);
  cv_.wait(lock, [&] { return loaded_ || !loader_.joinable(); });
  if (!loaded_) return absl::FailedPreconditionError("the server never started");
  return load_status_;
}

void HitprServer::Shutdown() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (shut_down_) return;
    shut_down_ = true;
  }
  if (loader_.joinable()) loader_.join();
  if (server_) {
    health_.Shutdown();  // NOT_SERVING, and every Watch ends
    service_.StartDraining();
    spdlog::info("draining: NOT_SERVING, waiting up to {:.0f} s for in-flight requests",
                 config_.drain_timeout_s);
    server_->Shutdown(
        std::chrono::system_clock::now() +
        std::chrono::milliseconds(static_cast<int64_t>(config_.drain_timeout_s * 1000)));
    server_->Wait();
  }
  service_.SetCore(nullptr);
  if (metrics_http_) metrics_http_->stop();  // its handler reads the core
  if (metrics_thread_.joinable()) metrics_thread_.join();
  const bool had_core = core_ != nullptr;
  core_.reset();  // closes the store
  lock_.reset();  // after the store is closed
  if (had_core) spdlog::info("stopped; store closed");
}

absl::Status HitprServer::StartMetrics() {
  const auto colon = config_.metrics_listen.rfind(':');
  int port = -1;
  if (colon == std::string::npos ||
      !absl::SimpleAtoi(config_.metrics_listen.substr(colon + 1), &port) || port < 0 ||
      port > 65535) {
    return absl::InvalidArgumentError(
        absl::StrCat("metrics_listen ", Quoted(config_.metrics_listen), ": expected HOST:PORT"));
  }
  const std::string host = config_.metrics_listen.substr(0, colon);
  metrics_http_ = std::make_unique<httplib::Server>();
  // Slow or idle clients must not starve a scrape: short read/write timeouts, and more
  // workers than a handful of stalled connections can occupy.
  metrics_http_->set_read_timeout(2, 0);
  metrics_http_->set_write_timeout(2, 0);
  metrics_http_->set_keep_alive_timeout(2);
  metrics_http_->set_keep_alive_max_count(10);
  metrics_http_->new_task_queue = [] { return new httplib::ThreadPool(32); };
  // httplib's default turns SO_REUSEPORT on, which would let a second process share the port.
  metrics_http_->set_socket_options([](socket_t sock) {
    int yes = 1;
    setsockopt(sock, SOL_SOCKET, SO_REUSEADDR, &yes, sizeof(yes));
  });
  HitprServer* self = this;
  metrics_http_->Get("/metrics", [self](const httplib::Request&, httplib::Response& res) {
    MapCore* core = self->service_.core();
    std::optional<CoreStats> stats;
    if (core) stats = core->Stats();
    res.set_content(RenderMetrics(stats ? &*stats : nullptr),
                    "text/plain; version=0.0.4; charset=utf-8");
  });
  metrics_port_ = port == 0 ? metrics_http_->bind_to_any_port(host)
                            : (metrics_http_->bind_to_port(host, port) ? port : -1);
  if (metrics_port_ <= 0) {
    metrics_port_ = 0;
    return absl::UnavailableError(
        absl::StrCat("metrics_listen ", config_.metrics_listen, ": cannot bind (in use?)"));
  }
  metrics_thread_ = std::thread([self] { self->metrics_http_->listen_after_bind(); });
  spdlog::info("metrics on http://{}:{}/metrics", host, metrics_port_);
  return absl::OkStatus();
}

HitprServer::~HitprServer() { Shutdown(); }

}  // namespace hitpr::server
