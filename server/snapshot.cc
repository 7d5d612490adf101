#include "server/snapshot.h"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <ctime>
#include <filesystem>
#include <fstream>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "common/sha256.h"
#include "common/snapshot_file.h"
#include "common/status.h"
#include "spdlog/spdlog.h"

namespace hitpr::server {
namespace {

namespace fs = std::filesystem;
constexpr char kSuffix[] = ".hps";
constexpr std::size_t kChunk = 1 << 20;

absl::Status WriteError(const std::string& path, int err) {
  const std::string text = absl::StrCat("writing ", path, ": ", std::strerror(err));
  if (err == ENOSPC || err == EFBIG || err == EDQUOT) {
    return absl::ResourceExhaustedError(absl::StrCat(text, " (disk full)"));
  }
  return absl::UnavailableError(text);
}

// A file written through a descriptor, fsynced before it counts.
class OutFile {
 public:
  explicit OutFile(std::string path) : path_(std::move(path)) {
    fd_ = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0640);
  }
  ~OutFile() {
    if (fd_ >= 0) ::close(fd_);
  }
  absl::Status status() const { return fd_ >= 0 ? absl::OkStatus() : WriteError(path_, errno); }
  absl::Status Write(const void* data, std::size_t n) {
    const char* p = static_cast<const char*>(data);
    while (n > 0) {
      const ssize_t w = ::write(fd_, p, n);
      if (w < 0 && errno == EINTR) continue;
      if (w <= 0) return WriteError(path_, w < 0 ? errno : ENOSPC);
      p += w;
      n -= static_cast<std::size_t>(w);
    }
    return absl::OkStatus();
  }
  absl::Status WriteAt(off_t offset, const void* data, std::size_t n) {
    const char* p = static_cast<const char*>(data);
    while (n > 0) {
      const ssize_t w = ::pwrite(fd_, p, n, offset);
      if (w < 0 && errno == EINTR) continue;
      if (w <= 0) return WriteError(path_, w < 0 ? errno : ENOSPC);
      p += w;
      n -= static_cast<std::size_t>(w);
      offset += w;
    }
    return absl::OkStatus();
  }
  absl::Status SyncAndClose() {
    const int rc = ::fsync(fd_);
    const int err = errno;
    ::close(fd_);
    fd_ = -1;
    return rc == 0 ? absl::OkStatus() : WriteError(path_, err);
  }

 private:
  std::string path_;
  int fd_ = -1;
};

void SyncDir(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd >= 0) {
    ::fsync(fd);
    ::close(fd);
  }
}

absl::Status ValidateId(const std::string& id) {
  bool ok = id.size() > 5 && id.size() <= 64 && id.rfind("snap-", 0) == 0;
  for (char c : id) ok = ok && (std::isalnum(static_cast<unsigned char>(c)) || c == '-');
  if (!ok) {
    return absl::InvalidArgumentError(
        absl::StrCat("snapshot id '", id.substr(0, 80),
                     "': expected snap- followed by letters, digits and '-'"));
  }
  return absl::OkStatus();
}

SnapshotInfo InfoFromMeta(const std::map<std::string, std::string>& meta) {
  SnapshotInfo info;
  auto get = [&](const char* k) {
    auto it = meta.find(k);
    return it == meta.end() ? std::string() : it->second;
  };
  info.id = get("id");
  if (!absl::SimpleAtod(get("created_at"), &info.created_at)) info.created_at = 0;
  if (!absl::SimpleAtoi(get("places"), &info.places)) info.places = 0;
  info.maps = absl::StrSplit(get("maps"), ',', absl::SkipEmpty());
  info.model_versions = absl::StrSplit(get("model_versions"), ',', absl::SkipEmpty());
  return info;
}

absl::StatusOr<std::string> ReadExactly(std::ifstream& in, std::size_t n, const std::string& what) {
  std::string buf(n, '\0');
  in.read(buf.data(), static_cast<std::streamsize>(n));
  if (static_cast<std::size_t>(in.gcount()) != n) {
    return absl::InvalidArgumentError(absl::StrCat(what, " is truncated"));
  }
  return buf;
}

}  // namespace

absl::StatusOr<std::unique_ptr<SnapshotDir>> SnapshotDir::Create(const std::string& dir,
                                                                 int retention,
                                                                 int64_t retention_bytes) {
  if (retention < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("snapshot_retention ", retention, "; expected at least 1"));
  }
  if (retention_bytes < 0) {
    return absl::InvalidArgumentError(absl::StrCat("snapshot_retention_bytes ", retention_bytes,
                                                   "; expected 0 (no limit) or more"));
  }
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec)
    return absl::FailedPreconditionError(
        absl::StrCat("snapshot directory ", dir, ": ", ec.message()));
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (e.path().filename().string().rfind("tmp-", 0) == 0) {
      spdlog::info("snapshots: removing {} (left by an interrupted snapshot or restore)",
                   e.path().string());
      fs::remove(e.path(), ec);
    }
  }
  return std::unique_ptr<SnapshotDir>(new SnapshotDir(dir, retention, retention_bytes));
}

std::string SnapshotDir::TempPath(const std::string& what) {
  std::lock_guard<std::mutex> lock(mu_);
  return absl::StrCat(dir_, "/tmp-", what, "-", ::getpid(), "-", ++counter_);
}

absl::StatusOr<SnapshotInfo> SnapshotDir::Seal(const std::string& db_path,
                                               const SnapshotContents& contents) {
  const double now =
      std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
  std::string id;
  {
    std::lock_guard<std::mutex> lock(mu_);
    const std::time_t t = static_cast<std::time_t>(now);
    std::tm tm{};
    gmtime_r(&t, &tm);
    char stamp[32];
    std::strftime(stamp, sizeof stamp, "%Y%m%d-%H%M%S", &tm);
    // The counter keeps ids of one second apart; the process id those of two processes.
    id = absl::StrCat("snap-", stamp, "-", ::getpid(), "-", ++counter_);
  }
  std::vector<std::string> names;
  for (const auto& m : contents.maps) names.push_back(m.record.name);
  const std::map<std::string, std::string> meta_kv = {
      {"id", id},
      {"created_at", absl::StrFormat("%.3f", now)},
      {"maps", absl::StrJoin(names, ",")},
      {"places", absl::StrCat(contents.places)},
      {"model_versions", absl::StrJoin(contents.model_versions, ",")},
      {"store_schema", contents.schema_version},
  };
  const std::string meta = EncodeSnapshotMeta(meta_kv);
  std::error_code ec;
  SnapshotHeader h;
  h.meta_bytes = static_cast<uint32_t>(meta.size());
  h.payload_bytes = fs::file_size(db_path, ec);
  if (ec)
    return absl::UnavailableError(absl::StrCat("snapshot database ", db_path, ": ", ec.message()));
  // One pass: a placeholder header, then meta and payload hashed as they are written, then
  // the header with the checksum over the placeholder.
  Sha256 sha;
  sha.Update(meta.data(), meta.size());
  std::string buf(kChunk, '\0');
  const std::string part = TempPath("seal");
  const std::string final_path = absl::StrCat(dir_, "/", id, kSuffix);
  absl::Status s;
  {
    OutFile out(part);
    s = out.status();
    if (s.ok()) s = out.Write(std::string(kSnapshotHeaderBytes, '\0').data(), kSnapshotHeaderBytes);
    if (s.ok()) s = out.Write(meta.data(), meta.size());
    std::ifstream in(db_path, std::ios::binary);
    uint64_t copied = 0;
    while (s.ok() && (in.read(buf.data(), kChunk) || in.gcount() > 0)) {
      const auto n = static_cast<std::size_t>(in.gcount());
      sha.Update(buf.data(), n);
      s = out.Write(buf.data(), n);
      copied += n;
    }
    if (s.ok() && copied != h.payload_bytes) {
      s = absl::UnavailableError(
          absl::StrCat("snapshot database ", db_path, " changed while sealing"));
    }
    h.sha256 = sha.Final();
    if (s.ok()) s = out.WriteAt(0, h.Encode().data(), kSnapshotHeaderBytes);
    if (s.ok()) s = out.SyncAndClose();
  }
  if (s.ok()) {
    fs::rename(part, final_path, ec);
    if (ec) s = absl::UnavailableError(absl::StrCat("snapshot ", final_path, ": ", ec.message()));
  }
  if (!s.ok()) {
    fs::remove(part, ec);
    return s;
  }
  SyncDir(dir_);
  SnapshotInfo info = InfoFromMeta(meta_kv);
  info.bytes = h.file_bytes();
  info.sha256 = HexDigest(h.sha256);
  // Retention: the newest `retention_` stay, and of those the newest that fit in
  // `retention_bytes_` (the newest always).
  if (auto all = List(); all.ok()) {
    std::size_t first_kept = all->size() > static_cast<std::size_t>(retention_)
                                 ? all->size() - static_cast<std::size_t>(retention_)
                                 : 0;
    if (retention_bytes_ > 0) {
      uint64_t bytes = 0;
      for (std::size_t i = all->size(); i-- > first_kept;) {
        bytes += (*all)[i].bytes;
        if (bytes > static_cast<uint64_t>(retention_bytes_) && i + 1 < all->size()) {
          first_kept = i + 1;
          break;
        }
      }
    }
    for (std::size_t i = 0; i < first_kept; ++i) {
      spdlog::info("snapshots: deleting {} (retention {} snapshots, {} bytes)", (*all)[i].id,
                   retention_, retention_bytes_);
      Delete((*all)[i].id).IgnoreError();
    }
  }
  return info;
}

absl::StatusOr<std::vector<SnapshotInfo>> SnapshotDir::List() {
  std::vector<SnapshotInfo> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir_, ec)) {
    if (e.path().extension() != kSuffix) continue;
    auto info = ReadSnapshotInfo(e.path().string());
    if (!info.ok()) {
      spdlog::warn("snapshots: {} is not readable: {}", e.path().string(),
                   std::string(info.status().message()));
      continue;
    }
    info->id = e.path().stem().string();
    out.push_back(std::move(*info));
  }
  if (ec)
    return absl::UnavailableError(absl::StrCat("snapshot directory ", dir_, ": ", ec.message()));
  std::sort(out.begin(), out.end(), [](const SnapshotInfo& a, const SnapshotInfo& b) {
    return a.created_at != b.created_at ? a.created_at < b.created_at : a.id < b.id;
  });
  return out;
}

absl::StatusOr<std::string> SnapshotDir::PathOf(const std::string& id) {
  HITPR_RETURN_IF_ERROR(ValidateId(id));
  const std::string path = absl::StrCat(dir_, "/", id, kSuffix);
  std::error_code ec;
  if (!fs::is_regular_file(path, ec)) {
    return absl::NotFoundError(absl::StrCat("snapshot '", id, "' does not exist"));
  }
  return path;
}

absl::Status SnapshotDir::Delete(const std::string& id) {
  HITPR_ASSIGN_OR_RETURN(std::string path, PathOf(id));
  std::error_code ec;
  fs::remove(path, ec);
  if (ec) return absl::UnavailableError(absl::StrCat("snapshot ", path, ": ", ec.message()));
  return absl::OkStatus();
}

absl::StatusOr<SnapshotInfo> ReadSnapshotInfo(const std::string& file) {
  std::ifstream in(file, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("snapshot ", file, " cannot be opened"));
  HITPR_ASSIGN_OR_RETURN(std::string head, ReadExactly(in, kSnapshotHeaderBytes, file));
  HITPR_ASSIGN_OR_RETURN(SnapshotHeader h, SnapshotHeader::Decode(head, file));
  HITPR_ASSIGN_OR_RETURN(std::string meta, ReadExactly(in, h.meta_bytes, file));
  SnapshotInfo info = InfoFromMeta(DecodeSnapshotMeta(meta));
  info.bytes = h.file_bytes();
  info.sha256 = HexDigest(h.sha256);
  return info;
}

absl::StatusOr<SnapshotInfo> UnsealSnapshot(const std::string& file, const std::string& db_out) {
  std::error_code ec;
  const uint64_t size = fs::file_size(file, ec);
  if (ec) return absl::NotFoundError(absl::StrCat("snapshot ", file, ": ", ec.message()));
  std::ifstream in(file, std::ios::binary);
  HITPR_ASSIGN_OR_RETURN(std::string head, ReadExactly(in, kSnapshotHeaderBytes, "the snapshot"));
  HITPR_ASSIGN_OR_RETURN(SnapshotHeader h, SnapshotHeader::Decode(head, "the snapshot"));
  if (size != h.file_bytes()) {
    return absl::InvalidArgumentError(absl::StrCat("the snapshot has ", size,
                                                   " bytes; its header says ", h.file_bytes(),
                                                   size < h.file_bytes() ? " (truncated)" : ""));
  }
  HITPR_ASSIGN_OR_RETURN(std::string meta, ReadExactly(in, h.meta_bytes, "the snapshot"));
  Sha256 sha;
  sha.Update(meta.data(), meta.size());
  absl::Status s;
  {
    OutFile out(db_out);
    s = out.status();
    std::string buf(kChunk, '\0');
    uint64_t left = h.payload_bytes;
    while (s.ok() && left > 0) {
      const std::size_t n = static_cast<std::size_t>(std::min<uint64_t>(left, kChunk));
      in.read(buf.data(), static_cast<std::streamsize>(n));
      if (static_cast<std::size_t>(in.gcount()) != n) {
        s = absl::InvalidArgumentError("the snapshot is truncated");
        break;
      }
      sha.Update(buf.data(), n);
      s = out.Write(buf.data(), n);
      left -= n;
    }
    if (s.ok()) s = out.SyncAndClose();
  }
  if (s.ok() && sha.Final() != h.sha256) {
    s = absl::DataLossError(
        "the snapshot's SHA-256 does not match its header: the file is damaged");
  }
  if (!s.ok()) {
    fs::remove(db_out, ec);
    return s;
  }
  SnapshotInfo info = InfoFromMeta(DecodeSnapshotMeta(meta));
  info.bytes = size;
  info.sha256 = HexDigest(h.sha256);
  return info;
}

}  // namespace hitpr::server
