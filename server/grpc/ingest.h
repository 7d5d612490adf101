#pragma once

// The IngestPlaces stream: a reader thread keeps messages coming while groups of up to 64
// places are computed and committed; each group's acks are written after its commit.
// Contract (see hitpr.proto): the first message must name an existing map, else the stream
// ends at once with INVALID_ARGUMENT or NOT_FOUND; afterwards every failure is reported in
// the acks of the places it concerns (a repeated `sequence` is rejected in its ack), and the
// stream ends OK when the client half-closes, CANCELLED when the client goes away.

#include <grpcpp/grpcpp.h>

#include "absl/status/status.h"
#include "hitpr/v1/hitpr.grpc.pb.h"
#include "server/core.h"

namespace hitpr::server {

// A message above `max_message_bytes` (0 = no limit) ends the stream with RESOURCE_EXHAUSTED,
// after the acks of the messages before it.
absl::Status RunIngest(MapCore& core, grpc::ServerContext* ctx,
                       grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>* stream,
                       int64_t max_message_bytes);

}  // namespace hitpr::server
