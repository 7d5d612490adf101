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
  r.one_percent_n = std::max(static_cast<int>(std::lround(n / 100.0)), 1);
  const int max_n = std::max(options.max_n, r.one_percent_n);
  std::vector<int> hits(max_n + 1, 0);
  const double r2 = options.radius * options.radius;
  auto close = [&](int j, int q) {
    const double dx = positions[j][0] - positions[q][0], dy = positions[j][1] - positions[q][1];
    return dx * dx + dy * dy <= r2;
  };
  for (int q = 0; q < n; ++q) {
    const int db = q - options.exclude + 1;  // frames 0 .. q - exclude
    if (db <= 0) continue;
    bool any = false;
    for (int j = 0; j < db && !any; ++j) any = close(j, q);
    if (!any) continue;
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
    const int db = q - options.exclude + 1;
    dist.resize(db);
    for (int j = 0; j < db; ++j) {
      const float* dj = database_descriptors.data() + static_cast<std::size_t>(j) * dim;
      float best = std::numeric_limits<float>::infinity();
      for (int c = 0; c < copies; ++c) {
        const float* dq = query_descriptors.data() + (static_cast<std::size_t>(q) * copies + c) * dim;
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

}  // namespace hitpr::model::eval
