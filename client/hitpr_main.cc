// hitpr: the command line of the hitpr map server.
//   hitpr [--server HOST:PORT] <ingest|query|maps|stats|delete|health|bench|demo|snapshot|map|job>
//   ...
// Exit status 0 only on success; errors go to stderr with the server's message.

#include <unistd.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <random>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/time.h"
#include "client/cli_bag.h"
#include "client/cli_common.h"
#include "client/cli_demo.h"
#include "client/cli_job.h"
#include "client/cli_map_io.h"
#include "client/cli_snapshot.h"
#include "client/map_client.h"
#include "client/places.h"
#include "client/wire.h"
#include "pointcloud/dataset.h"
#include "pointcloud/levelling.h"
#include "pointcloud/synthetic.h"

namespace hitpr::client {
namespace {

// One options struct per subcommand, filled by its CLI11 options in main.
struct IngestArgs {
  std::string map, session, format = "files", path, pipeline, sensor;
  int limit = 0;
  BagArgs bag;
};
struct QueryArgs {
  std::string map, format = "auto";
  int k = 5, limit = 0;
  BagArgs bag;
  bool json = false, verify = false;
  int verify_k = 0;  // 0: the map's default
  std::vector<std::string> files;
};
struct DeleteArgs {
  std::string map, session;
  std::vector<uint64_t> ids;
  bool whole_map = false;
};
struct BenchArgs {
  std::string map = "bench", format, path;
  int concurrency = 4;
  double duration = 10, rate = 0, ingest_share = 0;
  bool verify = false;
};

int Ingest(MapClient& client, const IngestArgs& a) {
  if (a.format == "rosbag" || a.format == "rosbag2") {
    return IngestBag(client,
                     {a.map, a.session, a.format, a.path, a.pipeline, a.sensor, a.limit, a.bag});
  }
  const std::string& map = a.map;
  const std::string& path = a.path;
  const std::string format = a.format == "auto" ? "files" : a.format;
  const int limit = a.limit;
  std::string session = a.session;
  auto f = pointcloud::ParseDatasetFormat(format);
  if (!f.ok()) return Fail(f.status());
  auto dataset = pointcloud::OpenDataset(*f, path);
  if (!dataset.ok()) return Fail(dataset.status());
  for (const auto& w : dataset->warnings) std::fprintf(stderr, "warning: %s\n", w.c_str());
  if (session.empty()) session = std::filesystem::path(path).filename().string();
  const std::string pipeline = !a.pipeline.empty() ? a.pipeline
                               : a.sensor.empty()  ? PipelineForFormat(*f, ModelBevPipeline(client))
                                                   : "";
  auto info = EnsureMap(client, map, pipeline, a.sensor);
  if (!info.ok()) return Fail(info.status());
  if (!a.sensor.empty() && info->settings().sensor() != a.sensor) {
    return Fail(absl::FailedPreconditionError(
        absl::StrCat("map '", map, "' exists with sensor profile '", info->settings().sensor(),
                     "'; --sensor ", a.sensor, " applies to a map this creates")));
  }
  if (!a.pipeline.empty() && info->settings().pipeline() != a.pipeline) {
    return Fail(absl::FailedPreconditionError(
        absl::StrCat("map '", map, "' exists with pipeline ", info->settings().pipeline(),
                     "; --pipeline ", a.pipeline, " applies to a map this creates")));
  }
  const int model_points = info->model_points() ? static_cast<int>(info->model_points()) : 4096;
  std::size_t n = dataset->frames.size();
  if (limit > 0) n = std::min<std::size_t>(n, limit);
  Progress progress("ingest " + map, n);
  std::size_t next = 0, acked = 0;
  uint64_t read_errors = 0;
  std::vector<std::string> read_failures;
  const auto t0 = Clock::now();
  auto source = [&]() -> std::optional<v1::PlaceInput> {
    while (next < n) {
      const auto& frame = dataset->frames[next++];
      auto place =
          PlaceFromFrame(*dataset, frame, session, model_points, info->settings().pipeline());
      if (place.ok()) return std::move(*place);
      ++read_errors;
      if (read_failures.size() < 20) read_failures.push_back(std::string(place.status().message()));
    }
    return std::nullopt;
  };
  auto summary = client.Ingest(
      map, source, [&](const v1::IngestAck&) { progress.Update(++acked + read_errors); });
  if (!summary.ok()) return Fail(summary.status());
  progress.Update(n);
  const double s = std::chrono::duration<double>(Clock::now() - t0).count();
  std::printf(
      "ingest %s into '%s' (session %s): %llu added, %llu already there (skipped), %llu failed"
      ", in %.1f s (%.1f places/s)\n",
      path.c_str(), map.c_str(), session.c_str(), static_cast<unsigned long long>(summary->added),
      static_cast<unsigned long long>(summary->duplicates),
      static_cast<unsigned long long>(summary->failed + read_errors), s, n / std::max(s, 1e-9));
  for (const auto& r : read_failures) std::printf("  failed (read): %s\n", r.c_str());
  for (const auto& r : summary->failures) std::printf("  failed (server): %s\n", r.c_str());
  return summary->failed + read_errors == 0 ? 0 : 1;
}

// Queries one cloud and prints its matches under `label` (a file, or a bag's cloud key).
int QueryOne(MapClient& client, const QueryArgs& a, const std::string& label,
             v1::PointCloud cloud) {
  const bool json = a.json, verify = a.verify;
  v1::QueryPlaceRequest req;
  req.set_map(a.map);
  req.set_k(static_cast<uint32_t>(a.k));
  req.set_verify(verify);
  req.set_verify_k(static_cast<uint32_t>(a.verify_k));
  *req.mutable_cloud() = std::move(cloud);
  auto resp = client.QueryPlace(req);
  if (!resp.ok()) return Fail(resp.status());
  const std::string& file = label;
  if (json) {
    // One object per query file: {"file", "matches": [...]}, keys in this order.
    using Json = nlohmann::ordered_json;
    const auto xyz = [](const v1::Position& v) { return Json::array({v.x(), v.y(), v.z()}); };
    const auto wxyz = [](const v1::Orientation& q) {
      return Json::array({q.w(), q.x(), q.y(), q.z()});
    };
    Json matches = Json::array();
    for (const auto& m : resp->matches()) {
      Json j = {{"place_id", m.place().id()},
                {"distance", m.distance()},
                {"score", m.score()},
                {"session", m.place().session()},
                {"timestamp", m.place().timestamp()},
                {"position", xyz(m.place().pose().position())},
                {"orientation", wxyz(m.place().pose().orientation())}};
      if (verify) {
        j["verification"] = Verdict(m);
        j["verified"] = m.verified();
        j["fitness"] = m.fitness();
        j["rmse"] = m.rmse();
        j["ambiguity"] = m.ambiguity();
        j["overlap"] = m.overlap();
        if (!m.verification_reason().empty()) j["reason"] = m.verification_reason();
        if (m.has_relative_pose()) {
          j["relative_pose"] = {{"position", xyz(m.relative_pose().position())},
                                {"orientation", wxyz(m.relative_pose().orientation())}};
        }
      }
      matches.push_back(std::move(j));
    }
    const Json line = {{"file", file}, {"matches", std::move(matches)}};
    std::printf("%s\n", line.dump(-1, ' ', false, Json::error_handler_t::replace).c_str());
  } else {
    std::printf("%s\n  %-4s %-10s %-9s %-9s %-16s %-12s %s\n", file.c_str(), "rank", "place",
                "distance", "score", "session", "timestamp", "position");
    for (int i = 0; i < resp->matches_size(); ++i) {
      const auto& m = resp->matches(i);
      const auto& pos = m.place().pose().position();
      std::printf("  %-4d %-10llu %-9.4f %-9.4f %-16s %-12.3f (%.1f, %.1f, %.1f)\n", i + 1,
                  static_cast<unsigned long long>(m.place().id()), m.distance(), m.score(),
                  m.place().session().c_str(), m.place().timestamp(), pos.x(), pos.y(), pos.z());
      if (verify) {
        const auto& r = m.relative_pose();
        if (m.has_relative_pose()) {
          // A 6-degree map's pose carries roll and pitch too (docs/sensors.md).
          const auto& q = r.orientation();
          const auto rpy = pointcloud::RollPitchYaw({q.w(), q.x(), q.y(), q.z()});
          const double roll = rpy[0] * 180 / M_PI, pitch = rpy[1] * 180 / M_PI;
          const std::string tilt = std::fabs(roll) >= 0.05 || std::fabs(pitch) >= 0.05
                                       ? absl::StrFormat(", roll %.1f pitch %.1f deg", roll, pitch)
                                       : std::string();
          std::printf(
              "       %-11s fitness %.3f rmse %.3f m ambiguity %.2f overlap %.2f  relative pose "
              "x %.2f y %.2f z %.2f m, yaw %.1f deg%s\n",
              Verdict(m), m.fitness(), m.rmse(), m.ambiguity(), m.overlap(), r.position().x(),
              r.position().y(), r.position().z(), rpy[2] * 180 / M_PI, tilt.c_str());
        } else {
          std::printf("       %s\n", Verdict(m));
        }
        if (!m.verification_reason().empty())
          std::printf("       (%s)\n", m.verification_reason().c_str());
      }
    }
  }
  return 0;
}

int Query(MapClient& client, const QueryArgs& a) {
  const std::string& map = a.map;
  const std::string& format = a.format;
  auto maps = client.ListMaps();
  if (!maps.ok()) return Fail(maps.status());
  int model_points = 4096;
  bool found = false;
  std::string pipeline;
  for (const auto& m : maps->maps())
    if (m.name() == map) {
      found = true;
      if (m.model_points()) model_points = static_cast<int>(m.model_points());
      pipeline = m.settings().pipeline();
    }
  if (!found) return Fail(absl::NotFoundError(absl::StrCat("map '", map, "' does not exist")));
  if (a.format == "rosbag" || a.format == "rosbag2") {
    return QueryBag(a.bag, a.format, a.files, a.limit,
                    [&](const std::string& label, v1::PointCloud cloud) {
                      return QueryOne(client, a, label, std::move(cloud));
                    });
  }
  int rc = 0;
  for (const std::string& file : a.files) {
    auto cloud = QueryCloudFromFile(file, format, model_points, pipeline);
    if (!cloud.ok()) {
      rc = Fail(cloud.status());
      continue;
    }
    if (int r = QueryOne(client, a, file, std::move(*cloud)); r != 0) rc = r;
  }
  return rc;
}

int Maps(MapClient& client) {
  auto maps = client.ListMaps();
  if (!maps.ok()) return Fail(maps.status());
  std::printf("%-24s %10s %-9s %-6s %5s %s\n", "map", "places", "pipeline", "index", "views",
              "model");
  for (const auto& m : maps->maps()) {
    std::printf("%-24s %10llu %-9s %-6s %5u %s\n", m.name().c_str(),
                static_cast<unsigned long long>(m.num_places()), m.settings().pipeline().c_str(),
                m.settings().index_type().c_str(), m.settings().place_views(),
                m.model_version().c_str());
  }
  return 0;
}

int Stats(MapClient& client, bool json) {
  auto s = client.GetStats();
  if (!s.ok()) return Fail(s.status());
  if (json) {
    nlohmann::json maps = nlohmann::json::array();
    for (const auto& m : s->maps()) {
      maps.push_back({{"name", m.name()},
                      {"places", m.places()},
                      {"index_type", m.index_type()},
                      {"search", m.search()},
                      {"stored_bytes", m.stored_bytes()},
                      {"index_bytes", m.index_bytes()},
                      {"index_trained_at", m.index_trained_at()},
                      {"unavailable", m.unavailable()}});
    }
    nlohmann::json models = nlohmann::json::array();
    for (const auto& m : s->models()) {
      // The configuration as an object (it is JSON), not as a string inside the JSON.
      nlohmann::json config = nlohmann::json::parse(m.config_json(), nullptr, false);
      models.push_back(
          {{"version", m.version()},
           {"id", m.id()},
           {"config", config.is_discarded() ? nlohmann::json(m.config_json()) : config},
           {"descriptor_dim", m.descriptor_dim()}});
    }
    const nlohmann::json out = {
        {"maps", maps},
        {"models", models},
        {"model_version", s->model_version()},
        {"model_versions",
         std::vector<std::string>(s->model_versions().begin(), s->model_versions().end())},
        {"device", s->device()},
        {"queue_depth", s->queue_depth()},
        {"queue_capacity", s->queue_capacity()},
        {"batches", s->batches()},
        {"descriptors_computed", s->descriptors_computed()},
        {"batch_size_histogram",
         std::vector<uint64_t>(s->batch_size_histogram().begin(), s->batch_size_histogram().end())},
        {"rejected_queue_full", s->rejected_queue_full()},
        {"rejected_deadline", s->rejected_deadline()},
        {"mean_batch_ms", s->mean_batch_ms()},
        {"uptime_s", s->uptime_s()},
        {"store_file_bytes", s->store_file_bytes()},
        {"store_free_bytes", s->store_free_bytes()},
        {"store", s->store()},
        {"applied_sequence", s->applied_sequence()},
        {"store_sequence", s->store_sequence()},
    };
    std::printf("%s\n", out.dump().c_str());
    return 0;
  }
  for (int i = 0; i < s->models_size(); ++i) {
    const auto& m = s->models(i);
    if (i == 0) {
      std::printf("model %s (%s) on %s, up %.0f s\n", m.id().c_str(), m.version().c_str(),
                  s->device().c_str(), s->uptime_s());
    } else {
      std::printf("also loaded: model %s (%s)\n", m.id().c_str(), m.version().c_str());
    }
  }
  std::printf(
      "queue %llu/%llu, %llu batches, %llu descriptors, mean %.1f ms per batch, rejected: "
      "%llu queue full, %llu deadline\n",
      static_cast<unsigned long long>(s->queue_depth()),
      static_cast<unsigned long long>(s->queue_capacity()),
      static_cast<unsigned long long>(s->batches()),
      static_cast<unsigned long long>(s->descriptors_computed()), s->mean_batch_ms(),
      static_cast<unsigned long long>(s->rejected_queue_full()),
      static_cast<unsigned long long>(s->rejected_deadline()));
  for (const auto& m : s->maps()) {
    std::string trained;
    if (m.index_trained_at() > 0) {
      trained = absl::StrCat(
          ", trained ",
          absl::FormatTime("%Y-%m-%d %H:%M:%S UTC",
                           absl::FromUnixSeconds(static_cast<int64_t>(m.index_trained_at())),
                           absl::UTCTimeZone()));
    }
    std::printf("  %-24s %10llu places (%s, searched %s%s, index %.1f MiB, %.1f MiB stored)%s%s\n",
                m.name().c_str(), static_cast<unsigned long long>(m.places()),
                m.index_type().c_str(), m.search().c_str(), trained.c_str(),
                m.index_bytes() / 1048576.0, m.stored_bytes() / 1048576.0,
                m.unavailable().empty() ? "" : " UNAVAILABLE: ", m.unavailable().c_str());
  }
  if (s->store() == "postgres") {
    // A replica: how far it has followed the store's change feed.
    std::printf("store postgres: database %.1f MiB; change %llu applied of %llu (lag %llu)\n",
                s->store_file_bytes() / 1048576.0,
                static_cast<unsigned long long>(s->applied_sequence()),
                static_cast<unsigned long long>(s->store_sequence()),
                static_cast<unsigned long long>(s->store_sequence() > s->applied_sequence()
                                                    ? s->store_sequence() - s->applied_sequence()
                                                    : 0));
  } else {
    std::printf("store file %.1f MiB (%.1f MiB free pages)\n", s->store_file_bytes() / 1048576.0,
                s->store_free_bytes() / 1048576.0);
  }
  return 0;
}

int Delete(MapClient& client, const DeleteArgs& a) {
  const std::string& map = a.map;
  const std::string& session = a.session;
  const std::vector<uint64_t>& ids = a.ids;
  if (a.whole_map) {
    auto n = client.DeleteMap(map);
    if (!n.ok()) return Fail(n.status());
    std::printf("deleted map '%s' and its %llu places\n", map.c_str(),
                static_cast<unsigned long long>(*n));
    return 0;
  }
  if (ids.empty() && session.empty()) {
    return Fail(absl::InvalidArgumentError("delete: give --ids, --session or --map-itself"));
  }
  v1::DeletePlacesRequest req;
  req.set_map(map);
  for (uint64_t id : ids) req.add_ids(id);
  req.set_session(session);
  auto n = client.DeletePlaces(req);
  if (!n.ok()) return Fail(n.status());
  std::printf("deleted %llu places from '%s'\n", static_cast<unsigned long long>(*n), map.c_str());
  return 0;
}

// Load generator: closed loop (rate 0) or a fixed total rate, for a bounded duration.
int Bench(MapClient& client, const BenchArgs& a) {
  const std::string map = a.map.empty() ? "bench" : a.map;
  const std::string& format = a.format;
  const std::string& path = a.path;
  const int concurrency = a.concurrency;
  const double duration = a.duration, rate = a.rate, ingest_share = a.ingest_share;
  const bool verify = a.verify;
  auto f = pointcloud::ParseDatasetFormat(format);
  if (!f.ok()) return Fail(f.status());
  auto dataset = pointcloud::OpenDataset(*f, path);
  if (!dataset.ok()) return Fail(dataset.status());
  auto info = EnsureMap(client, map, PipelineForFormat(*f, ModelBevPipeline(client)));
  if (!info.ok()) return Fail(info.status());
  const int model_points = info->model_points() ? static_cast<int>(info->model_points()) : 4096;
  // Payloads read once, up front (at most 64 frames), so the bench measures the server.
  std::vector<v1::PlaceInput> payloads;
  for (std::size_t i = 0; i < dataset->frames.size() && payloads.size() < 64; ++i) {
    auto p = PlaceFromFrame(*dataset, dataset->frames[i], "bench", model_points,
                            info->settings().pipeline());
    if (p.ok()) payloads.push_back(std::move(*p));
  }
  if (payloads.empty()) return Fail(absl::InvalidArgumentError("bench: no readable frame"));
  std::mutex mu;
  std::vector<double> latencies;
  std::map<std::string, uint64_t> codes;
  std::atomic<uint64_t> issued{0};
  const auto t0 = Clock::now();
  const auto end =
      t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(duration));
  const uint64_t run_id =
      static_cast<uint64_t>(std::chrono::system_clock::now().time_since_epoch().count());
  std::vector<std::thread> workers;
  for (int w = 0; w < concurrency; ++w) {
    workers.emplace_back([&, w] {
      std::mt19937_64 rng(w + 1);
      std::uniform_real_distribution<double> u(0, 1);
      for (;;) {
        const uint64_t i = issued++;
        if (rate > 0) {
          const auto due = t0 + std::chrono::duration_cast<Clock::duration>(
                                    std::chrono::duration<double>(i / rate));
          if (due >= end) break;
          std::this_thread::sleep_until(due);
        } else if (Clock::now() >= end) {
          break;
        }
        const v1::PlaceInput& p = payloads[i % payloads.size()];
        const auto s0 = Clock::now();
        absl::Status st;
        if (u(rng) < ingest_share) {
          v1::PlaceInput place = p;
          place.set_idempotency_key(absl::StrCat("bench-", run_id, "-", i));
          st = client.AddPlace(map, place).status();
        } else {
          v1::QueryPlaceRequest req;
          req.set_map(map);
          req.set_k(5);
          req.set_verify(verify);
          *req.mutable_cloud() = p.cloud();
          st = client.QueryPlace(req).status();
        }
        const double ms = std::chrono::duration<double, std::milli>(Clock::now() - s0).count();
        std::lock_guard<std::mutex> lock(mu);
        ++codes[absl::StatusCodeToString(st.code())];
        if (st.ok()) latencies.push_back(ms);
      }
    });
  }
  for (auto& t : workers) t.join();
  const double el = std::chrono::duration<double>(Clock::now() - t0).count();
  std::sort(latencies.begin(), latencies.end());
  auto pct = [&](double q) {
    return latencies.empty() ? 0.0
                             : latencies[std::min(latencies.size() - 1,
                                                  static_cast<std::size_t>(q * latencies.size()))];
  };
  uint64_t total = 0;
  for (const auto& [c, n] : codes) total += n;
  std::printf("bench '%s': %d workers, %.1f s, %s, ingest share %.2f%s\n", map.c_str(), concurrency,
              el, rate > 0 ? absl::StrFormat("target %.1f req/s", rate).c_str() : "closed loop",
              ingest_share, verify ? ", queries verified" : "");
  std::printf("  %llu requests, %.2f req/s, %.2f ok/s\n", static_cast<unsigned long long>(total),
              total / el, latencies.size() / el);
  std::printf(
      "  latency of successful requests: p50 %.1f ms, p90 %.1f ms, p99 %.1f ms, max %.1f ms\n",
      pct(0.5), pct(0.9), pct(0.99), latencies.empty() ? 0.0 : latencies.back());
  for (const auto& [c, n] : codes)
    std::printf("  %-20s %llu\n", c.c_str(), static_cast<unsigned long long>(n));
  return 0;
}

}  // namespace
}  // namespace hitpr::client

int main(int argc, char** argv) {
  using namespace hitpr::client;
  CLI::App app{"hitpr: the command line of the hitpr LiDAR place-recognition map server"};
  app.require_subcommand(1);
  MapClientOptions options;
  const char* env = std::getenv("HITPR_SERVER");
  if (env && *env) options.target = env;
  app.add_option("--server", options.target,
                 "HOST:PORT of hitpr-server, or several comma-separated replicas (failover) [env "
                 "HITPR_SERVER]")
      ->capture_default_str();
  app.add_option("--deadline-ms", options.deadline_ms, "per-call deadline, retries included")
      ->capture_default_str();
  app.add_flag("--tls", options.tls, "connect with TLS (system roots unless --tls-ca)");
  app.add_option(
      "--tls-ca", options.tls_ca,
      "PEM CA bundle that signed the server certificate (implies --tls) [env HITPR_TLS_CA]");
  app.add_option("--tls-cert", options.tls_cert,
                 "PEM client certificate (mutual TLS) [env HITPR_CLIENT_TLS_CERT]");
  app.add_option("--tls-key", options.tls_key, "PEM key of --tls-cert [env HITPR_CLIENT_TLS_KEY]");
  app.add_option("--tls-server-name", options.tls_server_name,
                 "name to verify in the server certificate [env HITPR_TLS_SERVER_NAME]");
  std::string token_file;
  app.add_option("--token-file", token_file,
                 "file holding the bearer token [env HITPR_TOKEN: the token]");
  if (const char* t = std::getenv("HITPR_TOKEN"); t && *t) options.token = t;
  // For container health checks and jobs: TLS settings from the environment too.
  for (auto [name, field] : std::initializer_list<std::pair<const char*, std::string*>>{
           {"HITPR_TLS_CA", &options.tls_ca},
           {"HITPR_CLIENT_TLS_CERT", &options.tls_cert},
           {"HITPR_CLIENT_TLS_KEY", &options.tls_key},
           {"HITPR_TLS_SERVER_NAME", &options.tls_server_name}}) {
    if (const char* v = std::getenv(name); v && *v) *field = v;
  }

  IngestArgs ingest_args;
  auto* ingest = app.add_subcommand("ingest", "Stream a submap database into a map (resumable)");
  ingest
      ->add_option("--map", ingest_args.map, "map name (created with default settings if missing)")
      ->required();
  ingest->add_option("--session", ingest_args.session, "session name (default: the folder name)");
  ingest->add_option("--format", ingest_args.format, "pnv|kitti|kitti-bev|files|rosbag|rosbag2")
      ->required();
  ingest->add_option("--limit", ingest_args.limit, "at most this many frames (0 = all)");
  AddBagOptions(ingest, &ingest_args.bag);
  ingest->add_option("--sensor", ingest_args.sensor,
                     "sensor profile of a map this creates (hitpr map sensors): sets its "
                     "pipeline and refuses scans too sparse to be places");
  ingest->add_option("--pipeline", ingest_args.pipeline,
                     "pipeline of a map this creates: pnv|bev|bev-disc (default: the one the "
                     "server's model was made for; pnv for pnv submaps)");
  ingest
      ->add_option("path", ingest_args.path,
                   "dataset folder; a ROS 1 .bag; a ROS 2 .mcap or .db3 file or bag directory")
      ->required();

  QueryArgs query_args;
  auto* query = app.add_subcommand("query", "Top-k matches of query clouds");
  query->add_option("--map", query_args.map, "map name")->required();
  query->add_option("--k", query_args.k, "matches per query")->capture_default_str();
  query->add_option("--format", query_args.format, "auto|kitti|pnv|pcd|kitti-bev|rosbag|rosbag2")
      ->capture_default_str();
  query->add_option("--limit", query_args.limit,
                    "rosbag/rosbag2: at most this many clouds per bag (0 = all)");
  AddBagOptions(query, &query_args.bag);
  query->add_flag("--json", query_args.json, "one JSON object per line and query file");
  query->add_flag("--verify", query_args.verify,
                  "register the top candidates against their stored geometry: each match gains "
                  "its relative pose, fitness, rmse and verdict, verified ones first");
  query
      ->add_option("--verify-k", query_args.verify_k,
                   "candidates verified (1..50; default: the map's, 10 or its sensor profile's)")
      ->check(CLI::Range(0, 50));
  query->add_option("files", query_args.files, "query clouds (or bags)")->required();

  auto* maps = app.add_subcommand("maps", "List maps");
  bool stats_json = false;
  auto* stats = app.add_subcommand("stats", "Server statistics");
  stats->add_flag("--json", stats_json, "as one JSON object");

  DeleteArgs delete_args;
  auto* del = app.add_subcommand("delete", "Delete places (by ids or session) or a whole map");
  del->add_option("--map", delete_args.map, "map name")->required();
  del->add_option("--ids", delete_args.ids, "place ids")->delimiter(',');
  del->add_option("--session", delete_args.session, "every place of this session");
  del->add_flag("--map-itself", delete_args.whole_map, "delete the map and all its places");

  auto* health = app.add_subcommand("health", "Exit 0 only when the server is SERVING");
  double health_wait = 0;
  health
      ->add_option("--wait", health_wait,
                   "seconds to wait for SERVING (a server that is starting or loading its "
                   "model), polling every 0.2 s; 0 = ask once")
      ->check(CLI::Range(0.0, 3600.0));

  BenchArgs bench_args;
  auto* bench = app.add_subcommand("bench", "Load generator (stops by itself)");
  bench->add_option("--map", bench_args.map, "map name")->capture_default_str();
  bench->add_option("--concurrency", bench_args.concurrency)->capture_default_str();
  bench->add_option("--duration", bench_args.duration, "seconds")->capture_default_str();
  bench->add_option("--rate", bench_args.rate, "total requests/s (0 = closed loop)")
      ->capture_default_str();
  bench
      ->add_option("--ingest-share", bench_args.ingest_share,
                   "share of AddPlace requests (rest: QueryPlace)")
      ->capture_default_str();
  bench->add_option("--format", bench_args.format, "pnv|kitti|kitti-bev|files")->required();
  bench->add_flag("--verify", bench_args.verify, "queries ask for verification (verify_k 10)");
  bench->add_option("path", bench_args.path, "dataset folder with the payload clouds")->required();

  DemoArgs demo_args;
  auto* demo = AddDemoCommand(app, demo_args);

  SnapshotArgs snapshot_args;
  auto* snapshot = AddSnapshotCommands(app, snapshot_args);
  MapIoArgs map_io_args;
  auto* map_io = AddMapIoCommands(app, map_io_args);
  JobArgs job_args;
  auto* job = AddJobCommands(app, *map_io, job_args);

  CLI11_PARSE(app, argc, argv);
  if (!token_file.empty()) {
    std::ifstream in(token_file);
    std::string token;
    if (!in || !(in >> token)) {
      std::cerr << "hitpr: --token-file " << token_file << ": cannot read a token from it\n";
      return 2;
    }
    options.token = token;
  }
  auto client = MapClient::Create(options);
  if (!client.ok()) {
    std::cerr << "hitpr: " << client.status().message() << "\n";
    return 2;
  }
  MapClient& c = **client;
  if (*ingest) return Ingest(c, ingest_args);
  if (*query) return Query(c, query_args);
  if (*maps) return Maps(c);
  if (*stats) return Stats(c, stats_json);
  if (*del) return Delete(c, delete_args);
  if (*health) {
    auto s = c.Health();
    const auto until = Clock::now() + std::chrono::duration<double>(health_wait);
    while (!s.ok() && Clock::now() < until) {
      std::this_thread::sleep_for(std::chrono::milliseconds(200));
      s = c.Health();
    }
    if (!s.ok()) {
      std::cerr << "hitpr: " << s.message() << "\n";
      return 1;
    }
    std::printf("SERVING\n");
    return 0;
  }
  if (*bench) return Bench(c, bench_args);
  if (*demo) return RunDemo(c, demo_args);
  if (*snapshot) return RunSnapshot(c, snapshot_args);
  if (*job || *job_args.reembed) return RunJob(c, job_args);
  if (*map_io) return RunMapIo(c, map_io_args);
  return 2;
}
