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
#include "client/cli_common.h"
#include "client/cli_job.h"
#include "client/cli_map_io.h"
#include "client/cli_snapshot.h"
#include "client/map_client.h"
#include "client/places.h"
#include "client/wire.h"
#include "pointcloud/dataset.h"
#include "pointcloud/synthetic.h"

namespace hitpr::client {
namespace {

// The pipeline the server's model takes BEV-style input in ("bev" from a server that does
// not say).
std::string ModelBevPipeline(MapClient& client) {
  auto stats = client.GetStats();
  return stats.ok() && !stats->bev_pipeline().empty() ? stats->bev_pipeline() : "bev";
}

absl::StatusOr<v1::MapInfo> EnsureMap(MapClient& client, const std::string& map,
                                      const std::string& pipeline) {
  v1::MapSettings settings;
  settings.set_pipeline(pipeline);
  auto created = client.CreateMap(map, settings);
  if (created.ok()) {
    std::fprintf(stderr, "created map '%s' (pipeline %s)\n", map.c_str(), pipeline.c_str());
    return created;
  }
  if (created.status().code() != absl::StatusCode::kAlreadyExists) return created.status();
  auto maps = client.ListMaps();
  if (!maps.ok()) return maps.status();
  for (const auto& m : maps->maps())
    if (m.name() == map) return m;
  return absl::NotFoundError(absl::StrCat("map '", map, "' vanished"));
}

int Ingest(MapClient& client, const std::string& map, std::string session,
           const std::string& format, const std::string& path, int limit) {
  auto f = pointcloud::ParseDatasetFormat(format);
  if (!f.ok()) return Fail(f.status());
  auto dataset = pointcloud::OpenDataset(*f, path);
  if (!dataset.ok()) return Fail(dataset.status());
  for (const auto& w : dataset->warnings) std::fprintf(stderr, "warning: %s\n", w.c_str());
  if (session.empty()) session = std::filesystem::path(path).filename().string();
  auto info = EnsureMap(client, map, PipelineForFormat(*f, ModelBevPipeline(client)));
  if (!info.ok()) return Fail(info.status());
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

// A match's verification as the CLI prints it.
const char* Verdict(const v1::Match& m) {
  switch (m.verification()) {
    case v1::Match::VERIFICATION_VERIFIED:
      return "verified";
    case v1::Match::VERIFICATION_REJECTED:
      return "rejected";
    case v1::Match::VERIFICATION_NOT_VERIFIABLE:
      return "no-geometry";
    case v1::Match::VERIFICATION_NOT_CHECKED:
      return "not-checked";
    default:
      return "-";
  }
}

// The heading (radians) of a unit quaternion (w, x, y, z).
double YawOfQuaternion(double w, double x, double y, double z) {
  return std::atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
}

double YawDegrees(const v1::Orientation& q) {
  return YawOfQuaternion(q.w(), q.x(), q.y(), q.z()) * 180 / M_PI;
}

int Query(MapClient& client, const std::string& map, int k, const std::string& format, bool json,
          const std::vector<std::string>& files, bool verify, int verify_k) {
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
  int rc = 0;
  for (const std::string& file : files) {
    auto cloud = QueryCloudFromFile(file, format, model_points, pipeline);
    if (!cloud.ok()) {
      rc = Fail(cloud.status());
      continue;
    }
    v1::QueryPlaceRequest req;
    req.set_map(map);
    req.set_k(static_cast<uint32_t>(k));
    req.set_verify(verify);
    req.set_verify_k(static_cast<uint32_t>(verify_k));
    *req.mutable_cloud() = std::move(*cloud);
    auto resp = client.QueryPlace(req);
    if (!resp.ok()) {
      rc = Fail(resp.status());
      continue;
    }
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
            std::printf(
                "       %-11s fitness %.3f rmse %.3f m  relative pose x %.2f y %.2f z %.2f m, "
                "yaw %.1f deg\n",
                Verdict(m), m.fitness(), m.rmse(), r.position().x(), r.position().y(),
                r.position().z(), YawDegrees(r.orientation()));
          } else {
            std::printf("       %s\n", Verdict(m));
          }
        }
      }
    }
  }
  return rc;
}

int Maps(MapClient& client) {
  auto maps = client.ListMaps();
  if (!maps.ok()) return Fail(maps.status());
  std::printf("%-24s %10s %-9s %-6s %s\n", "map", "places", "pipeline", "index", "model");
  for (const auto& m : maps->maps()) {
    std::printf("%-24s %10llu %-9s %-6s %s\n", m.name().c_str(),
                static_cast<unsigned long long>(m.num_places()), m.settings().pipeline().c_str(),
                m.settings().index_type().c_str(), m.model_version().c_str());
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
                      {"unavailable", m.unavailable()}});
    }
    const nlohmann::json out = {
        {"maps", maps},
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
    };
    std::printf("%s\n", out.dump().c_str());
    return 0;
  }
  std::printf("model %s on %s, up %.0f s\n", s->model_version().c_str(), s->device().c_str(),
              s->uptime_s());
  for (int i = 1; i < s->model_versions_size(); ++i)
    std::printf("also loaded: model %s\n", s->model_versions(i).c_str());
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
    std::printf("  %-24s %10llu places (%s, searched %s, %.1f MiB stored)%s%s\n", m.name().c_str(),
                static_cast<unsigned long long>(m.places()), m.index_type().c_str(),
                m.search().c_str(), m.stored_bytes() / 1048576.0,
                m.unavailable().empty() ? "" : " UNAVAILABLE: ", m.unavailable().c_str());
  }
  std::printf("store file %.1f MiB (%.1f MiB free pages)\n", s->store_file_bytes() / 1048576.0,
              s->store_free_bytes() / 1048576.0);
  return 0;
}

int Delete(MapClient& client, const std::string& map, const std::vector<uint64_t>& ids,
           const std::string& session, bool whole_map) {
  if (whole_map) {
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
int Bench(MapClient& client, const std::string& map, int concurrency, double duration, double rate,
          double ingest_share, const std::string& format, const std::string& path, bool verify) {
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

double Dist2d(const v1::Pose& a, const pointcloud::Pose& b) {
  return std::hypot(a.position().x() - b.position[0], a.position().y() - b.position[1]);
}

// One demo query, verified: the answer (verified candidates first), the descriptor's own top
// candidate when verification overruled it, and the relative pose against the ground truth.
// Returns whether the answer lies within 10 m.
bool PrintVerifiedAnswer(const std::string& what, const v1::QueryPlaceResponse& resp,
                         const pointcloud::Pose& truth) {
  const auto& best = resp.matches(0);
  const double d = Dist2d(best.place().pose(), truth);
  std::printf("%s -> place %llu, %5.1f m away, score %.3f, %s: %s\n", what.c_str(),
              static_cast<unsigned long long>(best.place().id()), d, best.score(), Verdict(best),
              d <= 10.0 ? "right" : "wrong");
  int top = 0;  // the descriptor's best
  for (int i = 1; i < resp.matches_size(); ++i)
    if (resp.matches(i).score() > resp.matches(top).score()) top = i;
  if (top != 0) {
    const auto& t = resp.matches(top);
    std::printf(
        "    the descriptor's top candidate, place %llu %.1f m away (score %.3f), was %s "
        "(fitness %.2f, rmse %.2f m)\n",
        static_cast<unsigned long long>(t.place().id()), Dist2d(t.place().pose(), truth), t.score(),
        Verdict(t), t.fitness(), t.rmse());
  }
  if (best.has_relative_pose() && best.place().has_pose()) {
    const auto& pp = best.place().pose();
    const double yaw_p = YawOfQuaternion(pp.orientation().w(), pp.orientation().x(),
                                         pp.orientation().y(), pp.orientation().z());
    const double yaw_q = YawOfQuaternion(truth.orientation[0], truth.orientation[1],
                                         truth.orientation[2], truth.orientation[3]);
    const double dx = truth.position[0] - pp.position().x(),
                 dy = truth.position[1] - pp.position().y();
    const double tx = std::cos(yaw_p) * dx + std::sin(yaw_p) * dy,
                 ty = -std::sin(yaw_p) * dx + std::cos(yaw_p) * dy;
    const double tyaw = std::remainder(yaw_q - yaw_p, 2 * M_PI) * 180 / M_PI;
    const auto& r = best.relative_pose();
    std::printf(
        "    relative pose x %.2f y %.2f m yaw %.1f deg (fitness %.2f, rmse %.2f m); ground truth "
        "x %.2f y %.2f m yaw %.1f deg\n",
        r.position().x(), r.position().y(), YawDegrees(r.orientation()), best.fitness(),
        best.rmse(), tx, ty, tyaw);
  }
  return d <= 10.0;
}

// Builds a map from one drive and queries it with a revisit, printing what it found.
int Demo(MapClient& client, const std::string& kitti_bev, int queries) {
  const std::string map = "demo";
  (void)client.DeleteMap(map);
  int correct = 0, asked = 0;
  if (kitti_bev.empty()) {
    // A synthetic street loop: lap 1 is the map, lap 2 (1.5 m off lap 1's poses, other sensor
    // noise) revisits it.
    auto info = EnsureMap(client, map, "pnv");
    if (!info.ok()) return Fail(info.status());
    const auto scene = pointcloud::MakeStreetScene({});
    const auto lap1 = pointcloud::DrivePoses(scene, 4.f, 1.f);
    std::printf("demo: synthetic street loop of %.0f m, %zu scans on lap 1 (the map)\n",
                2 * (scene.loop_width + scene.loop_height), lap1.size());
    Progress progress("demo: mapping", lap1.size());
    std::size_t i = 0, acked = 0;
    auto summary = client.Ingest(
        map,
        [&]() -> std::optional<v1::PlaceInput> {
          if (i >= lap1.size()) return std::nullopt;
          const auto& pose = lap1[i];
          const float yaw = 2 * std::atan2(static_cast<float>(pose.orientation[3]),
                                           static_cast<float>(pose.orientation[0]));
          PointCloud scan =
              pointcloud::ScanScene(scene, pose.position[0], pose.position[1], yaw, {});
          v1::PlaceInput p;
          *p.mutable_cloud() = ToWire(scan, true);
          p.set_session("lap1");
          p.set_timestamp(static_cast<double>(i));
          ToWire(pose, p.mutable_pose());
          p.set_idempotency_key(absl::StrCat("lap1/", i));
          ++i;
          return p;
        },
        [&](const v1::IngestAck&) { progress.Update(++acked); });
    if (!summary.ok()) return Fail(summary.status());
    const auto lap2 = pointcloud::DrivePoses(scene, 4.f * lap1.size() / queries, 1.f, 1.5f);
    pointcloud::LidarOptions other;
    other.seed = 99;
    for (const auto& pose : lap2) {
      const float yaw = 2 * std::atan2(static_cast<float>(pose.orientation[3]),
                                       static_cast<float>(pose.orientation[0]));
      PointCloud scan =
          pointcloud::ScanScene(scene, pose.position[0], pose.position[1], yaw, other);
      v1::QueryPlaceRequest req;
      req.set_map(map);
      req.set_k(10);
      req.set_verify(true);
      *req.mutable_cloud() = ToWire(scan, true);
      auto resp = client.QueryPlace(req);
      if (!resp.ok()) return Fail(resp.status());
      ++asked;
      correct += PrintVerifiedAnswer(
          absl::StrFormat("query at (%6.1f, %6.1f)", pose.position[0], pose.position[1]), *resp,
          pose);
    }
  } else {
    auto dataset = pointcloud::OpenDataset(pointcloud::DatasetFormat::kKittiBev, kitti_bev);
    if (!dataset.ok()) return Fail(dataset.status());
    auto info = EnsureMap(client, map, ModelBevPipeline(client));
    if (!info.ok()) return Fail(info.status());
    const int model_points = info->model_points() ? static_cast<int>(info->model_points()) : 4096;
    const auto& frames = dataset->frames;
    Progress progress("demo: mapping", frames.size());
    std::size_t i = 0, acked = 0;
    auto summary = client.Ingest(
        map,
        [&]() -> std::optional<v1::PlaceInput> {
          while (i < frames.size()) {
            auto p = PlaceFromFrame(*dataset, frames[i++], "drive", model_points,
                                    info->settings().pipeline());
            if (p.ok()) return std::move(*p);
          }
          return std::nullopt;
        },
        [&](const v1::IngestAck&) { progress.Update(++acked); });
    if (!summary.ok()) return Fail(summary.status());
    // Queries: frames with a true match at least 100 frames (10 s) earlier, as in the KITTI
    // revisit protocol; the query excludes the last 10 s by a timestamp filter.
    std::vector<std::size_t> candidates;
    for (std::size_t q = 100; q < frames.size(); ++q) {
      for (std::size_t j = 0; j + 100 <= q; ++j) {
        if (std::hypot(frames[j].pose->position[0] - frames[q].pose->position[0],
                       frames[j].pose->position[1] - frames[q].pose->position[1]) <= 10.0) {
          candidates.push_back(q);
          break;
        }
      }
    }
    for (int n = 0; n < queries && !candidates.empty(); ++n) {
      const std::size_t q = candidates[n * candidates.size() / queries];
      auto place =
          PlaceFromFrame(*dataset, frames[q], "drive", model_points, info->settings().pipeline());
      if (!place.ok()) return Fail(place.status());
      v1::QueryPlaceRequest req;
      req.set_map(map);
      req.set_k(10);
      req.set_verify(true);
      *req.mutable_cloud() = place->cloud();
      req.mutable_filter()->set_max_timestamp(frames[q].timestamp - 10.0);
      auto resp = client.QueryPlace(req);
      if (!resp.ok()) return Fail(resp.status());
      ++asked;
      correct +=
          PrintVerifiedAnswer(absl::StrCat("query frame ", frames[q].key), *resp, *frames[q].pose);
    }
  }
  std::printf("demo: %d of %d revisits recognised (recall@1 %.1f %%)\n", correct, asked,
              asked ? 100.0 * correct / asked : 0.0);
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
  app.add_option("--server", options.target, "HOST:PORT of hitpr-server [env HITPR_SERVER]")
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

  std::string map, session, format = "files", path, kitti_bev;
  int k = 5, limit = 0, concurrency = 4, queries = 20;
  bool json = false, whole_map = false;
  double duration = 10, rate = 0, ingest_share = 0;
  std::vector<std::string> files;
  std::vector<uint64_t> ids;

  auto* ingest = app.add_subcommand("ingest", "Stream a submap database into a map (resumable)");
  ingest->add_option("--map", map, "map name (created with default settings if missing)")
      ->required();
  ingest->add_option("--session", session, "session name (default: the folder name)");
  ingest->add_option("--format", format, "pnv|kitti|kitti-bev|files")->required();
  ingest->add_option("--limit", limit, "at most this many frames (0 = all)");
  ingest->add_option("path", path, "dataset folder")->required();

  auto* query = app.add_subcommand("query", "Top-k matches of query clouds");
  query->add_option("--map", map, "map name")->required();
  query->add_option("--k", k, "matches per query")->capture_default_str();
  query->add_option("--format", format, "auto|kitti|pnv|pcd|kitti-bev")->default_str("auto");
  query->add_flag("--json", json, "one JSON object per line and query file");
  bool verify = false;
  int verify_k = 10;
  query->add_flag("--verify", verify,
                  "register the top candidates against their stored geometry: each match gains "
                  "its relative pose, fitness, rmse and verdict, verified ones first");
  query->add_option("--verify-k", verify_k, "candidates verified (1..50)")
      ->capture_default_str()
      ->check(CLI::Range(1, 50));
  query->add_option("files", files, "query clouds")->required();

  auto* maps = app.add_subcommand("maps", "List maps");
  auto* stats = app.add_subcommand("stats", "Server statistics");
  stats->add_flag("--json", json, "as one JSON object");

  auto* del = app.add_subcommand("delete", "Delete places (by ids or session) or a whole map");
  del->add_option("--map", map, "map name")->required();
  del->add_option("--ids", ids, "place ids")->delimiter(',');
  del->add_option("--session", session, "every place of this session");
  del->add_flag("--map-itself", whole_map, "delete the map and all its places");

  auto* health = app.add_subcommand("health", "Exit 0 only when the server is SERVING");

  auto* bench = app.add_subcommand("bench", "Load generator (stops by itself)");
  bench->add_option("--map", map, "map name")->default_str("bench");
  bench->add_option("--concurrency", concurrency)->capture_default_str();
  bench->add_option("--duration", duration, "seconds")->capture_default_str();
  bench->add_option("--rate", rate, "total requests/s (0 = closed loop)")->capture_default_str();
  bench->add_option("--ingest-share", ingest_share, "share of AddPlace requests (rest: QueryPlace)")
      ->capture_default_str();
  bench->add_option("--format", format, "pnv|kitti|kitti-bev|files")->required();
  bool bench_verify = false;
  bench->add_flag("--verify", bench_verify, "queries ask for verification (verify_k 10)");
  bench->add_option("path", path, "dataset folder with the payload clouds")->required();

  auto* demo = app.add_subcommand("demo", "Build a map from a drive and query it with a revisit");
  demo->add_option("--kitti-bev", kitti_bev,
                   "a kitti-bev sequence folder instead of the synthetic drive");
  demo->add_option("--queries", queries, "revisit queries")->capture_default_str();

  SnapshotArgs snapshot_args;
  auto* snapshot = AddSnapshotCommands(app, snapshot_args);
  MapIoArgs map_io_args;
  auto* map_io = AddMapIoCommands(app, map_io_args);
  JobArgs job_args;
  auto* job = AddJobCommands(app, *map_io, job_args);

  CLI11_PARSE(app, argc, argv);
  if (format == "auto" && *ingest) format = "files";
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
  if (*ingest) return Ingest(c, map, session, format, path, limit);
  if (*query) return Query(c, map, k, format, json, files, verify, verify_k);
  if (*maps) return Maps(c);
  if (*stats) return Stats(c, json);
  if (*del) return Delete(c, map, ids, session, whole_map);
  if (*health) {
    auto s = c.Health();
    if (!s.ok()) {
      std::cerr << "hitpr: " << s.message() << "\n";
      return 1;
    }
    std::printf("SERVING\n");
    return 0;
  }
  if (*bench) {
    return Bench(c, map.empty() ? "bench" : map, concurrency, duration, rate, ingest_share, format,
                 path, bench_verify);
  }
  if (*demo) return Demo(c, kitti_bev, queries);
  if (*snapshot) return RunSnapshot(c, snapshot_args);
  if (*job || *job_args.reembed) return RunJob(c, job_args);
  if (*map_io) return RunMapIo(c, map_io_args);
  return 2;
}
