#pragma once

// Snapshot files kept by the server (data_dir/snapshots/<id>.hps) and the sealing that turns a
// snapshot database (Store::WriteSnapshot) into one: the layout is common/snapshot_file.h and
// docs/lifecycle.md. Thread-safe.

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/store.h"

namespace hitpr::server {

struct SnapshotInfo {
  std::string id;
  double created_at = 0;  // unix seconds
  uint64_t bytes = 0;     // the whole file
  std::vector<std::string> maps;
  uint64_t places = 0;
  std::vector<std::string> model_versions;
  std::string sha256;  // hex, of meta and payload
};

class SnapshotDir {
 public:
  // `dir` is created; temporaries a crash left behind (tmp-*) are removed. Keeps the newest
  // `retention` (>= 1) snapshots, and, when `retention_bytes` > 0, no more than that many bytes
  // of them (the newest is always kept, whatever its size): Seal deletes the older ones.
  static absl::StatusOr<std::unique_ptr<SnapshotDir>> Create(const std::string& dir, int retention,
                                                             int64_t retention_bytes = 0);

  // A new temporary file name in the directory (the caller removes it).
  std::string TempPath(const std::string& what);
  // Seals the snapshot database at `db_path` into a new snapshot file (fsynced, then renamed
  // into place) and applies the retention count. ResourceExhausted when the disk is full.
  absl::StatusOr<SnapshotInfo> Seal(const std::string& db_path, const SnapshotContents& contents);
  absl::StatusOr<std::vector<SnapshotInfo>> List();  // oldest first
  absl::Status Delete(const std::string& id);
  // The file of a kept snapshot: InvalidArgument for a malformed id, NotFound for an unknown one.
  absl::StatusOr<std::string> PathOf(const std::string& id);

 private:
  SnapshotDir(std::string dir, int retention, int64_t retention_bytes)
      : dir_(std::move(dir)), retention_(retention), retention_bytes_(retention_bytes) {}
  std::string dir_;
  int retention_;
  int64_t retention_bytes_;
  std::mutex mu_;
  uint64_t counter_ = 0;
};

// Reads a snapshot file's header and meta (not its checksum).
absl::StatusOr<SnapshotInfo> ReadSnapshotInfo(const std::string& file);
// Checks a snapshot file (layout, sizes, checksum) and copies its database to `db_out`;
// nothing else is touched. InvalidArgument / DataLoss name what is wrong.
absl::StatusOr<SnapshotInfo> UnsealSnapshot(const std::string& file, const std::string& db_out);

}  // namespace hitpr::server
