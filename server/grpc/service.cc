#include "server/grpc/service.h"

#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "common/strings.h"
#include "pointcloud/geometry.h"
#include "pointcloud/levelling.h"
#include "pointcloud/packed.h"
#include "pointcloud/sensors.h"
#include "server/grpc/decode.h"
#include "server/grpc/ingest.h"
#include "server/grpc/snapshots.h"

namespace hitpr::server {

namespace {

using Clock = std::chrono::steady_clock;

grpc::StatusCode Code(absl::StatusCode c) {
  return static_cast<grpc::StatusCode>(static_cast<int>(c));
}

MapCore::Deadline DeadlineOf(const grpc::ServerContext* ctx) {
  const auto remaining = ctx->deadline() - std::chrono::system_clock::now();
  // No deadline set: gRPC reports the far future; cap it so arithmetic stays in range.
  const auto cap = std::chrono::hours(24);
  return Clock::now() +
         (remaining > cap ? cap : std::chrono::duration_cast<Clock::duration>(remaining));
}

absl::StatusOr<QueryFilter> FromProto(const v1::QueryFilter& f) {
  QueryFilter q;
  q.include_sessions.assign(f.include_sessions().begin(), f.include_sessions().end());
  q.exclude_sessions.assign(f.exclude_sessions().begin(), f.exclude_sessions().end());
  if (f.has_min_timestamp()) q.min_timestamp = f.min_timestamp();
  if (f.has_max_timestamp()) q.max_timestamp = f.max_timestamp();
  HITPR_RETURN_IF_ERROR(ValidateFilter(q));
  return q;
}

// `defaults`: the server's pipeline and index type, for a request that names neither.
absl::StatusOr<MapSettings> FromProto(const v1::MapSettings& s, const MapSettings& defaults) {
  MapSettings m;
  m.pipeline = defaults.pipeline;
  m.index_type = defaults.index_type;
  if (!s.pipeline().empty()) {
    HITPR_ASSIGN_OR_RETURN(m.pipeline, ParsePipeline(s.pipeline(), "settings.pipeline"));
  }
  if (!s.index_type().empty()) {
    HITPR_ASSIGN_OR_RETURN(m.index_type, ParseIndexType(s.index_type(), "settings.index_type"));
  }
  // The index checks each setting's range and names it; values beyond any range are refused
  // here with the value received (never a clamped value the client did not send).
  for (auto [name, value] : {std::pair<const char*, uint32_t>{"hnsw_m", s.hnsw_m()},
                             {"ivf_nlist", s.ivf_nlist()},
                             {"ivf_nprobe", s.ivf_nprobe()},
                             {"pca_dim", s.pca_dim()}}) {
    if (value > (1u << 20)) {
      return absl::InvalidArgumentError(
          absl::StrCat("settings.", name, " = ", value, "; expected at most ",
                       std::string(name) == "hnsw_m" ? "256" : "65536"));
    }
  }
  if (s.hnsw_m()) m.hnsw_m = static_cast<int>(s.hnsw_m());
  m.ivf_nlist = static_cast<int>(s.ivf_nlist());
  if (s.ivf_nprobe()) m.ivf_nprobe = static_cast<int>(s.ivf_nprobe());
  m.pca_dim = static_cast<int>(s.pca_dim());
  if (s.has_store_geometry()) m.store_geometry = s.store_geometry();
  if (s.has_store_source()) m.store_source = s.store_source();
  // The verification thresholds: 0 keeps the default; anything else must lie in (0, max].
  struct Threshold {
    const char* name;
    double value, max;
    const char* unit;      // after the value received
    const char* expected;  // the message's expectation
    double* out;
  };
  for (const Threshold& t : {Threshold{"verify_min_fitness", s.verify_min_fitness(), 1, "",
                                       "a share in (0, 1]", &m.verify_min_fitness},
                             Threshold{"verify_max_rmse", s.verify_max_rmse(), 10, " m",
                                       "(0, 10] m", &m.verify_max_rmse},
                             Threshold{"verify_max_ambiguity", s.verify_max_ambiguity(), 10, "",
                                       "(0, 10] (10 = off)", &m.verify_max_ambiguity},
                             Threshold{"verify_min_overlap", s.verify_min_overlap(), 1, "",
                                       "a share in (0, 1]", &m.verify_min_overlap}}) {
    if (t.value == 0) continue;
    if (!(t.value > 0 && t.value <= t.max)) {
      return absl::InvalidArgumentError(absl::StrCat("settings.", t.name, " = ", t.value, t.unit,
                                                     "; expected ", t.expected,
                                                     ", or 0 for the default"));
    }
    *t.out = t.value;
  }
  if (!s.sensor().empty()) {
    HITPR_ASSIGN_OR_RETURN(const pointcloud::SensorProfile* profile,
                           pointcloud::FindSensorProfile(s.sensor(), "settings.sensor"));
    m.sensor = profile->name;
    if (s.pipeline().empty()) {
      HITPR_ASSIGN_OR_RETURN(m.pipeline, ParsePipeline(profile->pipeline, "settings.sensor"));
    }
    if (!profile->level) m.verify_dof = 6;
  }
  if (s.verify_dof() != 0) {
    if (s.verify_dof() != 4 && s.verify_dof() != 6) {
      return absl::InvalidArgumentError(
          absl::StrCat("settings.verify_dof = ", s.verify_dof(),
                       "; expected 4 (a level sensor), 6 (tilted: scans levelled by their "
                       "ground plane), or 0 for the sensor profile's choice"));
    }
    m.verify_dof = static_cast<int>(s.verify_dof());
  }
  if (s.place_views() > static_cast<uint32_t>(MapSettings::kMaxPlaceViews)) {
    return absl::InvalidArgumentError(absl::StrCat("settings.place_views = ", s.place_views(),
                                                   "; expected 0 (none) to ",
                                                   MapSettings::kMaxPlaceViews));
  }
  m.place_views = static_cast<int>(s.place_views());
  return m;
}

void ToProto(const MapSettings& m, v1::MapSettings* s) {
  s->set_pipeline(PipelineName(m.pipeline));
  s->set_index_type(IndexTypeName(m.index_type));
  s->set_hnsw_m(m.hnsw_m);
  s->set_ivf_nlist(m.ivf_nlist);
  s->set_ivf_nprobe(m.ivf_nprobe);
  s->set_pca_dim(m.pca_dim);
  s->set_store_geometry(m.store_geometry);
  s->set_store_source(m.store_source);
  s->set_verify_min_fitness(m.verify_min_fitness);
  s->set_verify_max_rmse(m.verify_max_rmse);
  s->set_verify_max_ambiguity(m.verify_max_ambiguity);
  s->set_verify_min_overlap(m.verify_min_overlap);
  s->set_sensor(m.sensor);
  s->set_verify_dof(static_cast<uint32_t>(m.verify_dof));
  s->set_place_views(static_cast<uint32_t>(m.place_views));
}

void ToProto(const PoseData& p, v1::Pose* pose) {
  pose->mutable_position()->set_x(p.position[0]);
  pose->mutable_position()->set_y(p.position[1]);
  pose->mutable_position()->set_z(p.position[2]);
  pose->mutable_orientation()->set_w(p.orientation[0]);
  pose->mutable_orientation()->set_x(p.orientation[1]);
  pose->mutable_orientation()->set_y(p.orientation[2]);
  pose->mutable_orientation()->set_z(p.orientation[3]);
}

void ToProto(const PlaceRecord& p, v1::Place* out) {
  out->set_id(p.id);
  out->set_map(p.map);
  out->set_session(p.session);
  out->set_timestamp(p.timestamp);
  if (p.pose) ToProto(*p.pose, out->mutable_pose());
  for (const auto& [k, v] : p.attributes) (*out->mutable_attributes())[k] = v;
  out->set_model_version(p.model_version);
  out->set_idempotency_key(p.idempotency_key);
}

void ToProto(const MapInfo& m, const MapCore&, v1::MapInfo* out) {
  out->set_name(m.record.name);
  ToProto(m.record.settings, out->mutable_settings());
  out->set_num_places(m.num_places);
  // An unavailable map has no model here (empty, 0): `unavailable` says which it needs.
  out->set_model_version(m.model_version);
  out->set_descriptor_dim(m.descriptor_dim);
  out->set_created_at(m.record.created_at);
  out->set_model_points(m.model_points);
  out->set_unavailable(m.unavailable);
}

void MatchesToProto(const std::vector<Match>& matches, v1::QueryPlaceResponse* out) {
  for (const Match& m : matches) {
    auto* pm = out->add_matches();
    ToProto(m.place, pm->mutable_place());
    pm->set_distance(m.distance);
    pm->set_score(m.score);
    pm->set_verification(static_cast<v1::Match::Verification>(m.verification));
    pm->set_verified(m.verification == Verification::kVerified);
    if (m.verification == Verification::kVerified || m.verification == Verification::kRejected) {
      ToProto(m.relative_pose, pm->mutable_relative_pose());
      pm->set_fitness(static_cast<float>(m.fitness));
      pm->set_rmse(static_cast<float>(m.rmse));
      pm->set_ambiguity(static_cast<float>(m.ambiguity));
      pm->set_overlap(static_cast<float>(m.overlap));
    }
    pm->set_verification_reason(m.verification_reason);
  }
}

}  // namespace

grpc::Status ToGrpcStatus(const absl::Status& s) {
  if (s.ok()) return grpc::Status::OK;
  // Messages quote client strings escaped already; escaping the whole message again keeps it
  // valid UTF-8 on the wire whatever a lower layer put into it.
  return grpc::Status(Code(s.code()), Escaped(s.message()));
}

template <typename Fn>
grpc::Status MapService::Handle(const char* rpc, grpc::ServerContext* ctx,
                                const google::protobuf::Message* req, Fn fn, Responses responses) {
  const auto t0 = Clock::now();
  const std::string peer = ctx->peer();  // now: later (a cancelled stream) it reads "unknown"
  absl::Status s = Admit(rpc, ctx);
  if (s.ok() && req) s = CheckMessageSize(*req, max_message_bytes_);
  MapCore* core = core_.load();
  if (s.ok() && draining_.load()) s = absl::UnavailableError("server is draining");
  if (s.ok() && !core)
    s = absl::UnavailableError("server is starting (loading the model and indexes)");
  if (s.ok()) {
    try {
      s = fn(*core);
    } catch (const std::exception& e) {
      s = absl::InternalError(absl::StrCat("unexpected error: ", e.what()));
    }
  }
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  // Counted by the interceptor (server/grpc/interceptor.h) with the code the client sees.
  if (!s.ok()) {
    spdlog::warn("{} from {} failed in {:.1f} ms: {} {}", rpc, Escaped(peer), 1e3 * seconds,
                 absl::StatusCodeToString(s.code()), Escaped(s.message()));
    if (s.code() == absl::StatusCode::kResourceExhausted) {
      const std::string hint = std::to_string(std::max<int64_t>(1, RetryAfterMs(s)));
      ctx->AddTrailingMetadata("retry-after-ms", hint);
      if (responses == Responses::kOne) ctx->AddInitialMetadata("retry-after-ms", hint);
    }
  } else if (1e3 * seconds > slow_ms_) {
    spdlog::info("slow request: {} from {} took {:.1f} ms", rpc, Escaped(peer), 1e3 * seconds);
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
  return Handle("CreateMap", ctx, req, [&](MapCore& core) -> absl::Status {
    HITPR_RETURN_IF_ERROR(ValidateMapName(req->name()));
    HITPR_ASSIGN_OR_RETURN(MapSettings settings,
                           FromProto(req->settings(), core.default_map_settings()));
    auto info = core.CreateMap(req->name(), settings);
    if (!info.ok()) return info.status();
    ToProto(*info, core, resp->mutable_map());
    resp->set_change_sequence(info->sequence);
    return absl::OkStatus();
  });
}

grpc::Status MapService::ListMaps(grpc::ServerContext* ctx, const v1::ListMapsRequest* req,
                                  v1::ListMapsResponse* resp) {
  return Handle("ListMaps", ctx, nullptr, [&](MapCore& core) -> absl::Status {
    HITPR_RETURN_IF_ERROR(core.WaitForSequence(req->min_sequence(), DeadlineOf(ctx)));
    for (const MapInfo& m : core.ListMaps()) ToProto(m, core, resp->add_maps());
    return absl::OkStatus();
  });
}

grpc::Status MapService::DeleteMap(grpc::ServerContext* ctx, const v1::DeleteMapRequest* req,
                                   v1::DeleteMapResponse* resp) {
  return Handle("DeleteMap", ctx, req, [&](MapCore& core) -> absl::Status {
    uint64_t seq = 0;
    auto n = core.DeleteMap(req->name(), &seq);
    if (!n.ok()) return n.status();
    resp->set_places_deleted(*n);
    resp->set_change_sequence(seq);
    return absl::OkStatus();
  });
}

grpc::Status MapService::RebuildMap(grpc::ServerContext* ctx, const v1::RebuildMapRequest* req,
                                    v1::RebuildMapResponse* resp) {
  return Handle("RebuildMap", ctx, req, [&](MapCore& core) -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(uint64_t dropped,
                           core.RebuildMap(req->name(), req->drop_invalid(), req->retrain()));
    resp->set_places_dropped(dropped);
    for (const MapStats& m : core.Stats(/*fresh_usage=*/false).maps) {
      if (m.name != req->name()) continue;
      resp->set_num_places(m.places);
      resp->set_index_type(IndexTypeName(m.index_type));
      resp->set_index_trained_at(m.index_trained_at);
    }
    return absl::OkStatus();
  });
}

grpc::Status MapService::AddPlace(grpc::ServerContext* ctx, const v1::AddPlaceRequest* req,
                                  v1::AddPlaceResponse* resp) {
  return Handle("AddPlace", ctx, req, [&](MapCore& core) -> absl::Status {
    if (!req->has_place()) return absl::InvalidArgumentError("place: missing");
    auto place = PlaceFromProto(req->place(), core.limits());
    if (!place.ok()) return place.status();
    const uint64_t dropped = place->cloud ? place->cloud->points_dropped : 0;
    std::vector<PlaceInput> one;
    one.push_back(std::move(*place));
    uint64_t seq = 0;
    auto r = core.AddPlaces(req->map(), std::move(one), DeadlineOf(ctx), &seq);
    if (!r.ok()) return r.status();
    if (!(*r)[0].status.ok()) return (*r)[0].status;
    resp->set_id((*r)[0].id);
    resp->set_duplicate((*r)[0].duplicate);
    resp->set_change_sequence(seq);
    resp->set_points_dropped(dropped);
    return absl::OkStatus();
  });
}

grpc::Status MapService::IngestPlaces(
    grpc::ServerContext* ctx,
    grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>* stream) {
  return Handle(
      "IngestPlaces", ctx, nullptr,
      [&](MapCore& core) { return RunIngest(core, ctx, stream, max_message_bytes_); },
      Responses::kStream);
}

grpc::Status MapService::QueryPlace(grpc::ServerContext* ctx, const v1::QueryPlaceRequest* req,
                                    v1::QueryPlaceResponse* resp) {
  return Handle("QueryPlace", ctx, req, [&](MapCore& core) -> absl::Status {
    if (!req->has_cloud()) return absl::InvalidArgumentError("cloud: missing");
    HITPR_ASSIGN_OR_RETURN(QueryFilter filter, FromProto(req->filter()));
    HITPR_RETURN_IF_ERROR(core.WaitForSequence(req->min_sequence(), DeadlineOf(ctx)));
    auto cloud = DecodeCloud(req->cloud(), core.limits().max_points);
    if (!cloud.ok()) return cloud.status();
    resp->set_points_dropped(cloud->points_dropped);
    VerifyRequest verify;
    verify.enabled = req->verify();
    verify.k = static_cast<int64_t>(req->verify_k());  // 0: the map's default
    auto m = core.Query(req->map(), std::move(*cloud), req->k(), filter, DeadlineOf(ctx), verify);
    if (!m.ok()) return m.status();
    MatchesToProto(*m, resp);
    resp->set_model_version(core.MapModelVersion(req->map()).value_or(core.model_version()));
    return absl::OkStatus();
  });
}

grpc::Status MapService::QueryByDescriptor(grpc::ServerContext* ctx,
                                           const v1::QueryByDescriptorRequest* req,
                                           v1::QueryPlaceResponse* resp) {
  return Handle("QueryByDescriptor", ctx, req, [&](MapCore& core) -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(QueryFilter filter, FromProto(req->filter()));
    HITPR_RETURN_IF_ERROR(core.WaitForSequence(req->min_sequence(), DeadlineOf(ctx)));
    std::vector<float> d(req->descriptor_values().begin(), req->descriptor_values().end());
    auto m = core.QueryByDescriptor(req->map(), std::move(d), req->k(), filter);
    if (!m.ok()) return m.status();
    MatchesToProto(*m, resp);
    resp->set_model_version(core.MapModelVersion(req->map()).value_or(core.model_version()));
    return absl::OkStatus();
  });
}

grpc::Status MapService::ComputeDescriptor(grpc::ServerContext* ctx,
                                           const v1::ComputeDescriptorRequest* req,
                                           v1::ComputeDescriptorResponse* resp) {
  return Handle("ComputeDescriptor", ctx, req, [&](MapCore& core) -> absl::Status {
    if (!req->has_cloud()) return absl::InvalidArgumentError("cloud: missing");
    auto cloud = DecodeCloud(req->cloud(), core.limits().max_points);
    if (!cloud.ok()) return cloud.status();
    resp->set_points_dropped(cloud->points_dropped);
    auto d = core.ComputeDescriptor(req->map(), std::move(*cloud), DeadlineOf(ctx));
    if (!d.ok()) return d.status();
    resp->mutable_descriptor_values()->Add(d->begin(), d->end());
    resp->set_model_version(core.MapModelVersion(req->map()).value_or(core.model_version()));
    return absl::OkStatus();
  });
}

grpc::Status MapService::GetPlace(grpc::ServerContext* ctx, const v1::GetPlaceRequest* req,
                                  v1::GetPlaceResponse* resp) {
  return Handle("GetPlace", ctx, req, [&](MapCore& core) -> absl::Status {
    HITPR_RETURN_IF_ERROR(core.WaitForSequence(req->min_sequence(), DeadlineOf(ctx)));
    auto p =
        core.GetPlace(req->map(), req->id(), req->include_descriptor(), req->include_geometry());
    if (!p.ok()) return p.status();
    ToProto(*p, resp->mutable_place());
    resp->mutable_descriptor_values()->Add(p->descriptor.begin(), p->descriptor.end());
    if (!p->geometry.empty()) {
      pointcloud::Quaternion levelling;
      auto g = pointcloud::UnpackGeometry(p->geometry, absl::StrCat("place ", p->id, " geometry"),
                                          &levelling);
      // A levelled place's geometry is kept in its levelled frame; the client gets it back in
      // the sensor's own frame, like every other cloud of the API.
      if (g.ok() && levelling != pointcloud::kIdentityRotation)
        *g = pointcloud::Rotated(*g, pointcloud::Conjugate(levelling));
      if (!g.ok()) {
        spdlog::error("map {}: {}", Quoted(req->map()), std::string(g.status().message()));
        return absl::DataLossError(
            absl::StrCat("place ", p->id, ": its stored geometry is damaged"));
      }
      auto* out = resp->mutable_geometry();
      out->set_layout(v1::PointCloud::XYZ);
      out->set_raw(true);
      out->set_num_points(static_cast<uint32_t>(g->size()));
      out->set_data(reinterpret_cast<const char*>(g->xyz().data()),
                    g->xyz().size() * sizeof(float));
    }
    return absl::OkStatus();
  });
}

grpc::Status MapService::DeletePlaces(grpc::ServerContext* ctx, const v1::DeletePlacesRequest* req,
                                      v1::DeletePlacesResponse* resp) {
  return Handle("DeletePlaces", ctx, req, [&](MapCore& core) -> absl::Status {
    std::vector<uint64_t> ids(req->ids().begin(), req->ids().end());
    uint64_t seq = 0;
    auto n = core.DeletePlaces(req->map(), ids, req->session(), &seq);
    if (!n.ok()) return n.status();
    resp->set_deleted(*n);
    resp->set_change_sequence(seq);
    return absl::OkStatus();
  });
}

grpc::Status MapService::GetStats(grpc::ServerContext* ctx, const v1::GetStatsRequest*,
                                  v1::GetStatsResponse* resp) {
  return Handle("GetStats", ctx, nullptr, [&](MapCore& core) -> absl::Status {
    const CoreStats s = core.Stats(/*fresh_usage=*/true);
    for (const MapStats& ms : s.maps) {
      auto* m = resp->add_maps();
      m->set_name(ms.name);
      m->set_places(ms.places);
      m->set_index_type(IndexTypeName(ms.index_type));
      m->set_search(ms.search);
      m->set_index_size(ms.places);
      m->set_unavailable(ms.unavailable);
      m->set_stored_bytes(ms.stored_bytes);
      m->set_index_bytes(ms.index_bytes);
      m->set_index_trained_at(ms.index_trained_at);
    }
    resp->set_store_file_bytes(s.store_file_bytes);
    resp->set_store(StoreKindName(s.store));
    resp->set_applied_sequence(s.applied_sequence);
    resp->set_store_sequence(s.store_sequence);
    resp->set_store_free_bytes(s.store_free_bytes);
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
    resp->set_bev_pipeline(s.bev_pipeline);
    for (const std::string& v : s.model_versions) resp->add_model_versions(v);
    for (const CoreStats::Model& m : s.models) {
      auto* out = resp->add_models();
      out->set_version(m.version);
      out->set_id(m.id);
      out->set_config_json(m.config_json);
      out->set_descriptor_dim(static_cast<uint32_t>(m.descriptor_dim));
    }
    return absl::OkStatus();
  });
}

grpc::Status MapService::ExportPlaces(grpc::ServerContext* ctx, const v1::ExportPlacesRequest* req,
                                      grpc::ServerWriter<v1::ExportedPlace>* writer) {
  return Handle(
      "ExportPlaces", ctx, req,
      [&](MapCore& core) -> absl::Status {
        uint64_t after = req->after_id();
        for (;;) {
          HITPR_ASSIGN_OR_RETURN(auto page,
                                 core.ExportPlaces(req->map(), after, 256, req->include_geometry(),
                                                   req->include_source()));
          for (const PlaceRecord& p : page) {
            if (ctx->IsCancelled()) return absl::CancelledError("the client cancelled the export");
            v1::ExportedPlace out;
            ToProto(p, out.mutable_place());
            out.mutable_descriptor_values()->Add(p.descriptor.begin(), p.descriptor.end());
            if (!p.geometry.empty()) {
              // The export file carries the plain layout (HPG1 / HPG2), readable without zstd.
              auto plain =
                  pointcloud::PlainGeometry(p.geometry, absl::StrCat("place ", p.id, " geometry"));
              if (!plain.ok()) {
                spdlog::error("map {}: {}", Quoted(req->map()),
                              std::string(plain.status().message()));
                return absl::DataLossError(
                    absl::StrCat("place ", p.id, ": its stored geometry is damaged"));
              }
              out.set_geometry(std::move(*plain));
            }
            out.set_source(p.source);
            if (!writer->Write(out))
              return absl::CancelledError("the client went away during the export");
            after = p.id;
          }
          if (page.size() < 256) return absl::OkStatus();
        }
      },
      Responses::kStream);
}

grpc::Status MapService::CreateSnapshot(grpc::ServerContext* ctx,
                                        const v1::CreateSnapshotRequest* req,
                                        v1::CreateSnapshotResponse* resp) {
  return Handle("CreateSnapshot", ctx, req, [&](MapCore& core) -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(SnapshotInfo info, core.CreateSnapshot(req->map()));
    ToProto(info, resp->mutable_snapshot());
    return absl::OkStatus();
  });
}

grpc::Status MapService::ListSnapshots(grpc::ServerContext* ctx, const v1::ListSnapshotsRequest*,
                                       v1::ListSnapshotsResponse* resp) {
  return Handle("ListSnapshots", ctx, nullptr, [&](MapCore& core) -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(auto all, core.ListSnapshots());
    for (const SnapshotInfo& info : all) ToProto(info, resp->add_snapshots());
    return absl::OkStatus();
  });
}

grpc::Status MapService::DeleteSnapshot(grpc::ServerContext* ctx,
                                        const v1::DeleteSnapshotRequest* req,
                                        v1::DeleteSnapshotResponse*) {
  return Handle("DeleteSnapshot", ctx, req,
                [&](MapCore& core) { return core.DeleteSnapshot(req->id()); });
}

grpc::Status MapService::DownloadSnapshot(grpc::ServerContext* ctx,
                                          const v1::DownloadSnapshotRequest* req,
                                          grpc::ServerWriter<v1::SnapshotChunk>* writer) {
  return Handle(
      "DownloadSnapshot", ctx, req,
      [&](MapCore& core) { return RunDownload(core, ctx, *req, writer); }, Responses::kStream);
}

grpc::Status MapService::RestoreSnapshot(grpc::ServerContext* ctx,
                                         grpc::ServerReader<v1::RestoreSnapshotRequest>* reader,
                                         v1::RestoreSnapshotResponse* resp) {
  return Handle("RestoreSnapshot", ctx, nullptr, [&](MapCore& core) {
    return RunRestore(core, ctx, reader, resp, max_message_bytes_);
  });
}

namespace {
void ToProto(const JobInfo& j, v1::Job* out) {
  out->set_id(j.record.id);
  out->set_kind(JobKindName(j.record.kind));
  out->set_map(j.record.map);
  out->set_model_version(j.record.model_version);
  out->set_state(JobStateName(j.record.state));
  out->set_done(j.record.done);
  out->set_total(j.record.total);
  out->set_created_at(j.record.created_at);
  out->set_finished_at(j.record.finished_at);
  out->set_error(j.record.error);
  out->set_places_per_s(j.places_per_s);
  out->set_place_views(j.record.place_views);
}
}  // namespace

grpc::Status MapService::ReembedMap(grpc::ServerContext* ctx, const v1::ReembedMapRequest* req,
                                    v1::ReembedMapResponse* resp) {
  return Handle("ReembedMap", ctx, req, [&](MapCore& core) -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(
        JobInfo job,
        core.ReembedMap(
            req->map(), req->model_version(),
            req->has_place_views() ? std::optional<int64_t>(req->place_views()) : std::nullopt));
    ToProto(job, resp->mutable_job());
    return absl::OkStatus();
  });
}

grpc::Status MapService::GetJob(grpc::ServerContext* ctx, const v1::GetJobRequest* req,
                                v1::GetJobResponse* resp) {
  return Handle("GetJob", ctx, req, [&](MapCore& core) -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(JobInfo job, core.GetJob(req->id()));
    ToProto(job, resp->mutable_job());
    return absl::OkStatus();
  });
}

grpc::Status MapService::ListJobs(grpc::ServerContext* ctx, const v1::ListJobsRequest*,
                                  v1::ListJobsResponse* resp) {
  return Handle("ListJobs", ctx, nullptr, [&](MapCore& core) -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(auto jobs, core.ListJobs());
    for (const JobInfo& j : jobs) ToProto(j, resp->add_jobs());
    return absl::OkStatus();
  });
}

}  // namespace hitpr::server
