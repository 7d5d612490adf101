#include "server/grpc/snapshots.h"

#include <spdlog/spdlog.h>
#include <sys/statvfs.h>

#include <filesystem>
#include <fstream>

#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "server/grpc/decode.h"

namespace hitpr::server {

namespace {
constexpr std::size_t kChunkBytes = 1 << 20;

// Removes the spooled upload whatever happens.
struct Spool {
  std::string path;
  ~Spool() {
    std::error_code ec;
    std::filesystem::remove(path, ec);
  }
};
}  // namespace

void ToProto(const SnapshotInfo& info, v1::SnapshotInfo* out) {
  out->set_id(info.id);
  out->set_created_at(info.created_at);
  out->set_bytes(info.bytes);
  for (const auto& m : info.maps) out->add_maps(m);
  out->set_places(info.places);
  for (const auto& v : info.model_versions) out->add_model_versions(v);
  out->set_sha256(info.sha256);
}

absl::Status RunDownload(MapCore& core, grpc::ServerContext* ctx,
                         const v1::DownloadSnapshotRequest& req,
                         grpc::ServerWriter<v1::SnapshotChunk>* writer) {
  HITPR_ASSIGN_OR_RETURN(std::string path, core.SnapshotPath(req.id()));
  std::error_code ec;
  const uint64_t size = std::filesystem::file_size(path, ec);
  if (ec) return absl::UnavailableError(absl::StrCat("snapshot '", req.id(), "': ", ec.message()));
  if (req.offset() > size) {
    return absl::OutOfRangeError(absl::StrCat("offset ", req.offset(), " is beyond snapshot '",
                                              req.id(), "' of ", size, " bytes"));
  }
  std::ifstream in(path, std::ios::binary);
  in.seekg(static_cast<std::streamoff>(req.offset()));
  uint64_t offset = req.offset();
  std::string buf(kChunkBytes, '\0');
  do {
    if (ctx->IsCancelled()) return absl::CancelledError("the client cancelled the download");
    in.read(buf.data(), kChunkBytes);
    const std::size_t n = static_cast<std::size_t>(in.gcount());
    if (n == 0 && offset < size) {
      return absl::UnavailableError(
          absl::StrCat("snapshot '", req.id(), "' was deleted or shortened while read"));
    }
    v1::SnapshotChunk chunk;
    chunk.set_offset(offset);
    chunk.set_total_bytes(size);
    chunk.set_data(buf.data(), n);
    if (!writer->Write(chunk))
      return absl::CancelledError("the client went away during the download");
    offset += n;
  } while (offset < size);
  return absl::OkStatus();
}

absl::Status RunRestore(MapCore& core, grpc::ServerContext* ctx,
                        grpc::ServerReader<v1::RestoreSnapshotRequest>* reader,
                        v1::RestoreSnapshotResponse* resp, int64_t max_message_bytes) {
  // Refused before the upload when this server's store cannot restore at all.
  HITPR_RETURN_IF_ERROR(core.CheckSnapshotsSupported());
  v1::RestoreSnapshotRequest msg;
  if (!reader->Read(&msg))
    return absl::InvalidArgumentError("restore: the upload ended before its options");
  HITPR_RETURN_IF_ERROR(CheckMessageSize(msg, max_message_bytes, "restore message"));
  if (!msg.has_options()) {
    return absl::InvalidArgumentError(
        "restore: the first message must carry options (maps, replace, total_bytes)");
  }
  const v1::RestoreOptions options = msg.options();
  const uint64_t total = options.total_bytes();
  if (total == 0)
    return absl::InvalidArgumentError(
        "restore: options.total_bytes is 0; expected the file's size");
  Spool spool{core.SnapshotUploadPath()};
  // The upload, its extracted database and the store's write-ahead log of the restore (one
  // transaction) each take about the file's size: refuse at once when there is no room.
  struct statvfs fs {};
  const std::string dir = std::filesystem::path(spool.path).parent_path().string();
  if (::statvfs(dir.c_str(), &fs) == 0) {
    const uint64_t free_bytes = static_cast<uint64_t>(fs.f_bavail) * fs.f_frsize;
    // total > free / 3, without computing 3 * total (which wraps for a hostile total).
    if (total > free_bytes / 3) {
      spdlog::warn(
          "restore refused: an upload of {} bytes needs 3 times that free in {}; {} "
          "bytes are free",
          total, dir, free_bytes);
      return absl::ResourceExhaustedError(
          absl::StrCat("restore: an upload of ", total,
                       " bytes needs three times that much free disk space on the server, which "
                       "it does not have"));
    }
  }
  std::ofstream out(spool.path, std::ios::binary | std::ios::trunc);
  if (!out) {
    spdlog::error("restore: cannot write the upload spool {}", spool.path);
    return absl::UnavailableError("restore: the server cannot spool the upload");
  }
  uint64_t received = 0;
  while (reader->Read(&msg)) {
    if (ctx->IsCancelled()) return absl::CancelledError("the client cancelled the restore");
    HITPR_RETURN_IF_ERROR(CheckMessageSize(msg, max_message_bytes, "restore message"));
    if (!msg.has_chunk() && msg.has_options()) {
      return absl::InvalidArgumentError("restore: options may only come in the first message");
    }
    received += msg.chunk().size();
    if (received > total) {
      return absl::InvalidArgumentError(
          absl::StrCat("restore: received more than options.total_bytes = ", total));
    }
    out.write(msg.chunk().data(), static_cast<std::streamsize>(msg.chunk().size()));
    if (!out) {
      spdlog::error("restore: writing the upload spool {} failed", spool.path);
      return absl::ResourceExhaustedError("restore: writing the upload failed (disk full?)");
    }
  }
  if (ctx->IsCancelled()) return absl::CancelledError("the client cancelled the restore");
  if (received != total) {
    return absl::InvalidArgumentError(absl::StrCat("restore: the upload ended after ", received,
                                                   " of ", total, " bytes; nothing was changed"));
  }
  out.close();
  if (!out) return absl::ResourceExhaustedError("restore: writing the upload failed (disk full?)");
  std::vector<std::string> maps(options.maps().begin(), options.maps().end());
  HITPR_ASSIGN_OR_RETURN(RestoreResult r,
                         core.RestoreSnapshot(spool.path, maps, options.replace()));
  for (const auto& m : r.maps) resp->add_maps(m);
  resp->set_places(r.places);
  return absl::OkStatus();
}

}  // namespace hitpr::server
