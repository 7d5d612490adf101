#include "client/cli_demo.h"

#include <cmath>
#include <cstdio>
#include <functional>
#include <optional>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "client/cli_common.h"
#include "client/places.h"
#include "client/wire.h"
#include "common/status.h"
#include "pointcloud/dataset.h"
#include "pointcloud/synthetic.h"

namespace hitpr::client {
namespace {

constexpr char kMap[] = "demo";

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

// What both drives share: the mapping pass with a progress bar...
absl::Status MapDrive(MapClient& client, std::size_t frames,
                      const std::function<std::optional<v1::PlaceInput>()>& next) {
  Progress progress("demo: mapping", frames);
  std::size_t acked = 0;
  return client.Ingest(kMap, next, [&](const v1::IngestAck&) { progress.Update(++acked); })
      .status();
}

// ... and one verified revisit query, judged against the ground truth (true: within 10 m).
struct Tally {
  int asked = 0, correct = 0;
};
absl::Status AskRevisit(MapClient& client, v1::PointCloud cloud, std::optional<double> before,
                        const std::string& what, const pointcloud::Pose& truth, Tally& tally) {
  v1::QueryPlaceRequest req;
  req.set_map(kMap);
  req.set_k(10);
  req.set_verify(true);
  *req.mutable_cloud() = std::move(cloud);
  if (before) req.mutable_filter()->set_max_timestamp(*before);
  auto resp = client.QueryPlace(req);
  if (!resp.ok()) return resp.status();
  ++tally.asked;
  tally.correct += PrintVerifiedAnswer(what, *resp, truth);
  return absl::OkStatus();
}

// A synthetic street loop: lap 1 is the map, lap 2 (1.5 m off lap 1's poses, other sensor
// noise) revisits it.
absl::Status SyntheticDrive(MapClient& client, int queries, Tally& tally) {
  HITPR_RETURN_IF_ERROR(EnsureMap(client, kMap, "pnv").status());
  const auto scene = pointcloud::MakeStreetScene({});
  const auto lap1 = pointcloud::DrivePoses(scene, 4.f, 1.f);
  std::printf("demo: synthetic street loop of %.0f m, %zu scans on lap 1 (the map)\n",
              2 * (scene.loop_width + scene.loop_height), lap1.size());
  const auto scan = [&](const pointcloud::Pose& pose, const pointcloud::LidarOptions& lidar) {
    const float yaw = 2 * std::atan2(static_cast<float>(pose.orientation[3]),
                                     static_cast<float>(pose.orientation[0]));
    return pointcloud::ScanScene(scene, pose.position[0], pose.position[1], yaw, lidar);
  };
  std::size_t i = 0;
  HITPR_RETURN_IF_ERROR(MapDrive(client, lap1.size(), [&]() -> std::optional<v1::PlaceInput> {
    if (i >= lap1.size()) return std::nullopt;
    v1::PlaceInput p;
    *p.mutable_cloud() = ToWire(scan(lap1[i], {}), true);
    p.set_session("lap1");
    p.set_timestamp(static_cast<double>(i));
    ToWire(lap1[i], p.mutable_pose());
    p.set_idempotency_key(absl::StrCat("lap1/", i));
    ++i;
    return p;
  }));
  const auto lap2 = pointcloud::DrivePoses(scene, 4.f * lap1.size() / queries, 1.f, 1.5f);
  pointcloud::LidarOptions other;
  other.seed = 99;
  for (const auto& pose : lap2) {
    HITPR_RETURN_IF_ERROR(
        AskRevisit(client, ToWire(scan(pose, other), true), std::nullopt,
                   absl::StrFormat("query at (%6.1f, %6.1f)", pose.position[0], pose.position[1]),
                   pose, tally));
  }
  return absl::OkStatus();
}

// A kitti-bev sequence: every frame is the map; the queries are frames with a true match at
// least 100 frames (10 s) earlier, as in the KITTI revisit protocol, and exclude the last
// 10 s by a timestamp filter.
absl::Status KittiBevDrive(MapClient& client, const std::string& folder, int queries,
                           Tally& tally) {
  HITPR_ASSIGN_OR_RETURN(auto dataset,
                         pointcloud::OpenDataset(pointcloud::DatasetFormat::kKittiBev, folder));
  HITPR_ASSIGN_OR_RETURN(auto info, EnsureMap(client, kMap, ModelBevPipeline(client)));
  const int model_points = info.model_points() ? static_cast<int>(info.model_points()) : 4096;
  const auto& frames = dataset.frames;
  const auto place = [&](const pointcloud::Frame& frame) {
    return PlaceFromFrame(dataset, frame, "drive", model_points, info.settings().pipeline());
  };
  std::size_t i = 0;
  HITPR_RETURN_IF_ERROR(MapDrive(client, frames.size(), [&]() -> std::optional<v1::PlaceInput> {
    while (i < frames.size()) {
      auto p = place(frames[i++]);
      if (p.ok()) return std::move(*p);
    }
    return std::nullopt;
  }));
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
    HITPR_ASSIGN_OR_RETURN(v1::PlaceInput p, place(frames[q]));
    HITPR_RETURN_IF_ERROR(AskRevisit(client, p.cloud(), frames[q].timestamp - 10.0,
                                     absl::StrCat("query frame ", frames[q].key), *frames[q].pose,
                                     tally));
  }
  return absl::OkStatus();
}

}  // namespace

CLI::App* AddDemoCommand(CLI::App& app, DemoArgs& a) {
  auto* demo = app.add_subcommand("demo", "Build a map from a drive and query it with a revisit");
  demo->add_option("--kitti-bev", a.kitti_bev,
                   "a kitti-bev sequence folder instead of the synthetic drive");
  demo->add_option("--queries", a.queries, "revisit queries")->capture_default_str();
  return demo;
}

int RunDemo(MapClient& client, const DemoArgs& a) {
  (void)client.DeleteMap(kMap);
  Tally tally;
  const absl::Status s = a.kitti_bev.empty() ? SyntheticDrive(client, a.queries, tally)
                                             : KittiBevDrive(client, a.kitti_bev, a.queries, tally);
  if (!s.ok()) return Fail(s);
  std::printf("demo: %d of %d revisits recognised (recall@1 %.1f %%)\n", tally.correct, tally.asked,
              tally.asked ? 100.0 * tally.correct / tally.asked : 0.0);
  return 0;
}

}  // namespace hitpr::client
