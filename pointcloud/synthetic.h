#pragma once

// A procedural street scene and a simulated spinning LiDAR, so that demos and tests have
// realistic-looking scans without any real data. Deterministic for a given seed.
//
// The scene: flat ground (z = 0), a closed rectangular road loop, buildings (boxes) of random
// footprint and height lining both sides, poles (vertical cylinders) and parked cars (low
// boxes). A drive follows the loop and comes back to its start, so later scans revisit the
// places of the first ones.

#include <array>
#include <cstdint>
#include <vector>

#include "common/point_cloud.h"
#include "pointcloud/dataset.h"

namespace hitpr::pointcloud {

struct SyntheticBox {
  std::array<float, 3> min, max;
};
struct SyntheticPole {
  float x, y, radius, height;
};

struct SyntheticScene {
  std::vector<SyntheticBox> boxes;
  std::vector<SyntheticPole> poles;
  float loop_width = 0;  // the road loop is the rectangle [0, width] x [0, height]
  float loop_height = 0;
};

struct SceneOptions {
  float loop_width = 160.f;  // metres
  float loop_height = 100.f;
  float setback = 9.f;  // road centre to building front
  uint64_t seed = 7;
};

struct LidarOptions {
  int beams = 32;
  float min_elevation_deg = -25.f;
  float max_elevation_deg = 3.f;
  int azimuth_steps = 720;
  float max_range = 60.f;
  float sensor_height = 1.73f;
  float noise = 0.01f;  // metres, Gaussian range noise
  uint64_t seed = 11;
};

SyntheticScene MakeStreetScene(const SceneOptions& options);

// Scans the scene from (x, y) with heading `yaw` (radians, x forward): sensor-frame points.
PointCloud ScanScene(const SyntheticScene& scene, float x, float y, float yaw,
                     const LidarOptions& options);

// Poses along the loop every `spacing` metres, `laps` times round (position z = 0, heading
// along the road). The second lap revisits the first one's places.
// `start`: arc length (m) of the first pose, so a second drive can pass between the first's.
std::vector<Pose> DrivePoses(const SyntheticScene& scene, float spacing, float laps,
                             float start = 0.f);

}  // namespace hitpr::pointcloud
