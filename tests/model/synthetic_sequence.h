#pragma once

// A kitti-bev-style sequence from the synthetic street, for the trainer's and the evaluation
// runner's tests.

#include <gtest/gtest.h>

#include <cmath>
#include <filesystem>
#include <string>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/strings.h"
#include "pointcloud/bev.h"
#include "pointcloud/synthetic.h"

namespace hitpr::testing {

// A kitti-bev-style sequence from the synthetic street: `laps` laps of BEV frames with poses.
inline std::string SyntheticSequence(const std::string& dir, float laps = 2.f) {
  std::filesystem::create_directories(dir + "/imgs");
  const auto scene = pointcloud::MakeStreetScene({});
  const auto poses = pointcloud::DrivePoses(scene, 6.f, laps);
  pointcloud::LidarOptions lidar;
  lidar.beams = 16;
  lidar.azimuth_steps = 360;
  std::string pose_txt;
  for (std::size_t i = 0; i < poses.size(); ++i) {
    const auto& p = poses[i];
    const float yaw =
        2 * std::atan2(static_cast<float>(p.orientation[3]), static_cast<float>(p.orientation[0]));
    lidar.seed = 11 + i;  // each pass sees other noise
    auto scan = pointcloud::ScanScene(scene, p.position[0], p.position[1], yaw, lidar);
    auto image = pointcloud::RasterizeBev(scan, pointcloud::BevRasterOptions{});
    EXPECT_TRUE(image.ok());
    auto png = pointcloud::EncodeBevPng(*image, pointcloud::BevGridOptions{});
    EXPECT_TRUE(WriteStringToFile(absl::StrFormat("%s/imgs/%06d.png", dir, i), *png).ok());
    absl::StrAppend(&pose_txt, "1 0 0 ", p.position[0], " 0 1 0 ", p.position[1], " 0 0 1 0\n");
  }
  EXPECT_TRUE(WriteStringToFile(dir + "/pose.txt", pose_txt).ok());
  return "kitti-bev:" + dir;
}

}  // namespace hitpr::testing
