#include "client/places.h"

#include "absl/strings/str_cat.h"
#include "client/wire.h"
#include "common/status.h"
#include "pointcloud/io.h"
#include "pointcloud/preprocess.h"

namespace hitpr::client {

std::string PipelineForFormat(pointcloud::DatasetFormat format, const std::string& model_pipeline) {
  return format == pointcloud::DatasetFormat::kPnv ? "pnv" : model_pipeline;
}

namespace {

absl::StatusOr<v1::PointCloud> Encode(const PointCloud& cloud, pointcloud::CloudFormat format,
                                      int model_points, const std::string& map_pipeline) {
  if (format == pointcloud::CloudFormat::kBevPng || format == pointcloud::CloudFormat::kPnvBin) {
    // Already in the model's representation: resample and normalise here, send as model input.
    pointcloud::PreprocessOptions o;
    if (format == pointcloud::CloudFormat::kBevPng) {
      const std::string bev = map_pipeline == "bev-disc" ? "bev-disc" : "bev";
      HITPR_ASSIGN_OR_RETURN(o, pointcloud::PipelineForInput(bev, format));
    } else {
      HITPR_ASSIGN_OR_RETURN(o, pointcloud::NamedPipeline("none"));
      o.normalize = false;  // PNV submaps are normalised by the benchmark already
    }
    o.num_points = static_cast<std::size_t>(model_points);
    pointcloud::Normalization n;
    HITPR_ASSIGN_OR_RETURN(PointCloud input, pointcloud::Preprocess(cloud, o, nullptr, &n));
    v1::PointCloud wire = ToWire(input, /*raw=*/false);
    if (o.normalize) {
      // A BEV frame is metric before normalisation: the server keeps its geometry with this.
      wire.set_metric_scale(n.scale);
      wire.mutable_metric_origin()->set_x(n.origin[0]);
      wire.mutable_metric_origin()->set_y(n.origin[1]);
      wire.mutable_metric_origin()->set_z(n.origin[2]);
    }
    return wire;
  }
  return ToWire(cloud, /*raw=*/true);
}

}  // namespace

absl::StatusOr<v1::PlaceInput> PlaceFromFrame(const pointcloud::Dataset& dataset,
                                              const pointcloud::Frame& frame,
                                              const std::string& session, int model_points,
                                              const std::string& map_pipeline) {
  HITPR_ASSIGN_OR_RETURN(PointCloud cloud, pointcloud::ReadFrame(dataset, frame));
  pointcloud::CloudFormat format = dataset.cloud_format;
  if (format == pointcloud::CloudFormat::kAuto) {
    HITPR_ASSIGN_OR_RETURN(format, pointcloud::DetectFormat(frame.path));
  }
  v1::PlaceInput p;
  HITPR_ASSIGN_OR_RETURN(*p.mutable_cloud(), Encode(cloud, format, model_points, map_pipeline));
  p.set_session(session);
  p.set_timestamp(frame.timestamp);
  if (frame.pose) ToWire(*frame.pose, p.mutable_pose());
  (*p.mutable_attributes())["frame"] = frame.key;
  p.set_idempotency_key(absl::StrCat(session, "/", frame.key));
  return p;
}

absl::StatusOr<v1::PointCloud> QueryCloudFromFile(const std::string& path,
                                                  const std::string& format, int model_points,
                                                  const std::string& map_pipeline) {
  pointcloud::ReadOptions ro;
  HITPR_ASSIGN_OR_RETURN(ro.format,
                         pointcloud::ParseCloudFormat(format == "files" ? "auto" : format));
  if (ro.format == pointcloud::CloudFormat::kAuto) {
    HITPR_ASSIGN_OR_RETURN(ro.format, pointcloud::DetectFormat(path));
  }
  HITPR_ASSIGN_OR_RETURN(PointCloud cloud, pointcloud::ReadCloud(path, ro));
  return Encode(cloud, ro.format, model_points, map_pipeline);
}

}  // namespace hitpr::client
