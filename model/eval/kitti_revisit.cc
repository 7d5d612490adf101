#include "model/eval/kitti_revisit.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

namespace hitpr::model::eval {

RevisitResult EvaluateRevisitWith(const std::vector<std::array<double, 3>>& positions,
                                  const std::function<std::vector<int>(int, int)>& nearest,
                                  const RevisitOptions& options) {
  RevisitResult r;
  const int n = static_cast<int>(positions.size());
  r.frames = n;
  const int one_percent_of = options.database_end >= 0 ? std::min(options.database_end, n) : n;
  r.one_percent_n = std::max(static_cast<int>(std::lround(one_percent_of / 100.0)), 1);
  const int max_n = std::max(options.max_n, r.one_percent_n);
  std::vector<int> hits(max_n + 1, 0);
  const double r2 = options.radius * options.radius;
  auto close = [&](int j, int q) {
    const double dx = positions[j][0] - positions[q][0], dy = positions[j][1] - positions[q][1];
    return dx * dx + dy * dy <= r2;
  };
  for (int q = 0; q < n; ++q) {
    const int db = std::min(DatabaseSize(options, q), n);
    if (db <= 0) continue;
    bool any = false;
    for (int j = 0; j < db && !any; ++j) any = close(j, q);
    if (!any) continue;
    if (!options.reverse_orientations.empty()) {
      // The nearest true match, and the angle of the turn between the two frames.
      int nearest_j = -1;
      double best = std::numeric_limits<double>::infinity();
      for (int j = 0; j < db; ++j) {
        const double dx = positions[j][0] - positions[q][0], dy = positions[j][1] - positions[q][1];
        if (dx * dx + dy * dy < best) {
          best = dx * dx + dy * dy;
          nearest_j = j;
        }
      }
      const auto& a = options.reverse_orientations[q];
      const auto& b = options.reverse_orientations[nearest_j];
      const double dot = std::fabs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]);
      if (2 * std::acos(std::min(1.0, dot)) <= M_PI / 2) continue;
    }
    ++r.queries;
    const std::vector<int> ranked = nearest(q, max_n);
    for (std::size_t rank = 0; rank < ranked.size(); ++rank) {
      if (close(ranked[rank], q)) {
        ++hits[rank];  // first true match at this rank
        break;
      }
    }
  }
  double cum = 0;
  for (int i = 0; i < max_n; ++i) {
    cum += hits[i];
    const double recall = r.queries ? cum / r.queries : 0;
    if (i < options.max_n) r.recall_at.push_back(recall);
    if (i + 1 == r.one_percent_n) r.recall_one_percent = recall;
  }
  return r;
}

RevisitResult EvaluateRevisit(const std::vector<std::array<double, 3>>& positions,
                              const std::vector<float>& descriptors, int dim,
                              const RevisitOptions& options) {
  return EvaluateRevisit(positions, descriptors, descriptors, dim, options);
}

RevisitResult EvaluateRevisit(const std::vector<std::array<double, 3>>& positions,
                              const std::vector<float>& query_descriptors,
                              const std::vector<float>& database_descriptors, int dim,
                              const RevisitOptions& options, int copies) {
  std::vector<std::pair<float, int>> dist;
  copies = std::max(copies, 1);
  auto nearest = [&](int q, int n) {
    const int db = DatabaseSize(options, q);
    dist.resize(db);
    for (int j = 0; j < db; ++j) {
      const float* dj = database_descriptors.data() + static_cast<std::size_t>(j) * dim;
      float best = std::numeric_limits<float>::infinity();
      for (int c = 0; c < copies; ++c) {
        const float* dq =
            query_descriptors.data() + (static_cast<std::size_t>(q) * copies + c) * dim;
        float s = 0;
        for (int k = 0; k < dim; ++k) s += (dq[k] - dj[k]) * (dq[k] - dj[k]);
        best = std::min(best, s);
      }
      dist[j] = {best, j};
    }
    const int top = std::min(n, db);
    std::partial_sort(dist.begin(), dist.begin() + top, dist.end());
    std::vector<int> out(top);
    for (int i = 0; i < top; ++i) out[i] = dist[i].second;
    return out;
  };
  return EvaluateRevisitWith(positions, nearest, options);
}

int BevPlaceDatabaseFrames(const std::string& sequence) {
  if (sequence == "00") return 3000;
  if (sequence == "02") return 3400;
  if (sequence == "05") return 1000;
  if (sequence == "06") return 600;
  return 0;
}

RevisitOptions BevPlaceProtocol(int database_frames) {
  RevisitOptions o;
  o.radius = 5.0;
  o.database_end = database_frames;
  o.query_begin = database_frames + 200;
  return o;
}

std::vector<std::pair<int, double>> Top1ByDescriptor(const std::vector<float>& query_descriptors,
                                                     const std::vector<float>& database_descriptors,
                                                     int dim, int exclude, int copies) {
  copies = std::max(copies, 1);
  const int n = static_cast<int>(database_descriptors.size() / dim);
  std::vector<std::pair<int, double>> out(n, {-1, 0.0});
  for (int q = 0; q < n; ++q) {
    double best = std::numeric_limits<double>::infinity();
    for (int j = 0; j <= q - exclude; ++j) {
      const float* dj = database_descriptors.data() + static_cast<std::size_t>(j) * dim;
      for (int c = 0; c < copies; ++c) {
        const float* dq =
            query_descriptors.data() + (static_cast<std::size_t>(q) * copies + c) * dim;
        double s = 0;
        for (int k = 0; k < dim; ++k) s += (static_cast<double>(dq[k]) - dj[k]) * (dq[k] - dj[k]);
        if (s < best) {
          best = s;
          out[q] = {j, s};
        }
      }
    }
  }
  return out;
}

F1Result EvaluateF1Max(const std::vector<std::array<double, 3>>& positions,
                       const std::vector<std::pair<int, double>>& top1, const F1Options& options) {
  F1Result r;
  const int n = static_cast<int>(positions.size());
  auto dist = [&](int a, int b) {
    return std::hypot(positions[a][0] - positions[b][0], positions[a][1] - positions[b][1]);
  };
  struct Q {
    double d;  // descriptor distance of the top-1
    bool revisit, tp, fp;
  };
  std::vector<Q> qs;
  for (int q = 0; q < n && q < static_cast<int>(top1.size()); ++q) {
    if (top1[q].first < 0 || q - options.exclude < 0) continue;
    bool revisit = false;
    for (int j = 0; j <= q - options.exclude && !revisit; ++j)
      revisit = dist(j, q) <= options.revisit_m;
    const double place = dist(top1[q].first, q);
    qs.push_back({top1[q].second, revisit, place <= options.revisit_m, place > options.far_m});
    r.revisits += revisit;
  }
  r.queries = static_cast<int>(qs.size());
  // Sweep the threshold over every distinct top-1 distance, ascending.
  std::sort(qs.begin(), qs.end(), [](const Q& a, const Q& b) { return a.d < b.d; });
  int tp = 0, fp = 0, fn_detected_revisits = 0;
  for (std::size_t i = 0; i < qs.size(); ++i) {
    tp += qs[i].tp;
    fp += qs[i].fp;
    fn_detected_revisits += qs[i].revisit;
    if (i + 1 < qs.size() && qs[i + 1].d == qs[i].d) continue;
    // Undetected revisits are false negatives; detected revisits whose top-1 is wrong are
    // neither TP nor FN (LoGG3D-Net counts them as FP only beyond far_m).
    const int fn = r.revisits - fn_detected_revisits;
    const double precision = tp + fp ? static_cast<double>(tp) / (tp + fp) : 1.0;
    const double recall = tp + fn ? static_cast<double>(tp) / (tp + fn) : 0.0;
    r.curve.push_back({qs[i].d, precision, recall});
    const double f1 = precision + recall > 0 ? 2 * precision * recall / (precision + recall) : 0;
    if (f1 > r.f1max) {
      r.f1max = f1;
      r.threshold = qs[i].d;
      r.precision = precision;
      r.recall = recall;
    }
  }
  return r;
}

}  // namespace hitpr::model::eval
