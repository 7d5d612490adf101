#pragma once

// Conversions between hitpr's PointCloud/Pose and the hitpr.v1 wire messages.

#include "common/point_cloud.h"
#include "common/point_cloud2.h"
#include "hitpr/v1/hitpr.pb.h"
#include "pointcloud/dataset.h"

namespace hitpr::client {

// XYZI when the cloud has intensities, else XYZ; little-endian float32.
v1::PointCloud ToWire(const PointCloud& cloud, bool raw);
// A sensor_msgs/PointCloud2 as the driver wrote it (layout POINTCLOUD2): its data bytes are
// copied once into the message, unchanged, with the field table; the server decodes it.
v1::PointCloud ToWire(const PointCloud2View& cloud, bool raw = true);
void ToWire(const pointcloud::Pose& pose, v1::Pose* out);

}  // namespace hitpr::client
