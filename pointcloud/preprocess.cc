#include "pointcloud/preprocess.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <numeric>
#include <random>
#include <tuple>

#include "absl/strings/str_cat.h"
#include "common/status.h"

namespace hitpr::pointcloud {

absl::Status ValidateCloud(const PointCloud& cloud, std::size_t min_points, const char* what) {
  HITPR_RETURN_IF_ERROR(cloud.Validate(what));
  if (cloud.size() < min_points) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, " has ", cloud.size(), " points; at least ", min_points, " are needed"));
  }
  return absl::OkStatus();
}

namespace {

template <typename Keep>
PointCloud Filter(const PointCloud& cloud, Keep keep) {
  PointCloud out;
  out.Reserve(cloud.size(), cloud.has_intensity());
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    if (!keep(cloud.point(i))) continue;
    const float* p = cloud.point(i);
    if (cloud.has_intensity()) {
      out.Add(p[0], p[1], p[2], cloud.intensity()[i]);
    } else {
      out.Add(p[0], p[1], p[2]);
    }
  }
  return out;
}

// Indices of the points in lexicographic order of (x, y, z, intensity): a canonical order
// that makes order-dependent algorithms (RANSAC sampling) depend on geometry alone.
std::vector<std::size_t> CanonicalOrder(const PointCloud& cloud) {
  std::vector<std::size_t> idx(cloud.size());
  std::iota(idx.begin(), idx.end(), 0);
  auto key = [&](std::size_t i) {
    return std::make_tuple(cloud.x(i), cloud.y(i), cloud.z(i),
                           cloud.has_intensity() ? cloud.intensity()[i] : 0.f);
  };
  std::sort(idx.begin(), idx.end(), [&](std::size_t a, std::size_t b) { return key(a) < key(b); });
  return idx;
}

uint64_t SplitMix64(uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

uint64_t FloatBits(float v) {
  if (v == 0.f) v = 0.f;  // +0 and -0 hash alike
  uint32_t bits;
  std::memcpy(&bits, &v, 4);
  return bits;
}

// A hash of what a turn about the sensor's z axis keeps: the squared horizontal range rounded
// to a multiple of kRankRangeSqQuantum, the height and the intensity. A turn moves r^2 by float
// rounding only (~1e-4 m^2 at 25 m), so a point changes rank only when r^2 lies that close to
// a quantum's edge. Lifted kitti-bev columns never do: their centres (ColumnCentre) are 0 or
// (k + 1/2) 0.4 m along each axis, so r^2 / (0.2 m)^2 is an integer and lies mid-quantum,
// 0.02 m^2 from either edge. (A range quantised to 1 cm put the centres of the sensor's row
// and column, at exact multiples of 0.2 m, on the edges.)
constexpr double kRankRangeSqQuantum = 0.04;  // m^2
uint64_t PointHash(const PointCloud& cloud, std::size_t i) {
  const float* p = cloud.point(i);
  const double r2 = static_cast<double>(p[0]) * p[0] + static_cast<double>(p[1]) * p[1];
  const int64_t rq = FloorIndex(r2 + 0.5 * kRankRangeSqQuantum, kRankRangeSqQuantum);
  uint64_t h = SplitMix64(0x1234567ULL ^ static_cast<uint64_t>(rq));
  h = SplitMix64(h ^ FloatBits(p[2]));
  if (cloud.has_intensity()) h = SplitMix64(h ^ FloatBits(cloud.intensity()[i]));
  return h;
}

}  // namespace

PointCloud CropRange(const PointCloud& cloud, float min_range, float max_range) {
  const float lo = min_range * min_range, hi = max_range * max_range;
  return Filter(cloud, [&](const float* p) {
    const float r2 = p[0] * p[0] + p[1] * p[1];
    return r2 >= lo && r2 <= hi;
  });
}

PointCloud CropBox(const PointCloud& cloud, const std::array<float, 3>& min,
                   const std::array<float, 3>& max) {
  return Filter(cloud, [&](const float* p) {
    for (int a = 0; a < 3; ++a)
      if (p[a] < min[a] || p[a] > max[a]) return false;
    return true;
  });
}

absl::StatusOr<Plane> FitGroundPlane(const PointCloud& cloud, const GroundOptions& options) {
  std::vector<std::size_t> order = CanonicalOrder(cloud);
  std::vector<std::size_t> seeds;
  for (std::size_t i : order)
    if (cloud.z(i) <= options.seed_max_z) seeds.push_back(i);
  if (seeds.size() < 3) {
    return absl::NotFoundError(
        absl::StrCat("ground fit: ", seeds.size(), " candidate points; at least 3 are needed"));
  }
  const double cos_tilt = std::cos(options.max_tilt_deg * M_PI / 180.0);
  std::mt19937_64 rng(options.seed);
  std::uniform_int_distribution<std::size_t> pick(0, seeds.size() - 1);
  Plane best;
  best.inliers = 0;
  // Score hypotheses on a fixed subsample for speed on 120k-point scans; refit on all.
  const std::size_t stride = std::max<std::size_t>(1, order.size() / 20000);
  for (int it = 0; it < options.iterations; ++it) {
    const float* a = cloud.point(seeds[pick(rng)]);
    const float* b = cloud.point(seeds[pick(rng)]);
    const float* c = cloud.point(seeds[pick(rng)]);
    const double u[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
    const double v[3] = {c[0] - a[0], c[1] - a[1], c[2] - a[2]};
    double n[3] = {u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]};
    const double norm = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    if (norm < 1e-9) continue;
    for (double& x : n) x /= norm;
    if (n[2] < 0)
      for (double& x : n) x = -x;
    if (n[2] < cos_tilt) continue;
    const double d = -(n[0] * a[0] + n[1] * a[1] + n[2] * a[2]);
    if (d < options.min_sensor_height) continue;
    std::size_t inliers = 0;
    for (std::size_t k = 0; k < order.size(); k += stride) {
      const float* p = cloud.point(order[k]);
      if (std::fabs(n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + d) <= options.distance) ++inliers;
    }
    if (inliers > best.inliers) {
      best.normal = {n[0], n[1], n[2]};
      best.d = d;
      best.inliers = inliers;
    }
  }
  if (best.inliers < 3) {
    return absl::NotFoundError("ground fit: no near-horizontal plane with 3 or more inliers");
  }
  // Least-squares refit z = alpha x + beta y + gamma on the inliers (normal equations).
  double s[6] = {0, 0, 0, 0, 0, 0}, t[3] = {0, 0, 0};
  std::size_t count = 0;
  for (std::size_t i : order) {
    const float* p = cloud.point(i);
    const auto& n = best.normal;
    if (std::fabs(n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + best.d) > options.distance) continue;
    s[0] += p[0] * p[0];
    s[1] += p[0] * p[1];
    s[2] += p[0];
    s[3] += p[1] * p[1];
    s[4] += p[1];
    s[5] += 1;
    t[0] += p[0] * p[2];
    t[1] += p[1] * p[2];
    t[2] += p[2];
    ++count;
  }
  // Solve the symmetric 3x3 system by Cramer's rule; keep the RANSAC plane if singular.
  const double m[3][3] = {{s[0], s[1], s[2]}, {s[1], s[3], s[4]}, {s[2], s[4], s[5]}};
  auto det3 = [](const double a[3][3]) {
    return a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) -
           a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
           a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
  };
  const double det = det3(m);
  if (count >= 3 && std::fabs(det) > 1e-9) {
    double sol[3];
    for (int col = 0; col < 3; ++col) {
      double mm[3][3];
      for (int r = 0; r < 3; ++r)
        for (int c = 0; c < 3; ++c) mm[r][c] = (c == col) ? t[r] : m[r][c];
      sol[col] = det3(mm) / det;
    }
    // z = a x + b y + g  <=>  -a x - b y + z - g = 0
    double n[3] = {-sol[0], -sol[1], 1.0};
    const double norm = std::sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
    if (n[2] / norm >= cos_tilt && -sol[2] / norm >= options.min_sensor_height) {
      best.normal = {n[0] / norm, n[1] / norm, n[2] / norm};
      best.d = -sol[2] / norm;
    }
  }
  best.inliers = count;
  return best;
}

PointCloud RemoveGround(const PointCloud& cloud, const GroundOptions& options) {
  auto plane = FitGroundPlane(cloud, options);
  if (!plane.ok()) return cloud;
  const auto& n = plane->normal;
  const double d = plane->d;
  return Filter(cloud, [&](const float* p) {
    return n[0] * p[0] + n[1] * p[1] + n[2] * p[2] + d > options.distance;
  });
}

VoxelGroups GroupByVoxel(const PointCloud& cloud, float voxel) {
  struct Keyed {
    int64_t key[3];
    uint32_t index;
  };
  std::vector<Keyed> keyed(cloud.size());
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const float* p = cloud.point(i);
    keyed[i] = {{FloorIndex(p[0], voxel), FloorIndex(p[1], voxel), FloorIndex(p[2], voxel)},
                static_cast<uint32_t>(i)};
  }
  auto same_voxel = [](const Keyed& a, const Keyed& b) {
    return a.key[0] == b.key[0] && a.key[1] == b.key[1] && a.key[2] == b.key[2];
  };
  std::sort(keyed.begin(), keyed.end(), [](const Keyed& a, const Keyed& b) {
    return std::tie(a.key[0], a.key[1], a.key[2], a.index) <
           std::tie(b.key[0], b.key[1], b.key[2], b.index);
  });
  VoxelGroups groups;
  groups.order.resize(keyed.size());
  for (std::size_t i = 0; i < keyed.size(); ++i) {
    if (i == 0 || !same_voxel(keyed[i - 1], keyed[i])) {
      groups.starts.push_back(static_cast<uint32_t>(i));
    }
    groups.order[i] = keyed[i].index;
  }
  groups.starts.push_back(static_cast<uint32_t>(keyed.size()));
  return groups;
}

PointCloud VoxelDownsample(const PointCloud& cloud, float voxel) {
  const VoxelGroups groups = GroupByVoxel(cloud, voxel);
  PointCloud out;
  out.Reserve(groups.size(), cloud.has_intensity());
  for (std::size_t v = 0; v < groups.size(); ++v) {
    // Summed in point order, as before the grouping was a sort: the same centroids to the bit.
    double sum[4] = {0, 0, 0, 0};
    for (uint32_t j = groups.starts[v]; j < groups.starts[v + 1]; ++j) {
      const uint32_t i = groups.order[j];
      const float* p = cloud.point(i);
      for (int a = 0; a < 3; ++a) sum[a] += p[a];
      if (cloud.has_intensity()) sum[3] += cloud.intensity()[i];
    }
    const int n = static_cast<int>(groups.starts[v + 1] - groups.starts[v]);
    const float x = static_cast<float>(sum[0] / n);
    const float y = static_cast<float>(sum[1] / n);
    const float z = static_cast<float>(sum[2] / n);
    if (cloud.has_intensity()) {
      out.Add(x, y, z, static_cast<float>(sum[3] / n));
    } else {
      out.Add(x, y, z);
    }
  }
  return out;
}

PointCloud ResampleToN(const PointCloud& cloud, std::size_t n) {
  PointCloud out;
  if (cloud.empty() || n == 0) return out;
  std::vector<std::pair<uint64_t, std::size_t>> ranked(cloud.size());
  for (std::size_t i = 0; i < cloud.size(); ++i) ranked[i] = {PointHash(cloud, i), i};
  std::sort(ranked.begin(), ranked.end(), [&](const auto& a, const auto& b) {
    if (a.first != b.first) return a.first < b.first;
    const float* p = cloud.point(a.second);
    const float* q = cloud.point(b.second);
    return std::lexicographical_compare(p, p + 3, q, q + 3);
  });
  // Runs of equal hash are points the hash cannot tell apart (the same range bin, height and
  // intensity: on a BEV lattice, a point and its mirror images). Their order comes from their
  // coordinates, which a turn changes, so a run is taken whole or not at all: passes over the
  // ranking take every run that still fits (first fit), so which points are kept, and which
  // repeated, does not depend on the heading.
  std::vector<std::pair<std::size_t, std::size_t>> runs;  // [begin, end) in `ranked`
  for (std::size_t b = 0; b < ranked.size();) {
    std::size_t e = b + 1;
    while (e < ranked.size() && ranked[e].first == ranked[b].first) ++e;
    runs.emplace_back(b, e);
    b = e;
  }
  out.Reserve(n, cloud.has_intensity());
  for (bool added = true; added && out.size() < n;) {
    added = false;
    for (const auto& [b, e] : runs) {
      if (out.size() + (e - b) > n) continue;
      for (std::size_t k = b; k < e; ++k) out.AddFrom(cloud, ranked[k].second);
      added = true;
      if (out.size() == n) break;
    }
  }
  // Every run is longer than what is missing (a cloud of mirror images only): the first run's
  // centroid makes up the rest. A centroid turns with the cloud; any one of its points would be
  // chosen by coordinates, which a turn changes.
  if (out.size() < n) {
    const auto [b, e] = runs.front();
    double sum[4] = {0, 0, 0, 0};
    for (std::size_t k = b; k < e; ++k) {
      const float* p = cloud.point(ranked[k].second);
      for (int a = 0; a < 3; ++a) sum[a] += p[a];
      if (cloud.has_intensity()) sum[3] += cloud.intensity()[ranked[k].second];
    }
    const double count = static_cast<double>(e - b);
    while (out.size() < n) {
      if (cloud.has_intensity()) {
        out.Add(static_cast<float>(sum[0] / count), static_cast<float>(sum[1] / count),
                static_cast<float>(sum[2] / count), static_cast<float>(sum[3] / count));
      } else {
        out.Add(static_cast<float>(sum[0] / count), static_cast<float>(sum[1] / count),
                static_cast<float>(sum[2] / count));
      }
    }
  }
  return out;
}

void RotateAboutZ(float* xyz, std::size_t n, double angle) {
  const double c = std::cos(angle), s = std::sin(angle);
  for (std::size_t k = 0; k < n; ++k) {
    const double x = xyz[3 * k], y = xyz[3 * k + 1];
    xyz[3 * k] = static_cast<float>(c * x - s * y);
    xyz[3 * k + 1] = static_cast<float>(s * x + c * y);
  }
}

PointCloud CropToFieldOfView(const PointCloud& cloud, double fov_deg) {
  if (fov_deg >= 360) return cloud;
  PointCloud out;
  const double half = fov_deg / 2 * M_PI / 180;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const float* p = cloud.point(i);
    if (std::abs(std::atan2(p[1], p[0])) <= half) out.AddFrom(cloud, i);
  }
  return out;
}

std::vector<std::optional<PointCloud>> PlaceViewClouds(const PointCloud& source, int views,
                                                       double fov_deg, std::size_t n,
                                                       std::size_t min_points) {
  std::vector<std::optional<PointCloud>> out;
  for (int v = 0; v < views; ++v) {
    PointCloud turned = source;
    if (v > 0) RotateAboutZ(turned, -2 * M_PI * v / views);
    PointCloud view = CropToFieldOfView(turned, fov_deg);
    if (view.size() < std::max<std::size_t>(min_points, 1)) {
      out.emplace_back(std::nullopt);
      continue;
    }
    out.emplace_back(ResampleToN(view, n));
  }
  return out;
}

namespace {

// Centroid and mean distance to it (PointNetVLAD's normalisation statistics).
double CentroidAndMeanRadius(const PointCloud& cloud, double c[3]) {
  c[0] = c[1] = c[2] = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i)
    for (int a = 0; a < 3; ++a) c[a] += cloud.point(i)[a];
  for (int a = 0; a < 3; ++a) c[a] /= static_cast<double>(cloud.size());
  double mean_r = 0;
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const float* p = cloud.point(i);
    mean_r += std::sqrt((p[0] - c[0]) * (p[0] - c[0]) + (p[1] - c[1]) * (p[1] - c[1]) +
                        (p[2] - c[2]) * (p[2] - c[2]));
  }
  return mean_r / static_cast<double>(cloud.size());
}

}  // namespace

Normalization PnvNormalization(const PointCloud& cloud, float mean_radius) {
  Normalization n;
  if (cloud.empty()) return n;
  double c[3];
  const double mean_r = CentroidAndMeanRadius(cloud, c);
  n.scale = mean_r > 1e-12 ? mean_r / mean_radius : 1.0;
  n.origin = {c[0], c[1], c[2]};
  return n;
}

PointCloud NormalizePnv(const PointCloud& cloud, float mean_radius, float clip, bool radial) {
  PointCloud out = cloud;
  if (cloud.empty()) return out;
  double c[3];
  const double mean_r = CentroidAndMeanRadius(cloud, c);
  const double scale = mean_r > 1e-12 ? mean_radius / mean_r : 1.0;
  absl::Span<float> xyz = out.mutable_xyz();
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    double v[3];
    for (int a = 0; a < 3; ++a) v[a] = (xyz[3 * i + a] - c[a]) * scale;
    if (radial) {
      // A cylinder instead of a cube: the horizontal part is shortened to `clip`, which a turn
      // about z leaves alone (a per-axis clip would cut the corners differently per heading).
      const double h = std::sqrt(v[0] * v[0] + v[1] * v[1]);
      if (h > clip) {
        // Shrink a hair below clip so that float rounding cannot leave |x| or |y| above it.
        const double f = clip * (1 - 1e-6) / h;
        v[0] *= f;
        v[1] *= f;
      }
    }
    for (int a = 0; a < 3; ++a) {
      xyz[3 * i + a] = static_cast<float>(std::clamp<double>(v[a], -clip, clip));
    }
  }
  return out;
}

PointCloud NormalizeAboutSensor(const PointCloud& cloud, float radius) {
  PointCloud out = cloud;
  const double inv = 1.0 / radius;
  absl::Span<float> xyz = out.mutable_xyz();
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    double v[3];
    for (int a = 0; a < 3; ++a) v[a] = xyz[3 * i + a] * inv;
    const double h = std::sqrt(v[0] * v[0] + v[1] * v[1]);
    if (h > 1.0) {  // outside the disc: shortened onto it (a turn leaves that alone)
      v[0] *= (1 - 1e-6) / h;
      v[1] *= (1 - 1e-6) / h;
    }
    for (int a = 0; a < 3; ++a) xyz[3 * i + a] = static_cast<float>(std::clamp(v[a], -1.0, 1.0));
  }
  return out;
}

absl::Status PreprocessOptions::Validate() const {
  if (crop_range && !(min_range >= 0 && max_range > min_range)) {
    return absl::InvalidArgumentError(absl::StrCat("range crop [", min_range, ", ", max_range,
                                                   "]; expected 0 <= min_range < max_range"));
  }
  for (int a = 0; a < 3; ++a) {
    if (crop_box && !(box_min[a] < box_max[a])) {
      return absl::InvalidArgumentError(
          absl::StrCat("crop box axis ", a, ": min ", box_min[a], " >= max ", box_max[a]));
    }
  }
  if (voxel && !(voxel_size > 0 && std::isfinite(voxel_size))) {
    return absl::InvalidArgumentError(
        absl::StrCat("voxel_size = ", voxel_size, "; expected > 0 metres"));
  }
  if (remove_ground && (ground.iterations < 1 || !(ground.distance > 0))) {
    return absl::InvalidArgumentError(
        "ground removal needs iterations >= 1 and distance > 0 metres");
  }
  if (bev) HITPR_RETURN_IF_ERROR(bev_options.grid.Validate());
  if (normalize_about_sensor && !(sensor_radius > 0 && std::isfinite(sensor_radius))) {
    return absl::InvalidArgumentError(
        absl::StrCat("sensor_radius = ", sensor_radius, "; expected > 0 metres"));
  }
  if (num_points > (1u << 22)) {
    return absl::InvalidArgumentError(
        absl::StrCat("num_points = ", num_points, "; expected at most ", 1u << 22));
  }
  return absl::OkStatus();
}

absl::StatusOr<PreprocessOptions> NamedPipeline(absl::string_view name) {
  PreprocessOptions o;
  o.name = std::string(name);
  if (name == "pnv") {
    o.crop_range = true;
    o.min_range = 2.f;  // the vehicle itself
    o.max_range = 40.f;
    o.remove_ground = true;
    o.ground.seed_max_z = -1.0f;  // roof-mounted sensor: the road is well below it
    o.voxel = true;
    o.voxel_size = 0.3f;
    return o;
  }
  if (name == "bev") {
    o.bev = true;
    return o;
  }
  if (name == "bev-disc") {
    o.bev = true;
    // A disc, not the generator's square: a turn about the sensor's z axis maps the disc onto
    // itself, so a place seen in another heading gives the same points. 24.9 m lies between
    // lifted column centres (whose ranges are 0.4 m * sqrt(a^2 + b^2) with a, b each 0 or
    // k + 0.5 for an integer k >= 1: ColumnCentre), so no point sits on the boundary where
    // float rounding of a turn could move it across.
    o.crop_range = true;
    o.min_range = 0.f;
    o.max_range = 24.9f;
    // Scaled about the sensor, not the centroid: a turn about the sensor's z axis is then
    // exactly a turn of the model input about its z axis (a centroid would move with which
    // points the resampling kept).
    o.normalize_about_sensor = true;
    o.sensor_radius = 24.9f;
    return o;
  }
  if (name == "none" || name == "normalized") {
    o.normalize = false;
    o.min_input_points = 1;
    o.min_points_after = 1;
    return o;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("pipeline '", name, "' is unknown; expected pnv, bev, bev-disc or none"));
}

absl::StatusOr<PreprocessOptions> PipelineForInput(absl::string_view name,
                                                   CloudFormat input_format) {
  HITPR_ASSIGN_OR_RETURN(PreprocessOptions options, NamedPipeline(name));
  if (input_format == CloudFormat::kBevPng) options.bev = false;
  return options;
}

absl::StatusOr<PointCloud> Preprocess(const PointCloud& cloud, const PreprocessOptions& options) {
  return Preprocess(cloud, options, nullptr);
}

PointCloud NormalizeForModel(const PointCloud& resampled, const PreprocessOptions& options) {
  if (!options.normalize) return resampled;
  return options.normalize_about_sensor ? NormalizeAboutSensor(resampled, options.sensor_radius)
                                        : NormalizePnv(resampled, 0.5f, 1.f, options.radial_clip);
}

std::vector<std::optional<PointCloud>> PlaceViewInputs(const PointCloud& source, bool normalized,
                                                       const PreprocessOptions& pipeline, int views,
                                                       double fov_deg, std::size_t min_points) {
  PointCloud cloud = source;
  bool normalize = !normalized;
  if (normalized && pipeline.normalize && pipeline.normalize_about_sensor) {
    // Model input about the sensor is the metric cloud over the radius (within the disc).
    for (float& v : cloud.mutable_xyz()) v *= pipeline.sensor_radius;
    normalize = true;
  }
  auto clouds = PlaceViewClouds(cloud, views, fov_deg, pipeline.num_points, min_points);
  if (normalize) {
    for (auto& c : clouds)
      if (c) *c = NormalizeForModel(*c, pipeline);
  }
  return clouds;
}

absl::StatusOr<PointCloud> Preprocess(const PointCloud& cloud, const PreprocessOptions& options,
                                      PointCloud* metric, Normalization* normalization,
                                      PointCloud* source) {
  HITPR_RETURN_IF_ERROR(options.Validate());
  HITPR_RETURN_IF_ERROR(ValidateCloud(cloud, options.min_input_points, "input cloud"));
  PointCloud current = cloud;
  if (options.crop_range) current = CropRange(current, options.min_range, options.max_range);
  if (options.crop_box) current = CropBox(current, options.box_min, options.box_max);
  if (options.remove_ground) current = RemoveGround(current, options.ground);
  if (options.voxel) current = VoxelDownsample(current, options.voxel_size);
  if (options.bev) {
    HITPR_ASSIGN_OR_RETURN(BevImage image, RasterizeBev(current, options.bev_options));
    current = LiftBev(image, options.bev_options.grid);
  }
  if (current.size() < options.min_points_after) {
    return absl::InvalidArgumentError(absl::StrCat(
        "input cloud has ", current.size(), " points left after pipeline '", options.name,
        "' (from ", cloud.size(), "); at least ", options.min_points_after, " are needed"));
  }
  if (metric) *metric = current;
  if (options.num_points > 0) current = ResampleToN(current, options.num_points);
  if (source) *source = current;
  if (normalization) *normalization = Normalization{};
  if (options.normalize && normalization) {
    *normalization = options.normalize_about_sensor
                         ? Normalization{options.sensor_radius, {0, 0, 0}}
                         : PnvNormalization(current, 0.5f);
  }
  return NormalizeForModel(current, options);
}

}  // namespace hitpr::pointcloud
