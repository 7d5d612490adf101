#pragma once

// Preprocessing: each step is a pure function of its input and options (deterministic, no
// global state), and `Preprocess` composes the enabled ones into the pipeline that turns a
// raw metric scan into the model's input.

#include <array>
#include <cstdint>
#include <limits>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/point_cloud.h"
#include "pointcloud/bev.h"
#include "pointcloud/io.h"

namespace hitpr::pointcloud {

// Fails with the numbers when the cloud is malformed or has fewer than `min_points` points.
absl::Status ValidateCloud(const PointCloud& cloud, std::size_t min_points,
                           const char* what = "cloud");

// Keeps points whose horizontal range sqrt(x^2 + y^2) lies in [min_range, max_range].
PointCloud CropRange(const PointCloud& cloud, float min_range, float max_range);

// Keeps points inside the axis-aligned box [min, max] (inclusive).
PointCloud CropBox(const PointCloud& cloud, const std::array<float, 3>& min,
                   const std::array<float, 3>& max);

struct GroundOptions {
  int iterations = 100;       // RANSAC hypotheses
  float distance = 0.25f;     // metres from the plane counted as ground
  float max_tilt_deg = 20.f;  // plane normals further than this from +z are rejected
  // Only points below this height (sensor frame) can seed hypotheses: ground lies below a
  // roof-mounted sensor, and a wall or car roof must not win the fit.
  float seed_max_z = std::numeric_limits<float>::infinity();
  // Planes whose signed distance from the sensor (the origin, along the upward normal) is less
  // than this are rejected: the ground lies below the sensor. -infinity: any.
  float min_sensor_height = -std::numeric_limits<float>::infinity();
  uint64_t seed = 1;  // RNG seed: the same input gives the same output
};

struct Plane {
  // n . p + d = 0 with |n| = 1 and n_z > 0.
  std::array<double, 3> normal{0, 0, 1};
  double d = 0;
  std::size_t inliers = 0;
};

// Robust ground-plane fit: RANSAC over near-horizontal planes, then a least-squares refit on
// the inliers. NotFound when no hypothesis has at least 3 inliers. Deterministic for a given
// seed and independent of the order of the input points.
absl::StatusOr<Plane> FitGroundPlane(const PointCloud& cloud, const GroundOptions& options);

// Removes the points within options.distance of the fitted ground plane (and below it).
// A cloud with no plane found is returned unchanged.
PointCloud RemoveGround(const PointCloud& cloud, const GroundOptions& options);

// The points of `cloud` grouped by voxel of edge `voxel` metres aligned to the origin: `order`
// holds every point index, sorted by voxel index (x, then y, then z) and, within a voxel, by
// point index; the points of the v-th occupied voxel are order[starts[v]] ..
// order[starts[v + 1] - 1] (`starts` ends with the point count). One sort, no per-voxel
// allocation: what VoxelDownsample and the registration's voxel representatives build on.
struct VoxelGroups {
  std::vector<uint32_t> order;
  std::vector<uint32_t> starts;
  std::size_t size() const { return starts.empty() ? 0 : starts.size() - 1; }
};
VoxelGroups GroupByVoxel(const PointCloud& cloud, float voxel);

// Voxel-grid downsampling: one point per occupied voxel of edge `voxel` metres aligned to the
// origin, at the centroid of its points (intensity averaged). Output sorted by voxel index,
// so it is independent of the input order.
PointCloud VoxelDownsample(const PointCloud& cloud, float voxel);

// Exactly `n` points, deterministically and independently of the input order: points are
// ranked by a hash of what a turn about z keeps (squared horizontal range rounded to 0.04 m^2,
// height, intensity; ties by coordinates); more than n keeps the lowest ranks (an unbiased spatial
// subsample), fewer repeats points in rank order until n are reached. Points of equal hash
// (mirror images on a lattice) are kept or repeated together or not at all, first fit down
// the ranking, so a cloud turned about the z axis keeps the same points and repeats the same
// ones (up to range-quantum boundary cases). When no whole run fits what is missing, the
// first run's centroid (which turns with the cloud) makes up the rest.
PointCloud ResampleToN(const PointCloud& cloud, std::size_t n);

// Raised whenever a change makes Preprocess give other points for the same input, so that
// caches of preprocessed frames (hitpr-model train --cache-dir) are not reused across it.
// 2: ResampleToN keeps runs of equal hash whole.
// 3: the BEV grid truncates toward zero (bev.h: ColumnIndex, ColumnCentre) and ResampleToN
//    ranks by the squared range rounded to 0.04 m^2.
inline constexpr int kPreprocessVersion = 3;

// Rotates `xyz` ([n, 3] row-major) about the z axis by `angle` radians, in place.
void RotateAboutZ(float* xyz, std::size_t n, double angle);
inline void RotateAboutZ(PointCloud& cloud, double angle) {
  RotateAboutZ(cloud.mutable_xyz().data(), cloud.size(), angle);
}

// The points within +-fov_deg / 2 of the sensor's forward axis (+x), as a forward-looking
// sensor with that horizontal field of view would see the scene (every point at 360 or more).
PointCloud CropToFieldOfView(const PointCloud& cloud, double fov_deg);

// The views of a place a forward-looking sensor could have had of it (a map's place views,
// docs/sensors.md): for v = 0 .. views - 1, `source` (a place's resampled cloud, in metres or in
// model units about the sensor) turned by -360 v / views degrees about z, so that heading
// 360 v / views looks forward, cut to +-fov_deg / 2 of forward, resampled to n points
// (ResampleToN). A view that keeps fewer than `min_points` points is nullopt (too little in
// that direction to describe).
std::vector<std::optional<PointCloud>> PlaceViewClouds(const PointCloud& source, int views,
                                                       double fov_deg, std::size_t n,
                                                       std::size_t min_points);

// PointNetVLAD benchmark normalisation: centre on the centroid, scale so that the mean
// distance to the centre is `mean_radius`, clip every coordinate to [-clip, clip]. With
// `radial`, the horizontal part of a point is first shortened to length `clip` (a cylinder,
// which commutes with turns about z; the per-axis clip then changes nothing in x and y).
PointCloud NormalizePnv(const PointCloud& cloud, float mean_radius = 0.5f, float clip = 1.f,
                        bool radial = false);

// Model input about the sensor: every coordinate divided by `radius` (metres), the horizontal
// part shortened onto the unit disc where it lies outside, z clipped to [-1, 1]. A turn of the
// scan about the sensor's z axis is exactly the same turn of the result.
PointCloud NormalizeAboutSensor(const PointCloud& cloud, float radius);

struct PreprocessOptions {
  std::string name = "custom";
  std::size_t min_input_points = 33;  // before any step (the model needs K + 1 for K = 32)
  bool crop_range = false;
  float min_range = 0.f;
  float max_range = std::numeric_limits<float>::infinity();
  bool crop_box = false;
  std::array<float, 3> box_min{-1e9f, -1e9f, -1e9f};
  std::array<float, 3> box_max{1e9f, 1e9f, 1e9f};
  bool remove_ground = false;
  GroundOptions ground;
  bool voxel = false;
  float voxel_size = 0.3f;
  // BEV: rasterise the scan into voxel-column counts and lift them back (kitti-bev form).
  // A cloud read from a kitti-bev PNG is already in that form: PipelineForInput turns this
  // step off for it (the 25 m crop would otherwise cut the frame's outermost columns, whose
  // lifted centres lie exactly on the crop boundary).
  bool bev = false;
  BevRasterOptions bev_options;
  std::size_t min_points_after = 33;  // after cropping / ground removal / voxelisation
  std::size_t num_points = 4096;      // 0 keeps the count
  bool normalize = true;
  bool radial_clip = false;  // NormalizePnv's `radial`: clip to a cylinder, not a cube
  // Instead of NormalizePnv: NormalizeAboutSensor(sensor_radius).
  bool normalize_about_sensor = false;
  float sensor_radius = 24.9f;

  absl::Status Validate() const;
};

// Named pipelines: "pnv" (range crop 2-40 m, ground removal, 0.3 m voxels, 4096 points,
// normalised; what PointNetVLAD did to its Oxford submaps, applied to one scan), "bev" (the
// kitti-bev voxel-column form, 4096 points, PointNetVLAD-normalised: what the shipped default
// model was trained on) and "bev-disc" (for the yaw-invariant models: a 24.9 m disc, the
// voxel-column form, 4096 points, scaled about the sensor by 1 / 24.9 m; every step commutes
// with a turn about the sensor's z axis, except the axis-aligned rasterisation of raw scans).
// InvalidArgument otherwise.
absl::StatusOr<PreprocessOptions> NamedPipeline(absl::string_view name);

// NamedPipeline(name), adjusted for clouds read in `input_format` (a kitti-bev PNG skips the
// rasterisation step of the "bev" pipeline, being in that form already).
absl::StatusOr<PreprocessOptions> PipelineForInput(absl::string_view name,
                                                   CloudFormat input_format);

absl::StatusOr<PointCloud> Preprocess(const PointCloud& cloud, const PreprocessOptions& options);
// The same, and `metric` (when not null) receives the cloud in metres as it stood before
// resampling and normalisation: what loop-closure verification keeps of a place.
// How normalisation maps model units back to metres: metres = value * scale + origin.
struct Normalization {
  double scale = 1;                       // metres per model unit
  std::array<double, 3> origin{0, 0, 0};  // metres, sensor frame
};

// The normalisation NormalizePnv(cloud, mean_radius) applies (before its clip).
Normalization PnvNormalization(const PointCloud& cloud, float mean_radius = 0.5f);

// `source` (when not null) receives the cloud in metres after resampling, before
// normalisation: what the map keeps to re-embed a place with another model (docs/lifecycle.md);
// NormalizeForModel(*source, options) is then bit for bit the returned model input.
absl::StatusOr<PointCloud> Preprocess(const PointCloud& cloud, const PreprocessOptions& options,
                                      PointCloud* metric, Normalization* normalization = nullptr,
                                      PointCloud* source = nullptr);

// The pipeline's last step alone: its normalisation of a resampled metric cloud (a copy when
// options.normalize is off).
PointCloud NormalizeForModel(const PointCloud& resampled, const PreprocessOptions& options);

// The model inputs of a place's views: PlaceViewClouds of `source`, a place's resampled cloud
// in metres or, when `normalized`, its model input (about the sensor when the pipeline
// normalises about it: scaled back by its radius first), each then normalised as the pipeline
// normalises; model input of another normalisation is cut as it is.
std::vector<std::optional<PointCloud>> PlaceViewInputs(const PointCloud& source, bool normalized,
                                                       const PreprocessOptions& pipeline, int views,
                                                       double fov_deg, std::size_t min_points);

}  // namespace hitpr::pointcloud
