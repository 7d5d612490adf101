#pragma once

// The compact layouts a map keeps on disk (docs/lifecycle.md, docs/verification.md): a place's
// model source and its geometry, sorted and zstd-compressed. A target of its own (hitpr_packed), so
// that the client library, which links hitpr_pointcloud, needs no zstd; the server and the benches
// link it.
//
// "HPM2", a place's model source, lossless (every float comes back bit for bit, so that a
// re-embedded place gets exactly the descriptor a fresh ingest computed; the network is not
// invariant to a last-bit change of a coordinate on the lattice of the BEV pipelines),
// little-endian:
//   bytes 0-3    magic "HPM2"
//   bytes 4-7    uint32 point count N (1..kMaxSourcePoints)
//   bytes 8-11   uint32 flags: bit 0 as in HPM1 (the points are model input as a client sent
//                it); bit 1: the points are stored sorted, and their order is the one
//                pointcloud::ResampleToN gives their distinct points (what a pipeline's
//                resampling gives); clear: they are stored in their order; bit 2: the block
//                holds the floats themselves (below)
//   bytes 12-15  uint32 byte count T of the value tables
//   bytes 16-19  uint32 byte count C of the compressed block
//   then C bytes: one zstd frame of T + 6 N bytes: for x, y and z, a uint32 count and that
//   many float32 values (the axis's distinct values, ascending); then three planes of N
//   uint16 each, each plane its low bytes then its high bytes: the points' indices into the
//   tables, as dx (x index minus the previous point's, modulo 2^16; the first against 0), dy
//   (y index minus the previous one where the x index repeats, else the y index), z index.
//   With flag bit 2 (mostly distinct values: voxel centroids, raw clouds; whichever is
//   smaller), T is 0 and the frame holds 12 N bytes: the 3 N float32 coordinates (x y z, point
//   after point) as four planes, each one byte of every float, lowest first.
// The voxel-column lattice of the BEV pipelines has few distinct values per axis, so a
// 4096-point source of a KITTI scan packs to about 2.9 KB (HPM1: 49,164 bytes).
// "HPG3": a place's geometry (pointcloud/geometry.h, int16 centimetres as in HPG1), packed the
// same way without tables (the planes hold the int16 coordinates):
//   bytes 0-3    magic "HPG3"
//   bytes 4-7    uint32 point count N (at most kMaxGeometryPoints)
//   bytes 8-11   float32 quantum q (kGeometryQuantum)
//   bytes 12-15  uint32 flags: bit 0 set: a levelling rotation follows (as HPG2)
//   [16 bytes    float32 w x y z, the levelling rotation, when flag bit 0 is set]
//   uint32 byte count C, then C bytes: one zstd frame of the same three planes, sorted.
// Registration does not depend on the order of a geometry's points, so HPG3 keeps them sorted.

#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/point_cloud.h"
#include "pointcloud/geometry.h"
#include "pointcloud/levelling.h"

namespace hitpr::pointcloud {

// HPM2 of the cloud's xyz (intensity dropped, as HPM1 does: the model reads none).
std::string PackModelSource(const PointCloud& cloud, bool normalized);
// HPM1 or HPM2, decoded and validated (magic, count, flags, sizes, table indices, finite
// values); `what` names the input in errors.
absl::StatusOr<ModelSource> UnpackModelSource(absl::string_view bytes, absl::string_view what);

// HPG3 of a geometry (points beyond the int16 range dropped, more than kMaxGeometryPoints
// subsampled, as EncodeGeometry does).
std::string PackGeometry(const PointCloud& geometry,
                         const Quaternion& levelling = kIdentityRotation);
// HPG1, HPG2 or HPG3, decoded and validated.
absl::StatusOr<PointCloud> UnpackGeometry(absl::string_view bytes, absl::string_view what,
                                          Quaternion* levelling = nullptr);
// Any geometry layout as HPG3 (what the store keeps), and as HPG1 / HPG2 (what an export file
// carries, readable without zstd).
absl::StatusOr<std::string> PackedGeometry(absl::string_view bytes, absl::string_view what);
absl::StatusOr<std::string> PlainGeometry(absl::string_view bytes, absl::string_view what);

}  // namespace hitpr::pointcloud
