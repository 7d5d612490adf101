#pragma once

// The loop-closure verification evaluation behind hitpr-verify-eval (bench/verify_eval.cc), with
// the server's own pieces: each frame's geometry as the client and server make it (the map
// pipeline's model input, de-normalised, pointcloud::MakeGeometry), candidates by descriptor
// (a `hitpr-model embed` .npy), pointcloud::Register on each of the top k, the map's default
// thresholds, the KITTI revisit protocol's database (frames <= q - exclude).

#include <cstdint>
#include <cstdio>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "model/eval/plot.h"
#include "pointcloud/registration.h"
#include "server/types.h"

namespace hitpr::bench {

struct VerifyEvalOptions {
  std::string dataset;      // kitti-bev:PATH, kitti:PATH or files:PATH, optionally #FIRST-LAST
  std::string descriptors;  // float32 [frames, dim] .npy
  std::string query_descriptors;  // with rotate_seed: the turned queries' descriptors
  // A map with place views (docs/sensors.md, "Place views"): `place_views` descriptors per
  // frame, float32 [frames x place_views, dim] (`hitpr-model embed --place-views N`), frame f's
  // at rows f x N ... f x N + N - 1. A narrow query (pointcloud::ViewShare of its cloud below
  // MapSettings::kNarrowViewOfWholePlaceShare) ranks each place by the nearer of its
  // descriptor and its nearest view that is not all zeros, as the server searches such a map;
  // empty: no views.
  std::string place_view_descriptors;
  int place_views = 8;
  std::string pipeline = "bev-disc";
  int model_points = 4096;
  int k = 10;         // candidates verified per query
  int limit = 0;      // the first N frames only (0 = all)
  int exclude = 100;  // database = frames <= q - exclude
  // The relative poses' ground truth: KITTI camera-0 poses and the velodyne-to-camera Tr (the
  // 12 numbers after truth_calib_key on a line of truth_calib); empty: the dataset's poses.
  std::string truth_poses, truth_calib, truth_calib_key = "Tr:";
  // Turn every query frame about the vertical axis by a random yaw from this seed; the places
  // keep the frames as recorded, the ground truth turns with the query.
  std::optional<uint64_t> rotate_seed;
  // Queries as another sensor would see the place: only the points within +-query_fov_deg / 2
  // of the sensor's forward axis (360 = all), then at most query_max_points of them (a
  // deterministic subsample; 0 = all), before the geometry is made. The places keep the frames.
  double query_fov_deg = 360;
  int query_max_points = 0;
  // Places as a forward-looking sensor maps them: each place's geometry from its points within
  // +-place_fov_deg / 2 of forward (360 = all), as a map made with that sensor holds it.
  double place_fov_deg = 360;
  pointcloud::RegistrationOptions registration;
  double min_fitness = server::MapSettings::kDefaultVerifyMinFitness;
  double max_rmse = server::MapSettings::kDefaultVerifyMaxRmse;
  double max_ambiguity = server::MapSettings::kDefaultVerifyMaxAmbiguity;
  double min_overlap = server::MapSettings::kDefaultVerifyMinOverlap;
  // Prepare every frame's place side once first (the server's cache, warm).
  bool warm = false;
};

// One query's outcome (a CSV row): its top-1 by descriptor and its claim, the best candidate by
// fitness among those with rmse and ambiguity within bounds (-1 frames: none).
struct VerifyEvalQuery {
  int query = 0;
  int top1 = -1;
  double top1_m = -1;
  int claim = -1;
  double claim_m = -1, claim_fitness = 0, claim_rmse = 0, claim_t_err = -1, claim_yaw_err_deg = -1,
         claim_ambiguity = -1, claim_overlap = -1;
  int query_points = 0;          // the query's geometry
  int claim_overlap_points = 0;  // the claim's place points where the query looked
  bool verified = false;
};

// One registered candidate (a --candidates-csv row): every candidate of every query, in the
// descriptor's order, with its registration and the decision on it alone.
struct VerifyEvalCandidate {
  int query = 0, rank = 0, frame = 0;
  double metres = 0;  // the candidate's distance from the query (the dataset's poses)
  pointcloud::RegistrationResult reg;
  double t_err = 0, yaw_err_deg = 0;  // against the ground truth's relative pose
  bool verified = false;
};

struct VerifyEvalReport {
  std::string dataset;
  int frames = 0, queries = 0, k = 0;
  int revisits = 0;   // a database frame within 10 m
  int positives = 0;  // ... within 5 m
  std::optional<uint64_t> rotate_seed;
  int hit_before = 0, hit_after = 0;  // recall@1 (10 m) by descriptor, after re-ranking
  double min_fitness = 0, max_rmse = 0, max_ambiguity = 0, min_overlap = 0;
  double query_fov_deg = 360;
  int query_max_points = 0;
  double place_fov_deg = 360;
  int place_views = 0;   // views per place searched for narrow queries (0: none)
  int view_queries = 0;  // queries that searched the place views
  // False loop closures: verified claims whose place lies more than 20 m from the query.
  int verified_claims = 0, verified_far = 0;
  int verified_correct = 0, verified_correct_positive = 0;  // the decision's precision and recall
  double verified_far_max_fitness = 0;
  // What the server answers: every candidate that passes the decision is VERIFIED, not only
  // the claim. Queries with a verified candidate more than 20 m away (and those candidates),
  // and queries with a right verified candidate (within 2 m and 5 degrees of the truth).
  int any_verified_far_queries = 0, any_verified_far_candidates = 0, any_verified_right_queries = 0;
  // The overlap of the correct claims, and of the claims more than 20 m away (before the
  // overlap bound).
  std::vector<double> correct_overlap, far_overlap;
  // The loop-closure decision over the fitness threshold.
  double precision_at_default = 0, recall_at_default = 0;
  double f1max = 0, f1_fitness = 0, f1_precision = 0, f1_recall = 0;
  double p99_fitness = 0,
         p99_recall = 0;     // the lowest threshold with precision >= 99 % (NaN: none)
  model::eval::Curve curve;  // recall (x) against precision (y), in percent
  // Relative-pose errors of the registrations of candidates within 10 m, and of the verified
  // claims alone (what a back end receives).
  std::vector<double> near_t_err, near_yaw_err, verified_t_err, verified_yaw_err;
  int near_success = 0;  // < 2 m and < 5 degrees
  // Reverse-direction revisits (heading > 90 degrees from the true match's).
  int reverse = 0, reverse_before = 0, reverse_after = 0, reverse_registered = 0,
      reverse_success = 0;
  std::vector<double> registration_ms, query_ms;
  int64_t icp_iterations = 0;
  bool warm = false;
  double prepare_ms = 0;  // warm: preparing one place side, mean
  std::vector<VerifyEvalQuery> rows;
  std::vector<VerifyEvalCandidate> candidates;

  void Print(std::FILE* out) const;
  absl::Status WriteCsv(const std::string& path) const;
  absl::Status WriteCandidatesCsv(const std::string& path) const;
};

absl::StatusOr<VerifyEvalReport> RunVerifyEval(const VerifyEvalOptions& options);

}  // namespace hitpr::bench
