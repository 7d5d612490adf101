#pragma once

// Levelling a tilted scan (docs/sensors.md, "Six degrees of freedom"): a handheld, legged or
// pitched-mount sensor sees the ground tilted. Before a map's pipeline the scan is turned so
// that its ground plane is horizontal; the descriptor and the geometry are made from the
// levelled scan, the rotation is stored with the geometry, and verification, which registers
// in x, y, z and yaw, composes its estimate with both scans' levelling rotations, so the
// relative pose it reports carries roll and pitch (ComposeLevelled).
//
// Rotations are unit quaternions (w, x, y, z); a levelling rotation L turns sensor-frame
// points into the levelled frame: p_levelled = L p_sensor. It has no yaw component (the
// smallest rotation that takes the ground normal to +z), so a turn of the scan about the
// levelled vertical is left to the registration and to the turn-invariant descriptor.

#include <array>

#include "absl/status/statusor.h"
#include "common/point_cloud.h"

namespace hitpr::pointcloud {

using Quaternion = std::array<double, 4>;  // w, x, y, z
inline constexpr Quaternion kIdentityRotation{1, 0, 0, 0};

struct LevellingOptions {
  // Ground tilts beyond this (degrees from the sensor's +z) are not searched: past 45 degrees
  // a wall and the ground cannot be told apart by their normals.
  float max_tilt_deg = 45.f;
  // The ground lies at least this far below the sensor along its normal (metres): a ceiling,
  // a car roof beside the sensor, or a table under a handheld rig cannot be the ground.
  float min_sensor_height = 0.3f;
  float distance = 0.15f;  // metres from the plane counted as ground
  int iterations = 200;    // RANSAC hypotheses
  // The plane must hold at least this share of the scan's points, or the scan is left as it is.
  float min_inlier_share = 0.05f;
};

struct Levelling {
  Quaternion rotation = kIdentityRotation;  // p_levelled = rotation * p_sensor
  double tilt_deg = 0;                      // the ground normal's angle from the sensor's +z
  double sensor_height = 0;                 // metres above the plane, along its normal
  std::size_t inliers = 0;
};

// The levelling rotation of a raw metric scan (sensor frame): NotFound, with the reason, when
// no plane below the sensor within max_tilt_deg holds min_inlier_share of the points (the
// caller keeps the scan as it is). Deterministic and independent of the points' order.
absl::StatusOr<Levelling> EstimateLevelling(const PointCloud& scan,
                                            const LevellingOptions& options = {});

// `cloud` turned by `q` about the origin (intensity kept).
PointCloud Rotated(const PointCloud& cloud, const Quaternion& q);

Quaternion Multiply(const Quaternion& a, const Quaternion& b);
Quaternion Conjugate(const Quaternion& q);
std::array<double, 3> RotateVector(const Quaternion& q, const std::array<double, 3>& v);
// The unit quaternion of a turn by `yaw` radians about +z.
Quaternion YawRotation(double yaw);
// Roll, pitch, yaw (radians, Z-Y-X convention: R = Rz(yaw) Ry(pitch) Rx(roll)) of `q`.
std::array<double, 3> RollPitchYaw(const Quaternion& q);
Quaternion FromRollPitchYaw(double roll, double pitch, double yaw);

// The relative pose in the two sensors' own frames of a registration made in their levelled
// frames: registration p_place_lev = Rz(yaw) p_query_lev + t with p_lev = L p_sensor gives
//   p_place = L_place^-1 Rz(yaw) L_query p_query + L_place^-1 t.
struct RigidTransform {
  std::array<double, 3> translation{0, 0, 0};
  Quaternion rotation = kIdentityRotation;
};
RigidTransform ComposeLevelled(double yaw, const std::array<double, 3>& translation,
                               const Quaternion& place_levelling,
                               const Quaternion& query_levelling);

}  // namespace hitpr::pointcloud
