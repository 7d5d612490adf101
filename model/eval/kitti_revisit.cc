#include "model/eval/kitti_revisit.h"

#include <algorithm>
#include <cmath>
#include <numeric>

namespace hitpr::model::eval {

RevisitResult EvaluateRevisit(const std::vector<std::array<double, 3>>& positions,
                              const std::vector<float>& descriptors, int dim,
                              const RevisitOptions& options) {
  RevisitResult r;
  const int n = static_cast<int>(positions.size());
  r.frames = n;
  r.one_percent_n = std::max(static_cast<int>(std::lround(n / 100.0)), 1);
  const int max_n = std::max(options.max_n, r.one_percent_n);
  std::vector<int> hits(max_n + 1, 0);
  const double r2 = options.radius * options.radius;
  std::vector<std::pair<float, int>> dist;
  for (int q = 0; q < n; ++q) {
    const int db = q - options.exclude + 1;  // frames 0 .. q - exclude
    if (db <= 0) continue;
    bool any = false;
    for (int j = 0; j < db && !any; ++j) {
      const double dx = positions[j][0] - positions[q][0], dy = positions[j][1] - positions[q][1];
      any = dx * dx + dy * dy <= r2;
    }
    if (!any) continue;
    ++r.queries;
    dist.resize(db);
    const float* dq = descriptors.data() + static_cast<std::size_t>(q) * dim;
    for (int j = 0; j < db; ++j) {
      const float* dj = descriptors.data() + static_cast<std::size_t>(j) * dim;
      float s = 0;
      for (int k = 0; k < dim; ++k) s += (dq[k] - dj[k]) * (dq[k] - dj[k]);
      dist[j] = {s, j};
    }
    const int top = std::min(max_n, db);
    std::partial_sort(dist.begin(), dist.begin() + top, dist.end());
    for (int rank = 0; rank < top; ++rank) {
      const int j = dist[rank].second;
      const double dx = positions[j][0] - positions[q][0], dy = positions[j][1] - positions[q][1];
      if (dx * dx + dy * dy <= r2) {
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

}  // namespace hitpr::model::eval
