#include "model/cells.h"

#include <algorithm>
#include <cassert>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <numeric>

namespace hitpr::model {

namespace {

// Lexicographic coordinate order: the last tie-breaker, which keeps everything order
// independent.
inline bool CoordLess(const float* p, const float* q) {
  if (p[0] != q[0]) return p[0] < q[0];
  if (p[1] != q[1]) return p[1] < q[1];
  return p[2] < q[2];
}

inline float Dist2(const float* p, const float* q) {
  const float dx = p[0] - q[0], dy = p[1] - q[1], dz = p[2] - q[2];
  return dx * dx + dy * dy + dz * dz;
}

inline uint64_t Mix(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

// What a turn about the z axis keeps of a point: its height (bit for bit: a turn does not
// touch z) and its horizontal range quantised to 2^-12 (a turn moves it by float rounding,
// ~1e-7), hashed. Ties of distances (common on gridded clouds such as lifted BEV frames,
// whose exact ties float rounding breaks differently in every heading) are broken by this key
// before the coordinates, so that a turned cloud picks the same centres and neighbours.
inline uint64_t TurnKey(const float* p) {
  const double r = std::sqrt(static_cast<double>(p[0]) * p[0] + static_cast<double>(p[1]) * p[1]);
  const int64_t rq = static_cast<int64_t>(std::floor(r * 4096.0));
  float z = p[2] == 0.f ? 0.f : p[2];
  uint32_t zbits;
  std::memcpy(&zbits, &z, 4);
  return Mix(Mix(static_cast<uint64_t>(rq)) ^ zbits);
}

// FPS arg-max: distances within kFpsTieRel of the largest are ties (float rounding of a
// turned cloud moves a small squared distance by up to ~1e-5 relative), broken by the larger
// TurnKey, then by the smaller coordinates.
constexpr float kFpsTieRel = 1e-4f;
// kNN order: squared distance quantised to 2^-16 (on a 0.4 m grid scaled by 1 / 24.9 m,
// distinct squared distances are multiples of 2.6e-4 apart and rounding noise is ~1e-9),
// then TurnKey, then coordinates.
inline uint64_t NeighbourKey(float d2, uint64_t turn_key) {
  const uint64_t dq = static_cast<uint64_t>(std::min(static_cast<double>(d2), 65536.0) * 65536.0);
  return (dq << 24) | (turn_key >> 40);
}

// Secondary tie-breakers for FPS, for points that TurnKey cannot tell apart (mirror images
// of each other on a grid): their dot product with the centroid, then their squared distance
// to the first and second centres, each quantised to 2^-20; all unchanged by a turn.
struct FpsContext {
  const float* xyz;
  const std::vector<uint64_t>* keys;
  double centroid[3];
  const std::vector<int32_t>* centers;  // chosen so far
  int64_t Quantised(int i, int what) const {
    const float* p = xyz + 3 * i;
    double v = 0;
    if (what == 0) {
      v = p[0] * centroid[0] + p[1] * centroid[1] + p[2] * centroid[2];
    } else {
      v = Dist2(p, xyz + 3 * (*centers)[what - 1]);
    }
    return static_cast<int64_t>(std::floor(v * 1048576.0));
  }
  // True when candidate a is preferred over b.
  bool Prefer(int a, int b) const {
    if ((*keys)[a] != (*keys)[b]) return (*keys)[a] > (*keys)[b];
    const int levels = 1 + std::min<int>(2, static_cast<int>(centers->size()));
    for (int w = 0; w < levels; ++w) {
      const int64_t qa = Quantised(a, w), qb = Quantised(b, w);
      if (qa != qb) return qa > qb;
    }
    return CoordLess(xyz + 3 * a, xyz + 3 * b);
  }
};

// The preferred index among those within kFpsTieRel of `best`, the largest of `d`.
int PickAmongTies(const std::vector<float>& d, float best, const FpsContext& ctx) {
  const int n = static_cast<int>(d.size());
  const float floor_value = best - kFpsTieRel * best;
  int pick = -1;
  for (int i = 0; i < n; ++i) {
    if (d[i] < floor_value) continue;
    if (pick < 0 || ctx.Prefer(i, pick)) pick = i;
  }
  return pick;
}

int ArgMaxWithTies(const std::vector<float>& d, const FpsContext& ctx) {
  const int n = static_cast<int>(d.size());
  float best = d[0];
  for (int i = 1; i < n; ++i) best = d[i] > best ? d[i] : best;
  return PickAmongTies(d, best, ctx);
}

FpsContext MakeFpsContext(const float* xyz, int n, const std::vector<uint64_t>& keys,
                          const std::vector<int32_t>& centers) {
  FpsContext ctx{xyz, &keys, {0, 0, 0}, &centers};
  for (int i = 0; i < n; ++i)
    for (int a = 0; a < 3; ++a) ctx.centroid[a] += xyz[3 * i + a];
  for (double& c : ctx.centroid) c /= n;
  return ctx;
}

std::vector<int32_t> FarthestPointSampling(const float* xyz, int n, int m,
                                           const std::vector<uint64_t>& keys) {
  std::vector<int32_t> centers;
  centers.reserve(m);
  const FpsContext ctx = MakeFpsContext(xyz, n, keys, centers);
  // Structure of arrays so that the distance update and the max reduction vectorise.
  std::vector<float> xs(n), ys(n), zs(n);
  for (int i = 0; i < n; ++i) {
    xs[i] = xyz[3 * i];
    ys[i] = xyz[3 * i + 1];
    zs[i] = xyz[3 * i + 2];
  }
  // The start: the point farthest from the origin, which is the centroid of PNV-normalised
  // input and the sensor of sensor-normalised input (where a centroid would move with the
  // resampling's choices).
  const float cf[3] = {0.f, 0.f, 0.f};
  std::vector<float> min_d(n);
  for (int i = 0; i < n; ++i) min_d[i] = Dist2(xyz + 3 * i, cf);
  int current = ArgMaxWithTies(min_d, ctx);
  std::fill(min_d.begin(), min_d.end(), std::numeric_limits<float>::infinity());
  for (int s = 0; s < m; ++s) {
    centers.push_back(current);
    const float px = xs[current], py = ys[current], pz = zs[current];
    float* md = min_d.data();
    const float* X = xs.data();
    const float* Y = ys.data();
    const float* Z = zs.data();
    // The update and the running maximum in one pass, in kLanes independent maxima so that
    // the loop vectorises (the maximum of the lanes is the maximum: no rounding involved).
    constexpr int kLanes = 16;
    float lane_max[kLanes];
    std::fill_n(lane_max, kLanes, -std::numeric_limits<float>::infinity());
    int i = 0;
    for (; i + kLanes <= n; i += kLanes) {
      for (int l = 0; l < kLanes; ++l) {
        const float dx = X[i + l] - px, dy = Y[i + l] - py, dz = Z[i + l] - pz;
        const float d = dx * dx + dy * dy + dz * dz;
        const float v = d < md[i + l] ? d : md[i + l];
        md[i + l] = v;
        lane_max[l] = v > lane_max[l] ? v : lane_max[l];
      }
    }
    float best = -std::numeric_limits<float>::infinity();
    for (; i < n; ++i) {
      const float dx = X[i] - px, dy = Y[i] - py, dz = Z[i] - pz;
      const float d = dx * dx + dy * dy + dz * dz;
      md[i] = d < md[i] ? d : md[i];
      best = md[i] > best ? md[i] : best;
    }
    for (float v : lane_max) best = v > best ? v : best;
    current = PickAmongTies(min_d, best, ctx);
  }
  return centers;
}

std::vector<uint64_t> TurnKeys(const float* xyz, int n) {
  std::vector<uint64_t> keys(n);
  for (int i = 0; i < n; ++i) keys[i] = TurnKey(xyz + 3 * i);
  return keys;
}

// The points bucketed in a grid over (x, y), for the kNN search: about four points a cell,
// at most 256 cells a side. A cloud with a non-finite coordinate gets one cell (every search
// is then the full scan it always was).
struct PointGrid {
  int side = 1;
  double min_x = 0, min_y = 0, hx = 0, hy = 0;
  std::vector<int32_t> start;  // [side * side + 1] offsets into `items`
  std::vector<int32_t> items;  // point indices, cell by cell
  int CellX(float x) const { return Clamp(hx > 0 ? std::floor((x - min_x) / hx) : 0.0); }
  int CellY(float y) const { return Clamp(hy > 0 ? std::floor((y - min_y) / hy) : 0.0); }
  int Clamp(double v) const { return static_cast<int>(std::clamp(v, 0.0, side - 1.0)); }
};

PointGrid MakeGrid(const float* xyz, int n) {
  PointGrid g;
  double max_x = -std::numeric_limits<double>::infinity(), max_y = max_x;
  g.min_x = std::numeric_limits<double>::infinity(), g.min_y = g.min_x;
  bool finite = true;
  for (int i = 0; i < n; ++i) {
    const float* p = xyz + 3 * i;
    finite = finite && std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]);
    g.min_x = std::min<double>(g.min_x, p[0]), max_x = std::max<double>(max_x, p[0]);
    g.min_y = std::min<double>(g.min_y, p[1]), max_y = std::max<double>(max_y, p[1]);
  }
  if (finite && n > 0) {
    g.side = std::clamp(static_cast<int>(std::sqrt(n / 4.0)), 1, 256);
    g.hx = (max_x - g.min_x) / g.side, g.hy = (max_y - g.min_y) / g.side;
  } else {
    g.min_x = g.min_y = 0;
  }
  const int cells = g.side * g.side;
  std::vector<int32_t> cell(n);
  g.start.assign(cells + 1, 0);
  for (int i = 0; i < n; ++i) {
    cell[i] = g.CellX(xyz[3 * i]) * g.side + g.CellY(xyz[3 * i + 1]);
    ++g.start[cell[i] + 1];
  }
  for (int c = 0; c < cells; ++c) g.start[c + 1] += g.start[c];
  g.items.resize(n);
  std::vector<int32_t> fill(g.start.begin(), g.start.end() - 1);
  for (int i = 0; i < n; ++i) g.items[fill[cell[i]]++] = i;
  return g;
}

}  // namespace

Cells ComputeCells(const float* xyz, int n, int num_cells, int k) {
  assert(n >= k + 1 && num_cells >= 1 && num_cells <= n);
  Cells cells;
  cells.num_cells = num_cells;
  cells.k = k;
  const std::vector<uint64_t> keys = TurnKeys(xyz, n);
  cells.centers = FarthestPointSampling(xyz, n, num_cells, keys);
  cells.neighbors.resize(static_cast<std::size_t>(num_cells) * k);
  // kNN per centre: the k points other than the centre least in the order (NeighbourKey,
  // coordinates, index), which is ComputeCellsReference's, searched ring by ring of grid cells
  // about the centre's own, until the k-th best so far is nearer (in quantised squared
  // distance) than any point outside the rings can be. Parallel over centres (a nested region
  // inside a parallel batch loop runs serially).
  const PointGrid grid = MakeGrid(xyz, n);
  struct Candidate {
    uint64_t key;
    int32_t index;
  };
  auto less = [&](const Candidate& a, const Candidate& b) {
    if (a.key != b.key) return a.key < b.key;
    const float* p = xyz + 3 * a.index;
    const float* q = xyz + 3 * b.index;
    if (CoordLess(p, q)) return true;
    if (CoordLess(q, p)) return false;
    return a.index < b.index;
  };
#pragma omp parallel
  {
    std::vector<Candidate> heap;
    heap.reserve(k + 1);
#pragma omp for schedule(static)
    for (int c = 0; c < num_cells; ++c) {
      const int32_t ci = cells.centers[c];
      const float* pc = xyz + 3 * ci;
      const float px = pc[0], py = pc[1], pz = pc[2];
      const int cx = grid.CellX(px), cy = grid.CellY(py);
      heap.clear();
      auto visit = [&](int gx, int gy) {
        const int cell = gx * grid.side + gy;
        for (int32_t t = grid.start[cell]; t < grid.start[cell + 1]; ++t) {
          const int32_t i = grid.items[t];
          if (i == ci) continue;
          const float* q = xyz + 3 * i;
          const float dx = q[0] - px, dy = q[1] - py, dz = q[2] - pz;
          const Candidate cand{NeighbourKey(dx * dx + dy * dy + dz * dz, keys[i]), i};
          if (static_cast<int>(heap.size()) < k) {
            heap.push_back(cand);
            std::push_heap(heap.begin(), heap.end(), less);
          } else if (cand.key <= heap.front().key && less(cand, heap.front())) {
            std::pop_heap(heap.begin(), heap.end(), less);
            heap.back() = cand;
            std::push_heap(heap.begin(), heap.end(), less);
          }
        }
      };
      for (int r = 0;; ++r) {
        const int x0 = cx - r, x1 = cx + r, y0 = cy - r, y1 = cy + r;
        for (int gx = std::max(0, x0); gx <= std::min(grid.side - 1, x1); ++gx) {
          for (int gy = std::max(0, y0); gy <= std::min(grid.side - 1, y1); ++gy) {
            if (r > 0 && gx != x0 && gx != x1 && gy != y0 && gy != y1) continue;  // inner rings
            visit(gx, gy);
          }
        }
        // Every point outside the searched block is at least `bound` away in (x, y) from the
        // centre (a side at the grid's edge has nothing beyond it).
        double bound = std::numeric_limits<double>::infinity();
        if (x0 > 0) bound = std::min(bound, px - (grid.min_x + x0 * grid.hx));
        if (x1 < grid.side - 1) bound = std::min(bound, grid.min_x + (x1 + 1) * grid.hx - px);
        if (y0 > 0) bound = std::min(bound, py - (grid.min_y + y0 * grid.hy));
        if (y1 < grid.side - 1) bound = std::min(bound, grid.min_y + (y1 + 1) * grid.hy - py);
        if (bound == std::numeric_limits<double>::infinity()) break;  // the whole grid
        if (static_cast<int>(heap.size()) < k || bound <= 0) continue;
        // Margins for the float squared distances and the cell assignment's rounding.
        const double b = bound - 1e-9 * (1 + std::abs(px) + std::abs(py));
        const uint64_t outside = NeighbourKey(static_cast<float>(b * b * (1 - 1e-6)), 0) >> 24;
        if (b > 0 && outside > (heap.front().key >> 24)) break;
      }
      std::sort_heap(heap.begin(), heap.end(), less);
      for (int j = 0; j < k; ++j)
        cells.neighbors[static_cast<std::size_t>(c) * k + j] = heap[j].index;
    }
  }
  return cells;
}

Cells ComputeCellsReference(const float* xyz, int n, int num_cells, int k) {
  Cells cells;
  cells.num_cells = num_cells;
  cells.k = k;
  const std::vector<uint64_t> keys = TurnKeys(xyz, n);
  // FPS written directly from its definition: each new centre maximises the distance to the
  // nearest centre chosen so far (recomputed from scratch every step), ties as in ComputeCells.
  const float cf[3] = {0.f, 0.f, 0.f};  // the start: farthest from the origin
  const FpsContext ctx = MakeFpsContext(xyz, n, keys, cells.centers);
  std::vector<float> d(n);
  for (int i = 0; i < n; ++i) d[i] = Dist2(xyz + 3 * i, cf);
  cells.centers.push_back(ArgMaxWithTies(d, ctx));
  while (static_cast<int>(cells.centers.size()) < num_cells) {
    for (int i = 0; i < n; ++i) {
      float nearest = std::numeric_limits<float>::infinity();
      for (int32_t s : cells.centers) nearest = std::min(nearest, Dist2(xyz + 3 * i, xyz + 3 * s));
      d[i] = nearest;
    }
    cells.centers.push_back(ArgMaxWithTies(d, ctx));
  }
  for (int32_t center : cells.centers) {
    std::vector<int> all;
    for (int i = 0; i < n; ++i)
      if (i != center) all.push_back(i);
    const float* p = xyz + 3 * center;
    std::stable_sort(all.begin(), all.end(), [&](int a, int b) {
      const uint64_t ka = NeighbourKey(Dist2(xyz + 3 * a, p), keys[a]);
      const uint64_t kb = NeighbourKey(Dist2(xyz + 3 * b, p), keys[b]);
      if (ka != kb) return ka < kb;
      return CoordLess(xyz + 3 * a, xyz + 3 * b);
    });
    cells.neighbors.insert(cells.neighbors.end(), all.begin(), all.begin() + k);
  }
  return cells;
}

}  // namespace hitpr::model
