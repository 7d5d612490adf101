// hitpr-verify-eval: loop-closure verification on a real sequence with poses
// (kitti-bev frames, raw KITTI scans, or files with a poses.csv), with
// the server's own pieces: each frame's geometry as the client and server make it (the map
// pipeline's model input, de-normalised, pointcloud::MakeGeometry), candidates by descriptor
// (a `hitpr-model embed` .npy), pointcloud::Register on each of the top k, the map's default
// thresholds. The KITTI revisit protocol's database (frames <= q - exclude); reports
// - recall@1 (a database frame within 10 m) by descriptor alone and after re-ranking
//   (the best verified candidate first);
// - the loop-closure decision: a query's claim is its best verified candidate; a claim is
//   correct when its relative pose is within 2 m and 5 degrees of the ground truth; precision
//   over claims, recall over the queries that have a database frame within 5 m; the
//   precision-recall curve over the fitness threshold (PNG) and F1max;
// - relative-pose errors of the registrations of candidates within 10 m (median, p95,
//   success under 2 m and 5 degrees) and of the verified claims alone;
// - reverse-direction revisits (heading > 90 degrees from the true match's) on their own;
// - the time per registered candidate.
//   hitpr-verify-eval --dataset kitti-bev:PATH|kitti:PATH|files:PATH --descriptors D.npy
//                     [--k 10] [--limit N]
//                     [--pipeline bev-disc|bev] [--pr-plot FILE.png] [--csv FILE]
//                     [--rotate-queries SEED [--query-descriptors Q.npy]]
// --truth-poses POSES.txt --truth-calib FILE [--truth-calib-key KEY] measure the relative-pose
// errors (and so whether a claim is correct) against another ground truth, KITTI's own as LiDAR
// poses (pointcloud::ReadKittiLidarPoses), while the dataset's poses still decide which frames
// are revisits. The kitti-bev pose.txt is not the LiDAR's pose: a reverse revisit's relative
// pose from it is off by about 2 m (docs/verification.md, "Ground truth").
// --rotate-queries turns every query frame about the sensor's vertical axis by a random yaw
// (drawn as `hitpr-model eval --rotate-queries SEED` draws them) before its geometry is made,
// while the places keep the frames as recorded; the ground truth turns with it. The candidates
// then come from --query-descriptors (`hitpr-model embed --rotate-queries SEED`), or from
// --descriptors when it is not given.

#include <CLI/CLI.hpp>
#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <numeric>
#include <random>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/npy.h"
#include "model/eval/plot.h"
#include "pointcloud/dataset.h"
#include "pointcloud/geometry.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/registration.h"
#include "server/types.h"

namespace {

using namespace hitpr;
constexpr double kPi = 3.14159265358979323846;

Eigen::Isometry3d ToIsometry(const pointcloud::Pose& p) {
  Eigen::Isometry3d t = Eigen::Isometry3d::Identity();
  t.linear() =
      Eigen::Quaterniond(p.orientation[0], p.orientation[1], p.orientation[2], p.orientation[3])
          .normalized()
          .toRotationMatrix();
  t.translation() = Eigen::Vector3d(p.position[0], p.position[1], p.position[2]);
  return t;
}

double YawOf(const Eigen::Matrix3d& r) { return std::atan2(r(1, 0), r(0, 0)); }

double Percentile(std::vector<double> v, double p) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const std::size_t i =
      std::min(v.size() - 1, static_cast<std::size_t>(std::floor(p * (v.size() - 1) + 0.5)));
  return v[i];
}

struct Candidate {
  int frame;
  float distance;
  pointcloud::RegistrationResult reg;
  bool verified;
  double t_err, yaw_err;  // against the ground truth
};

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "hitpr-verify-eval: %s\n", std::string(s.message()).c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Loop-closure verification on a sequence with poses (kitti-bev, KITTI scans)"};
  std::string dataset_arg, descriptors_path, query_descriptors_path, pipeline = "bev-disc", pr_plot,
                                                                     csv;
  std::string truth_poses, truth_calib, truth_calib_key = "Tr:";
  uint64_t rotate_seed = 0;
  int k = 10, limit = 0, exclude = 100, model_points = 4096;
  app.add_option("--dataset", dataset_arg,
                 "kitti-bev:PATH, kitti:PATH or files:PATH (with poses), optionally #FIRST-LAST")
      ->required();
  app.add_option("--descriptors", descriptors_path,
                 "float32 [frames, dim] .npy (hitpr-model embed)")
      ->required();
  app.add_option("--k", k, "candidates verified per query")
      ->capture_default_str()
      ->check(CLI::Range(1, 50));
  app.add_option("--limit", limit, "first N frames only (0 = all)")->check(CLI::NonNegativeNumber);
  app.add_option("--exclude", exclude, "database = frames <= q - exclude")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.add_option("--pipeline", pipeline, "the map pipeline whose model input the client sends")
      ->capture_default_str();
  app.add_option("--model-points", model_points, "points per model-input cloud")
      ->capture_default_str()
      ->check(CLI::Range(64, 1 << 20));
  app.add_option("--pr-plot", pr_plot, "precision-recall curve of `verified` (PNG)");
  app.add_option("--csv", csv, "one row per query");
  auto* truth_opt = app.add_option(
      "--truth-poses", truth_poses,
      "the relative poses' ground truth: KITTI camera-0 poses (poses.txt), one per frame; the "
      "dataset's poses still decide the revisits");
  app.add_option("--truth-calib", truth_calib,
                 "the velodyne-to-camera-0 Tr for --truth-poses: the 12 numbers after "
                 "--truth-calib-key on a line of this file (KITTI's calib.txt)")
      ->needs(truth_opt);
  truth_opt->needs(app.get_option("--truth-calib"));
  app.add_option("--truth-calib-key", truth_calib_key,
                 "the key that starts the Tr line (e.g. '00 ' in kitti-scans/velo_to_cam_Tr.txt)")
      ->capture_default_str();
  auto* rotate_opt = app.add_option(
      "--rotate-queries", rotate_seed,
      "turn every query frame by a random yaw from this seed (places stay as recorded)");
  app.add_option("--query-descriptors", query_descriptors_path,
                 "the queries' descriptors, float32 [frames, dim] (hitpr-model embed "
                 "--rotate-queries SEED; default: --descriptors)")
      ->needs(rotate_opt);
  pointcloud::RegistrationOptions reg;
  double max_ambiguity = server::MapSettings::kDefaultVerifyMaxAmbiguity;
  app.add_option("--yaw-hypotheses", reg.yaw_hypotheses, "headings tried")
      ->capture_default_str()
      ->check(CLI::Range(1, 60));
  app.add_option("--max-ambiguity", max_ambiguity,
                 "verified only at most this ambiguity (10 = off; default: the map default)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 10.0));
  app.add_option("--orientation-hypotheses", reg.orientation_hypotheses,
                 "headings from the orientation histograms (0 = off)")
      ->capture_default_str()
      ->check(CLI::Range(0, 45));
  app.add_option("--coarse-points", reg.coarse_points, "query points, coarse stages")
      ->capture_default_str()
      ->check(CLI::Range(10, 100000));
  app.add_option("--fine-points", reg.fine_points, "query points, fine stages")
      ->capture_default_str()
      ->check(CLI::Range(10, 100000));
  app.add_option(
         "--fine-min-coarse-fitness", reg.fine_min_coarse_fitness,
         "fine stages only when the best coarse pose lays at least this share of the coarse "
         "points within 1 m (the first fine distance) of the place (0 = always)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--fine-runner-up-margin", reg.fine_runner_up_margin,
                 "the runner-up coarse start through the fine stages too when it faces more than "
                 "a quarter turn from the best and its coarse fitness is within this of the "
                 "best's (negative = never)")
      ->capture_default_str()
      ->check(CLI::Range(-1.0, 1.0));
  app.add_option("--iterations", reg.iterations_per_stage, "ICP iterations per fine stage")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000));
  app.add_option("--refine-headings", reg.refine_headings,
                 "refine each heading hypothesis between the correlation's bins (0 = bin centres)")
      ->capture_default_str();
  app.add_option("--coarse-iterations", reg.coarse_iterations, "ICP iterations per coarse stage")
      ->capture_default_str()
      ->check(CLI::Range(1, 1000));
  bool warm = false;
  app.add_flag("--warm", warm,
               "prepare every frame's place side once first (the server's verification cache, "
               "warm): per-candidate times then exclude the place's k-d tree and grids");
  std::string fine_metric = "point-to-point";
  app.add_option("--fine-metric", fine_metric, "the fine stages' error")
      ->capture_default_str()
      ->check(CLI::IsMember({"point-to-point", "point-to-plane"}));
  app.add_option("--normal-radius", reg.normal_radius,
                 "point-to-plane: the neighbourhood of a query point's normal (m)")
      ->capture_default_str()
      ->check(CLI::Range(0.05, 10.0));
  app.add_option("--min-planarity", reg.min_planarity,
                 "point-to-plane: a normal only where (l1 - l0) / l2 reaches this")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--voxel", reg.voxel, "query voxel (m)")
      ->capture_default_str()
      ->check(CLI::Range(0.05, 10.0));
  CLI11_PARSE(app, argc, argv);
  reg.fine_metric = fine_metric == "point-to-plane"
                        ? pointcloud::RegistrationOptions::FineMetric::kPointToPlane
                        : pointcloud::RegistrationOptions::FineMetric::kPointToPoint;

  // Any sequence of metric clouds with poses: kitti-bev frames, raw KITTI scans (through the
  // map pipeline's rasterisation, as the client converts them), or a folder of files with a
  // poses.csv. PointNetVLAD submaps are normalised model input, without a metric scale.
  auto spec = pointcloud::ParseDatasetSpec(dataset_arg);
  if (spec.ok() && spec->format == pointcloud::DatasetFormat::kPnv) {
    spec = absl::InvalidArgumentError(
        "pnv submaps are normalised model input without a metric scale; expected kitti-bev, "
        "kitti or files");
  }
  if (!spec.ok()) {
    return Fail(absl::InvalidArgumentError(
        absl::StrCat("--dataset ", dataset_arg, ": ", spec.status().message())));
  }
  auto ds = pointcloud::OpenDatasetSpec(*spec);
  if (!ds.ok()) return Fail(ds.status());
  for (const std::string& w : ds->warnings) std::fprintf(stderr, "%s\n", w.c_str());
  const int frames = limit ? std::min<int>(limit, static_cast<int>(ds->frames.size()))
                           : static_cast<int>(ds->frames.size());
  auto npy = ReadNpyFile(descriptors_path, "--descriptors", frames);
  if (!npy.ok()) return Fail(npy.status());
  absl::StatusOr<NpyMatrix> turned_npy;  // --query-descriptors, when given
  if (!query_descriptors_path.empty()) {
    turned_npy = ReadNpyFile(query_descriptors_path, "--query-descriptors", frames);
    if (!turned_npy.ok()) return Fail(turned_npy.status());
    if (turned_npy->cols != npy->cols)
      return Fail(absl::InvalidArgumentError(absl::StrCat("--query-descriptors: ", turned_npy->cols,
                                                          " columns, expected ", npy->cols)));
  }
  const NpyMatrix& query_npy = query_descriptors_path.empty() ? *npy : *turned_npy;
  const bool rotate = rotate_opt->count() > 0;
  auto options = pointcloud::PipelineForInput(pipeline, ds->cloud_format);
  if (!options.ok()) return Fail(options.status());
  options->num_points = static_cast<std::size_t>(model_points);

  std::vector<PointCloud> geometry(frames), query_geometry(rotate ? frames : 0);
  std::vector<Eigen::Isometry3d> pose(frames);
  // --truth-poses, when given: the relative poses' ground truth (`truth_pose` below).
  std::vector<Eigen::Isometry3d> kitti_pose;
  if (!truth_poses.empty()) {
    auto t = pointcloud::ReadKittiLidarPoses(truth_poses, truth_calib, truth_calib_key);
    if (!t.ok()) return Fail(t.status());
    if (t->size() < static_cast<std::size_t>(frames)) {
      return Fail(absl::InvalidArgumentError(absl::StrCat(
          "--truth-poses ", truth_poses, ": ", t->size(), " poses; the dataset has ", frames)));
    }
    for (int i = 0; i < frames; ++i) kitti_pose.push_back(ToIsometry((*t)[i]));
  }
  std::vector<double> query_yaw(frames, 0.0);  // the query's turn (--rotate-queries)
  std::mt19937_64 rng(rotate_seed);
  auto make_geometry = [&](const PointCloud& cloud) -> absl::StatusOr<PointCloud> {
    pointcloud::Normalization n;
    auto input = pointcloud::Preprocess(cloud, *options, nullptr, &n);
    if (!input.ok()) return input.status();
    return pointcloud::MakeGeometry(pointcloud::Denormalize(*input, n));
  };
  for (int i = 0; i < frames; ++i) {
    const auto& f = ds->frames[i];
    if (!f.pose) return Fail(absl::InvalidArgumentError(absl::StrCat(f.path, ": no pose")));
    pose[i] = ToIsometry(*f.pose);
    auto cloud = pointcloud::ReadFrame(*ds, f);
    if (!cloud.ok()) return Fail(cloud.status());
    auto g = make_geometry(*cloud);
    if (!g.ok()) return Fail(g.status());
    geometry[i] = std::move(*g);
    if (rotate) {
      query_yaw[i] = std::uniform_real_distribution<double>(0, 2 * kPi)(rng);
      pointcloud::RotateAboutZ(*cloud, query_yaw[i]);
      auto turned = make_geometry(*cloud);
      if (!turned.ok()) return Fail(turned.status());
      query_geometry[i] = std::move(*turned);
    }
    if ((i + 1) % 500 == 0) std::fprintf(stderr, "geometry %d/%d\n", i + 1, frames);
  }
  const std::vector<Eigen::Isometry3d>& truth_pose = kitti_pose.empty() ? pose : kitti_pose;
  const int dim = npy->cols;
  const double min_fitness = server::MapSettings::kDefaultVerifyMinFitness;
  const double max_rmse = server::MapSettings::kDefaultVerifyMaxRmse;

  int queries = 0, revisits = 0, positives = 0, hit_before = 0, hit_after = 0, reverse = 0,
      reverse_before = 0, reverse_after = 0, reverse_success = 0, reverse_registered = 0;
  std::vector<double> t_errs, yaw_errs, times_ms, query_ms;
  int64_t icp_iterations = 0;                              // over every registration
  std::vector<double> verified_t_errs, verified_yaw_errs;  // of the verified claims
  std::vector<pointcloud::PreparedPlace> prepared_places;  // --warm: one per frame
  double prepare_ms = 0;
  int near_registered = 0, near_success = 0;
  struct Claim {
    double fitness;
    bool correct;   // its relative pose within 2 m and 5 degrees
    bool positive;  // the query has a database frame within 5 m
  };
  // Every query's best candidate by fitness among those with rmse and ambiguity within bounds.
  std::vector<Claim> claims;
  std::FILE* out = csv.empty() ? nullptr : std::fopen(csv.c_str(), "w");
  if (out)
    std::fprintf(out,
                 "query,top1,top1_m,claim,claim_m,claim_fitness,claim_rmse,claim_t_err,claim_yaw_"
                 "err_deg,verified,claim_ambiguity\n");
  for (int q = exclude; q < frames; ++q) {
    const int db = q - exclude + 1;
    // True matches and the nearest one (for the reverse-direction split).
    int nearest = -1;
    double nearest_d = 1e18;
    for (int j = 0; j < db; ++j) {
      const double d = (pose[j].translation() - pose[q].translation()).head<2>().norm();
      if (d < nearest_d) nearest_d = d, nearest = j;
    }
    const bool revisit = nearest_d <= 10.0;
    const bool positive = nearest_d <= 5.0;
    ++queries;
    revisits += revisit;
    positives += positive;
    // Top k by descriptor.
    std::vector<std::pair<float, int>> dist(db);
    const float* dq = query_npy.values.data() + static_cast<std::size_t>(q) * dim;
    for (int j = 0; j < db; ++j) {
      const float* dj = npy->values.data() + static_cast<std::size_t>(j) * dim;
      float s = 0;
      for (int c = 0; c < dim; ++c) s += (dq[c] - dj[c]) * (dq[c] - dj[c]);
      dist[j] = {s, j};
    }
    const int kk = std::min(k, db);
    std::partial_sort(dist.begin(), dist.begin() + kk, dist.end());
    std::vector<Candidate> cands;
    if (warm && prepared_places.empty()) {
      const auto t_prep = std::chrono::steady_clock::now();
      for (const PointCloud& g : geometry) {
        auto pp = pointcloud::PreparedPlace::Prepare(g, reg);
        if (!pp.ok()) return Fail(pp.status());
        prepared_places.push_back(std::move(*pp));
      }
      prepare_ms =
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_prep)
              .count() /
          static_cast<double>(geometry.size());
    }
    const auto t_query = std::chrono::steady_clock::now();
    auto prepared =
        pointcloud::PreparedQuery::Prepare(rotate ? query_geometry[q] : geometry[q], reg);
    if (!prepared.ok()) return Fail(prepared.status());
    for (int c = 0; c < kk; ++c) {
      Candidate cand{dist[c].second, dist[c].first, {}, false, 0, 0};
      const auto t0 = std::chrono::steady_clock::now();
      auto r = warm ? prepared->RegisterTo(prepared_places[cand.frame])
                    : prepared->RegisterTo(geometry[cand.frame]);
      times_ms.push_back(
          std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      if (!r.ok()) continue;
      icp_iterations += r->iterations;
      cand.reg = *r;
      cand.verified =
          r->fitness >= min_fitness && r->rmse <= max_rmse && r->ambiguity <= max_ambiguity;
      // A query turned by yaw (its points Rz(yaw) p) was taken by a sensor at pose * Rz(-yaw).
      const Eigen::Isometry3d truth = truth_pose[cand.frame].inverse() * truth_pose[q] *
                                      Eigen::AngleAxisd(-query_yaw[q], Eigen::Vector3d::UnitZ());
      const Eigen::Vector3d t_est(r->translation[0], r->translation[1], r->translation[2]);
      cand.t_err = (t_est - truth.translation()).head<2>().norm();
      cand.yaw_err = std::abs(std::remainder(r->yaw - YawOf(truth.linear()), 2 * kPi)) * 180 / kPi;
      cands.push_back(cand);
      const double m = (pose[cand.frame].translation() - pose[q].translation()).head<2>().norm();
      if (m <= 10.0) {
        ++near_registered;
        t_errs.push_back(cand.t_err);
        yaw_errs.push_back(cand.yaw_err);
        near_success += cand.t_err < 2.0 && cand.yaw_err < 5.0;
      }
    }
    query_ms.push_back(
        std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t_query)
            .count());
    auto metres = [&](int j) {
      return (pose[j].translation() - pose[q].translation()).head<2>().norm();
    };
    const bool before = !cands.empty() && metres(cands[0].frame) <= 10.0;
    const Candidate* best = nullptr;  // the best fitness among candidates with rmse in bound
    for (const auto& c : cands) {
      if (c.reg.rmse <= max_rmse && c.reg.ambiguity <= max_ambiguity &&
          (!best || c.reg.fitness > best->reg.fitness))
        best = &c;
    }
    const Candidate* first = best && best->verified ? best : (cands.empty() ? nullptr : &cands[0]);
    const bool after = first && metres(first->frame) <= 10.0;
    if (revisit) {
      hit_before += before;
      hit_after += after;
      const double heading =
          std::abs(std::remainder(YawOf((pose[nearest].inverse() * pose[q]).linear()), 2 * kPi));
      if (heading > kPi / 2) {
        ++reverse;
        reverse_before += before;
        reverse_after += after;
        for (const auto& c : cands) {
          if (metres(c.frame) <= 10.0) {
            ++reverse_registered;
            reverse_success += c.t_err < 2.0 && c.yaw_err < 5.0;
          }
        }
      }
    }
    if (best)
      claims.push_back({best->reg.fitness, best->t_err < 2.0 && best->yaw_err < 5.0, positive});
    if (best && best->verified) {
      verified_t_errs.push_back(best->t_err);
      verified_yaw_errs.push_back(best->yaw_err);
    }
    if (out) {
      std::fprintf(
          out, "%d,%d,%.2f,%d,%.2f,%.4f,%.4f,%.3f,%.3f,%d,%.4f\n", q,
          cands.empty() ? -1 : cands[0].frame, cands.empty() ? -1.0 : metres(cands[0].frame),
          best ? best->frame : -1, best ? metres(best->frame) : -1.0,
          best ? best->reg.fitness : 0.0, best ? best->reg.rmse : 0.0, best ? best->t_err : -1.0,
          best ? best->yaw_err : -1.0, best && best->verified, best ? best->reg.ambiguity : -1.0);
    }
  }
  if (out) std::fclose(out);
  // The decision over the fitness threshold (rmse bound fixed).
  std::sort(claims.begin(), claims.end(),
            [](const Claim& a, const Claim& b) { return a.fitness > b.fitness; });
  model::eval::Curve curve{"VERIFIED", {}, {}};
  double f1max = 0, f1_t = 0, f1_p = 0, f1_r = 0, p_at_default = 0, r_at_default = 0;
  double p99_fitness = NAN, p99_recall = 0;  // the lowest fitness threshold with precision >= 99 %
  int tp = 0, tp_positive = 0;
  for (std::size_t i = 0; i < claims.size(); ++i) {
    tp += claims[i].correct;
    tp_positive += claims[i].correct && claims[i].positive;
    const double p = static_cast<double>(tp) / static_cast<double>(i + 1);
    const double r = positives ? static_cast<double>(tp_positive) / positives : 0;
    curve.x.push_back(100 * std::min(r, 1.0));
    curve.y.push_back(100 * p);
    if (p >= 0.99) p99_fitness = claims[i].fitness, p99_recall = r;
    const double f1 = p + r > 0 ? 2 * p * r / (p + r) : 0;
    if (f1 > f1max) f1max = f1, f1_t = claims[i].fitness, f1_p = p, f1_r = r;
    if (claims[i].fitness >= min_fitness) p_at_default = p, r_at_default = r;
  }
  std::printf(
      "%s: %d frames, %d queries (%d revisits within 10 m, %d with a frame within 5 m), k = "
      "%d%s\n",
      dataset_arg.c_str(), frames, queries, revisits, positives, k,
      rotate ? absl::StrCat(", every query turned by a random yaw (seed ", rotate_seed, ")").c_str()
             : "");
  std::printf("recall@1 (10 m): %.1f by descriptor, %.1f after verification re-ranking\n",
              100.0 * hit_before / std::max(revisits, 1),
              100.0 * hit_after / std::max(revisits, 1));
  std::printf(
      "verified (fitness >= %.2f, rmse <= %.2f m, ambiguity <= %.2f): precision %.1f, recall "
      "%.1f; F1max %.3f at "
      "fitness "
      "%.3f (P %.1f R %.1f)\n",
      min_fitness, max_rmse, max_ambiguity, 100 * p_at_default, 100 * r_at_default, f1max, f1_t,
      100 * f1_p, 100 * f1_r);
  std::printf("precision >= 99 %% down to fitness %.4f (recall there %.1f)\n", p99_fitness,
              100 * p99_recall);
  std::printf(
      "relative pose of %d candidates within 10 m: translation median %.3f m p95 %.3f m, yaw "
      "median "
      "%.3f deg p95 %.3f deg, success (< 2 m, < 5 deg) %.1f %%\n",
      near_registered, Percentile(t_errs, 0.5), Percentile(t_errs, 0.95), Percentile(yaw_errs, 0.5),
      Percentile(yaw_errs, 0.95), 100.0 * near_success / std::max(near_registered, 1));
  std::printf(
      "relative pose of the %zu verified loop closures (what a back end receives): translation "
      "median %.3f m p95 %.3f m, yaw median %.3f deg p95 %.3f deg\n",
      verified_t_errs.size(), Percentile(verified_t_errs, 0.5), Percentile(verified_t_errs, 0.95),
      Percentile(verified_yaw_errs, 0.5), Percentile(verified_yaw_errs, 0.95));
  std::printf(
      "reverse-direction revisits: %d; recall@1 %.1f by descriptor, %.1f after; registration "
      "success "
      "%.1f %% of %d candidates within 10 m\n",
      reverse, 100.0 * reverse_before / std::max(reverse, 1),
      100.0 * reverse_after / std::max(reverse, 1),
      100.0 * reverse_success / std::max(reverse_registered, 1), reverse_registered);
  std::printf(
      "time per registered candidate%s: median %.2f ms, p95 %.2f ms (%zu registrations, 1 "
      "thread); per query (preparation + %d candidates): median %.1f ms, p95 %.1f ms\n",
      warm ? " (place sides prepared beforehand)" : "", Percentile(times_ms, 0.5),
      Percentile(times_ms, 0.95), times_ms.size(), k, Percentile(query_ms, 0.5),
      Percentile(query_ms, 0.95));
  std::printf("ICP iterations per registration (coarse and fine stages): mean %.2f\n",
              static_cast<double>(icp_iterations) / std::max<std::size_t>(times_ms.size(), 1));
  if (warm) std::printf("preparing one place side: %.2f ms (mean over every frame)\n", prepare_ms);
  if (!pr_plot.empty()) {
    auto png = model::eval::PlotCurvesPng({curve}, "VERIFIED LOOP CLOSURES", "RECALL", "PRECISION");
    if (!png.ok()) return Fail(png.status());
    std::ofstream(pr_plot, std::ios::binary) << *png;
  }
  return 0;
}
