#pragma once

// Sensor profiles: what a map made for a given LiDAR sets (`hitpr map create --sensor NAME`,
// MapSettings.sensor): the pipeline its raw clouds go through, and the least a scan must hold
// to become a place that can be matched. docs/sensors.md says what each sets and why.
// Intensity: every pipeline ignores it (descriptors and verification are geometric), so the
// sensors' different scales (KITTI 0-1, Velodyne and Livox 0-255, Ouster 16-bit) need no
// normalisation; `intensity_max` records each scale for clients that keep it.

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace hitpr::pointcloud {

struct SensorProfile {
  std::string name;         // "vlp16"
  std::string description;  // "Velodyne VLP-16: 16 beams, 360 x 30 deg"
  std::string pipeline;     // NamedPipeline name
  // A raw cloud with fewer points is refused (InvalidArgument with the reason): a scan this
  // sparse is a fault (a dropped packet, a blocked sensor), not a place.
  int min_points = 0;
  // ... and one that keeps fewer points after the pipeline's crop (nothing near the sensor,
  // a wall in front of a narrow view): it could never be matched or verified.
  int min_kept = 0;
  double intensity_max = 1;  // the driver's intensity scale (informational)
  bool level = true;         // usually mounted level (cars); false: handheld, legged
  // Candidates a query verifies when it leaves verify_k at 0 (0: the server's 10). A narrow
  // view's descriptor ranks its place lower (docs/sensors.md, figures).
  int verify_k = 0;
};

// Every profile, in a fixed order.
const std::vector<SensorProfile>& SensorProfiles();

// The profile of `name`; InvalidArgument naming `field` and listing every name otherwise.
absl::StatusOr<const SensorProfile*> FindSensorProfile(absl::string_view name,
                                                       absl::string_view field = "sensor");

}  // namespace hitpr::pointcloud
