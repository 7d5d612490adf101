#include "server/grpc/decode.h"

#include <cstring>

#include "absl/strings/str_cat.h"
#include "common/point_cloud2.h"
#include "common/status.h"

namespace hitpr::server {

absl::Status CheckMessageSize(const google::protobuf::Message& message, int64_t limit,
                              const char* what) {
  const std::size_t bytes = message.ByteSizeLong();
  if (limit > 0 && bytes > static_cast<std::size_t>(limit)) {
    return absl::ResourceExhaustedError(absl::StrCat(what, " of ", bytes, " bytes; at most ", limit,
                                                     " are accepted (max_message_bytes)"));
  }
  return absl::OkStatus();
}

namespace {

// Model-input metadata (raw = false) of any layout.
void SetMetric(const v1::PointCloud& cloud, CloudInput* in) {
  in->raw = cloud.raw();
  if (!in->raw) {
    in->metric_scale = cloud.metric_scale();
    in->metric_origin = {cloud.metric_origin().x(), cloud.metric_origin().y(),
                         cloud.metric_origin().z()};
  }
}

absl::StatusOr<CloudInput> DecodeCloud2(const v1::PointCloud& cloud, int64_t max_points,
                                        const char* field) {
  PointCloud2View view;
  view.height = cloud.height();
  view.width = cloud.width();
  view.point_step = cloud.point_step();
  view.row_step = cloud.row_step();
  view.is_bigendian = cloud.is_bigendian();
  view.is_dense = cloud.is_dense();
  view.data = cloud.data();
  if (cloud.fields_size() > 64) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, ".fields: ", cloud.fields_size(), " fields; at most 64"));
  }
  for (const v1::PointField& f : cloud.fields()) {
    view.fields.push_back({f.name(), f.offset(), f.datatype(), f.count()});
  }
  const uint64_t points = uint64_t{cloud.height()} * cloud.width();
  if (cloud.num_points() != 0 && cloud.num_points() != points) {
    return absl::InvalidArgumentError(absl::StrCat(field, ".num_points = ", cloud.num_points(),
                                                   "; expected 0 or height x width = ", points));
  }
  PointCloud2Options options;
  options.what = field;
  options.max_points = max_points;
  PointCloud2Stats stats;
  HITPR_ASSIGN_OR_RETURN(PointCloud decoded, DecodePointCloud2(view, options, &stats));
  CloudInput in;
  in.cloud = std::move(decoded);
  in.points_dropped = stats.non_finite;
  SetMetric(cloud, &in);
  return in;
}

}  // namespace

absl::StatusOr<CloudInput> DecodeCloud(const v1::PointCloud& cloud, int64_t max_points,
                                       const char* field) {
  if (cloud.layout() == v1::PointCloud::POINTCLOUD2) return DecodeCloud2(cloud, max_points, field);
  int stride = 0;
  switch (cloud.layout()) {
    case v1::PointCloud::XYZ:
      stride = 12;
      break;
    case v1::PointCloud::XYZI:
      stride = 16;
      break;
    default:
      return absl::InvalidArgumentError(
          absl::StrCat(field, ".layout: ", static_cast<int>(cloud.layout()),
                       "; expected XYZ (1), XYZI (2) or POINTCLOUD2 (3)"));
  }
  const std::string& data = cloud.data();
  if (data.size() % stride != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, ".data: ", data.size(), " bytes is not a multiple of ", stride, " (",
                     stride == 12 ? "XYZ" : "XYZI", " float32 per point)"));
  }
  const uint64_t n = data.size() / stride;
  if (n != cloud.num_points()) {
    return absl::InvalidArgumentError(absl::StrCat(field, ".num_points = ", cloud.num_points(),
                                                   " but data holds ", n, " points"));
  }
  if (n == 0) return absl::InvalidArgumentError(absl::StrCat(field, ": no points"));
  if (static_cast<int64_t>(n) > max_points) {
    return absl::InvalidArgumentError(
        absl::StrCat(field, ": ", n, " points; at most ", max_points, " are accepted"));
  }
  std::vector<float> xyz(n * 3), intensity;
  if (stride == 16) intensity.resize(n);
  for (uint64_t i = 0; i < n; ++i) {
    float v[4];
    std::memcpy(v, data.data() + i * stride, stride);  // little-endian hosts only (x86, arm)
    xyz[3 * i] = v[0];
    xyz[3 * i + 1] = v[1];
    xyz[3 * i + 2] = v[2];
    if (stride == 16) intensity[i] = v[3];
  }
  CloudInput in;
  in.cloud = PointCloud(std::move(xyz), std::move(intensity));
  SetMetric(cloud, &in);
  if (auto s = in.cloud.Validate(field); !s.ok()) return s;
  return in;
}

absl::StatusOr<PlaceInput> PlaceFromProto(const v1::PlaceInput& in, const Limits& limits) {
  PlaceInput p;
  if (in.has_cloud()) {
    auto cloud = DecodeCloud(in.cloud(), limits.max_points, "place.cloud");
    if (!cloud.ok()) return cloud.status();
    p.cloud = std::move(*cloud);
  } else {
    p.descriptor.assign(in.descriptor_values().begin(), in.descriptor_values().end());
  }
  p.session = in.session();
  p.timestamp = in.timestamp();
  if (in.has_pose()) {
    PoseData pose;
    pose.position = {in.pose().position().x(), in.pose().position().y(), in.pose().position().z()};
    pose.orientation = {in.pose().orientation().w(), in.pose().orientation().x(),
                        in.pose().orientation().y(), in.pose().orientation().z()};
    p.pose = pose;
  }
  if (in.attributes_size() > limits.max_attributes) {
    return absl::InvalidArgumentError(absl::StrCat("place.attributes: ", in.attributes_size(),
                                                   " entries; at most ", limits.max_attributes));
  }
  for (const auto& [k, v] : in.attributes()) p.attributes.emplace_back(k, v);
  p.idempotency_key = in.idempotency_key();
  p.geometry = in.geometry();
  p.source = in.source();
  p.model_version = in.model_version();
  return p;
}

}  // namespace hitpr::server
