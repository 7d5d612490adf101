#include "pointcloud/registration.h"

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cassert>
#include <cmath>
#include <limits>
#include <memory>
#include <nanoflann.hpp>
#include <unordered_set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "pointcloud/bev.h"
#include "pointcloud/preprocess.h"

namespace hitpr::pointcloud {

namespace {

constexpr double kPi = 3.14159265358979323846;

}  // namespace

namespace internal {

// atan2(y, x) in [-pi, pi] within 1e-7 rad: atan on [0, 1] by the polynomial of Abramowitz and
// Stegun 4.4.49 (error at most 2e-8), then the octant. Several times cheaper than std::atan2,
// which was a third of the polar grid's cost; a point moves to the next sector only when it
// lies within 1e-7 rad of a sector boundary.
double FastAtan2(double y, double x) {
  const double ax = std::abs(x), ay = std::abs(y);
  const double hi = std::max(ax, ay), lo = std::min(ax, ay);
  if (hi == 0) return 0;
  const double t = lo / hi, t2 = t * t;
  double a =
      t * (1 + t2 * (-0.3333314528 +
                     t2 * (0.1999355085 +
                           t2 * (-0.1420889944 +
                                 t2 * (0.1065626393 +
                                       t2 * (-0.0752896400 +
                                             t2 * (0.0429096138 +
                                                   t2 * (-0.0161657367 + t2 * 0.0028662257))))))));
  if (ay > ax) a = kPi / 2 - a;
  if (x < 0) a = kPi - a;
  return std::signbit(y) ? -a : a;
}

}  // namespace internal

namespace {

// nanoflann's view of a PointCloud.
struct CloudAdaptor {
  const PointCloud& cloud;
  std::size_t kdtree_get_point_count() const { return cloud.size(); }
  float kdtree_get_pt(std::size_t i, std::size_t dim) const { return cloud.point(i)[dim]; }
  template <class Box>
  bool kdtree_get_bbox(Box&) const {
    return false;
  }
};
using KdTree =
    nanoflann::KDTreeSingleIndexAdaptor<nanoflann::L2_Simple_Adaptor<float, CloudAdaptor>,
                                        CloudAdaptor, 3, uint32_t>;

// Points per k-d tree leaf.
constexpr std::size_t kLeafSize = 10;

struct Transform4 {
  double yaw = 0;
  Eigen::Vector3d t = Eigen::Vector3d::Zero();
};

// A Transform4 with its rotation evaluated once, for applying it to many points.
struct Posed {
  explicit Posed(const Transform4& T) : c(std::cos(T.yaw)), s(std::sin(T.yaw)), t(T.t) {}
  double c, s;
  Eigen::Vector3d t;
  Eigen::Vector3d Apply(const float* p) const {
    return {c * p[0] - s * p[1] + t.x(), s * p[0] + c * p[1] + t.y(), p[2] + t.z()};
  }
};

// One real point per voxel of `voxel` metres (the one nearest the voxel's centroid; ties by
// coordinates), so that the query keeps its own measurements (voxel centroids would bias the
// alignment) at an even density. Independent of the input order.
PointCloud VoxelRepresentatives(const PointCloud& cloud, float voxel) {
  const VoxelGroups groups = GroupByVoxel(cloud, voxel);
  PointCloud out;
  out.Reserve(groups.size(), false);
  for (std::size_t v = 0; v < groups.size(); ++v) {
    const uint32_t* first = groups.order.data() + groups.starts[v];
    const uint32_t* last = groups.order.data() + groups.starts[v + 1];
    double c[3] = {0, 0, 0};
    for (const uint32_t* i = first; i != last; ++i) {
      for (int k = 0; k < 3; ++k) c[k] += cloud.point(*i)[k];
    }
    const double n = static_cast<double>(last - first);
    for (double& ck : c) ck /= n;
    auto d2 = [&](std::size_t i) {
      const float* p = cloud.point(i);
      return (p[0] - c[0]) * (p[0] - c[0]) + (p[1] - c[1]) * (p[1] - c[1]) +
             (p[2] - c[2]) * (p[2] - c[2]);
    };
    std::size_t best = *first;
    double best_d2 = d2(best);
    for (const uint32_t* i = first + 1; i != last; ++i) {
      const double d = d2(*i);
      const float* p = cloud.point(*i);
      const float* b = cloud.point(best);
      if (d < best_d2 || (d == best_d2 && std::lexicographical_compare(p, p + 3, b, b + 3))) {
        best = *i;
        best_d2 = d;
      }
    }
    const float* p = cloud.point(best);
    out.Add(p[0], p[1], p[2]);
  }
  return out;
}

// Ring x sector grid of the highest point above the cloud's lowest (0 = empty).
Eigen::MatrixXf PolarGrid(const PointCloud& cloud, const RegistrationOptions& o) {
  Eigen::MatrixXf grid = Eigen::MatrixXf::Zero(o.rings, o.sectors);
  float zmin = std::numeric_limits<float>::infinity();
  for (std::size_t i = 0; i < cloud.size(); ++i) zmin = std::min(zmin, cloud.z(i));
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const float x = cloud.x(i), y = cloud.y(i);
    const double r =
        std::sqrt(static_cast<double>(x) * x + static_cast<double>(y) * y);  // not hypot: slow
    if (r >= o.max_range) continue;
    const int ring = std::min(o.rings - 1, static_cast<int>(r / o.max_range * o.rings));
    const double a = internal::FastAtan2(y, x) + kPi;  // [0, 2 pi]
    const int sector = std::min(o.sectors - 1, static_cast<int>(a / (2 * kPi) * o.sectors));
    grid(ring, sector) = std::max(grid(ring, sector), cloud.z(i) - zmin + 0.1f);
  }
  return grid;
}

// The fractional offset, in [-0.5, 0.5], of the vertex of the parabola through the scores at
// s - 1, s and s + 1 of a local maximum at s (0 when they do not bend down): the peak between
// the bins. A turned query's true heading lies anywhere within its bin, up to half a bin (3
// degrees for the polar grid) from the bin's centre.
double PeakOffset(double left, double centre, double right) {
  const double bend = left - 2 * centre + right;
  if (!(bend < 0)) return 0;
  return std::clamp(0.5 * (left - right) / bend, -0.5, 0.5);
}

// The `count` highest local maxima of a circular correlation (only those above 0 when
// `positive_only`), best first (ties: the smaller shift), as shifts in bins, each refined between
// the bins when `refine`.
std::vector<double> BestPeaks(const std::vector<double>& score, int count, bool refine,
                              bool positive_only) {
  const int bins = static_cast<int>(score.size());
  auto at = [&](int s) { return score[(s + bins) % bins]; };
  std::vector<int> order;
  for (int s = 0; s < bins; ++s) {
    if ((!positive_only || score[s] > 0) && score[s] >= at(s - 1) && score[s] >= at(s + 1))
      order.push_back(s);
  }
  std::sort(order.begin(), order.end(),
            [&](int a, int b) { return score[a] != score[b] ? score[a] > score[b] : a < b; });
  if (static_cast<int>(order.size()) > count) order.resize(count);
  std::vector<double> peaks;
  for (int s : order)
    peaks.push_back(s + (refine ? PeakOffset(at(s - 1), score[s], at(s + 1)) : 0));
  return peaks;
}

// The `count` best sector shifts s (a query point at sector j sits at sector j + s in the
// place), as yaw angles, best first; local maxima of the column-cosine correlation, each
// refined between the sectors when `refine`.
std::vector<double> YawHypotheses(const Eigen::Ref<const Eigen::MatrixXf>& q,
                                  const Eigen::MatrixXf& p, int count, bool refine) {
  const int sectors = static_cast<int>(q.cols());
  Eigen::VectorXf qn = q.colwise().norm(), pn = p.colwise().norm();
  std::vector<double> score(sectors, 0.0);
  for (int s = 0; s < sectors; ++s) {
    double sum = 0;
    for (int j = 0; j < sectors; ++j) {
      const int k = (j + s) % sectors;
      if (qn[j] > 0 && pn[k] > 0) sum += q.col(j).dot(p.col(k)) / (qn[j] * pn[k]);
    }
    score[s] = sum;
  }
  std::vector<double> yaws = BestPeaks(score, count, refine, /*positive_only=*/false);
  for (double& y : yaws) y = 2 * kPi * y / sectors;
  return yaws;
}

// Orientation histogram: over [0, pi) in kOrientationBins bins, the direction of the local
// line structure around up to kOrientationSamples points of the cloud (the major axis of the
// 2-D covariance of its neighbours within kOrientationRadius), weighted by how line-like the
// neighbourhood is, (l1 - l2) / l1. A translation leaves it alone; a turn by yaw shifts it
// circularly by yaw (mod pi).
constexpr int kOrientationBins = 90;  // 2 degrees
constexpr int kOrientationSamples = 200;
constexpr float kOrientationRadius = 1.2f;
std::vector<float> OrientationHistogram(const PointCloud& cloud, const KdTree& tree) {
  std::vector<float> h(kOrientationBins, 0.f);
  const std::size_t n = cloud.size();
  const std::size_t stride = std::max<std::size_t>(1, n / kOrientationSamples);
  std::vector<std::pair<uint32_t, float>> found;
  const nanoflann::SearchParams params(32, 0.f, /*sorted=*/false);
  for (std::size_t i = 0; i < n; i += stride) {
    found.clear();
    tree.radiusSearch(cloud.point(i), kOrientationRadius * kOrientationRadius, found, params);
    if (found.size() < 5) continue;
    double mx = 0, my = 0;
    for (const auto& f : found) mx += cloud.x(f.first), my += cloud.y(f.first);
    mx /= static_cast<double>(found.size());
    my /= static_cast<double>(found.size());
    double cxx = 0, cyy = 0, cxy = 0;
    for (const auto& f : found) {
      const double dx = cloud.x(f.first) - mx, dy = cloud.y(f.first) - my;
      cxx += dx * dx, cyy += dy * dy, cxy += dx * dy;
    }
    const double half_diff = 0.5 * (cxx - cyy), root = std::hypot(half_diff, cxy);
    const double l1 = 0.5 * (cxx + cyy) + root, l2 = 0.5 * (cxx + cyy) - root;
    if (!(l1 > 0)) continue;
    const double weight = (l1 - l2) / l1;
    double angle = 0.5 * std::atan2(cxy, half_diff);  // the major axis, (-pi/2, pi/2]
    if (angle < 0) angle += kPi;
    // Linear interpolation between the two nearest bin centres.
    const double u = angle / kPi * kOrientationBins - 0.5;
    const double lo = std::floor(u), frac = u - lo;
    const int a = (static_cast<int>(lo) + kOrientationBins) % kOrientationBins;
    h[a] += static_cast<float>(weight * (1 - frac));
    h[(a + 1) % kOrientationBins] += static_cast<float>(weight * frac);
  }
  // Smooth with [1 2 1] / 4 (the directions of a wall seen from two places differ by noise).
  std::vector<float> out(kOrientationBins);
  for (int b = 0; b < kOrientationBins; ++b) {
    out[b] = 0.25f * h[(b + kOrientationBins - 1) % kOrientationBins] + 0.5f * h[b] +
             0.25f * h[(b + 1) % kOrientationBins];
  }
  return out;
}

// The `count` best circular shifts of the query's orientation histogram onto the place's, as
// yaw angles in [0, pi) (refined ones may lie just outside), best first; local maxima of the
// correlation.
std::vector<double> OrientationHypotheses(const std::vector<float>& q, const std::vector<float>& p,
                                          int count, bool refine) {
  const int bins = static_cast<int>(q.size());
  std::vector<float> twice(p);  // p twice over: twice[j + s] = p[(j + s) % bins]
  twice.insert(twice.end(), p.begin(), p.end());
  std::vector<double> score(bins, 0.0);
  for (int s = 0; s < bins; ++s) {
    double sum = 0;
    for (int j = 0; j < bins; ++j) sum += static_cast<double>(q[j]) * twice[j + s];
    score[s] = sum;
  }
  std::vector<double> yaws = BestPeaks(score, count, refine, /*positive_only=*/true);
  for (double& y : yaws) y = kPi * y / bins;
  return yaws;
}

// The nearest place point to query point `q` moved by T, when within sqrt(max_sq). The search
// itself is bounded by that distance (the result set starts full at it), so a point with no
// correspondence costs a few nodes instead of a search for its far-away nearest neighbour.
// `bound` = SearchBound(max_sq).
float SearchBound(double max_sq) {
  // Points at exactly max_sq are kept, as with an unbounded search (the leaf test is strict).
  return std::nextafter(static_cast<float>(max_sq), std::numeric_limits<float>::infinity());
}
// `hint` (in/out): the place point that was nearest in the previous ICP iteration, or kNoHint.
// Its distance after this move bounds the search from the start, so the tree prunes nearly
// everything outside that ball; the answer is still the nearest point (ties aside): the true
// nearest lies no farther than the hinted one.
constexpr uint32_t kNoHint = std::numeric_limits<uint32_t>::max();
bool Nearest(const KdTree& tree, const PointCloud& place, const Posed& T, const float* q,
             double max_sq, float bound, uint32_t& hint, uint32_t* idx, float* d2) {
  const Eigen::Vector3d x = T.Apply(q);
  const float xf[3] = {static_cast<float>(x.x()), static_cast<float>(x.y()),
                       static_cast<float>(x.z())};
  float start = bound;
  float hinted = std::numeric_limits<float>::infinity();
  if (hint != kNoHint) {
    const float* p = place.point(hint);
    hinted = 0;
    for (int k = 0; k < 3; ++k) hinted += (xf[k] - p[k]) * (xf[k] - p[k]);
    // A margin over rounding: the hinted point itself passes the tree's strict test.
    start = std::min(start, hinted * (1 + 1e-5f) + 1e-12f);
  }
  nanoflann::KNNResultSet<float, uint32_t, std::size_t> result(1);
  result.init(idx, d2);
  *d2 = start;
  tree.findNeighbors(result, xf, nanoflann::SearchParams());
  if (result.size() == 0 && hinted <= start) *idx = hint, *d2 = hinted;  // rounding
  const bool found = (result.size() == 1 || hinted <= start) && *d2 <= max_sq;
  hint = found ? *idx : kNoHint;
  return found;
}

// 2-D occupancy of the place's points, cells of `cell` metres over [-extent, extent]^2. GridHits
// shifts query cells by up to `reach` cells and keeps only the query cells within `reach` of
// the grid, so the grid is stored with 2 reach empty cells on every side: every such lookup is
// inside the array, without a bounds test.
constexpr int kLatticeBlock = 16;  // cells a GridHits::Lattice row adds at a time
struct Occupancy {
  float cell, extent;
  int size, reach, margin, stride;  // margin = 2 reach, stride = size + 2 margin
  std::vector<uint8_t> occupied;    // stride x stride, row-major, the grid at (margin, margin)
  Occupancy(const PointCloud& place, float cell_m, float extent_m, int reach_cells)
      : cell(cell_m),
        extent(extent_m),
        size(static_cast<int>(std::ceil(2 * extent_m / cell_m))),
        reach(reach_cells),
        margin(2 * reach_cells),
        stride(size + 4 * reach_cells),
        // kLatticeBlock more: GridHits::Lattice reads whole blocks, up to kLatticeBlock - 1
        // cells past the last cell it uses.
        occupied(static_cast<std::size_t>(stride) * stride + kLatticeBlock, 0) {
    for (std::size_t i = 0; i < place.size(); ++i) {
      const int cx = Cell(place.x(i)), cy = Cell(place.y(i));
      if (cx >= 0 && cy >= 0) occupied[Index(cx, cy)] = 1;
    }
  }
  // The cell of a coordinate in [0, size), or -1 outside the grid.
  int Cell(double v) const {
    const double c = std::floor((v + extent) / cell);
    return c >= 0 && c < size ? static_cast<int>(c) : -1;
  }
  // For cx, cy in [-margin, size + margin).
  std::size_t Index(int cx, int cy) const {
    return static_cast<std::size_t>(cy + margin) * stride + static_cast<std::size_t>(cx + margin);
  }
};

// The query's points moved by T, as cells of the place's occupancy grid (each point's cell is
// found once); At counts those on occupied cells after a shift by whole cells, at most `reach`
// cells in each direction (BestShift and Ambiguity stay within it by construction of reach). A
// point whose cell lies more than `reach` cells outside the grid can never be shifted onto it
// and is left out.
class GridHits {
 public:
  GridHits(const PointCloud& query, const Occupancy& place, const Transform4& T) : place_(place) {
    const Posed posed(T);
    cells_.reserve(query.size());
    const double lo = -place.reach, hi = place.size + place.reach;
    for (std::size_t i = 0; i < query.size(); ++i) {
      const Eigen::Vector3d x = posed.Apply(query.point(i));
      const double cx = std::floor((x.x() + place.extent) / place.cell);
      const double cy = std::floor((x.y() + place.extent) / place.cell);
      if (cx >= lo && cy >= lo && cx < hi && cy < hi)
        cells_.push_back(place.Index(static_cast<int>(cx), static_cast<int>(cy)));
    }
  }
  int At(int ox, int oy) const {
    assert(std::abs(ox) <= place_.reach && std::abs(oy) <= place_.reach);
    const uint8_t* base =
        place_.occupied.data() + static_cast<std::ptrdiff_t>(oy) * place_.stride + ox;
    int hits = 0;
    for (std::size_t c : cells_) hits += base[c];
    return hits;
  }
  // At(x0 + ix * step, y0 + iy * step) for ix, iy in [0, count), row-major by iy: the same
  // counts, for a whole lattice of shifts at once. Each point adds, for each row of shifts, the
  // contiguous run of cells that row covers, in blocks that vectorise, instead of one lookup
  // per shift (BestShift and Ambiguity spent 14 % of a registration's instructions in At).
  std::vector<int> Lattice(int x0, int y0, int count, int step) const {
    // The narrowest count that cannot overflow: each point adds at most 1 per shift.
    if (cells_.size() <= std::numeric_limits<uint8_t>::max())
      return LatticeAs<uint8_t>(x0, y0, count, step);
    if (cells_.size() <= std::numeric_limits<uint16_t>::max())
      return LatticeAs<uint16_t>(x0, y0, count, step);
    return LatticeAs<uint32_t>(x0, y0, count, step);
  }

 private:
  template <class Count>
  std::vector<int> LatticeAs(int x0, int y0, int count, int step) const {
    assert(count >= 1 && step >= 1);
    assert(std::abs(x0) <= place_.reach && std::abs(y0) <= place_.reach);
    assert(std::abs(x0 + (count - 1) * step) <= place_.reach &&
           std::abs(y0 + (count - 1) * step) <= place_.reach);
    const int span = (count - 1) * step + 1;  // the cells one row of shifts covers
    const int blocks = (span + kLatticeBlock - 1) / kLatticeBlock;
    const int width = blocks * kLatticeBlock;
    std::vector<Count> sums(static_cast<std::size_t>(count) * width, 0);
    const uint8_t* origin =
        place_.occupied.data() + static_cast<std::ptrdiff_t>(y0) * place_.stride + x0;
    const std::ptrdiff_t row_step = static_cast<std::ptrdiff_t>(step) * place_.stride;
    // A row width known at compile time for the usual searches (+-10 cells: 1 or 2 blocks).
    switch (blocks) {
      case 1:
        AddRows<Count, 1>(origin, count, row_step, width, sums.data());
        break;
      case 2:
        AddRows<Count, 2>(origin, count, row_step, width, sums.data());
        break;
      default:
        AddRows<Count, 0>(origin, count, row_step, width, sums.data());
        break;
    }
    std::vector<int> hits(static_cast<std::size_t>(count) * count);
    for (int iy = 0; iy < count; ++iy) {
      for (int ix = 0; ix < count; ++ix) {
        hits[static_cast<std::size_t>(iy) * count + ix] =
            static_cast<int>(sums[static_cast<std::size_t>(iy) * width + ix * step]);
      }
    }
    return hits;
  }
  // sums[iy * width + j] += the place cell j cells right of and iy * row_step cells after
  // origin + the point's cell, for every point. kBlocks: width / kLatticeBlock (0 = not fixed).
  template <class Count, int kBlocks>
  void AddRows(const uint8_t* origin, int count, std::ptrdiff_t row_step, int width,
               Count* sums) const {
    const int w = kBlocks > 0 ? kBlocks * kLatticeBlock : width;
    for (std::size_t c : cells_) {
      const uint8_t* row = origin + c;
      Count* sum = sums;
      for (int iy = 0; iy < count; ++iy, row += row_step, sum += w) {
        for (int j = 0; j < w; ++j) sum[j] = static_cast<Count>(sum[j] + row[j]);
      }
    }
  }

  const Occupancy& place_;
  std::vector<std::size_t> cells_;  // Occupancy::Index of each kept point's cell
};

// The translation on a grid of `step` metres within +-search of the origin that puts the most
// of the query's points, turned by `yaw`, on occupied place cells; returns that count. The
// occupancy grid's cell is `step`, so every shift is a whole number of cells: each point's cell
// is found once, and a shift only offsets cell indices.
int BestShift(const PointCloud& query, const Occupancy& place, double yaw, float search, float step,
              Eigen::Vector3d* t) {
  Transform4 turn;
  turn.yaw = yaw;
  const GridHits grid(query, place, turn);
  const double cell = place.cell;
  int best = -1, best_ox = 0, best_oy = 0;
  const int per_step = std::max(1, static_cast<int>(std::lround(step / cell)));
  // Every shift of `step` within +-search, in one lattice. A coarser first pass (every second
  // shift, then `step` around the best of those) missed true shifts an odd number of cells
  // away in both directions: a wall's points then all land in the next cells, the right
  // heading got few hits and lost its start to a wrong one (docs/verification.md, "Translation
  // search"). The whole lattice costs the same rows of cells per point, twice as many of them.
  const int n = static_cast<int>(std::floor(search / step));
  const int side = 2 * n + 1;
  const std::vector<int> lattice = grid.Lattice(-n * per_step, -n * per_step, side, per_step);
  for (int iy = -n; iy <= n; ++iy) {
    for (int ix = -n; ix <= n; ++ix) {
      const int ox = ix * per_step, oy = iy * per_step;
      const int hits = lattice[static_cast<std::size_t>(iy + n) * side + (ix + n)];
      // Ties: the smaller shift (revisits are near).
      if (hits > best ||
          (hits == best && ox * ox + oy * oy < best_ox * best_ox + best_oy * best_oy)) {
        best = hits;
        best_ox = ox;
        best_oy = oy;
      }
    }
  }
  *t = {best_ox * cell, best_oy * cell, 0};
  return best;
}

// RegistrationResult::ambiguity for the estimate T.
double Ambiguity(const PointCloud& query, const Occupancy& place, const Transform4& T,
                 float search) {
  const GridHits grid(query, place, T);
  const int at = grid.At(0, 0);
  if (at == 0) return 1.0;
  // The best shift at least 3 cells away: every second cell first, then every cell around the
  // best of those (a third of the lookups of a full scan; a fit that good is no single cell).
  const int n = static_cast<int>(std::floor(search / place.cell));
  int other = 0, best_ox = 0, best_oy = 0;
  // Every shift (x0 + ix * step, y0 + iy * step), ix, iy in [0, count), at least 3 cells from
  // the estimate and within +-n, from one lattice of counts.
  auto scan = [&](int x0, int y0, int count, int step) {
    const std::vector<int> lattice = grid.Lattice(x0, y0, count, step);
    for (int iy = 0; iy < count; ++iy) {
      for (int ix = 0; ix < count; ++ix) {
        const int ox = x0 + ix * step, oy = y0 + iy * step;
        if (ox * ox + oy * oy < 9 || std::abs(ox) > n || std::abs(oy) > n) continue;
        const int hits = lattice[static_cast<std::size_t>(iy) * count + ix];
        if (hits > other) other = hits, best_ox = ox, best_oy = oy;
      }
    }
  };
  scan(-n, -n, n + 1, 2);                // -n, -n + 2, ..., n
  scan(best_ox - 1, best_oy - 1, 3, 1);  // around the best of those (within reach: n + 1)
  return static_cast<double>(other) / at;
}

// One Gauss-Newton step of 4-DoF point-to-plane ICP with the query's normals. The update
// (theta, dt) turns the aligned query x = T q about the place's z axis and shifts it:
// x' = R(theta) x + dt. A query point with normal n (in the place's frame m = R(T.yaw) n) and
// partner p has the residual (R(theta) m) . (x' - p): the distance of p from the query's
// tangent plane, which moves with the query. To first order in the update it is
//   m . (x - p) + (m_y p_x - m_x p_y) theta + m . dt,
// a point without a normal has the three residuals x - p + theta (-x_y, x_x, 0) + dt. The
// normal equations get a tiny damping, so a direction that nothing constrains (a scene of
// ground alone leaves x, y and yaw free) stays where it is. False when under 3 pairs.
bool PlaneStep(const PointCloud& query, const KdTree& tree, const PointCloud& place,
               const std::vector<std::array<float, 3>>& normals, double max_sq, float bound,
               std::vector<uint32_t>& hints, Transform4& T) {
  const Posed posed(T);
  Eigen::Matrix4d H = Eigen::Matrix4d::Zero();
  Eigen::Vector4d g = Eigen::Vector4d::Zero();
  auto add = [&](const Eigen::Vector4d& J, double r) {
    H.noalias() += J * J.transpose();
    g += J * r;
  };
  int pairs = 0;
  for (std::size_t i = 0; i < query.size(); ++i) {
    uint32_t idx;
    float d2;
    if (!Nearest(tree, place, posed, query.point(i), max_sq, bound, hints[i], &idx, &d2)) continue;
    ++pairs;
    const Eigen::Vector3d x = posed.Apply(query.point(i));
    const float* pf = place.point(idx);
    const Eigen::Vector3d p(pf[0], pf[1], pf[2]);
    const auto& n = normals[i];
    if (n[0] != 0 || n[1] != 0 || n[2] != 0) {
      const Eigen::Vector3d m(posed.c * n[0] - posed.s * n[1], posed.s * n[0] + posed.c * n[1],
                              n[2]);
      add(Eigen::Vector4d(m.y() * p.x() - m.x() * p.y(), m.x(), m.y(), m.z()), m.dot(x - p));
    } else {
      add(Eigen::Vector4d(-x.y(), 1, 0, 0), x.x() - p.x());
      add(Eigen::Vector4d(x.x(), 0, 1, 0), x.y() - p.y());
      add(Eigen::Vector4d(0, 0, 0, 1), x.z() - p.z());
    }
  }
  if (pairs < 3) return false;
  H.diagonal().array() += 1e-9 * H.trace() + 1e-12;
  const Eigen::Vector4d delta = -H.ldlt().solve(g);
  if (!delta.allFinite()) return false;
  const double c = std::cos(delta[0]), s = std::sin(delta[0]);
  T.yaw += delta[0];
  T.t = Eigen::Vector3d(c * T.t.x() - s * T.t.y() + delta[1], s * T.t.x() + c * T.t.y() + delta[2],
                        T.t.z() + delta[3]);
  return true;
}

// One closed-form 4-DoF point-to-point step: with the pairs of `query` moved by T and their
// nearest place points within sqrt(max_sq), the yaw is the 2-D Procrustes rotation of the
// centred xy pairs and the translation follows from the centroids (z included). False when
// under 3 pairs.
bool PointStep(const PointCloud& query, const KdTree& tree, const PointCloud& place, double max_sq,
               float bound, std::vector<uint32_t>& hints, Transform4& T) {
  const Posed posed(T);
  // One pass: the sums of the pairs and of their xy products, from which the centred ones
  // follow (sum a.b = sum q.p - n qc.pc for a = q - qc, b = p - pc).
  Eigen::Vector3d qs = Eigen::Vector3d::Zero(), ps = Eigen::Vector3d::Zero();
  double dot = 0, cross = 0;  // sums of q_xy . p_xy and q_xy x p_xy
  std::size_t n = 0;
  for (std::size_t i = 0; i < query.size(); ++i) {
    uint32_t idx;
    float d2;
    if (!Nearest(tree, place, posed, query.point(i), max_sq, bound, hints[i], &idx, &d2)) continue;
    const float* q = query.point(i);
    const float* p = place.point(idx);
    const double qx = q[0], qy = q[1], px = p[0], py = p[1];
    qs += Eigen::Vector3d(qx, qy, q[2]);
    ps += Eigen::Vector3d(px, py, p[2]);
    dot += qx * px + qy * py;
    cross += qx * py - qy * px;
    ++n;
  }
  if (n < 3) return false;
  const double count = static_cast<double>(n);
  const Eigen::Vector3d qc = qs / count;
  const Eigen::Vector3d pc = ps / count;
  // The centred xy pairs' sums of dot and cross products.
  const double sxx = dot - count * (qc.x() * pc.x() + qc.y() * pc.y());
  const double sxy = cross - count * (qc.x() * pc.y() - qc.y() * pc.x());
  T.yaw = std::atan2(sxy, sxx);
  const double c = std::cos(T.yaw), s = std::sin(T.yaw);
  T.t = {pc.x() - (c * qc.x() - s * qc.y()), pc.y() - (s * qc.x() + c * qc.y()), pc.z() - qc.z()};
  return true;
}

// One ICP stage: up to `iterations` 4-DoF updates with correspondences within `max_distance`,
// point-to-point (PointStep), or point-to-plane (PlaneStep) when `normals` is given (one per
// query point, (0, 0, 0) = none); it stops once an update moves the pose by under 1 mm.
// `hints`: one per query point, carried from iteration to iteration and stage to stage
// (Nearest).
int IcpStage(const PointCloud& query, const KdTree& tree, const PointCloud& place,
             float max_distance, int iterations, Transform4& T, std::vector<uint32_t>& hints,
             const std::vector<std::array<float, 3>>* normals = nullptr) {
  const double max_sq = static_cast<double>(max_distance) * max_distance;
  const float bound = SearchBound(max_sq);
  int done = 0;
  for (int it = 0; it < iterations; ++it, ++done) {
    const Transform4 before = T;
    const bool stepped = normals != nullptr
                             ? PlaneStep(query, tree, place, *normals, max_sq, bound, hints, T)
                             : PointStep(query, tree, place, max_sq, bound, hints, T);
    if (!stepped) break;
    const double change =
        std::abs(std::remainder(T.yaw - before.yaw, 2 * kPi)) * 10 + (T.t - before.t).norm();
    if (change < 1e-3) {
      ++done;
      break;
    }
  }
  return done;
}

// Per point of `points`, the unit normal of its neighbourhood in `cloud` (the points within
// `radius`, through `tree`): the covariance's eigenvector of the smallest eigenvalue, when
// the neighbourhood is planar ((l1 - l0) / l2 >= min_planarity: its thinnest extent well
// below the other two, which a line's or a blob's is not) and has 5 points or more;
// (0, 0, 0) otherwise. Its sign does not matter (the residual is squared).
std::vector<std::array<float, 3>> Normals(const PointCloud& points, const PointCloud& cloud,
                                          const KdTree& tree, float radius, float min_planarity) {
  std::vector<std::array<float, 3>> out(points.size(), {0.f, 0.f, 0.f});
  std::vector<std::pair<uint32_t, float>> found;
  const nanoflann::SearchParams params(32, 0.f, /*sorted=*/false);
  for (std::size_t i = 0; i < points.size(); ++i) {
    found.clear();
    tree.radiusSearch(points.point(i), radius * radius, found, params);
    if (found.size() < 5) continue;
    // One pass, about the point itself (its neighbours lie within `radius` of it, so the
    // sums stay small and the cancellation in S / n - mean mean^T harmless).
    const float* o = points.point(i);
    Eigen::Vector3d sum = Eigen::Vector3d::Zero();
    Eigen::Matrix3d outer = Eigen::Matrix3d::Zero();
    for (const auto& f : found) {
      const float* q = cloud.point(f.first);
      const Eigen::Vector3d d(q[0] - o[0], q[1] - o[1], q[2] - o[2]);
      sum += d;
      outer.noalias() += d * d.transpose();
    }
    const double count = static_cast<double>(found.size());
    const Eigen::Matrix3d C = outer / count - (sum / count) * (sum / count).transpose();
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
    eig.computeDirect(C);                         // closed form, cheaper than the iterative solver
    const Eigen::Vector3d l = eig.eigenvalues();  // ascending
    if (!(l[2] > 0) || (l[1] - l[0]) / l[2] < min_planarity) continue;
    const Eigen::Vector3d n = eig.eigenvectors().col(0).normalized();
    out[i] = {static_cast<float>(n.x()), static_cast<float>(n.y()), static_cast<float>(n.z())};
  }
  return out;
}

// fitness = the share of `query`'s points, moved by T, whose nearest place point lies within
// `inlier`; rmse = the RMS distance of those. With `within`, also the share within sqrt(within_sq)
// <= inlier, from the same searches: a nearest point within the smaller distance is the one the
// search within the larger finds.
void Score(const PointCloud& query, const KdTree& tree, const PointCloud& place, float inlier,
           const Transform4& T, std::vector<uint32_t>& hints, double* fitness, double* rmse,
           double within_sq = 0, double* within = nullptr) {
  const double max_sq = static_cast<double>(inlier) * inlier;
  const float bound = SearchBound(max_sq);
  const Posed posed(T);
  std::size_t n = 0, near = 0;
  double sum = 0;
  for (std::size_t i = 0; i < query.size(); ++i) {
    uint32_t idx;
    float d2;
    if (Nearest(tree, place, posed, query.point(i), max_sq, bound, hints[i], &idx, &d2)) {
      ++n;
      sum += d2;
      if (d2 <= within_sq) ++near;
    }
  }
  const double count = static_cast<double>(query.size());
  *fitness = query.empty() ? 0 : static_cast<double>(n) / count;
  *rmse = n ? std::sqrt(sum / static_cast<double>(n)) : 0;
  if (within != nullptr) *within = query.empty() ? 0 : static_cast<double>(near) / count;
}

// The overlap's cells (metres): a place point is explained when a query point lies in its cell
// or in one of the 26 around it (within 0.5 to 1.5 m: the query's points are one per 0.6 m
// voxel); sectors of the query's azimuth coverage.
constexpr float kOverlapCell = 0.5f;
constexpr int kOverlapSectors = 72;

int64_t OverlapKey(int64_t ix, int64_t iy, int64_t iz) {
  return (ix & 0x1FFFFF) | ((iy & 0x1FFFFF) << 21) | ((iz & 0x1FFFFF) << 42);
}

int OverlapSector(double x, double y) {
  const double a = internal::FastAtan2(y, x);  // [-pi, pi]
  return std::clamp(static_cast<int>((a + kPi) / (2 * kPi) * kOverlapSectors), 0,
                    kOverlapSectors - 1);
}

// The sectors around a cloud's sensor (its origin) with a point beyond 1 m.
std::array<bool, kOverlapSectors> SeenSectors(const PointCloud& cloud) {
  std::array<bool, kOverlapSectors> seen{};
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const float* p = cloud.point(i);
    if (std::hypot(p[0], p[1]) >= 1.0) seen[OverlapSector(p[0], p[1])] = true;
  }
  return seen;
}

// The share of the azimuth a cloud looked into: all but the longest run (around the circle) of
// the sectors it saw nothing in, over all of them.
double AzimuthShare(const std::array<bool, kOverlapSectors>& seen) {
  int longest = 0, run = 0;
  for (int s = 0; s < 2 * kOverlapSectors; ++s) {  // twice round: a run may wrap
    run = seen[s % kOverlapSectors] ? 0 : run + 1;
    longest = std::max(longest, std::min(run, kOverlapSectors));
  }
  return static_cast<double>(kOverlapSectors - longest) / kOverlapSectors;
}

}  // namespace

double ViewShare(const PointCloud& cloud) { return AzimuthShare(SeenSectors(cloud)); }

// What the query saw: its occupied cells, the azimuth sectors it has points in (and their
// neighbours), its horizontal reach (the 95th percentile of its points' horizontal ranges) and
// its height band.
struct PreparedQuery::Coverage {
  std::unordered_set<int64_t> cells;
  std::array<bool, kOverlapSectors> sectors{};
  std::array<bool, kOverlapSectors> seen;  // SeenSectors: not widened
  double max_range = 0, min_z = 0, max_z = 0;

  explicit Coverage(const PointCloud& query) : seen(SeenSectors(query)) {
    std::vector<double> ranges;
    min_z = std::numeric_limits<double>::max();
    max_z = std::numeric_limits<double>::lowest();
    for (std::size_t i = 0; i < query.size(); ++i) {
      const float* p = query.point(i);
      cells.insert(OverlapKey(static_cast<int64_t>(std::floor(p[0] / kOverlapCell)),
                              static_cast<int64_t>(std::floor(p[1] / kOverlapCell)),
                              static_cast<int64_t>(std::floor(p[2] / kOverlapCell))));
      ranges.push_back(std::hypot(p[0], p[1]));
      min_z = std::min(min_z, static_cast<double>(p[2]));
      max_z = std::max(max_z, static_cast<double>(p[2]));
    }
    for (int s = 0; s < kOverlapSectors; ++s) {
      sectors[s] = seen[s] || seen[(s + 1) % kOverlapSectors] ||
                   seen[(s + kOverlapSectors - 1) % kOverlapSectors];
    }
    if (!ranges.empty()) {
      const std::size_t at = (ranges.size() - 1) * 95 / 100;
      std::nth_element(ranges.begin(), ranges.begin() + static_cast<std::ptrdiff_t>(at),
                       ranges.end());
      max_range = ranges[at];
    }
  }

  double ViewShare() const { return AzimuthShare(seen); }

  bool Occupied(double x, double y, double z) const {
    const int64_t ix = static_cast<int64_t>(std::floor(x / kOverlapCell));
    const int64_t iy = static_cast<int64_t>(std::floor(y / kOverlapCell));
    const int64_t iz = static_cast<int64_t>(std::floor(z / kOverlapCell));
    for (int64_t dx = -1; dx <= 1; ++dx)
      for (int64_t dy = -1; dy <= 1; ++dy)
        for (int64_t dz = -1; dz <= 1; ++dz)
          if (cells.count(OverlapKey(ix + dx, iy + dy, iz + dz))) return true;
    return false;
  }

  // Of `place` (in the place's frame), with p_place = Rz(yaw) q + t: the points inside the
  // coverage, and the share of them explained.
  void Overlap(const PointCloud& place, const Transform4& T, double* overlap, int* covered) const {
    const double c = std::cos(T.yaw), s = std::sin(T.yaw);
    int in = 0, explained = 0;
    for (std::size_t i = 0; i < place.size(); ++i) {
      const float* p = place.point(i);
      const double dx = p[0] - T.t.x(), dy = p[1] - T.t.y(), z = p[2] - T.t.z();
      const double x = c * dx + s * dy, y = -s * dx + c * dy;  // Rz(-yaw) (p - t)
      const double r = std::hypot(x, y);
      if (r < 1.0 || r > max_range || z < min_z - 0.5 || z > max_z + 0.5) continue;
      if (!sectors[OverlapSector(x, y)]) continue;
      ++in;
      explained += Occupied(x, y, z);
    }
    *covered = in;
    *overlap = in ? static_cast<double>(explained) / in : 0;
  }
};

absl::Status RegistrationOptions::Validate() const {
  if (!(max_range > 0) || rings < 1 || sectors < 4 || yaw_hypotheses < 1 ||
      orientation_hypotheses < 0 || orientation_hypotheses > 45 || !(voxel > 0) ||
      !(shift_step > 0) || !(shift_search >= 0) || shift_search / shift_step > 100 ||
      coarse_points < 10 || fine_points < 10 || iterations_per_stage < 1 || coarse_iterations < 1 ||
      !(fine_min_coarse_fitness >= 0 && fine_min_coarse_fitness <= 1) || !(inlier_distance > 0) ||
      fine_schedule.empty() || !(normal_radius > 0) ||
      !(min_planarity >= 0 && min_planarity <= 1)) {
    return absl::InvalidArgumentError(
        "registration options: expected max_range > 0, rings >= 1, sectors >= 4, "
        "yaw_hypotheses >= 1, orientation_hypotheses 0..45, voxel > 0, coarse/fine points >= 10, "
        "iterations >= 1, fine_min_coarse_fitness 0..1, "
        "inlier_distance > 0, a fine schedule, normal_radius > 0 and min_planarity 0..1");
  }
  return absl::OkStatus();
}

std::array<double, 4> RegistrationResult::orientation() const {
  return {std::cos(yaw / 2), 0, 0, std::sin(yaw / 2)};
}

constexpr std::size_t kMinPoints = 10;

absl::StatusOr<PreparedQuery> PreparedQuery::Prepare(const PointCloud& query,
                                                     const RegistrationOptions& options) {
  if (absl::Status s = options.Validate(); !s.ok()) return s;
  if (query.size() < kMinPoints) {
    return absl::InvalidArgumentError(absl::StrCat("registration needs at least ", kMinPoints,
                                                   " points in each cloud (query ", query.size(),
                                                   ")"));
  }
  PreparedQuery p;
  p.options_ = options;
  const PointCloud voxels = VoxelRepresentatives(query, options.voxel);
  auto subsample = [&](int n) {
    return voxels.size() > static_cast<std::size_t>(n) ? ResampleToN(voxels, n) : voxels;
  };
  p.coarse_ = subsample(options.coarse_points);
  p.fine_ = subsample(options.fine_points);
  p.coverage_ = std::make_shared<const Coverage>(voxels);
  const Eigen::MatrixXf grid = PolarGrid(query, options);
  p.grid_.assign(grid.data(), grid.data() + grid.size());
  const bool plane = options.fine_metric == RegistrationOptions::FineMetric::kPointToPlane;
  if (options.orientation_hypotheses > 0 || plane) {
    const CloudAdaptor adaptor{query};
    const KdTree tree(3, adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(kLeafSize));
    if (options.orientation_hypotheses > 0) p.orientation_ = OrientationHistogram(query, tree);
    if (plane) {
      p.fine_normals_ = Normals(p.fine_, query, tree, options.normal_radius, options.min_planarity);
    }
  }
  return p;
}

struct PreparedPlace::Impl {
  Impl(PointCloud points, const RegistrationOptions& o)
      : cloud(std::move(points)),
        adaptor{cloud},
        tree(3, adaptor, nanoflann::KDTreeSingleIndexAdaptorParams(kLeafSize)),
        polar(PolarGrid(cloud, o)),
        // The reach of the translation searches: up to shift_search, and 2 cells around.
        occupancy(cloud, o.shift_step, o.max_range + o.shift_search,
                  static_cast<int>(std::ceil(o.shift_search / o.shift_step)) + 3),
        options(o),
        overlap_sample(cloud.size() > RegistrationResult::kOverlapSample
                           ? ResampleToN(cloud, RegistrationResult::kOverlapSample)
                           : cloud),
        view_share(AzimuthShare(SeenSectors(cloud))) {
    if (o.orientation_hypotheses > 0) orientation = OrientationHistogram(cloud, tree);
  }
  PointCloud cloud;
  CloudAdaptor adaptor;
  KdTree tree;  // over `cloud`, through `adaptor`: Impl never moves (held by shared_ptr)
  Eigen::MatrixXf polar;
  Occupancy occupancy;
  RegistrationOptions options;
  std::vector<float> orientation;  // empty when orientation_hypotheses is 0
  PointCloud overlap_sample;       // the points the overlap looks at
  double view_share;               // RegistrationResult::place_view_share
};

absl::StatusOr<PreparedPlace> PreparedPlace::Prepare(PointCloud place,
                                                     const RegistrationOptions& options) {
  if (absl::Status s = options.Validate(); !s.ok()) return s;
  if (place.size() < kMinPoints) {
    return absl::InvalidArgumentError(absl::StrCat("registration needs at least ", kMinPoints,
                                                   " points in each cloud (place ", place.size(),
                                                   ")"));
  }
  PreparedPlace p;
  p.impl_ = std::make_shared<const Impl>(std::move(place), options);
  return p;
}

namespace internal {
std::vector<int> ShiftCounts(const PointCloud& query, const PreparedPlace& place, double yaw,
                             int x0, int y0, int count, int step, bool one_at_a_time) {
  if (!place.impl_) return {};
  Transform4 turn;
  turn.yaw = yaw;
  const GridHits grid(query, place.impl_->occupancy, turn);
  if (!one_at_a_time) return grid.Lattice(x0, y0, count, step);
  std::vector<int> hits;
  for (int iy = 0; iy < count; ++iy)
    for (int ix = 0; ix < count; ++ix) hits.push_back(grid.At(x0 + ix * step, y0 + iy * step));
  return hits;
}
}  // namespace internal

std::size_t PreparedPlace::size() const { return impl_ ? impl_->cloud.size() : 0; }

std::size_t PreparedPlace::bytes() const {
  if (!impl_) return 0;
  // Points, the tree's index and nodes (about one node per 5 points, leaves of up to 10), the
  // two grids.
  const std::size_t n = impl_->cloud.size();
  return sizeof(Impl) + n * 3 * sizeof(float) + n * sizeof(uint32_t) + n / 5 * 48 +
         static_cast<std::size_t>(impl_->polar.size()) * sizeof(float) +
         impl_->occupancy.occupied.size() + impl_->orientation.size() * sizeof(float) +
         impl_->overlap_sample.size() * 3 * sizeof(float);
}

absl::StatusOr<RegistrationResult> PreparedQuery::RegisterTo(const PointCloud& place) const {
  HITPR_ASSIGN_OR_RETURN(PreparedPlace prepared, PreparedPlace::Prepare(place, options_));
  return RegisterTo(prepared);
}

absl::StatusOr<RegistrationResult> PreparedQuery::RegisterTo(const PreparedPlace& prepared) const {
  const RegistrationOptions& options = options_;
  if (!prepared.impl_) return absl::InvalidArgumentError("registration: an empty prepared place");
  const PreparedPlace::Impl& P = *prepared.impl_;
  const RegistrationOptions& po = P.options;
  if (po.max_range != options.max_range || po.rings != options.rings ||
      po.sectors != options.sectors || po.shift_step != options.shift_step ||
      po.shift_search != options.shift_search ||
      po.orientation_hypotheses != options.orientation_hypotheses) {
    return absl::InvalidArgumentError(
        "registration: the place was prepared with other grid options than the query");
  }
  const PointCloud& place = P.cloud;
  const KdTree& tree = P.tree;
  const Eigen::Map<const Eigen::MatrixXf> query_grid(grid_.data(), options.rings, options.sectors);
  // Headings: the best sector shifts and each one turned by half a turn (a street seen the
  // other way round correlates with its mirror image almost as well); for each, the best
  // translation on the occupancy grid; the `yaw_hypotheses` best pairs go on to ICP.
  std::vector<double> yaws =
      YawHypotheses(query_grid, P.polar, options.yaw_hypotheses, options.refine_headings);
  if (options.orientation_hypotheses > 0) {
    for (double yaw :
         OrientationHypotheses(orientation_, P.orientation, options.orientation_hypotheses,
                               options.refine_headings)) {
      // A heading the polar grid already proposed (within 4 degrees, mod pi) adds nothing.
      bool known = false;
      for (double y : yaws) known = known || std::abs(std::remainder(yaw - y, kPi)) < kPi / 45;
      if (!known) yaws.push_back(yaw);
    }
  }
  for (std::size_t i = 0, n = yaws.size(); i < n; ++i) yaws.push_back(yaws[i] + kPi);
  const Occupancy& occupancy = P.occupancy;
  std::vector<std::pair<int, Transform4>> starts;
  for (double yaw : yaws) {
    Transform4 T;
    T.yaw = yaw;
    const int hits =
        BestShift(coarse_, occupancy, yaw, options.shift_search, options.shift_step, &T.t);
    starts.emplace_back(hits, T);
  }
  std::stable_sort(starts.begin(), starts.end(),
                   [](const auto& a, const auto& b) { return a.first > b.first; });
  if (starts.size() > static_cast<std::size_t>(options.yaw_hypotheses))
    starts.resize(options.yaw_hypotheses);
  RegistrationResult best;
  best.view_share = coverage_->ViewShare();
  best.place_view_share = P.view_share;
  struct Coarse {
    Transform4 T;
    double fit = -1;
    double gate = -1;             // the share within the first fine distance; -1 = not measured
    std::vector<uint32_t> hints;  // the coarse partners, for the gate below
  };
  std::vector<Coarse> coarse;
  int iterations = 0;
  const float coarse_last =
      options.coarse_schedule.empty() ? options.inlier_distance : options.coarse_schedule.back();
  const float gate_distance = options.fine_schedule.front();
  // The gate's share comes from the coarse score's searches when those reach that far (on
  // defaults, 2 m and 1 m): the same nearest points, half the searches.
  const bool gate_in_score = coarse_last >= gate_distance;
  for (auto& [hits, T] : starts) {
    std::vector<uint32_t> hints(coarse_.size(), kNoHint);
    for (float d : options.coarse_schedule) {
      iterations += IcpStage(coarse_, tree, place, d, options.coarse_iterations, T, hints);
    }
    double fit, rmse, gate = -1;
    Score(coarse_, tree, place, coarse_last, T, hints, &fit, &rmse,
          static_cast<double>(gate_distance) * gate_distance, gate_in_score ? &gate : nullptr);
    coarse.push_back({T, fit, gate, std::move(hints)});
  }
  // The best coarse start first (the earlier of equals), then the runner-up.
  assert(!coarse.empty());  // yaw_hypotheses >= 1 (Validate)
  std::stable_sort(coarse.begin(), coarse.end(),
                   [](const Coarse& a, const Coarse& b) { return a.fit > b.fit; });
  // The runner-up also goes through the fine stages when it faces the other way (more than a
  // quarter turn from the best) and fits almost as well: a street's half-turned image.
  std::size_t finals = 1;
  if (coarse.size() > 1 && options.fine_runner_up_margin >= 0 &&
      coarse[1].fit >= coarse[0].fit - options.fine_runner_up_margin &&
      std::abs(std::remainder(coarse[1].T.yaw - coarse[0].T.yaw, 2 * kPi)) > kPi / 2)
    finals = 2;
  Transform4 best_T = coarse[0].T;
  double best_fit = -1, best_rmse = 0;
  for (std::size_t c = 0; c < finals; ++c) {
    Transform4 T = coarse[c].T;
    // A candidate whose coarse alignment lays few points within the first fine distance (1 m)
    // of the place is another place: the fine stages could not make it fit, and are left out
    // (its fitness and rmse are then measured at the coarse pose).
    bool fine = true;
    if (options.fine_min_coarse_fitness > 0) {
      double gate_fit = coarse[c].gate, gate_rmse = 0;
      if (gate_fit < 0) {
        Score(coarse_, tree, place, gate_distance, T, coarse[c].hints, &gate_fit, &gate_rmse);
      }
      fine = gate_fit >= options.fine_min_coarse_fitness;
    }
    std::vector<uint32_t> hints(fine_.size(), kNoHint);
    if (fine) {
      for (float d : options.fine_schedule) {
        iterations += IcpStage(fine_, tree, place, d, options.iterations_per_stage, T, hints,
                               fine_normals_.empty() ? nullptr : &fine_normals_);
      }
    }
    double fit, rmse;
    Score(fine_, tree, place, options.inlier_distance, T, hints, &fit, &rmse);
    if (fit > best_fit) {
      best_fit = fit;
      best_rmse = rmse;
      best_T = T;
    }
  }
  best.ambiguity = Ambiguity(fine_, occupancy, best_T, options.shift_search);
  coverage_->Overlap(P.overlap_sample, best_T, &best.overlap, &best.overlap_points);
  best.place_points = static_cast<int>(place.size());
  best.translation = {best_T.t.x(), best_T.t.y(), best_T.t.z()};
  best.yaw = std::remainder(best_T.yaw, 2 * kPi);
  best.fitness = best_fit;
  best.rmse = best_rmse;
  best.iterations = iterations;
  best.query_points = static_cast<int>(fine_.size());
  return best;
}

namespace internal {
double Overlap(const PointCloud& query, const PointCloud& place, double yaw,
               const std::array<double, 3>& translation, int* covered) {
  Transform4 T;
  T.yaw = yaw;
  T.t = Eigen::Vector3d(translation[0], translation[1], translation[2]);
  double overlap = 0;
  PreparedQuery::Coverage(query).Overlap(place, T, &overlap, covered);
  return overlap;
}
}  // namespace internal

absl::StatusOr<RegistrationResult> Register(const PointCloud& query, const PointCloud& place,
                                            const RegistrationOptions& options) {
  HITPR_ASSIGN_OR_RETURN(PreparedQuery prepared, PreparedQuery::Prepare(query, options));
  return prepared.RegisterTo(place);
}

}  // namespace hitpr::pointcloud
