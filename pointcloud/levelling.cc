#include "pointcloud/levelling.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "pointcloud/preprocess.h"

namespace hitpr::pointcloud {
namespace {

Quaternion Normalized(Quaternion q) {
  const double n = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
  for (double& v : q) v /= n;
  if (q[0] < 0)
    for (double& v : q) v = -v;  // one sign for one rotation
  return q;
}

}  // namespace

Quaternion Multiply(const Quaternion& a, const Quaternion& b) {
  return {a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
          a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
          a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
          a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]};
}

Quaternion Conjugate(const Quaternion& q) { return {q[0], -q[1], -q[2], -q[3]}; }

std::array<double, 3> RotateVector(const Quaternion& q, const std::array<double, 3>& v) {
  // v' = v + 2 w (u x v) + 2 u x (u x v), u the vector part.
  const double ux = q[1], uy = q[2], uz = q[3], w = q[0];
  const double cx = uy * v[2] - uz * v[1], cy = uz * v[0] - ux * v[2], cz = ux * v[1] - uy * v[0];
  const double dx = uy * cz - uz * cy, dy = uz * cx - ux * cz, dz = ux * cy - uy * cx;
  return {v[0] + 2 * (w * cx + dx), v[1] + 2 * (w * cy + dy), v[2] + 2 * (w * cz + dz)};
}

Quaternion YawRotation(double yaw) { return {std::cos(yaw / 2), 0, 0, std::sin(yaw / 2)}; }

std::array<double, 3> RollPitchYaw(const Quaternion& q) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  const double sp = std::clamp(2 * (w * y - z * x), -1.0, 1.0);
  return {std::atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)), std::asin(sp),
          std::atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))};
}

Quaternion FromRollPitchYaw(double roll, double pitch, double yaw) {
  const Quaternion rx{std::cos(roll / 2), std::sin(roll / 2), 0, 0};
  const Quaternion ry{std::cos(pitch / 2), 0, std::sin(pitch / 2), 0};
  return Normalized(Multiply(YawRotation(yaw), Multiply(ry, rx)));
}

PointCloud Rotated(const PointCloud& cloud, const Quaternion& q) {
  PointCloud out = cloud;
  float* xyz = out.mutable_xyz().data();
  for (std::size_t i = 0; i < out.size(); ++i) {
    const auto r = RotateVector(q, {xyz[3 * i], xyz[3 * i + 1], xyz[3 * i + 2]});
    for (int a = 0; a < 3; ++a) xyz[3 * i + a] = static_cast<float>(r[a]);
  }
  return out;
}

absl::StatusOr<Levelling> EstimateLevelling(const PointCloud& scan,
                                            const LevellingOptions& options) {
  GroundOptions g;
  g.iterations = options.iterations;
  g.distance = options.distance;
  g.max_tilt_deg = options.max_tilt_deg;
  g.min_sensor_height = options.min_sensor_height;
  auto plane = FitGroundPlane(scan, g);
  if (!plane.ok()) {
    return absl::NotFoundError(absl::StrCat("levelling: ", plane.status().message()));
  }
  const double need = options.min_inlier_share * static_cast<double>(scan.size());
  if (static_cast<double>(plane->inliers) < need) {
    return absl::NotFoundError(absl::StrCat(
        "levelling: the best ground plane holds ", plane->inliers, " of ", scan.size(),
        " points; at least ", static_cast<std::size_t>(std::ceil(need)), " are needed"));
  }
  const auto& n = plane->normal;  // unit, n_z > 0
  Levelling l;
  // The smallest turn taking n to +z: axis n x z, half-angle form (1 + n.z, n x z).
  l.rotation = Normalized({1 + n[2], n[1], -n[0], 0});
  l.tilt_deg = std::acos(std::clamp(n[2], -1.0, 1.0)) * 180.0 / M_PI;
  l.sensor_height = plane->d;
  l.inliers = plane->inliers;
  return l;
}

RigidTransform ComposeLevelled(double yaw, const std::array<double, 3>& translation,
                               const Quaternion& place_levelling,
                               const Quaternion& query_levelling) {
  const Quaternion back = Conjugate(place_levelling);
  RigidTransform t;
  t.rotation = Normalized(Multiply(back, Multiply(YawRotation(yaw), query_levelling)));
  t.translation = RotateVector(back, translation);
  return t;
}

}  // namespace hitpr::pointcloud
