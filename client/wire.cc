#include "client/wire.h"

#include <cstring>

namespace hitpr::client {

v1::PointCloud ToWire(const PointCloud& cloud, bool raw) {
  v1::PointCloud w;
  const bool wi = cloud.has_intensity();
  w.set_layout(wi ? v1::PointCloud::XYZI : v1::PointCloud::XYZ);
  w.set_num_points(static_cast<uint32_t>(cloud.size()));
  w.set_raw(raw);
  std::string* data = w.mutable_data();
  const std::size_t stride = wi ? 16 : 12;
  data->resize(cloud.size() * stride);
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    std::memcpy(data->data() + i * stride, cloud.point(i), 12);
    if (wi) std::memcpy(data->data() + i * stride + 12, &cloud.intensity()[i], 4);
  }
  return w;
}

v1::PointCloud ToWire(const PointCloud2View& cloud, bool raw) {
  v1::PointCloud w;
  w.set_layout(v1::PointCloud::POINTCLOUD2);
  w.set_raw(raw);
  w.set_data(cloud.data.data(), cloud.data.size());
  w.set_height(cloud.height);
  w.set_width(cloud.width);
  w.set_point_step(cloud.point_step);
  w.set_row_step(cloud.row_step);
  w.set_is_bigendian(cloud.is_bigendian);
  w.set_is_dense(cloud.is_dense);
  for (const PointField& f : cloud.fields) {
    v1::PointField* o = w.add_fields();
    o->set_name(f.name);
    o->set_offset(f.offset);
    o->set_datatype(f.datatype);
    o->set_count(f.count);
  }
  return w;
}

void ToWire(const pointcloud::Pose& pose, v1::Pose* out) {
  out->mutable_position()->set_x(pose.position[0]);
  out->mutable_position()->set_y(pose.position[1]);
  out->mutable_position()->set_z(pose.position[2]);
  out->mutable_orientation()->set_w(pose.orientation[0]);
  out->mutable_orientation()->set_x(pose.orientation[1]);
  out->mutable_orientation()->set_y(pose.orientation[2]);
  out->mutable_orientation()->set_z(pose.orientation[3]);
}

}  // namespace hitpr::client
