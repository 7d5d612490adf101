#include "client/map_client.h"

#include <condition_variable>
#include <deque>
#include <filesystem>
#include <fstream>
#include <mutex>
#include <random>
#include <thread>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/status.h"
#include "common/strings.h"
#include "grpc/health/v1/health.grpc.pb.h"

namespace hitpr::client {

namespace {
using SysClock = std::chrono::system_clock;
}

absl::Status FromGrpc(const grpc::Status& s, const char* what) {
  if (s.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(static_cast<int>(s.error_code())),
                      absl::StrCat(what, ": ", s.error_message()));
}

absl::StatusOr<std::unique_ptr<MapClient>> MapClient::Create(const MapClientOptions& options) {
  if (options.target.empty()) return absl::InvalidArgumentError("client: empty target");
  if (options.max_attempts < 1 || options.deadline_ms < 1) {
    return absl::InvalidArgumentError("client: max_attempts and deadline_ms must be >= 1");
  }
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(64 << 20);
  args.SetMaxSendMessageSize(64 << 20);
  std::shared_ptr<grpc::ChannelCredentials> creds = grpc::InsecureChannelCredentials();
  if (options.tls || !options.tls_ca.empty() || !options.tls_cert.empty() ||
      !options.tls_key.empty()) {
    grpc::SslCredentialsOptions ssl;
    auto read = [](const std::string& path, const char* what, std::string* out) -> absl::Status {
      if (path.empty()) return absl::OkStatus();
      auto text = ReadFileToString(path);
      // The same code as the server gives an unreadable TLS file: a configuration error.
      if (!text.ok()) {
        return absl::InvalidArgumentError(
            absl::StrCat("client: ", what, " ", path, ": ", text.status().message()));
      }
      *out = std::move(*text);
      return absl::OkStatus();
    };
    if (options.tls_cert.empty() != options.tls_key.empty()) {
      return absl::InvalidArgumentError("client: tls_cert and tls_key go together (mutual TLS)");
    }
    if (auto s = read(options.tls_ca, "tls_ca", &ssl.pem_root_certs); !s.ok()) return s;
    if (auto s = read(options.tls_cert, "tls_cert", &ssl.pem_cert_chain); !s.ok()) return s;
    if (auto s = read(options.tls_key, "tls_key", &ssl.pem_private_key); !s.ok()) return s;
    creds = grpc::SslCredentials(ssl);
    if (!options.tls_server_name.empty()) args.SetSslTargetNameOverride(options.tls_server_name);
  }
  for (char c : options.token) {
    if (c < 0x21 || c > 0x7e)
      return absl::InvalidArgumentError("client: token has a space or control character");
  }
  // A name with several addresses (dns:///hitpr:50051, a Kubernetes headless service) is
  // spread over all of them; one address is unaffected.
  args.SetLoadBalancingPolicyName("round_robin");
  // Each client its own connections (not gRPC's process-wide pool, where one client's backoff
  // on a dead replica would hold back another's), and a replica that comes back is used again
  // within seconds rather than gRPC's default of up to two minutes.
  args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
  args.SetInt(GRPC_ARG_INITIAL_RECONNECT_BACKOFF_MS, 200);
  args.SetInt(GRPC_ARG_MAX_RECONNECT_BACKOFF_MS, 5000);
  std::vector<Endpoint> endpoints;
  for (absl::string_view t : absl::StrSplit(options.target, ',', absl::SkipWhitespace())) {
    Endpoint e;
    e.target = std::string(absl::StripAsciiWhitespace(t));
    e.channel = grpc::CreateCustomChannel(e.target, creds, args);
    e.stub = v1::MapServer::NewStub(e.channel);
    endpoints.push_back(std::move(e));
  }
  if (endpoints.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("client: target '", options.target, "' names no endpoint"));
  }
  return std::unique_ptr<MapClient>(new MapClient(options, std::move(endpoints)));
}

std::unique_ptr<MapClient> MapClient::CreateWithStub(
    const MapClientOptions& options, std::unique_ptr<v1::MapServer::StubInterface> stub,
    std::shared_ptr<grpc::Channel> channel) {
  std::vector<Endpoint> endpoints(1);
  endpoints[0].target = options.target;
  endpoints[0].channel = std::move(channel);
  endpoints[0].stub = std::move(stub);
  return std::unique_ptr<MapClient>(new MapClient(options, std::move(endpoints)));
}

MapClient::MapClient(const MapClientOptions& options, std::vector<Endpoint> endpoints)
    : options_(options), endpoints_(std::move(endpoints)) {}

std::vector<std::string> MapClient::endpoints() const {
  std::vector<std::string> out;
  for (const Endpoint& e : endpoints_) out.push_back(e.target);
  return out;
}

std::string MapClient::current_endpoint() const { return endpoints_[Current()].target; }

void MapClient::Failover(std::size_t used) {
  if (endpoints_.size() < 2) return;
  // Only the first caller that saw `used` fail moves on; the others follow it.
  std::size_t expected = used;
  current_.compare_exchange_strong(expected, (used + 1) % endpoints_.size());
}

void MapClient::Saw(uint64_t sequence) {
  uint64_t old = last_sequence_.load();
  while (sequence > old && !last_sequence_.compare_exchange_weak(old, sequence)) {
  }
}

uint64_t MapClient::MinSequence(uint64_t requested) const {
  if (requested != 0 || !options_.read_your_writes) return requested;
  return last_sequence_;
}

void MapClient::Prepare(grpc::ClientContext* ctx, SysClock::time_point deadline) const {
  ctx->set_deadline(deadline);
  Authorize(ctx);
}

void MapClient::Authorize(grpc::ClientContext* ctx) const {
  if (!options_.token.empty()) ctx->AddMetadata("authorization", "Bearer " + options_.token);
}

template <typename Call>
absl::Status MapClient::WithRetry(const char* what, bool retry_unavailable, Call call,
                                  int64_t deadline_ms) {
  const auto deadline = SysClock::now() + std::chrono::milliseconds(
                                              deadline_ms > 0 ? deadline_ms : options_.deadline_ms);
  int64_t backoff = options_.initial_backoff_ms;
  thread_local std::mt19937_64 rng(std::random_device{}());
  for (int attempt = 1;; ++attempt) {
    grpc::ClientContext ctx;
    Prepare(&ctx, deadline);
    const std::size_t used = Current();
    const grpc::Status s = call(&ctx);
    if (s.ok()) return absl::OkStatus();
    if (s.error_code() == grpc::StatusCode::UNAVAILABLE) Failover(used);
    const bool retriable = s.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED ||
                           (retry_unavailable && s.error_code() == grpc::StatusCode::UNAVAILABLE);
    if (!retriable || attempt >= options_.max_attempts) return FromGrpc(s, what);
    // Full jitter over [backoff / 2, backoff], at least what the server asked for.
    std::uniform_int_distribution<int64_t> jitter(backoff / 2, std::max<int64_t>(backoff, 1));
    int64_t wait = jitter(rng);
    // The server sends the hint in its trailing and initial metadata. gRPC asserts when the
    // initial metadata of a call that never ran is read, which is what a mock stub without a
    // channel gives: such clients read the trailers only.
    std::vector<const std::multimap<grpc::string_ref, grpc::string_ref>*> sources = {
        &ctx.GetServerTrailingMetadata()};
    if (endpoints_[used].channel) sources.push_back(&ctx.GetServerInitialMetadata());
    for (const auto* md : sources) {
      if (auto it = md->find("retry-after-ms"); it != md->end()) {
        int64_t hint = 0;
        if (absl::SimpleAtoi(absl::string_view(it->second.data(), it->second.size()), &hint)) {
          wait = std::max(wait, hint);
        }
      }
    }
    if (SysClock::now() + std::chrono::milliseconds(wait) >= deadline) return FromGrpc(s, what);
    std::this_thread::sleep_for(std::chrono::milliseconds(wait));
    backoff = std::min(backoff * 2, options_.max_backoff_ms);
  }
}

absl::StatusOr<v1::MapInfo> MapClient::CreateMap(const std::string& name,
                                                 const v1::MapSettings& settings) {
  v1::CreateMapRequest req;
  req.set_name(name);
  *req.mutable_settings() = settings;
  v1::CreateMapResponse resp;
  auto s = WithRetry("CreateMap", true,
                     [&](grpc::ClientContext* c) { return Stub()->CreateMap(c, req, &resp); });
  if (!s.ok()) return s;
  Saw(resp.change_sequence());
  return resp.map();
}

absl::StatusOr<v1::ListMapsResponse> MapClient::ListMaps() {
  v1::ListMapsResponse resp;
  v1::ListMapsRequest req;
  req.set_min_sequence(MinSequence(0));
  auto s = WithRetry("ListMaps", true,
                     [&](grpc::ClientContext* c) { return Stub()->ListMaps(c, req, &resp); });
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<uint64_t> MapClient::DeleteMap(const std::string& name) {
  v1::DeleteMapRequest req;
  req.set_name(name);
  v1::DeleteMapResponse resp;
  auto s = WithRetry("DeleteMap", true,
                     [&](grpc::ClientContext* c) { return Stub()->DeleteMap(c, req, &resp); });
  if (!s.ok()) return s;
  Saw(resp.change_sequence());
  return resp.places_deleted();
}

absl::StatusOr<v1::RebuildMapResponse> MapClient::RebuildMap(const std::string& name,
                                                             bool drop_invalid, bool retrain) {
  v1::RebuildMapRequest req;
  req.set_name(name);
  req.set_drop_invalid(drop_invalid);
  req.set_retrain(retrain);
  v1::RebuildMapResponse resp;
  auto s = WithRetry(
      "RebuildMap", false,
      [&](grpc::ClientContext* c) { return Stub()->RebuildMap(c, req, &resp); },
      options_.lifecycle_deadline_ms);
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::AddPlaceResponse> MapClient::AddPlace(const std::string& map,
                                                         const v1::PlaceInput& place) {
  v1::AddPlaceRequest req;
  req.set_map(map);
  *req.mutable_place() = place;
  v1::AddPlaceResponse resp;
  auto s = WithRetry("AddPlace", !place.idempotency_key().empty(),
                     [&](grpc::ClientContext* c) { return Stub()->AddPlace(c, req, &resp); });
  if (!s.ok()) return s;
  Saw(resp.change_sequence());
  return resp;
}

absl::StatusOr<v1::QueryPlaceResponse> MapClient::QueryPlace(const v1::QueryPlaceRequest& request) {
  v1::QueryPlaceRequest req = request;
  req.set_min_sequence(MinSequence(request.min_sequence()));
  v1::QueryPlaceResponse resp;
  auto s = WithRetry("QueryPlace", true,
                     [&](grpc::ClientContext* c) { return Stub()->QueryPlace(c, req, &resp); });
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::QueryPlaceResponse> MapClient::QueryByDescriptor(
    const v1::QueryByDescriptorRequest& request) {
  v1::QueryByDescriptorRequest req = request;
  req.set_min_sequence(MinSequence(request.min_sequence()));
  v1::QueryPlaceResponse resp;
  auto s = WithRetry("QueryByDescriptor", true, [&](grpc::ClientContext* c) {
    return Stub()->QueryByDescriptor(c, req, &resp);
  });
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::ComputeDescriptorResponse> MapClient::ComputeDescriptor(
    const v1::ComputeDescriptorRequest& req) {
  v1::ComputeDescriptorResponse resp;
  auto s = WithRetry("ComputeDescriptor", true, [&](grpc::ClientContext* c) {
    return Stub()->ComputeDescriptor(c, req, &resp);
  });
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::GetPlaceResponse> MapClient::GetPlace(const std::string& map, uint64_t id,
                                                         bool with_descriptor, bool with_geometry) {
  v1::GetPlaceRequest req;
  req.set_map(map);
  req.set_id(id);
  req.set_include_descriptor(with_descriptor);
  req.set_include_geometry(with_geometry);
  req.set_min_sequence(MinSequence(0));
  v1::GetPlaceResponse resp;
  auto s = WithRetry("GetPlace", true,
                     [&](grpc::ClientContext* c) { return Stub()->GetPlace(c, req, &resp); });
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<uint64_t> MapClient::DeletePlaces(const v1::DeletePlacesRequest& req) {
  v1::DeletePlacesResponse resp;
  auto s = WithRetry("DeletePlaces", true,
                     [&](grpc::ClientContext* c) { return Stub()->DeletePlaces(c, req, &resp); });
  if (!s.ok()) return s;
  Saw(resp.change_sequence());
  return resp.deleted();
}

template <typename Attempt>
absl::Status MapClient::Resuming(const char* what, Attempt attempt) {
  const auto deadline = SysClock::now() + std::chrono::milliseconds(options_.lifecycle_deadline_ms);
  for (int i = 1;; ++i) {
    grpc::ClientContext ctx;
    Prepare(&ctx, deadline);
    absl::Status local;  // a failure on this side ends the call at once
    const std::size_t used = Current();
    const grpc::Status s = attempt(&ctx, &local);
    if (!local.ok()) return local;
    if (s.ok()) return absl::OkStatus();
    if (s.error_code() == grpc::StatusCode::UNAVAILABLE) Failover(used);
    if (s.error_code() != grpc::StatusCode::UNAVAILABLE || i >= options_.max_attempts) {
      return FromGrpc(s, what);
    }
    std::this_thread::sleep_for(
        std::chrono::milliseconds(options_.initial_backoff_ms << std::min(i, 6)));
  }
}

absl::Status MapClient::ExportPlaces(
    const std::string& map, bool include_geometry, bool include_source,
    const std::function<void(const v1::ExportedPlace&)>& on_place) {
  uint64_t after = 0;
  return Resuming("ExportPlaces", [&](grpc::ClientContext* ctx, absl::Status*) {
    v1::ExportPlacesRequest req;
    req.set_map(map);
    req.set_after_id(after);  // resumes after the last place received
    req.set_include_geometry(include_geometry);
    req.set_include_source(include_source);
    auto reader = Stub()->ExportPlaces(ctx, req);
    v1::ExportedPlace p;
    while (reader->Read(&p)) {
      on_place(p);
      after = p.place().id();
    }
    return reader->Finish();
  });
}

absl::StatusOr<v1::SnapshotInfo> MapClient::CreateSnapshot(const std::string& map) {
  v1::CreateSnapshotRequest req;
  req.set_map(map);
  v1::CreateSnapshotResponse resp;
  auto s = WithRetry(
      "CreateSnapshot", false,
      [&](grpc::ClientContext* c) { return Stub()->CreateSnapshot(c, req, &resp); },
      options_.lifecycle_deadline_ms);
  if (!s.ok()) return s;
  return resp.snapshot();
}

absl::StatusOr<v1::ListSnapshotsResponse> MapClient::ListSnapshots() {
  v1::ListSnapshotsResponse resp;
  auto s = WithRetry("ListSnapshots", true,
                     [&](grpc::ClientContext* c) { return Stub()->ListSnapshots(c, {}, &resp); });
  if (!s.ok()) return s;
  return resp;
}

absl::Status MapClient::DeleteSnapshot(const std::string& id) {
  v1::DeleteSnapshotRequest req;
  req.set_id(id);
  v1::DeleteSnapshotResponse resp;
  return WithRetry("DeleteSnapshot", true,
                   [&](grpc::ClientContext* c) { return Stub()->DeleteSnapshot(c, req, &resp); });
}

absl::StatusOr<v1::Job> MapClient::ReembedMap(const std::string& map,
                                              const std::string& model_version,
                                              std::optional<uint32_t> place_views) {
  v1::ReembedMapRequest req;
  req.set_map(map);
  req.set_model_version(model_version);
  if (place_views) req.set_place_views(*place_views);
  v1::ReembedMapResponse resp;
  // Not retried blindly: a second start would answer ALREADY_EXISTS for the first.
  auto s = WithRetry("ReembedMap", false,
                     [&](grpc::ClientContext* c) { return Stub()->ReembedMap(c, req, &resp); });
  if (!s.ok()) return s;
  return resp.job();
}

absl::StatusOr<v1::Job> MapClient::GetJob(uint64_t id) {
  v1::GetJobRequest req;
  req.set_id(id);
  v1::GetJobResponse resp;
  auto s = WithRetry("GetJob", true,
                     [&](grpc::ClientContext* c) { return Stub()->GetJob(c, req, &resp); });
  if (!s.ok()) return s;
  return resp.job();
}

absl::StatusOr<std::vector<v1::Job>> MapClient::ListJobs() {
  v1::ListJobsResponse resp;
  auto s = WithRetry("ListJobs", true,
                     [&](grpc::ClientContext* c) { return Stub()->ListJobs(c, {}, &resp); });
  if (!s.ok()) return s;
  return std::vector<v1::Job>(resp.jobs().begin(), resp.jobs().end());
}

absl::StatusOr<uint64_t> MapClient::DownloadSnapshot(
    const std::string& id, const std::string& path,
    const std::function<void(uint64_t, uint64_t)>& progress) {
  const std::string part = path + ".part";
  std::ofstream out(part, std::ios::binary | std::ios::trunc);
  if (!out) return absl::FailedPreconditionError(absl::StrCat("cannot write ", part));
  uint64_t written = 0, total = 0;
  HITPR_RETURN_IF_ERROR(Resuming("DownloadSnapshot", [&](grpc::ClientContext* ctx,
                                                         absl::Status* local) {
    v1::DownloadSnapshotRequest req;
    req.set_id(id);
    req.set_offset(written);  // resumes where the last stream broke
    auto reader = Stub()->DownloadSnapshot(ctx, req);
    v1::SnapshotChunk chunk;
    while (local->ok() && reader->Read(&chunk)) {
      if (chunk.offset() != written) {
        *local = absl::DataLossError(absl::StrCat("DownloadSnapshot: chunk at offset ",
                                                  chunk.offset(), "; expected ", written));
      } else if (!out.write(chunk.data().data(),
                            static_cast<std::streamsize>(chunk.data().size()))) {
        *local =
            absl::ResourceExhaustedError(absl::StrCat("writing ", part, " failed (disk full?)"));
      } else {
        written += chunk.data().size();
        total = chunk.total_bytes();
        if (progress) progress(written, total);
      }
    }
    if (!local->ok()) ctx->TryCancel();
    return reader->Finish();
  }));
  out.close();
  if (!out)
    return absl::ResourceExhaustedError(absl::StrCat("writing ", part, " failed (disk full?)"));
  if (written != total) {
    return absl::DataLossError(
        absl::StrCat("DownloadSnapshot: got ", written, " of ", total, " bytes"));
  }
  std::error_code ec;
  std::filesystem::rename(part, path, ec);
  if (ec)
    return absl::FailedPreconditionError(
        absl::StrCat("renaming ", part, " to ", path, ": ", ec.message()));
  return written;
}

absl::StatusOr<v1::RestoreSnapshotResponse> MapClient::RestoreSnapshot(
    const std::string& path, const std::vector<std::string>& maps, bool replace,
    const std::function<void(uint64_t, uint64_t)>& progress) {
  std::error_code ec;
  const uint64_t total = std::filesystem::file_size(path, ec);
  if (ec) return absl::NotFoundError(absl::StrCat("snapshot file ", path, ": ", ec.message()));
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("snapshot file ", path, " cannot be read"));
  grpc::ClientContext ctx;
  Prepare(&ctx, SysClock::now() + std::chrono::milliseconds(options_.lifecycle_deadline_ms));
  v1::RestoreSnapshotResponse resp;
  auto writer = Stub()->RestoreSnapshot(&ctx, &resp);
  v1::RestoreSnapshotRequest msg;
  for (const auto& m : maps) msg.mutable_options()->add_maps(m);
  msg.mutable_options()->set_replace(replace);
  msg.mutable_options()->set_total_bytes(total);
  bool open = writer->Write(msg);
  std::string buf(1 << 20, '\0');
  uint64_t sent = 0;
  while (open && sent < total) {
    in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
    const std::size_t n = static_cast<std::size_t>(in.gcount());
    if (n == 0) break;
    msg.set_chunk(buf.data(), n);
    open = writer->Write(msg);
    sent += n;
    if (progress) progress(sent, total);
  }
  writer->WritesDone();
  const grpc::Status s = writer->Finish();
  if (!s.ok()) return FromGrpc(s, "RestoreSnapshot");
  return resp;
}

absl::StatusOr<v1::GetStatsResponse> MapClient::GetStats() {
  v1::GetStatsResponse resp;
  auto s = WithRetry("GetStats", true,
                     [&](grpc::ClientContext* c) { return Stub()->GetStats(c, {}, &resp); });
  if (!s.ok()) return s;
  return resp;
}

absl::Status MapClient::Health() {
  const Endpoint& e = endpoints_[Current()];
  if (!e.channel) return absl::UnimplementedError("health: no channel (stub-only client)");
  auto stub = grpc::health::v1::Health::NewStub(e.channel);
  grpc::ClientContext ctx;
  ctx.set_deadline(SysClock::now() +
                   std::chrono::milliseconds(std::min<int64_t>(options_.deadline_ms, 5000)));
  grpc::health::v1::HealthCheckRequest req;
  grpc::health::v1::HealthCheckResponse resp;
  auto s = stub->Check(&ctx, req, &resp);
  if (!s.ok()) return FromGrpc(s, "health");
  if (resp.status() != grpc::health::v1::HealthCheckResponse::SERVING) {
    return absl::UnavailableError(
        absl::StrCat("health: server is ",
                     grpc::health::v1::HealthCheckResponse::ServingStatus_Name(resp.status())));
  }
  return absl::OkStatus();
}

absl::StatusOr<IngestSummary> MapClient::Ingest(
    const std::string& map, const std::function<std::optional<v1::PlaceInput>()>& next,
    const std::function<void(const v1::IngestAck&)>& on_ack, int window) {
  IngestSummary summary;
  std::mutex mu;
  std::condition_variable cv;
  std::deque<v1::IngestRequest> unacked;  // sent (or to resend), not yet acknowledged
  uint64_t next_seq = 0;
  bool source_done = false;
  int64_t backoff = options_.initial_backoff_ms;
  for (int attempt = 1;; ++attempt) {
    grpc::ClientContext ctx;
    Authorize(&ctx);
    const std::size_t used = Current();
    auto stream = Stub()->IngestPlaces(&ctx);
    bool broken = false;
    std::thread reader([&] {
      v1::IngestResponse resp;
      while (stream->Read(&resp)) {
        std::lock_guard<std::mutex> lock(mu);
        for (const auto& a : resp.acks()) {
          while (!unacked.empty() && unacked.front().sequence() <= a.sequence())
            unacked.pop_front();
          if (a.code() == 0) {
            Saw(a.change_sequence());
            a.duplicate() ? ++summary.duplicates : ++summary.added;
          } else {
            ++summary.failed;
            if (summary.failures.size() < 20) summary.failures.push_back(a.error());
          }
          if (on_ack) on_ack(a);
        }
        cv.notify_all();
      }
      std::lock_guard<std::mutex> lock(mu);
      broken = true;
      cv.notify_all();
    });
    // Resend what was not acknowledged before a reconnect, then continue with the source.
    std::vector<v1::IngestRequest> resend;
    {
      std::lock_guard<std::mutex> lock(mu);
      resend.assign(unacked.begin(), unacked.end());
    }
    bool write_ok = true;
    for (const auto& r : resend) {
      if (!(write_ok = stream->Write(r))) break;
    }
    while (write_ok) {
      v1::IngestRequest req;
      {
        std::unique_lock<std::mutex> lock(mu);
        cv.wait(lock, [&] { return broken || static_cast<int>(unacked.size()) < window; });
        if (broken || source_done) break;
      }
      std::optional<v1::PlaceInput> place = next();
      if (!place) {
        std::lock_guard<std::mutex> lock(mu);
        source_done = true;
        break;
      }
      req.set_map(map);
      req.set_sequence(next_seq++);
      *req.mutable_place() = std::move(*place);
      {
        std::lock_guard<std::mutex> lock(mu);
        unacked.push_back(req);
        ++summary.sent;
      }
      write_ok = stream->Write(req);
    }
    stream->WritesDone();
    reader.join();
    const grpc::Status status = stream->Finish();
    bool complete;
    {
      std::lock_guard<std::mutex> lock(mu);
      complete = source_done && unacked.empty();
    }
    if (status.ok() && complete) return summary;
    const bool retriable = status.error_code() == grpc::StatusCode::UNAVAILABLE ||
                           status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED ||
                           (status.ok() && !complete);
    if (!retriable || attempt >= options_.max_attempts) {
      if (status.ok())
        return absl::DataLossError("ingest: the stream ended with places unacknowledged");
      return FromGrpc(status, "ingest");
    }
    // A broken stream resumes on the next replica (its keys make the resend add nothing twice).
    if (status.error_code() == grpc::StatusCode::UNAVAILABLE) Failover(used);
    std::this_thread::sleep_for(std::chrono::milliseconds(backoff));
    backoff = std::min(backoff * 2, options_.max_backoff_ms);
  }
}

}  // namespace hitpr::client
