#include "model/cells.h"

#include <algorithm>
#include <cassert>
#include <limits>
#include <numeric>

namespace hitpr::model {

namespace {

// Lexicographic coordinate order: the tie-breaker that keeps everything order independent.
inline bool CoordLess(const float* p, const float* q) {
  if (p[0] != q[0]) return p[0] < q[0];
  if (p[1] != q[1]) return p[1] < q[1];
  return p[2] < q[2];
}

inline float Dist2(const float* p, const float* q) {
  const float dx = p[0] - q[0], dy = p[1] - q[1], dz = p[2] - q[2];
  return dx * dx + dy * dy + dz * dz;
}

std::vector<int32_t> FarthestPointSampling(const float* xyz, int n, int m) {
  std::vector<int32_t> centers(m);
  // Start: the point farthest from the centroid.
  double c[3] = {0, 0, 0};
  for (int i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) c[a] += xyz[3 * i + a];
  const float cf[3] = {static_cast<float>(c[0] / n), static_cast<float>(c[1] / n),
                       static_cast<float>(c[2] / n)};
  int first = 0;
  float best = -1;
  for (int i = 0; i < n; ++i) {
    const float d = Dist2(xyz + 3 * i, cf);
    if (d > best || (d == best && CoordLess(xyz + 3 * i, xyz + 3 * first))) {
      best = d;
      first = i;
    }
  }
  std::vector<float> min_d(n, std::numeric_limits<float>::infinity());
  int current = first;
  for (int s = 0; s < m; ++s) {
    centers[s] = current;
    const float* p = xyz + 3 * current;
    int next = 0;
    float far = -1;
    for (int i = 0; i < n; ++i) {
      const float d = std::min(min_d[i], Dist2(xyz + 3 * i, p));
      min_d[i] = d;
      if (d > far || (d == far && CoordLess(xyz + 3 * i, xyz + 3 * next))) {
        far = d;
        next = i;
      }
    }
    current = next;
  }
  return centers;
}

}  // namespace

Cells ComputeCells(const float* xyz, int n, int num_cells, int k) {
  assert(n >= k + 1 && num_cells >= 1 && num_cells <= n);
  Cells cells;
  cells.num_cells = num_cells;
  cells.k = k;
  cells.centers = FarthestPointSampling(xyz, n, num_cells);
  cells.neighbors.resize(static_cast<std::size_t>(num_cells) * k);
  std::vector<float> d(n);
  std::vector<int32_t> idx(n);
  for (int c = 0; c < num_cells; ++c) {
    const float* p = xyz + 3 * cells.centers[c];
    for (int i = 0; i < n; ++i) d[i] = Dist2(xyz + 3 * i, p);
    std::iota(idx.begin(), idx.end(), 0);
    auto less = [&](int32_t a, int32_t b) {
      if (d[a] != d[b]) return d[a] < d[b];
      return CoordLess(xyz + 3 * a, xyz + 3 * b);
    };
    // The k + 1 nearest include the centre itself (distance 0); it is dropped, the rest sorted.
    std::nth_element(idx.begin(), idx.begin() + k, idx.end(), less);
    std::sort(idx.begin(), idx.begin() + k + 1, less);
    std::copy(idx.begin() + 1, idx.begin() + k + 1,
              cells.neighbors.begin() + static_cast<std::ptrdiff_t>(c) * k);
  }
  return cells;
}

Cells ComputeCellsReference(const float* xyz, int n, int num_cells, int k) {
  Cells cells;
  cells.num_cells = num_cells;
  cells.k = k;
  // FPS written directly from its definition: each new centre maximises the distance to the
  // nearest centre chosen so far (recomputed from scratch every step).
  double c[3] = {0, 0, 0};
  for (int i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) c[a] += xyz[3 * i + a];
  const float cf[3] = {static_cast<float>(c[0] / n), static_cast<float>(c[1] / n),
                       static_cast<float>(c[2] / n)};
  std::vector<int> order(n);
  std::iota(order.begin(), order.end(), 0);
  std::sort(order.begin(), order.end(), [&](int a, int b) {
    const float da = Dist2(xyz + 3 * a, cf), db = Dist2(xyz + 3 * b, cf);
    if (da != db) return da > db;
    return CoordLess(xyz + 3 * a, xyz + 3 * b);
  });
  cells.centers.push_back(order[0]);
  while (static_cast<int>(cells.centers.size()) < num_cells) {
    int best_i = -1;
    float best_d = -1;
    for (int i = 0; i < n; ++i) {
      float nearest = std::numeric_limits<float>::infinity();
      for (int32_t s : cells.centers) nearest = std::min(nearest, Dist2(xyz + 3 * i, xyz + 3 * s));
      if (nearest > best_d || (nearest == best_d && CoordLess(xyz + 3 * i, xyz + 3 * best_i))) {
        best_d = nearest;
        best_i = i;
      }
    }
    cells.centers.push_back(best_i);
  }
  for (int32_t center : cells.centers) {
    std::vector<int> all(n);
    std::iota(all.begin(), all.end(), 0);
    const float* p = xyz + 3 * center;
    std::stable_sort(all.begin(), all.end(), [&](int a, int b) {
      const float da = Dist2(xyz + 3 * a, p), db = Dist2(xyz + 3 * b, p);
      if (da != db) return da < db;
      return CoordLess(xyz + 3 * a, xyz + 3 * b);
    });
    cells.neighbors.insert(cells.neighbors.end(), all.begin() + 1, all.begin() + 1 + k);
  }
  return cells;
}

}  // namespace hitpr::model
