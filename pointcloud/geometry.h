#pragma once

// The compact metric copy of a place's cloud that loop-closure verification registers against
// (docs/verification.md): metres, sensor frame, after the map's preprocessing and before
// normalisation.
//
// Wire / store layout ("HPG1", little-endian, documented in docs/geometry.md):
//   bytes 0-3   magic "HPG1"
//   bytes 4-7   uint32 point count N (at most kMaxGeometryPoints)
//   bytes 8-11  float32 quantum q, metres per unit (kGeometryQuantum)
//   then N * 3  int16 x y z, point after point; a coordinate is value * q metres.
// So a place costs at most 12 + 6 * 4000 = 24,012 bytes.
// A place of a levelled map (pointcloud/levelling.h) whose scan was turned is "HPG2": the same
// with 16 bytes more after the quantum, the levelling rotation as float32 w x y z, and the
// points in the levelled frame (24,028 bytes at most).

#include <cstddef>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/point_cloud.h"
#include "pointcloud/levelling.h"
#include "pointcloud/preprocess.h"

namespace hitpr::pointcloud {

inline constexpr std::size_t kMaxGeometryPoints = 4000;
inline constexpr float kGeometryQuantum = 0.01f;  // 1 cm: +-327 m fits an int16
inline constexpr float kGeometryVoxel = 0.3f;     // metres

// The metric copy of `metric` (metres, sensor frame): voxel-downsampled to kGeometryVoxel
// (voxel centroids), points beyond the int16 range dropped, then at most kMaxGeometryPoints by
// ResampleToN's deterministic, order-independent subsample. Intensity is dropped.
PointCloud MakeGeometry(const PointCloud& metric);

// Encodes a cloud made by MakeGeometry (any cloud: points beyond the range are dropped, and
// more than kMaxGeometryPoints are subsampled).
// `levelling`: the rotation that levelled the scan (HPG2), or the identity (HPG1).
std::string EncodeGeometry(const PointCloud& geometry,
                           const Quaternion& levelling = kIdentityRotation);

// Decodes and validates (magic, count, size, quantum, a unit levelling rotation); `what` names
// the input in errors. `levelling`, when given, receives the stored rotation (the identity
// for HPG1).
absl::StatusOr<PointCloud> DecodeGeometry(absl::string_view bytes, absl::string_view what,
                                          Quaternion* levelling = nullptr);

// A place's model source ("HPM1", little-endian): what re-embedding feeds another model
// (docs/lifecycle.md). The cloud exactly as the model input was made from it, so
// that a re-embedded place gets the descriptor a fresh ingest would:
//   bytes 0-3    magic "HPM1"
//   bytes 4-7    uint32 point count N (1..kMaxSourcePoints)
//   bytes 8-11   uint32 flags: bit 0 set: the points are model input as a client sent it
//                (normalised already); clear: metres, after the map's pipeline and its
//                resampling, before its normalisation (pointcloud::NormalizeForModel)
//   then N * 3   float32 x y z, point after point (no intensity: the model reads none).
// 12 + 12 * 4096 = 49,164 bytes for a 4096-point model.
inline constexpr std::size_t kMaxSourcePoints = 16384;
struct ModelSource {
  PointCloud cloud;
  bool normalized = false;  // model input already (flag bit 0)
};
std::string EncodeModelSource(const PointCloud& cloud, bool normalized);
// Decodes and validates (magic, count, flags, size, finite values).
absl::StatusOr<ModelSource> DecodeModelSource(absl::string_view bytes, absl::string_view what);

// What the geometry layouts share (HPG2 here, HPG3 in pointcloud/packed.h): a coordinate in
// kGeometryQuantum steps (false beyond the int16 range, and for NaN), and the levelling
// rotation read from 16 bytes (float32 w x y z), normalised; DataLoss unless it is a unit
// quaternion to 1e-3.
bool QuantizeGeometry(float v, int16_t* out);
absl::StatusOr<Quaternion> DecodeLevelling(const char* bytes, absl::string_view what);

// The metric cloud of a model-input cloud (points clipped by the normalisation stay where the
// clip put them).
PointCloud Denormalize(const PointCloud& model_input, const Normalization& n);

}  // namespace hitpr::pointcloud
