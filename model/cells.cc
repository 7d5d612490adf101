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
  // Structure of arrays so that the distance update and the max reduction vectorise.
  std::vector<float> xs(n), ys(n), zs(n);
  double c[3] = {0, 0, 0};
  for (int i = 0; i < n; ++i) {
    xs[i] = xyz[3 * i];
    ys[i] = xyz[3 * i + 1];
    zs[i] = xyz[3 * i + 2];
    for (int a = 0; a < 3; ++a) c[a] += xyz[3 * i + a];
  }
  const float cf[3] = {static_cast<float>(c[0] / n), static_cast<float>(c[1] / n),
                       static_cast<float>(c[2] / n)};
  std::vector<float> min_d(n);
  for (int i = 0; i < n; ++i) min_d[i] = Dist2(xyz + 3 * i, cf);
  // The arg-max with coordinate tie-break: the max value first (vectorised), then the
  // coordinate-smallest point holding it.
  auto argmax = [&]() {
    float best = min_d[0];
    for (int i = 1; i < n; ++i) best = min_d[i] > best ? min_d[i] : best;
    int pick = -1;
    for (int i = 0; i < n; ++i) {
      if (min_d[i] == best && (pick < 0 || CoordLess(xyz + 3 * i, xyz + 3 * pick))) pick = i;
    }
    return pick;
  };
  int current = argmax();  // the start: the point farthest from the centroid
  std::fill(min_d.begin(), min_d.end(), std::numeric_limits<float>::infinity());
  for (int s = 0; s < m; ++s) {
    centers[s] = current;
    const float px = xs[current], py = ys[current], pz = zs[current];
    float* md = min_d.data();
    const float* X = xs.data();
    const float* Y = ys.data();
    const float* Z = zs.data();
    for (int i = 0; i < n; ++i) {
      const float dx = X[i] - px, dy = Y[i] - py, dz = Z[i] - pz;
      const float d = dx * dx + dy * dy + dz * dz;
      md[i] = d < md[i] ? d : md[i];
    }
    current = argmax();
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
  // kNN per centre: one pass over vectorised squared distances keeping the k + 1 best in a
  // max-heap (most points are rejected by one comparison with its top); the coordinate
  // tie-break orders equal distances. Parallel over centres (a nested region inside a
  // parallel batch loop runs serially).
  std::vector<float> xs(n), ys(n), zs(n);
  for (int i = 0; i < n; ++i) {
    xs[i] = xyz[3 * i];
    ys[i] = xyz[3 * i + 1];
    zs[i] = xyz[3 * i + 2];
  }
#pragma omp parallel
  {
    std::vector<float> d(n);
    std::vector<int32_t> heap;
    heap.reserve(k + 1);
#pragma omp for schedule(static)
    for (int c = 0; c < num_cells; ++c) {
      const int32_t ci = cells.centers[c];
      const float px = xs[ci], py = ys[ci], pz = zs[ci];
      for (int i = 0; i < n; ++i) {
        const float dx = xs[i] - px, dy = ys[i] - py, dz = zs[i] - pz;
        d[i] = dx * dx + dy * dy + dz * dz;
      }
      auto less = [&](int32_t a, int32_t b) {
        if (d[a] != d[b]) return d[a] < d[b];
        return CoordLess(xyz + 3 * a, xyz + 3 * b);
      };
      heap.clear();
      for (int i = 0; i <= k; ++i) heap.push_back(i);
      std::make_heap(heap.begin(), heap.end(), less);
      for (int i = k + 1; i < n; ++i) {
        if (d[i] > d[heap.front()]) continue;  // the common case: not among the k + 1 best
        if (less(i, heap.front())) {
          std::pop_heap(heap.begin(), heap.end(), less);
          heap.back() = i;
          std::push_heap(heap.begin(), heap.end(), less);
        }
      }
      std::sort_heap(heap.begin(), heap.end(), less);
      // The k + 1 nearest include the centre itself (distance 0); it is dropped.
      std::copy(heap.begin() + 1, heap.end(),
                cells.neighbors.begin() + static_cast<std::ptrdiff_t>(c) * k);
    }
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
