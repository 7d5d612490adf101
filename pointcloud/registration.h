#pragma once

// Geometric verification of a loop-closure candidate (docs/verification.md): the query sensor's
// pose in the candidate place's sensor frame, with a measure of how well the two clouds agree
// there.
//
// A ground robot's revisit differs from the stored place by a turn about the vertical axis
// (any heading: a street driven the other way) and a few metres; roll and pitch stay small.
// So the estimate has 4 degrees of freedom (x, y, z, yaw):
//   1. coarse, at any heading: both clouds become ring x sector grids of the highest point
//      above the cloud's lowest (Scan Context's polar form); the sector shift that best
//      correlates the two grids gives `yaw_hypotheses` candidate headings;
//      the circular correlation of the two clouds' orientation histograms (local line
//      directions, which a translation leaves alone) gives `orientation_hypotheses` more;
//      each heading and its half-turn get the translation (within +-shift_search) that
//      lays most query points on the place's 2-D occupancy grid; the best pairs go on;
//   2. ICP from each of those starts, correspondences from a nanoflann k-d tree over the
//      place's points, with a shrinking correspondence distance. The coarse stages are
//      point-to-point, each step in closed form (the 2-D Procrustes rotation about z of the
//      centred xy pairs, the translation from the centroids); the best heading after them goes
//      on to the fine stages, point-to-point as well or (`fine_metric`) point-to-plane: each
//      fine query point with a planar neighbourhood pulls only along its own surface normal
//      (3-D, from the query's whole cloud, turned with the estimate), the others pull as
//      points; each step one Gauss-Newton update of (yaw, x, y, z).
// fitness = the share of query points whose nearest place point lies within
// `inlier_distance` after alignment; rmse = the RMS distance of those inliers.
// overlap = the same question the other way round, within what the query could have seen: of
// the place's points (a subsample) that fall, in the query's frame, inside the query's
// coverage (its occupied azimuth sectors, within its horizontal range and height band), the
// share with a query point near them. Fitness alone is high for a sparse or narrow query laid
// on a dense place (most of its points land near something); overlap is then low, because most
// of what the place holds where the query looked is not in the query.

#include <array>
#include <memory>
#include <vector>

#include "absl/status/statusor.h"
#include "common/point_cloud.h"

namespace hitpr::pointcloud {

struct RegistrationOptions {
  float max_range = 30.f;  // metres: the polar grid's radius
  int rings = 20;
  int sectors = 60;  // 6 degrees per sector
  int yaw_hypotheses = 2;
  // Headings from the clouds' orientation histograms as well (0 = off): the directions of the
  // local line structure (walls, kerbs, fences) do not depend on where the sensor stands, so
  // their histogram gives the heading even when a revisit stands metres away or faces the
  // other way, where the polar grid (whose every cell moves with the sensor) does not.
  int orientation_hypotheses = 2;
  // Each heading refined between the bins of its correlation (the vertex of the parabola
  // through the peak and its two neighbours), not the bin's centre.
  bool refine_headings = true;
  // Translation search for each heading: the occupancy grid's best shift within +-shift_search
  // metres, in steps of shift_step (also the grid's cell).
  float shift_search = 10.f;
  float shift_step = 1.f;
  // Query points used: one real point per `voxel`-metre voxel, then a deterministic subsample.
  float voxel = 0.6f;
  int coarse_points = 200;
  int fine_points = 400;
  std::vector<float> coarse_schedule = {4.f, 2.f};  // max correspondence distance per stage
  std::vector<float> fine_schedule = {1.f, 0.5f};
  // ICP iterations per stage; each stage also stops once the update is below 1 mm. The coarse
  // stages rarely get there: 4 iterations cost 27 % fewer registration instructions than 8,
  // with the same verified decisions on kitti-bev 00, 02 and 06 (docs/verification.md,
  // "Speed").
  int coarse_iterations = 4;
  int iterations_per_stage = 8;  // the fine stages
  // The fine stages run only when the best coarse start lays at least this share of the
  // coarse points within the first fine distance (fine_schedule's first, 1 m) of the place
  // (0 = always). Below it the candidate is another place (docs/verification.md: on kitti-bev
  // 00, 02 and 06, with the shipped model's top 10, no candidate that ended at fitness >= 0.7
  // was under 0.735 (00; 02: 0.79, 06: 0.74), and 0.6 skips the fine stages of 50 % of the
  // candidates on 00 (02: 41 %, 06: 67 %)).
  float fine_min_coarse_fitness = 0.6f;
  // The runner-up coarse start goes through the fine stages as well when it faces more than a
  // quarter turn away from the best and its coarse fitness is within this of the best's
  // (negative = never); the better fine fitness wins. A street fits its
  // own half-turned image almost as well at the coarse distances: on kitti-bev 00, 63 % of the
  // reverse-direction candidates within 10 m register with it, 37.5 % without, for 0.5 % (06)
  // to 3.3 % (00) more registration instructions (docs/verification.md, "Reverse revisits").
  float fine_runner_up_margin = 0.1f;
  float inlier_distance = 0.5f;
  // The fine stages' error: point-to-point, or point-to-plane with the query's normals (a
  // fine point's neighbours within `normal_radius` in the query's whole cloud; a point whose
  // neighbourhood is not planar, (l1 - l0) / l2 < `min_planarity` for the covariance's
  // eigenvalues l0 <= l1 <= l2 (a line, a blob, or the edge row of a wall), or has fewer than
  // 5 neighbours, keeps point-to-point).
  enum class FineMetric { kPointToPoint, kPointToPlane };
  FineMetric fine_metric = FineMetric::kPointToPoint;
  float normal_radius = 1.f;
  float min_planarity = 0.3f;

  absl::Status Validate() const;
};

struct RegistrationResult {
  // p_place = Rz(yaw) * p_query + translation: the query sensor's pose in the place's frame.
  std::array<double, 3> translation{0, 0, 0};
  double yaw = 0;  // radians, (-pi, pi]
  double fitness = 0;
  double rmse = 0;
  // How well the best other translation fits, against the estimate: the share of fine query
  // points on occupied cells of the place's 2-D grid (cells of shift_step) at the estimated
  // heading, for the best translation at least 3 cells from the estimate within
  // +-shift_search, over the same share at the estimate. Near 1 = another position along the
  // street fits as well (an empty road, a row of trees): the estimate is not pinned down.
  double ambiguity = 0;
  // The share of the place's covered points explained by the query (see the top of this file);
  // 0 when none is covered. overlap_points: how many were covered (of at most kOverlapSample).
  double overlap = 0;
  int overlap_points = 0;
  int place_points = 0;  // the place's points (overlap_points are of a subsample of them)
  static constexpr int kOverlapSample = 600;
  int iterations = 0;
  int query_points = 0;
  // The share of the azimuth around the query's sensor that it looked into: of 72 sectors of
  // 5 degrees, all but the longest run (around the circle) without a query point beyond 1 m,
  // over 72 (a 70-degree view about 0.19, a 120-degree one 0.33; a scan along an open road,
  // empty ahead and behind, still more than half). The query's own field of view, whatever
  // the place's. 1 (a whole view) unless measured.
  double view_share = 1;
  // The same share of the place's own cloud around its sensor (the place's origin): a map made
  // with a narrow sensor holds narrow places. 1 unless measured.
  double place_view_share = 1;

  // Unit quaternion (w, x, y, z) of the yaw.
  std::array<double, 4> orientation() const;
};

// RegistrationResult::view_share of a metric cloud about its sensor (its origin).
double ViewShare(const PointCloud& cloud);

class PreparedPlace;
namespace internal {
// RegistrationResult::overlap of `place` for a query whose (voxelled) points are `query`, at
// p_place = Rz(yaw) q + translation; `covered`: the place points inside the query's coverage.
// Exposed for tests: every place point is looked at (RegisterTo looks at a subsample).
double Overlap(const PointCloud& query, const PointCloud& place, double yaw,
               const std::array<double, 3>& translation, int* covered);
// The counts of BestShift's and Ambiguity's translation search (exposed for tests): how many
// of `query`'s points, turned by `yaw`, fall on occupied cells of the place's occupancy grid
// after a shift of (x0 + ix * step, y0 + iy * step) cells, for ix, iy in [0, count),
// row-major by iy; counted one shift at a time (`one_at_a_time`) or for the whole lattice at
// once, as the search counts them. Every shift within the grid's reach (shift_search /
// shift_step + 3 cells).
std::vector<int> ShiftCounts(const PointCloud& query, const PreparedPlace& place, double yaw,
                             int x0, int y0, int count, int step, bool one_at_a_time);
}  // namespace internal

// The place side, prepared once for any number of queries: its points, k-d tree, polar grid and
// occupancy grid. Immutable and cheap to copy (shared); may be used from several threads.
class PreparedPlace {
 public:
  // InvalidArgument when the place has too few points (< 10) or the options are invalid.
  static absl::StatusOr<PreparedPlace> Prepare(PointCloud place,
                                               const RegistrationOptions& options = {});
  std::size_t bytes() const;  // the memory it holds, approximately
  std::size_t size() const;   // points

 private:
  friend class PreparedQuery;
  friend std::vector<int> internal::ShiftCounts(const PointCloud&, const PreparedPlace&, double,
                                                int, int, int, int, bool);
  struct Impl;
  std::shared_ptr<const Impl> impl_;
};

// The query side, prepared once for all of a query's candidates (its subsamples and polar
// grid). Immutable once made: RegisterTo may be called from several threads.
class PreparedQuery {
 public:
  // InvalidArgument when the query has too few points (< 10) or the options are invalid.
  static absl::StatusOr<PreparedQuery> Prepare(const PointCloud& query,
                                               const RegistrationOptions& options = {});
  // InvalidArgument when the place has too few points (< 10).
  absl::StatusOr<RegistrationResult> RegisterTo(const PointCloud& place) const;
  // InvalidArgument when the place was prepared with other grid options than the query.
  absl::StatusOr<RegistrationResult> RegisterTo(const PreparedPlace& place) const;

 private:
  RegistrationOptions options_;
  PointCloud coarse_, fine_;
  // Point-to-plane only: per fine point its unit normal in the query's frame, or (0, 0, 0)
  // where its neighbourhood is not planar.
  std::vector<std::array<float, 3>> fine_normals_;
  std::vector<float> grid_;         // rings x sectors, row-major
  std::vector<float> orientation_;  // the orientation histogram (empty when turned off)
  struct Coverage;                  // what the query saw, for the overlap
  std::shared_ptr<const Coverage> coverage_;
  friend double internal::Overlap(const PointCloud&, const PointCloud&, double,
                                  const std::array<double, 3>&, int*);
};

namespace internal {
// atan2(y, x) in [-pi, pi] within 1e-7 rad, for the polar grid's sectors (exposed for tests).
double FastAtan2(double y, double x);
}  // namespace internal

// Prepare(query).RegisterTo(place).
absl::StatusOr<RegistrationResult> Register(const PointCloud& query, const PointCloud& place,
                                            const RegistrationOptions& options = {});

}  // namespace hitpr::pointcloud
