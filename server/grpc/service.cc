#include "server/grpc/service.h"

#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <httplib.h>
#include <grpcpp/health_check_service_interface.h>
#include <spdlog/spdlog.h>

#include <chrono>
#include <cstring>
#include <deque>
#include <thread>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "common/strings.h"
#include "server/grpc/decode.h"
#include "server/metrics.h"

namespace hitpr::server {

namespace {

using Clock = std::chrono::steady_clock;

grpc::StatusCode Code(absl::StatusCode c) { return static_cast<grpc::StatusCode>(static_cast<int>(c)); }

MapCore::Deadline DeadlineOf(const grpc::ServerContext* ctx) {
  const auto remaining = ctx->deadline() - std::chrono::system_clock::now();
  // No deadline set: gRPC reports the far future; cap it so arithmetic stays in range.
  const auto cap = std::chrono::hours(24);
  return Clock::now() + (remaining > cap ? cap : std::chrono::duration_cast<Clock::duration>(remaining));
}

QueryFilter FromProto(const v1::QueryFilter& f) {
  QueryFilter q;
  q.include_sessions.assign(f.include_sessions().begin(), f.include_sessions().end());
  q.exclude_sessions.assign(f.exclude_sessions().begin(), f.exclude_sessions().end());
  if (f.has_min_timestamp()) q.min_timestamp = f.min_timestamp();
  if (f.has_max_timestamp()) q.max_timestamp = f.max_timestamp();
  return q;
}

MapSettings FromProto(const v1::MapSettings& s) {
  MapSettings m;
  m.pipeline = s.pipeline();
  m.index_type = s.index_type();
  if (s.hnsw_m()) m.hnsw_m = static_cast<int>(std::min<uint32_t>(s.hnsw_m(), 1 << 20));
  m.ivf_nlist = static_cast<int>(std::min<uint32_t>(s.ivf_nlist(), 1 << 20));
  if (s.ivf_nprobe()) m.ivf_nprobe = static_cast<int>(std::min<uint32_t>(s.ivf_nprobe(), 1 << 20));
  m.pca_dim = static_cast<int>(std::min<uint32_t>(s.pca_dim(), 1 << 20));
  return m;
}

void ToProto(const MapSettings& m, v1::MapSettings* s) {
  s->set_pipeline(m.pipeline);
  s->set_index_type(m.index_type);
  s->set_hnsw_m(m.hnsw_m);
  s->set_ivf_nlist(m.ivf_nlist);
  s->set_ivf_nprobe(m.ivf_nprobe);
  s->set_pca_dim(m.pca_dim);
}

void ToProto(const PlaceRecord& p, v1::Place* out) {
  out->set_id(p.id);
  out->set_map(p.map);
  out->set_session(p.session);
  out->set_timestamp(p.timestamp);
  if (p.pose) {
    auto* pose = out->mutable_pose();
    pose->mutable_position()->set_x(p.pose->position[0]);
    pose->mutable_position()->set_y(p.pose->position[1]);
    pose->mutable_position()->set_z(p.pose->position[2]);
    pose->mutable_orientation()->set_w(p.pose->orientation[0]);
    pose->mutable_orientation()->set_x(p.pose->orientation[1]);
    pose->mutable_orientation()->set_y(p.pose->orientation[2]);
    pose->mutable_orientation()->set_z(p.pose->orientation[3]);
  }
  for (const auto& [k, v] : p.attributes) (*out->mutable_attributes())[k] = v;
  out->set_model_version(p.model_version);
  out->set_idempotency_key(p.idempotency_key);
}

void ToProto(const MapInfo& m, const MapCore& core, v1::MapInfo* out) {
  out->set_name(m.record.name);
  ToProto(m.record.settings, out->mutable_settings());
  out->set_num_places(m.num_places);
  out->set_model_version(core.model_version());
  out->set_descriptor_dim(core.descriptor_dim());
  out->set_created_at(m.record.created_at);
  out->set_model_points(core.model_points());
}

void MatchesToProto(const std::vector<Match>& matches, v1::QueryPlaceResponse* out) {
  for (const Match& m : matches) {
    auto* pm = out->add_matches();
    ToProto(m.place, pm->mutable_place());
    pm->set_distance(m.distance);
    pm->set_score(m.score);
  }
}

}  // namespace

grpc::Status ToGrpcStatus(const absl::Status& s) {
  if (s.ok()) return grpc::Status::OK;
  return grpc::Status(Code(s.code()), std::string(s.message()));
}

template <typename Fn>
grpc::Status MapService::Handle(const char* rpc, grpc::ServerContext* ctx, Fn fn) {
  const auto t0 = Clock::now();
  absl::Status s = Admit(rpc, ctx);
  MapCore* core = core_.load();
  if (s.ok() && draining_.load()) s = absl::UnavailableError("server is draining");
  if (s.ok() && !core) s = absl::UnavailableError("server is starting (loading the model and indexes)");
  if (s.ok()) {
    try {
      s = fn(*core);
    } catch (const std::exception& e) {
      s = absl::InternalError(absl::StrCat("unexpected error: ", e.what()));
    }
  }
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  Metrics::Global().ObserveRequest(rpc, absl::StatusCodeToString(s.code()), seconds);
  if (!s.ok()) {
    spdlog::warn("{} from {} failed in {:.1f} ms: {} {}", rpc, ctx->peer(), 1e3 * seconds,
                 absl::StatusCodeToString(s.code()), std::string(s.message()));
    if (s.code() == absl::StatusCode::kResourceExhausted) {
      const std::string hint = std::to_string(std::max<int64_t>(1, MapCore::LastRetryAfterMs()));
      ctx->AddTrailingMetadata("retry-after-ms", hint);
      if (std::string(rpc) != "IngestPlaces") ctx->AddInitialMetadata("retry-after-ms", hint);
    }
  } else if (1e3 * seconds > slow_ms_) {
    spdlog::info("slow request: {} from {} took {:.1f} ms", rpc, ctx->peer(), 1e3 * seconds);
  }
  return ToGrpcStatus(s);
}

absl::Status MapService::Admit(const char* rpc, const grpc::ServerContext* ctx) const {
  std::shared_ptr<const TokenTable> tokens = std::atomic_load(&tokens_);
  if (!tokens || tokens->empty()) return absl::OkStatus();  // authorisation off
  const auto& md = ctx->client_metadata();
  auto it = md.find("authorization");
  const std::string value = it == md.end() ? "" : std::string(it->second.data(), it->second.size());
  auto who = tokens->Authorize(value, RequiredScope(rpc));
  if (!who.ok()) return who.status();  // messages never contain the token
  return absl::OkStatus();
}

grpc::Status MapService::CreateMap(grpc::ServerContext* ctx, const v1::CreateMapRequest* req,
                                   v1::CreateMapResponse* resp) {
  return Handle("CreateMap", ctx, [&](MapCore& core) -> absl::Status {
    auto info = core.CreateMap(req->name(), FromProto(req->settings()));
    if (!info.ok()) return info.status();
    ToProto(*info, core, resp->mutable_map());
    return absl::OkStatus();
  });
}

grpc::Status MapService::ListMaps(grpc::ServerContext* ctx, const v1::ListMapsRequest*,
                                  v1::ListMapsResponse* resp) {
  return Handle("ListMaps", ctx, [&](MapCore& core) -> absl::Status {
    for (const MapInfo& m : core.ListMaps()) ToProto(m, core, resp->add_maps());
    return absl::OkStatus();
  });
}

grpc::Status MapService::DeleteMap(grpc::ServerContext* ctx, const v1::DeleteMapRequest* req,
                                   v1::DeleteMapResponse* resp) {
  return Handle("DeleteMap", ctx, [&](MapCore& core) -> absl::Status {
    auto n = core.DeleteMap(req->name());
    if (!n.ok()) return n.status();
    resp->set_places_deleted(*n);
    return absl::OkStatus();
  });
}

grpc::Status MapService::AddPlace(grpc::ServerContext* ctx, const v1::AddPlaceRequest* req,
                                  v1::AddPlaceResponse* resp) {
  return Handle("AddPlace", ctx, [&](MapCore& core) -> absl::Status {
    if (!req->has_place()) return absl::InvalidArgumentError("place: missing");
    auto place = PlaceFromProto(req->place(), core.limits());
    if (!place.ok()) return place.status();
    std::vector<PlaceInput> one;
    one.push_back(std::move(*place));
    auto r = core.AddPlaces(req->map(), std::move(one), DeadlineOf(ctx));
    if (!r.ok()) return r.status();
    if (!(*r)[0].status.ok()) return (*r)[0].status;
    resp->set_id((*r)[0].id);
    resp->set_duplicate((*r)[0].duplicate);
    return absl::OkStatus();
  });
}

grpc::Status MapService::IngestPlaces(
    grpc::ServerContext* ctx, grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>* stream) {
  return Handle("IngestPlaces", ctx, [&](MapCore& core) -> absl::Status {
    // A reader thread keeps the next messages coming while a group is computed and
    // committed; each loop takes what has arrived (up to kGroup) as one group.
    constexpr std::size_t kGroup = 64;
    std::mutex mu;
    std::condition_variable cv;
    std::deque<v1::IngestRequest> queue;
    bool done = false;
    std::thread reader([&] {
      v1::IngestRequest req;
      while (true) {
        {
          // Flow control: do not read far ahead of what has been committed.
          std::unique_lock<std::mutex> lock(mu);
          cv.wait(lock, [&] { return queue.size() < 4 * kGroup || ctx->IsCancelled(); });
        }
        if (!stream->Read(&req)) break;
        std::lock_guard<std::mutex> lock(mu);
        queue.push_back(std::move(req));
        cv.notify_all();
      }
      std::lock_guard<std::mutex> lock(mu);
      done = true;
      cv.notify_all();
    });
    std::string map;
    absl::Status result = absl::OkStatus();
    for (;;) {
      std::vector<v1::IngestRequest> group;
      {
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] { return done || !queue.empty(); });
        if (queue.empty() && done) break;
        while (!queue.empty() && group.size() < kGroup) {
          group.push_back(std::move(queue.front()));
          queue.pop_front();
        }
        cv.notify_all();
      }
      if (ctx->IsCancelled()) {
        result = absl::CancelledError("client cancelled the ingest stream");
        break;
      }
      v1::IngestResponse resp;
      std::vector<PlaceInput> inputs;
      std::vector<std::size_t> where;
      std::vector<v1::IngestAck> acks(group.size());
      for (std::size_t i = 0; i < group.size(); ++i) {
        acks[i].set_sequence(group[i].sequence());
        if (!group[i].map().empty()) {
          if (map.empty()) map = group[i].map();
          if (group[i].map() != map) {
            acks[i].set_code(static_cast<int>(absl::StatusCode::kInvalidArgument));
            acks[i].set_error(absl::StrCat("map: '", group[i].map(), "' differs from this stream's map '", map, "'"));
            continue;
          }
        }
        if (map.empty()) {
          acks[i].set_code(static_cast<int>(absl::StatusCode::kInvalidArgument));
          acks[i].set_error("map: empty; the first message of a stream must name the map");
          continue;
        }
        auto p = PlaceFromProto(group[i].place(), core.limits());
        if (!p.ok()) {
          acks[i].set_code(static_cast<int>(p.status().code()));
          acks[i].set_error(std::string(p.status().message()));
          continue;
        }
        inputs.push_back(std::move(*p));
        where.push_back(i);
      }
      if (!inputs.empty()) {
        auto r = core.AddPlaces(map, std::move(inputs), DeadlineOf(ctx));
        if (!r.ok()) {
          // An unknown map or a store failure ends the stream; nothing of this group is acked.
          result = r.status();
          break;
        }
        for (std::size_t j = 0; j < r->size(); ++j) {
          v1::IngestAck& a = acks[where[j]];
          const AddResult& ar = (*r)[j];
          a.set_code(static_cast<int>(ar.status.code()));
          if (!ar.status.ok()) a.set_error(std::string(ar.status.message()));
          a.set_id(ar.id);
          a.set_duplicate(ar.duplicate);
        }
      }
      for (auto& a : acks) *resp.add_acks() = std::move(a);
      if (!stream->Write(resp)) {
        result = absl::CancelledError("client went away before its acks were written");
        break;
      }
    }
    {
      std::lock_guard<std::mutex> lock(mu);
      cv.notify_all();
    }
    if (!result.ok()) ctx->TryCancel();
    reader.join();
    return result;
  });
}

grpc::Status MapService::QueryPlace(grpc::ServerContext* ctx, const v1::QueryPlaceRequest* req,
                                    v1::QueryPlaceResponse* resp) {
  return Handle("QueryPlace", ctx, [&](MapCore& core) -> absl::Status {
    if (!req->has_cloud()) return absl::InvalidArgumentError("cloud: missing");
    if (req->k() == 0 || req->k() > static_cast<uint32_t>(core.limits().max_k)) {
      return absl::InvalidArgumentError(absl::StrCat("k = ", req->k(), "; expected 1..", core.limits().max_k));
    }
    auto cloud = DecodeCloud(req->cloud(), core.limits().max_points);
    if (!cloud.ok()) return cloud.status();
    auto m = core.Query(req->map(), std::move(*cloud), static_cast<int>(req->k()), FromProto(req->filter()),
                        DeadlineOf(ctx));
    if (!m.ok()) return m.status();
    MatchesToProto(*m, resp);
    resp->set_model_version(core.model_version());
    return absl::OkStatus();
  });
}

grpc::Status MapService::QueryByDescriptor(grpc::ServerContext* ctx,
                                           const v1::QueryByDescriptorRequest* req,
                                           v1::QueryPlaceResponse* resp) {
  return Handle("QueryByDescriptor", ctx, [&](MapCore& core) -> absl::Status {
    if (req->k() == 0 || req->k() > static_cast<uint32_t>(core.limits().max_k)) {
      return absl::InvalidArgumentError(absl::StrCat("k = ", req->k(), "; expected 1..", core.limits().max_k));
    }
    std::vector<float> d(req->descriptor_values().begin(), req->descriptor_values().end());
    auto m = core.QueryByDescriptor(req->map(), std::move(d), static_cast<int>(req->k()),
                                    FromProto(req->filter()));
    if (!m.ok()) return m.status();
    MatchesToProto(*m, resp);
    resp->set_model_version(core.model_version());
    return absl::OkStatus();
  });
}

grpc::Status MapService::ComputeDescriptor(grpc::ServerContext* ctx,
                                           const v1::ComputeDescriptorRequest* req,
                                           v1::ComputeDescriptorResponse* resp) {
  return Handle("ComputeDescriptor", ctx, [&](MapCore& core) -> absl::Status {
    if (!req->has_cloud()) return absl::InvalidArgumentError("cloud: missing");
    auto cloud = DecodeCloud(req->cloud(), core.limits().max_points);
    if (!cloud.ok()) return cloud.status();
    auto d = core.ComputeDescriptor(req->map(), std::move(*cloud), DeadlineOf(ctx));
    if (!d.ok()) return d.status();
    resp->mutable_descriptor_values()->Add(d->begin(), d->end());
    resp->set_model_version(core.model_version());
    return absl::OkStatus();
  });
}

grpc::Status MapService::GetPlace(grpc::ServerContext* ctx, const v1::GetPlaceRequest* req,
                                  v1::GetPlaceResponse* resp) {
  return Handle("GetPlace", ctx, [&](MapCore& core) -> absl::Status {
    auto p = core.GetPlace(req->map(), req->id(), req->include_descriptor());
    if (!p.ok()) return p.status();
    ToProto(*p, resp->mutable_place());
    resp->mutable_descriptor_values()->Add(p->descriptor.begin(), p->descriptor.end());
    return absl::OkStatus();
  });
}

grpc::Status MapService::DeletePlaces(grpc::ServerContext* ctx, const v1::DeletePlacesRequest* req,
                                      v1::DeletePlacesResponse* resp) {
  return Handle("DeletePlaces", ctx, [&](MapCore& core) -> absl::Status {
    std::vector<uint64_t> ids(req->ids().begin(), req->ids().end());
    auto n = core.DeletePlaces(req->map(), ids, req->session());
    if (!n.ok()) return n.status();
    resp->set_deleted(*n);
    return absl::OkStatus();
  });
}

grpc::Status MapService::GetStats(grpc::ServerContext* ctx, const v1::GetStatsRequest*,
                                  v1::GetStatsResponse* resp) {
  return Handle("GetStats", ctx, [&](MapCore& core) -> absl::Status {
    const CoreStats s = core.Stats();
    for (const auto& [name, sz] : s.maps) {
      auto* m = resp->add_maps();
      m->set_name(name);
      m->set_places(sz.first);
      m->set_index_type(sz.second);
      m->set_index_size(sz.first);
    }
    resp->set_model_version(s.model_version);
    resp->set_device(s.device);
    resp->set_queue_depth(s.batcher.queue_depth);
    resp->set_queue_capacity(s.batcher.queue_capacity);
    resp->set_batches(s.batcher.batches);
    resp->set_descriptors_computed(s.batcher.computed);
    for (uint64_t h : s.batcher.histogram) resp->add_batch_size_histogram(h);
    resp->set_rejected_queue_full(s.batcher.rejected_full);
    resp->set_rejected_deadline(s.batcher.rejected_deadline);
    resp->set_mean_batch_ms(s.batcher.batches ? s.batcher.total_batch_ms / s.batcher.batches : 0);
    resp->set_uptime_s(s.uptime_s);
    return absl::OkStatus();
  });
}

// ---------------------------------------------------------------------------------------

absl::StatusOr<std::unique_ptr<HitprServer>> HitprServer::Start(const ServerConfig& config) {
  std::unique_ptr<HitprServer> s(new HitprServer());
  s->config_ = config;
  s->service_.set_slow_request_ms(config.slow_request_ms);
  grpc::EnableDefaultHealthCheckService(true);
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  // Tokens and TLS material are read (and checked) before anything listens.
  std::string token_text = config.tokens;
  if (!config.tokens_file.empty()) {
    auto text = ReadFileToString(config.tokens_file);
    if (!text.ok()) return absl::InvalidArgumentError(absl::StrCat("tokens_file: ", text.status().message()));
    token_text = absl::StrCat(*text, "\n", token_text);
  }
  auto tokens = TokenTable::Parse(token_text, config.tokens_file.empty() ? "tokens" : config.tokens_file);
  if (!tokens.ok()) return tokens.status();
  s->service_.SetTokens(std::make_shared<const TokenTable>(std::move(*tokens)));
  std::shared_ptr<grpc::ServerCredentials> creds = grpc::InsecureServerCredentials();
  if (!config.tls_cert.empty() || !config.tls_key.empty() || !config.tls_client_ca.empty()) {
    if (config.tls_cert.empty() || config.tls_key.empty()) {
      return absl::InvalidArgumentError("tls_cert and tls_key: both are needed for TLS");
    }
    grpc::SslServerCredentialsOptions ssl;
    grpc::SslServerCredentialsOptions::PemKeyCertPair pair;
    auto cert = ReadFileToString(config.tls_cert);
    if (!cert.ok()) return absl::InvalidArgumentError(absl::StrCat("tls_cert: ", cert.status().message()));
    auto key = ReadFileToString(config.tls_key);
    if (!key.ok()) return absl::InvalidArgumentError(absl::StrCat("tls_key: ", key.status().message()));
    if (cert->find("-----BEGIN CERTIFICATE-----") == std::string::npos) {
      return absl::InvalidArgumentError(absl::StrCat("tls_cert ", config.tls_cert, ": no PEM certificate in it"));
    }
    if (key->find("PRIVATE KEY-----") == std::string::npos) {
      return absl::InvalidArgumentError(absl::StrCat("tls_key ", config.tls_key, ": no PEM private key in it"));
    }
    pair.cert_chain = *cert;
    pair.private_key = *key;
    ssl.pem_key_cert_pairs.push_back(pair);
    if (!config.tls_client_ca.empty()) {
      auto ca = ReadFileToString(config.tls_client_ca);
      if (!ca.ok()) return absl::InvalidArgumentError(absl::StrCat("tls_client_ca: ", ca.status().message()));
      ssl.pem_root_certs = *ca;
      ssl.client_certificate_request = GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
    }
    creds = grpc::SslServerCredentials(ssl);
  }
  if (s->service_.token_count() > 0) {
    spdlog::info("authorisation on: {} bearer tokens", s->service_.token_count());
  } else if (config.listen.rfind("127.0.0.1:", 0) != 0 && config.listen.rfind("localhost:", 0) != 0) {
    spdlog::warn("no tokens configured: every client that reaches {} may read, write and delete", config.listen);
  }
  grpc::ServerBuilder builder;
  builder.AddListeningPort(config.listen, creds, &s->port_);
  builder.SetMaxReceiveMessageSize(static_cast<int>(config.max_message_bytes));
  builder.SetMaxSendMessageSize(static_cast<int>(config.max_message_bytes));
  builder.RegisterService(&s->service_);
  s->server_ = builder.BuildAndStart();
  if (!s->server_ || s->port_ == 0) {
    return absl::UnavailableError(absl::StrCat("cannot listen on ", config.listen,
                                               " (address in use or not an address of this host)"));
  }
  auto* health = s->server_->GetHealthCheckService();
  health->SetServingStatus(false);
  spdlog::info("listening on {} (port {}, {}); loading", config.listen, s->port_,
               config.tls_cert.empty() ? "plaintext" : (config.tls_client_ca.empty() ? "TLS" : "mutual TLS"));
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
        raw->server_->GetHealthCheckService()->SetServingStatus(true);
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
  cv_.wait(lock, [&] { return loaded_; });
  return load_status_;
}

void HitprServer::Shutdown() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (shut_down_) return;
    shut_down_ = true;
  }
  if (loader_.joinable()) loader_.join();
  server_->GetHealthCheckService()->SetServingStatus(false);
  service_.StartDraining();
  spdlog::info("draining: NOT_SERVING, waiting up to {:.0f} s for in-flight requests",
               config_.drain_timeout_s);
  server_->Shutdown(std::chrono::system_clock::now() +
                    std::chrono::milliseconds(static_cast<int64_t>(config_.drain_timeout_s * 1000)));
  server_->Wait();
  service_.SetCore(nullptr);
  if (metrics_http_) metrics_http_->stop();  // its handler reads the core
  if (metrics_thread_.joinable()) metrics_thread_.join();
  core_.reset();  // closes the store
  spdlog::info("stopped; store closed");
}

absl::Status HitprServer::StartMetrics() {
  const auto colon = config_.metrics_listen.rfind(':');
  int port = -1;
  if (colon == std::string::npos || !absl::SimpleAtoi(config_.metrics_listen.substr(colon + 1), &port) || port < 0 ||
      port > 65535) {
    return absl::InvalidArgumentError(absl::StrCat("metrics_listen '", config_.metrics_listen, "': expected HOST:PORT"));
  }
  const std::string host = config_.metrics_listen.substr(0, colon);
  metrics_http_ = std::make_unique<httplib::Server>();
  HitprServer* self = this;
  metrics_http_->Get("/metrics", [self](const httplib::Request&, httplib::Response& res) {
    MapCore* core = self->service_.core();
    std::optional<CoreStats> stats;
    if (core) stats = core->Stats();
    res.set_content(Metrics::Global().Render(stats ? &*stats : nullptr), "text/plain; version=0.0.4; charset=utf-8");
  });
  metrics_port_ = port == 0 ? metrics_http_->bind_to_any_port(host) : (metrics_http_->bind_to_port(host, port) ? port : -1);
  if (metrics_port_ <= 0) {
    metrics_port_ = 0;
    return absl::UnavailableError(absl::StrCat("metrics_listen: cannot listen on ", config_.metrics_listen));
  }
  metrics_thread_ = std::thread([self] { self->metrics_http_->listen_after_bind(); });
  spdlog::info("metrics on http://{}:{}/metrics", host, metrics_port_);
  return absl::OkStatus();
}

HitprServer::~HitprServer() {
  Shutdown();
  if (metrics_http_) metrics_http_->stop();
  if (metrics_thread_.joinable()) metrics_thread_.join();
}

}  // namespace hitpr::server
