// hitpr-verify-eval: loop-closure verification on a real sequence with poses
// (kitti-bev frames, raw KITTI scans, or files with a poses.csv), as bench/verify_eval_runner.h
// describes; this file parses the flags and prints the report. It reports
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
//                     [--candidates-csv FILE]
//                     [--rotate-queries SEED] [--query-fov DEG] [--place-fov DEG]
//                     [--query-descriptors Q.npy] [--place-view-descriptors V.npy
//                     [--place-views 8]]
// --truth-poses POSES.txt --truth-calib FILE [--truth-calib-key KEY] measure the relative-pose
// errors (and so whether a claim is correct) against another ground truth, KITTI's own as LiDAR
// poses (pointcloud::ReadKittiLidarPoses), while the dataset's poses still decide which frames
// are revisits. The kitti-bev pose.txt is not the LiDAR's pose: a reverse revisit's relative
// pose from it is off by about 2 m (docs/verification.md, "Ground truth").
// --rotate-queries turns every query frame about the sensor's vertical axis by a random yaw
// (drawn as `hitpr-model eval --rotate-queries SEED` draws them) before its geometry is made,
// while the places keep the frames as recorded; the ground truth turns with it. The candidates
// then come from --query-descriptors (`hitpr-model embed --rotate-queries SEED`), or from
// --descriptors when it is not given. --query-fov and --place-fov keep only a forward wedge of
// the queries and of the places (a solid-state sensor's view, a map made with one); the
// queries' own descriptors then come from `hitpr-model embed --query-fov DEG`.
// --place-view-descriptors (`hitpr-model embed --place-views N`) makes the database a map with
// place views: a narrow query ranks each place by its descriptor or its nearest view, as the
// server searches such a map (docs/sensors.md, "Place views"); verification is unchanged.

#include <CLI/CLI.hpp>
#include <cstdio>
#include <fstream>
#include <string>

#include "bench/verify_eval_runner.h"
#include "model/eval/plot.h"

namespace {

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "hitpr-verify-eval: %s\n", std::string(s.message()).c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  using namespace hitpr;
  bench::VerifyEvalOptions o;
  CLI::App app{"Loop-closure verification on a sequence with poses (kitti-bev, KITTI scans)"};
  std::string pr_plot, csv, candidates_csv;
  uint64_t rotate_seed = 0;
  app.add_option("--dataset", o.dataset,
                 "kitti-bev:PATH, kitti:PATH or files:PATH (with poses), optionally #FIRST-LAST")
      ->required();
  app.add_option("--descriptors", o.descriptors, "float32 [frames, dim] .npy (hitpr-model embed)")
      ->required();
  app.add_option("--k", o.k, "candidates verified per query")
      ->capture_default_str()
      ->check(CLI::Range(1, 50));
  app.add_option("--limit", o.limit, "first N frames only (0 = all)")
      ->check(CLI::NonNegativeNumber);
  app.add_option("--exclude", o.exclude, "database = frames <= q - exclude")
      ->capture_default_str()
      ->check(CLI::PositiveNumber);
  app.add_option("--pipeline", o.pipeline, "the map pipeline whose model input the client sends")
      ->capture_default_str();
  app.add_option("--model-points", o.model_points, "points per model-input cloud")
      ->capture_default_str()
      ->check(CLI::Range(64, 1 << 20));
  app.add_option("--pr-plot", pr_plot, "precision-recall curve of `verified` (PNG)");
  app.add_option("--csv", csv, "one row per query");
  app.add_option("--candidates-csv", candidates_csv,
                 "one row per registered candidate (every query's top k, the descriptor's order)");
  auto* truth_opt = app.add_option(
      "--truth-poses", o.truth_poses,
      "the relative poses' ground truth: KITTI camera-0 poses (poses.txt), one per frame; the "
      "dataset's poses still decide the revisits");
  app.add_option("--truth-calib", o.truth_calib,
                 "the velodyne-to-camera-0 Tr for --truth-poses: the 12 numbers after "
                 "--truth-calib-key on a line of this file (KITTI's calib.txt)")
      ->needs(truth_opt);
  truth_opt->needs(app.get_option("--truth-calib"));
  app.add_option("--truth-calib-key", o.truth_calib_key,
                 "the key that starts the Tr line (e.g. '00 ' in kitti-scans/velo_to_cam_Tr.txt)")
      ->capture_default_str();
  auto* rotate_opt = app.add_option(
      "--rotate-queries", rotate_seed,
      "turn every query frame by a random yaw from this seed (places stay as recorded)");
  app.add_option("--query-descriptors", o.query_descriptors,
                 "the queries' descriptors, float32 [frames, dim] (hitpr-model embed with the "
                 "same --rotate-queries SEED and --query-fov; default: --descriptors)");
  auto* views_opt = app.add_option(
      "--place-view-descriptors", o.place_view_descriptors,
      "a map with place views: float32 [frames x N, dim] (hitpr-model embed --place-views N); "
      "a narrow query (less than 60 % of the azimuth) ranks each place by its descriptor or its "
      "nearest view, as the server does");
  app.add_option("--place-views", o.place_views, "views per place in --place-view-descriptors")
      ->capture_default_str()
      ->check(CLI::Range(1, 8))
      ->needs(views_opt);
  pointcloud::RegistrationOptions& reg = o.registration;
  app.add_option("--yaw-hypotheses", reg.yaw_hypotheses, "headings tried")
      ->capture_default_str()
      ->check(CLI::Range(1, 60));
  app.add_option("--min-overlap", o.min_overlap,
                 "verified only at least this overlap (0 = off; default: the map default)")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 1.0));
  app.add_option("--query-fov", o.query_fov_deg,
                 "queries keep only the points within +-FOV/2 degrees of forward (360 = all)")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 360.0));
  app.add_option("--place-fov", o.place_fov_deg,
                 "places keep only the points within +-FOV/2 degrees of forward (360 = all): "
                 "a map made by a forward-looking sensor")
      ->capture_default_str()
      ->check(CLI::Range(1.0, 360.0));
  app.add_option("--query-max-points", o.query_max_points,
                 "queries keep at most this many raw points (0 = all), after --query-fov")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  app.add_option("--max-ambiguity", o.max_ambiguity,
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
  app.add_flag("--warm", o.warm,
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
  if (rotate_opt->count() > 0) o.rotate_seed = rotate_seed;
  auto report = bench::RunVerifyEval(o);
  if (!report.ok()) return Fail(report.status());
  if (!candidates_csv.empty()) {
    if (auto s = report->WriteCandidatesCsv(candidates_csv); !s.ok()) return Fail(s);
  }
  if (!csv.empty()) {
    if (auto s = report->WriteCsv(csv); !s.ok()) return Fail(s);
  }
  report->Print(stdout);
  if (!pr_plot.empty()) {
    auto png = model::eval::PlotCurvesPng({report->curve}, "VERIFIED LOOP CLOSURES", "RECALL",
                                          "PRECISION");
    if (!png.ok()) return Fail(png.status());
    std::ofstream(pr_plot, std::ios::binary) << *png;
  }
  return 0;
}
