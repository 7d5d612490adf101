#pragma once

// Request decoding and validation for the gRPC layer: wire messages to the core's input
// types, checked before anything proportional to the request is allocated. Depends on the
// generated protobuf code, common/ and server/types.h only (no model, no gRPC runtime), so
// the fuzz targets in fuzz/ build it alone.

#include "absl/status/statusor.h"
#include "hitpr/v1/hitpr.pb.h"
#include "server/types.h"

namespace hitpr::server {

// ResourceExhausted when `message` is over `limit` bytes (0 = no limit): the one size rule of
// every RPC, unary or streamed, each streamed message on its own. `what` names it in the error
// ("request", "ingest message", "restore message").
absl::Status CheckMessageSize(const google::protobuf::Message& message, int64_t limit,
                              const char* what = "request");

// Decodes a wire cloud, checking the byte length against layout and num_points before
// copying. `max_points` bounds the allocation.
absl::StatusOr<CloudInput> DecodeCloud(const v1::PointCloud& cloud, int64_t max_points,
                                       const char* field = "cloud");

// A wire place: its cloud (DecodeCloud) or descriptor, pose, attributes (at most
// limits.max_attributes) and keys.
absl::StatusOr<PlaceInput> PlaceFromProto(const v1::PlaceInput& in, const Limits& limits);

}  // namespace hitpr::server
