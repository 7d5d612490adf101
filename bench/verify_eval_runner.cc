#include "bench/verify_eval_runner.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <random>

#include "absl/strings/str_cat.h"
#include "common/npy.h"
#include "common/status.h"
#include "pointcloud/dataset.h"
#include "pointcloud/geometry.h"
#include "pointcloud/preprocess.h"
#include "server/verification.h"

namespace hitpr::bench {

namespace {

constexpr double kPi = 3.14159265358979323846;
constexpr double kRevisitM = 10.0;   // recall@1 and the near candidates
constexpr double kPositiveM = 5.0;   // a query the decision should close
constexpr double kSuccessM = 2.0;    // a correct relative pose: translation ...
constexpr double kSuccessDeg = 5.0;  // ... and yaw
constexpr double kFalseM = 20.0;     // a verified claim this far away is a false loop closure

using Clock = std::chrono::steady_clock;

double Ms(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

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

// The points within +-fov_deg / 2 of the forward axis (+x), then at most max_points of them.
PointCloud CropQuery(const PointCloud& cloud, double fov_deg, int max_points) {
  PointCloud out = pointcloud::CropToFieldOfView(cloud, fov_deg);
  if (max_points > 0 && out.size() > static_cast<std::size_t>(max_points))
    out = pointcloud::ResampleToN(out, static_cast<std::size_t>(max_points));
  return out;
}

// What the evaluation reads: every frame's geometry (and the turned queries'), poses, the
// descriptors.
struct Inputs {
  int frames = 0;
  NpyMatrix descriptors, query_descriptors;  // query_descriptors: empty when the same
  NpyMatrix views;                           // place views: empty when none
  int views_per_place = 0;
  std::vector<char> view_present;  // per view row: not all zeros (the server leaves those out)
  std::vector<PointCloud> geometry, query_geometry;
  std::vector<Eigen::Isometry3d> pose;        // the dataset's: which frames are revisits
  std::vector<Eigen::Isometry3d> truth_pose;  // the relative poses' ground truth
  std::vector<double> query_yaw;              // the query's turn (rotate_seed)

  const NpyMatrix& queries() const {
    return query_descriptors.values.empty() ? descriptors : query_descriptors;
  }
  const PointCloud& query_cloud(int q) const {
    return query_geometry.empty() ? geometry[q] : query_geometry[q];
  }
  double Metres(int a, int b) const {
    return (pose[a].translation() - pose[b].translation()).head<2>().norm();
  }
};

absl::StatusOr<Inputs> LoadInputs(const VerifyEvalOptions& o) {
  // Any sequence of metric clouds with poses: kitti-bev frames, raw KITTI scans (through the
  // map pipeline's rasterisation, as the client converts them), or a folder of files with a
  // poses.csv. PointNetVLAD submaps are normalised model input, without a metric scale.
  auto spec = pointcloud::ParseDatasetSpec(o.dataset);
  if (spec.ok() && spec->format == pointcloud::DatasetFormat::kPnv) {
    spec = absl::InvalidArgumentError(
        "pnv submaps are normalised model input without a metric scale; expected kitti-bev, "
        "kitti or files");
  }
  if (!spec.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--dataset ", o.dataset, ": ", spec.status().message()));
  }
  HITPR_ASSIGN_OR_RETURN(auto ds, pointcloud::OpenDatasetSpec(*spec));
  for (const std::string& w : ds.warnings) std::fprintf(stderr, "%s\n", w.c_str());
  Inputs in;
  in.frames = o.limit ? std::min<int>(o.limit, static_cast<int>(ds.frames.size()))
                      : static_cast<int>(ds.frames.size());
  HITPR_ASSIGN_OR_RETURN(in.descriptors, ReadNpyFile(o.descriptors, "--descriptors", in.frames));
  if (!o.query_descriptors.empty()) {
    HITPR_ASSIGN_OR_RETURN(in.query_descriptors,
                           ReadNpyFile(o.query_descriptors, "--query-descriptors", in.frames));
    if (in.query_descriptors.cols != in.descriptors.cols) {
      return absl::InvalidArgumentError(
          absl::StrCat("--query-descriptors: ", in.query_descriptors.cols, " columns, expected ",
                       in.descriptors.cols));
    }
  }
  if (!o.place_view_descriptors.empty()) {
    if (o.place_views < 1 || o.place_views > server::MapSettings::kMaxPlaceViews) {
      return absl::InvalidArgumentError(absl::StrCat("--place-views ", o.place_views,
                                                     ": expected 1 to ",
                                                     server::MapSettings::kMaxPlaceViews));
    }
    HITPR_ASSIGN_OR_RETURN(in.views,
                           ReadNpyFile(o.place_view_descriptors, "--place-view-descriptors",
                                       in.frames * o.place_views));
    if (in.views.cols != in.descriptors.cols) {
      return absl::InvalidArgumentError(absl::StrCat("--place-view-descriptors: ", in.views.cols,
                                                     " columns, expected ", in.descriptors.cols));
    }
    in.views_per_place = o.place_views;
    const int dim = in.views.cols;
    in.view_present.resize(static_cast<std::size_t>(in.frames) * o.place_views);
    for (std::size_t v = 0; v < in.view_present.size(); ++v) {
      const float* row = in.views.values.data() + v * dim;
      in.view_present[v] = !std::all_of(row, row + dim, [](float x) { return x == 0.f; });
    }
  }
  HITPR_ASSIGN_OR_RETURN(auto pipeline, pointcloud::PipelineForInput(o.pipeline, ds.cloud_format));
  pipeline.num_points = static_cast<std::size_t>(o.model_points);
  auto make_geometry = [&](const PointCloud& cloud) -> absl::StatusOr<PointCloud> {
    pointcloud::Normalization n;
    HITPR_ASSIGN_OR_RETURN(auto input, pointcloud::Preprocess(cloud, pipeline, nullptr, &n));
    return pointcloud::MakeGeometry(pointcloud::Denormalize(input, n));
  };
  in.geometry.resize(in.frames);
  in.pose.resize(in.frames);
  in.query_yaw.assign(in.frames, 0.0);
  const bool crop = o.query_fov_deg < 360 || o.query_max_points > 0;
  if (o.rotate_seed || crop) in.query_geometry.resize(in.frames);
  std::mt19937_64 rng(o.rotate_seed.value_or(0));
  for (int i = 0; i < in.frames; ++i) {
    const auto& f = ds.frames[i];
    if (!f.pose) return absl::InvalidArgumentError(absl::StrCat(f.path, ": no pose"));
    in.pose[i] = ToIsometry(*f.pose);
    HITPR_ASSIGN_OR_RETURN(auto cloud, pointcloud::ReadFrame(ds, f));
    if (o.place_fov_deg < 360) {
      // A view the pipeline cannot use is no place (the server refuses it): no geometry, so it
      // never verifies.
      auto place = make_geometry(pointcloud::CropToFieldOfView(cloud, o.place_fov_deg));
      if (place.ok()) in.geometry[i] = std::move(*place);
    } else {
      HITPR_ASSIGN_OR_RETURN(in.geometry[i], make_geometry(cloud));
    }
    if (o.rotate_seed || crop) {
      PointCloud query = crop ? CropQuery(cloud, o.query_fov_deg, o.query_max_points) : cloud;
      if (o.rotate_seed) {
        in.query_yaw[i] = std::uniform_real_distribution<double>(0, 2 * kPi)(rng);
        pointcloud::RotateAboutZ(query, in.query_yaw[i]);
      }
      auto g = make_geometry(query);
      // A query the pipeline cannot use (too few points left) has no geometry: not verifiable.
      if (g.ok()) in.query_geometry[i] = std::move(*g);
    }
    if ((i + 1) % 500 == 0) std::fprintf(stderr, "geometry %d/%d\n", i + 1, in.frames);
  }
  in.truth_pose = in.pose;
  if (!o.truth_poses.empty()) {
    HITPR_ASSIGN_OR_RETURN(
        auto t, pointcloud::ReadKittiLidarPoses(o.truth_poses, o.truth_calib, o.truth_calib_key));
    if (t.size() < static_cast<std::size_t>(in.frames)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "--truth-poses ", o.truth_poses, ": ", t.size(), " poses; the dataset has ", in.frames));
    }
    for (int i = 0; i < in.frames; ++i) in.truth_pose[i] = ToIsometry(t[i]);
  }
  return in;
}

struct Candidate {
  int frame;
  pointcloud::RegistrationResult reg;
  bool verified;
  double t_err, yaw_err;  // against the ground truth
};

// A query's best candidate by fitness among those with rmse and ambiguity within bounds.
struct Claim {
  double fitness;
  bool correct;   // its relative pose within 2 m and 5 degrees
  bool positive;  // the query has a database frame within 5 m
};

// The top k of the database (frames 0..db-1) by descriptor distance to query q; with
// `with_views`, each frame at the nearer of its descriptor and its nearest place view (the
// all-zero views, which the server leaves out, skipped).
std::vector<int> TopK(const Inputs& in, int q, int db, int k, bool with_views) {
  const int dim = in.descriptors.cols;
  std::vector<std::pair<float, int>> dist(db);
  const float* dq = in.queries().values.data() + static_cast<std::size_t>(q) * dim;
  auto squared = [&](const float* d) {
    float s = 0;
    for (int c = 0; c < dim; ++c) s += (dq[c] - d[c]) * (dq[c] - d[c]);
    return s;
  };
  for (int j = 0; j < db; ++j) {
    float s = squared(in.descriptors.values.data() + static_cast<std::size_t>(j) * dim);
    for (int v = 0; with_views && v < in.views_per_place; ++v) {
      const std::size_t row = static_cast<std::size_t>(j) * in.views_per_place + v;
      if (in.view_present[row]) s = std::min(s, squared(in.views.values.data() + row * dim));
    }
    dist[j] = {s, j};
  }
  const int kk = std::min(k, db);
  std::partial_sort(dist.begin(), dist.begin() + kk, dist.end());
  std::vector<int> top(kk);
  for (int c = 0; c < kk; ++c) top[c] = dist[c].second;
  return top;
}

// The decision over the fitness threshold (the rmse and ambiguity bounds fixed).
void Decide(std::vector<Claim> claims, VerifyEvalReport& r) {
  std::sort(claims.begin(), claims.end(),
            [](const Claim& a, const Claim& b) { return a.fitness > b.fitness; });
  r.curve = {"VERIFIED", {}, {}};
  r.p99_fitness = NAN;
  int tp = 0, tp_positive = 0;
  for (std::size_t i = 0; i < claims.size(); ++i) {
    tp += claims[i].correct;
    tp_positive += claims[i].correct && claims[i].positive;
    const double p = static_cast<double>(tp) / static_cast<double>(i + 1);
    const double rec = r.positives ? static_cast<double>(tp_positive) / r.positives : 0;
    r.curve.x.push_back(100 * std::min(rec, 1.0));
    r.curve.y.push_back(100 * p);
    if (p >= 0.99) r.p99_fitness = claims[i].fitness, r.p99_recall = rec;
    const double f1 = p + rec > 0 ? 2 * p * rec / (p + rec) : 0;
    if (f1 > r.f1max)
      r.f1max = f1, r.f1_fitness = claims[i].fitness, r.f1_precision = p, r.f1_recall = rec;
    if (claims[i].fitness >= r.min_fitness) r.precision_at_default = p, r.recall_at_default = rec;
  }
}

}  // namespace

absl::StatusOr<VerifyEvalReport> RunVerifyEval(const VerifyEvalOptions& o) {
  HITPR_ASSIGN_OR_RETURN(const Inputs in, LoadInputs(o));
  const pointcloud::RegistrationOptions& reg = o.registration;
  VerifyEvalReport r;
  r.dataset = o.dataset;
  r.frames = in.frames;
  r.k = o.k;
  r.rotate_seed = o.rotate_seed;
  r.min_fitness = o.min_fitness;
  r.max_rmse = o.max_rmse;
  r.max_ambiguity = o.max_ambiguity;
  r.min_overlap = o.min_overlap;
  r.query_fov_deg = o.query_fov_deg;
  r.query_max_points = o.query_max_points;
  r.place_fov_deg = o.place_fov_deg;
  r.place_views = o.place_view_descriptors.empty() ? 0 : o.place_views;
  r.warm = o.warm;
  server::MapSettings thresholds;  // the map's decision, with these bounds
  thresholds.verify_min_fitness = o.min_fitness;
  thresholds.verify_max_rmse = o.max_rmse;
  thresholds.verify_max_ambiguity = o.max_ambiguity;
  thresholds.verify_min_overlap = o.min_overlap;
  std::vector<pointcloud::PreparedPlace> prepared_places;  // warm: one per frame
  if (o.warm && o.exclude < in.frames) {
    const auto t_prep = Clock::now();
    for (const PointCloud& g : in.geometry) {
      HITPR_ASSIGN_OR_RETURN(auto pp, pointcloud::PreparedPlace::Prepare(g, reg));
      prepared_places.push_back(std::move(pp));
    }
    r.prepare_ms = Ms(t_prep) / static_cast<double>(in.geometry.size());
  }
  std::vector<Claim> claims;
  for (int q = o.exclude; q < in.frames; ++q) {
    const int db = q - o.exclude + 1;
    // True matches and the nearest one (for the reverse-direction split).
    int nearest = -1;
    double nearest_d = 1e18;
    for (int j = 0; j < db; ++j) {
      const double d = in.Metres(j, q);
      if (d < nearest_d) nearest_d = d, nearest = j;
    }
    const bool revisit = nearest_d <= kRevisitM;
    const bool positive = nearest_d <= kPositiveM;
    ++r.queries;
    r.revisits += revisit;
    r.positives += positive;
    const auto t_query = Clock::now();
    auto prepared = pointcloud::PreparedQuery::Prepare(in.query_cloud(q), reg);
    if (!prepared.ok() && in.query_cloud(q).size() >= 10) return prepared.status();
    std::vector<Candidate> cands;
    const std::size_t first_candidate = r.candidates.size();
    // A map with place views answers a narrow query with them too (server/core.cc's rule).
    const bool with_views =
        in.views_per_place > 0 && pointcloud::ViewShare(in.query_cloud(q)) <
                                      server::MapSettings::kNarrowViewOfWholePlaceShare;
    r.view_queries += with_views;
    for (int frame : prepared.ok() ? TopK(in, q, db, o.k, with_views) : std::vector<int>{}) {
      const auto t0 = Clock::now();
      auto reg_result = o.warm ? prepared->RegisterTo(prepared_places[frame])
                               : prepared->RegisterTo(in.geometry[frame]);
      r.registration_ms.push_back(Ms(t0));
      if (!reg_result.ok()) continue;
      const pointcloud::RegistrationResult& res = *reg_result;
      r.icp_iterations += res.iterations;
      Candidate cand{frame, res, false, 0, 0};
      // A query turned by yaw (its points Rz(yaw) p) was taken by a sensor at pose * Rz(-yaw).
      const Eigen::Isometry3d truth = in.truth_pose[frame].inverse() * in.truth_pose[q] *
                                      Eigen::AngleAxisd(-in.query_yaw[q], Eigen::Vector3d::UnitZ());
      const Eigen::Vector3d t_est(res.translation[0], res.translation[1], res.translation[2]);
      cand.t_err = (t_est - truth.translation()).head<2>().norm();
      cand.yaw_err = std::abs(std::remainder(res.yaw - YawOf(truth.linear()), 2 * kPi)) * 180 / kPi;
      cands.push_back(cand);
      r.candidates.push_back({q, static_cast<int>(r.candidates.size() - first_candidate), frame,
                              in.Metres(frame, q), res, cand.t_err, cand.yaw_err, false});
      if (in.Metres(frame, q) <= kRevisitM) {
        r.near_t_err.push_back(cand.t_err);
        r.near_yaw_err.push_back(cand.yaw_err);
        r.near_success += cand.t_err < kSuccessM && cand.yaw_err < kSuccessDeg;
      }
    }
    r.query_ms.push_back(Ms(t_query));
    {  // The server's decision, on each candidate and across them.
      std::vector<const pointcloud::RegistrationResult*> results;
      for (const auto& c : cands) results.push_back(&c.reg);
      const std::vector<std::string> reasons = server::DecideCandidates(results, thresholds);
      for (std::size_t i = 0; i < cands.size(); ++i) {
        cands[i].verified = reasons[i].empty();
        r.candidates[first_candidate + i].verified = cands[i].verified;
      }
    }
    bool any_far = false, any_right = false;
    for (const auto& c : cands) {
      if (!c.verified) continue;
      const bool far = in.Metres(c.frame, q) > kFalseM;
      r.any_verified_far_candidates += far;
      any_far = any_far || far;
      any_right = any_right || (c.t_err < kSuccessM && c.yaw_err < kSuccessDeg);
    }
    r.any_verified_far_queries += any_far;
    r.any_verified_right_queries += any_right;
    const bool before = !cands.empty() && in.Metres(cands[0].frame, q) <= kRevisitM;
    const Candidate* best = nullptr;
    for (const auto& c : cands) {
      if (c.reg.rmse <= o.max_rmse && c.reg.ambiguity <= o.max_ambiguity &&
          (!best || c.reg.fitness > best->reg.fitness))
        best = &c;
    }
    const Candidate* first = best && best->verified ? best : (cands.empty() ? nullptr : &cands[0]);
    const bool after = first && in.Metres(first->frame, q) <= kRevisitM;
    if (revisit) {
      r.hit_before += before;
      r.hit_after += after;
      const double heading = std::abs(
          std::remainder(YawOf((in.pose[nearest].inverse() * in.pose[q]).linear()), 2 * kPi));
      if (heading > kPi / 2) {
        ++r.reverse;
        r.reverse_before += before;
        r.reverse_after += after;
        for (const auto& c : cands) {
          if (in.Metres(c.frame, q) <= kRevisitM) {
            ++r.reverse_registered;
            r.reverse_success += c.t_err < kSuccessM && c.yaw_err < kSuccessDeg;
          }
        }
      }
    }
    if (best) {
      const bool correct = best->t_err < kSuccessM && best->yaw_err < kSuccessDeg;
      claims.push_back({best->reg.fitness, correct, positive});
      const bool far = in.Metres(best->frame, q) > kFalseM;
      if (correct) r.correct_overlap.push_back(best->reg.overlap);
      if (far) r.far_overlap.push_back(best->reg.overlap);
      if (best->verified) {
        ++r.verified_claims;
        r.verified_correct += correct;
        r.verified_correct_positive += correct && positive;
        if (far) {
          ++r.verified_far;
          r.verified_far_max_fitness = std::max(r.verified_far_max_fitness, best->reg.fitness);
        }
      }
    }
    if (best && best->verified) {
      r.verified_t_err.push_back(best->t_err);
      r.verified_yaw_err.push_back(best->yaw_err);
    }
    VerifyEvalQuery row;
    row.query = q;
    row.query_points = static_cast<int>(in.query_cloud(q).size());
    if (!cands.empty()) row.top1 = cands[0].frame, row.top1_m = in.Metres(cands[0].frame, q);
    if (best) {
      row.claim = best->frame;
      row.claim_m = in.Metres(best->frame, q);
      row.claim_fitness = best->reg.fitness;
      row.claim_rmse = best->reg.rmse;
      row.claim_t_err = best->t_err;
      row.claim_yaw_err_deg = best->yaw_err;
      row.claim_ambiguity = best->reg.ambiguity;
      row.claim_overlap = best->reg.overlap;
      row.claim_overlap_points = best->reg.overlap_points;
      row.verified = best->verified;
    }
    r.rows.push_back(row);
  }
  Decide(std::move(claims), r);
  return r;
}

absl::Status VerifyEvalReport::WriteCsv(const std::string& path) const {
  std::FILE* out = std::fopen(path.c_str(), "w");
  if (!out) return absl::InvalidArgumentError(absl::StrCat("--csv ", path, ": cannot be written"));
  std::fprintf(
      out,
      "query,top1,top1_m,claim,claim_m,claim_fitness,claim_rmse,claim_t_err,claim_yaw_"
      "err_deg,verified,claim_ambiguity,claim_overlap,query_points,claim_overlap_points\n");
  for (const VerifyEvalQuery& q : rows) {
    std::fprintf(out, "%d,%d,%.2f,%d,%.2f,%.4f,%.4f,%.3f,%.3f,%d,%.4f,%.4f,%d,%d\n", q.query,
                 q.top1, q.top1_m, q.claim, q.claim_m, q.claim_fitness, q.claim_rmse, q.claim_t_err,
                 q.claim_yaw_err_deg, q.verified ? 1 : 0, q.claim_ambiguity, q.claim_overlap,
                 q.query_points, q.claim_overlap_points);
  }
  return std::fclose(out) == 0
             ? absl::OkStatus()
             : absl::InternalError(absl::StrCat("--csv ", path, ": the write failed"));
}

absl::Status VerifyEvalReport::WriteCandidatesCsv(const std::string& path) const {
  std::FILE* out = std::fopen(path.c_str(), "w");
  if (!out) {
    return absl::InvalidArgumentError(
        absl::StrCat("--candidates-csv ", path, ": cannot be written"));
  }
  std::fprintf(out,
               "query,rank,frame,metres,fitness,rmse,ambiguity,overlap,overlap_points,place_"
               "points,query_points,t_err,yaw_err_deg,verified,view_share,place_view_share\n");
  for (const VerifyEvalCandidate& c : candidates) {
    std::fprintf(out, "%d,%d,%d,%.2f,%.4f,%.4f,%.4f,%.4f,%d,%d,%d,%.3f,%.3f,%d,%.3f,%.3f\n",
                 c.query, c.rank, c.frame, c.metres, c.reg.fitness, c.reg.rmse, c.reg.ambiguity,
                 c.reg.overlap, c.reg.overlap_points, c.reg.place_points, c.reg.query_points,
                 c.t_err, c.yaw_err_deg, c.verified ? 1 : 0, c.reg.view_share,
                 c.reg.place_view_share);
  }
  return std::fclose(out) == 0
             ? absl::OkStatus()
             : absl::InternalError(absl::StrCat("--candidates-csv ", path, ": the write failed"));
}

void VerifyEvalReport::Print(std::FILE* out) const {
  std::fprintf(
      out,
      "%s: %d frames, %d queries (%d revisits within 10 m, %d with a frame within 5 m), "
      "k = %d%s\n",
      dataset.c_str(), frames, queries, revisits, positives, k,
      rotate_seed
          ? absl::StrCat(", every query turned by a random yaw (seed ", *rotate_seed, ")").c_str()
          : "");
  if (query_fov_deg < 360 || query_max_points > 0) {
    std::fprintf(out, "queries: the points within +-%.0f deg of forward, at most %d of them\n",
                 query_fov_deg / 2, query_max_points);
  }
  if (place_fov_deg < 360) {
    std::fprintf(out, "places: the points within +-%.0f deg of forward\n", place_fov_deg / 2);
  }
  if (place_views > 0) {
    std::fprintf(out, "place views: %d per place, searched for %d narrow queries of %d\n",
                 place_views, view_queries, queries);
  }
  std::fprintf(out, "recall@1 (10 m): %.1f by descriptor, %.1f after verification re-ranking\n",
               100.0 * hit_before / std::max(revisits, 1),
               100.0 * hit_after / std::max(revisits, 1));
  std::fprintf(out,
               "claims by fitness >= %.2f (rmse <= %.2f m, ambiguity <= %.2f): precision %.1f, "
               "recall %.1f; F1max %.3f at fitness %.3f (P %.1f R %.1f)\n",
               min_fitness, max_rmse, max_ambiguity, 100 * precision_at_default,
               100 * recall_at_default, f1max, f1_fitness, 100 * f1_precision, 100 * f1_recall);
  std::fprintf(out,
               "the decision (server/verification.h, overlap >= %.2f): %d verified, precision "
               "%.1f, recall %.1f\n",
               min_overlap, verified_claims,
               100.0 * verified_correct / std::max(verified_claims, 1),
               100.0 * verified_correct_positive / std::max(positives, 1));
  std::fprintf(out,
               "false loop closures (verified claims more than 20 m away): %d of %d verified "
               "claims (their best fitness %.3f); overlap >= %.2f required\n",
               verified_far, verified_claims, verified_far_max_fitness, min_overlap);
  std::fprintf(out,
               "as the server answers (every verified candidate): %d queries with a verified "
               "candidate more than 20 m away (%d candidates); %d queries with a right one (< 2 m, "
               "< 5 deg)\n",
               any_verified_far_queries, any_verified_far_candidates, any_verified_right_queries);
  std::fprintf(out,
               "claim overlap: correct claims median %.3f p5 %.3f p1 %.3f (%zu); claims more than "
               "20 m away median %.3f p95 %.3f max %.3f (%zu)\n",
               Percentile(correct_overlap, 0.5), Percentile(correct_overlap, 0.05),
               Percentile(correct_overlap, 0.01), correct_overlap.size(),
               Percentile(far_overlap, 0.5), Percentile(far_overlap, 0.95),
               Percentile(far_overlap, 1.0), far_overlap.size());
  std::fprintf(out, "precision >= 99 %% down to fitness %.4f (recall there %.1f)\n", p99_fitness,
               100 * p99_recall);
  std::fprintf(out,
               "relative pose of %zu candidates within 10 m: translation median %.3f m p95 %.3f "
               "m, yaw median %.3f deg p95 %.3f deg, success (< 2 m, < 5 deg) %.1f %%\n",
               near_t_err.size(), Percentile(near_t_err, 0.5), Percentile(near_t_err, 0.95),
               Percentile(near_yaw_err, 0.5), Percentile(near_yaw_err, 0.95),
               100.0 * near_success / std::max<std::size_t>(near_t_err.size(), 1));
  std::fprintf(out,
               "relative pose of the %zu verified loop closures (what a back end receives): "
               "translation median %.3f m p95 %.3f m, yaw median %.3f deg p95 %.3f deg\n",
               verified_t_err.size(), Percentile(verified_t_err, 0.5),
               Percentile(verified_t_err, 0.95), Percentile(verified_yaw_err, 0.5),
               Percentile(verified_yaw_err, 0.95));
  std::fprintf(out,
               "reverse-direction revisits: %d; recall@1 %.1f by descriptor, %.1f after; "
               "registration success %.1f %% of %d candidates within 10 m\n",
               reverse, 100.0 * reverse_before / std::max(reverse, 1),
               100.0 * reverse_after / std::max(reverse, 1),
               100.0 * reverse_success / std::max(reverse_registered, 1), reverse_registered);
  std::fprintf(out,
               "time per registered candidate%s: median %.2f ms, p95 %.2f ms (%zu registrations, "
               "1 thread); per query (preparation + %d candidates): median %.1f ms, p95 %.1f ms\n",
               warm ? " (place sides prepared beforehand)" : "", Percentile(registration_ms, 0.5),
               Percentile(registration_ms, 0.95), registration_ms.size(), k,
               Percentile(query_ms, 0.5), Percentile(query_ms, 0.95));
  std::fprintf(out, "ICP iterations per registration (coarse and fine stages): mean %.2f\n",
               static_cast<double>(icp_iterations) /
                   static_cast<double>(std::max<std::size_t>(registration_ms.size(), 1)));
  if (warm)
    std::fprintf(out, "preparing one place side: %.2f ms (mean over every frame)\n", prepare_ms);
}

}  // namespace hitpr::bench
