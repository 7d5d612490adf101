// gRPC request decoding and validation: any bytes are parsed as an IngestRequest (the
// richest message: a place with cloud or descriptor, pose, attributes) and decoded with the
// server's limits. A decoded cloud never holds more points than the limit, and its size
// agrees with the wire byte count.
#include <cstddef>
#include <cstdint>

#include "hitpr/v1/hitpr.pb.h"
#include "server/grpc/decode.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  hitpr::v1::IngestRequest req;
  if (!req.ParseFromArray(data, static_cast<int>(size))) return 0;
  hitpr::server::Limits limits;
  limits.max_points = 100000;
  auto place = hitpr::server::PlaceFromProto(req.place(), limits);
  if (place.ok() && place->cloud) {
    const auto& c = place->cloud->cloud;
    if (static_cast<int64_t>(c.size()) > limits.max_points) __builtin_trap();
    const int stride = req.place().cloud().layout() == hitpr::v1::PointCloud::XYZI ? 16 : 12;
    if (c.size() * stride != req.place().cloud().data().size()) __builtin_trap();
  }
  return 0;
}
