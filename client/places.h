#pragma once

// Turning dataset frames into places to send: how each format meets the server.

#include <string>

#include "absl/status/statusor.h"
#include "hitpr/v1/hitpr.pb.h"
#include "pointcloud/dataset.h"

namespace hitpr::client {

// The map pipeline `hitpr ingest` creates a map with: PointNetVLAD submaps (normalised model
// input without a metric scale) -> "pnv"; every metric format (kitti-bev, KITTI scans, folders
// of files) -> `model_pipeline`, the pipeline the server's model was made for (GetStats
// bev_pipeline: "bev-disc" for the shipped model), so that a new map is one the model was
// trained and measured on unless the user asks for another (`--pipeline`).
std::string PipelineForFormat(pointcloud::DatasetFormat format,
                              const std::string& model_pipeline = "bev");

// Reads one frame and builds its PlaceInput: the cloud (kitti-bev frames and PNV submaps are
// preprocessed here into `model_points`-point model input, raw = false; KITTI scans and files
// go raw, for the server's map pipeline), session, timestamp, pose, the frame key as an
// attribute, and the idempotency key "<session>/<frame key>".
// `map_pipeline`: the map's pipeline; kitti-bev frames are converted with it when it is a BEV
// pipeline ("bev" or "bev-disc"), else with "bev".
absl::StatusOr<v1::PlaceInput> PlaceFromFrame(const pointcloud::Dataset& dataset,
                                              const pointcloud::Frame& frame,
                                              const std::string& session, int model_points,
                                              const std::string& map_pipeline = "bev");

// A single query file of a given format ("auto" decides by extension; "kitti-bev" PNGs are
// preprocessed locally like ingested frames).
absl::StatusOr<v1::PointCloud> QueryCloudFromFile(const std::string& path,
                                                  const std::string& format, int model_points,
                                                  const std::string& map_pipeline = "bev");

}  // namespace hitpr::client
