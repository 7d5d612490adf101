#include "pointcloud/sensors.h"

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/strings.h"

namespace hitpr::pointcloud {

// Every profile takes "bev-disc": the shipped model was trained and measured on it, it needs
// no ground model (the height cut is relative to the sensor), and it is turn-invariant; "pnv"
// removes the ground assuming a roof mount. The minima: on the real scans measured
// (docs/sensors.md), the sparsest usable ones keep 500-1,000 points after bev-disc (Ouster
// OS1-64 scans voxel-downsampled to 5-7k points keep about 960; a 70-degree view of an HDL-64
// scan 522), while a scan cut to 500 random points keeps about 120.
const std::vector<SensorProfile>& SensorProfiles() {
  static const std::vector<SensorProfile> kProfiles = {
      {"hdl64", "Velodyne HDL-64E: 64 beams, 360 x 26.9 deg (KITTI)", "bev-disc", 5000, 200, 1},
      {"hdl32", "Velodyne HDL-32E: 32 beams, 360 x 41.3 deg", "bev-disc", 3000, 200, 255},
      {"vlp32", "Velodyne VLP-32C: 32 beams, 360 x 40 deg", "bev-disc", 3000, 200, 255},
      {"vlp16", "Velodyne VLP-16 / Puck: 16 beams, 360 x 30 deg", "bev-disc", 2000, 200, 255},
      {"ouster32", "Ouster OS0/OS1/OS2, 32 beams, 360 deg", "bev-disc", 2000, 200, 65535},
      {"ouster64", "Ouster OS0/OS1/OS2, 64 beams, 360 deg (OS1-64: MulRan)", "bev-disc", 3000, 200,
       65535},
      {"ouster128", "Ouster OS0/OS1/OS2, 128 beams, 360 deg", "bev-disc", 4000, 200, 65535},
      {"hesai-xt32", "Hesai PandarXT-32: 32 beams, 360 x 31 deg", "bev-disc", 3000, 200, 255},
      {"hesai-pandar64", "Hesai Pandar64: 64 beams, 360 x 40 deg", "bev-disc", 5000, 200, 255},
      {"livox-avia", "Livox Avia: non-repetitive, 70.4 x 77.2 deg forward (often handheld)",
       "bev-disc", 1000, 150, 255, /*level=*/false, /*verify_k=*/50},
      {"livox-mid360", "Livox Mid-360: non-repetitive, 360 x 59 deg (robots, legged)", "bev-disc",
       1000, 150, 255, /*level=*/false},
      {"livox-hap", "Livox HAP: non-repetitive, 120 x 25 deg forward (cars)", "bev-disc", 1000, 150,
       255, /*level=*/true, /*verify_k=*/50},
  };
  return kProfiles;
}

absl::StatusOr<const SensorProfile*> FindSensorProfile(absl::string_view name,
                                                       absl::string_view field) {
  std::vector<std::string> names;
  for (const SensorProfile& p : SensorProfiles()) {
    if (p.name == name) return &p;
    names.push_back(p.name);
  }
  return absl::InvalidArgumentError(absl::StrCat(field, ": sensor ", Quoted(name, 64),
                                                 " has no profile; expected one of ",
                                                 absl::StrJoin(names, ", ")));
}

}  // namespace hitpr::pointcloud
