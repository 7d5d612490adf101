#pragma once

// The snapshot RPCs' streams (docs/lifecycle.md): DownloadSnapshot sends a kept snapshot in
// 1 MiB chunks from an offset; RestoreSnapshot spools an upload to data_dir/snapshots, then
// MapCore::RestoreSnapshot checks and restores it (nothing changes unless all of it checks out).

#include <grpcpp/grpcpp.h>

#include "absl/status/status.h"
#include "hitpr/v1/hitpr.grpc.pb.h"
#include "server/core.h"

namespace hitpr::server {

void ToProto(const SnapshotInfo& info, v1::SnapshotInfo* out);

absl::Status RunDownload(MapCore& core, grpc::ServerContext* ctx,
                         const v1::DownloadSnapshotRequest& req,
                         grpc::ServerWriter<v1::SnapshotChunk>* writer);

// Every message is held to `max_message_bytes` (0 = no limit), as every other RPC's. A store
// without snapshots (postgres) is refused before the upload is read. The caller sees what was
// wrong with its upload; the server's paths and free space go to the server's log only.
absl::Status RunRestore(MapCore& core, grpc::ServerContext* ctx,
                        grpc::ServerReader<v1::RestoreSnapshotRequest>* reader,
                        v1::RestoreSnapshotResponse* resp, int64_t max_message_bytes);

}  // namespace hitpr::server
