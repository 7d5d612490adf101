#pragma once

// The snapshot file's layout (docs/lifecycle.md), shared by the server that writes and checks
// snapshots and the client that downloads them. Little-endian:
//   0   8 bytes  magic "HITPRSNP"
//   8   u32      format version (kSnapshotFormatVersion)
//   12  u32      meta bytes M (at most kMaxSnapshotMetaBytes)
//   16  u64      payload bytes P
//   24  32 bytes SHA-256 of the M meta bytes followed by the P payload bytes
//   56  M bytes  meta: UTF-8 lines "key=value\n" (created_at, maps, places, model_versions, ...)
//   56+M P bytes payload: an SQLite database in hitpr's store schema 2
// The checksum covers everything after the fixed header, so a damaged or truncated file is
// refused before anything reads its database.

#include <array>
#include <cstdint>
#include <cstring>
#include <map>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace hitpr {

inline constexpr char kSnapshotMagic[8] = {'H', 'I', 'T', 'P', 'R', 'S', 'N', 'P'};
inline constexpr uint32_t kSnapshotFormatVersion = 1;
inline constexpr uint32_t kMaxSnapshotMetaBytes = 1 << 20;
inline constexpr std::size_t kSnapshotHeaderBytes = 56;

struct SnapshotHeader {
  uint32_t format_version = kSnapshotFormatVersion;
  uint32_t meta_bytes = 0;
  uint64_t payload_bytes = 0;
  std::array<uint8_t, 32> sha256{};

  uint64_t file_bytes() const { return kSnapshotHeaderBytes + meta_bytes + payload_bytes; }

  std::string Encode() const {
    std::string out(kSnapshotHeaderBytes, '\0');
    std::memcpy(out.data(), kSnapshotMagic, 8);
    std::memcpy(out.data() + 8, &format_version, 4);
    std::memcpy(out.data() + 12, &meta_bytes, 4);
    std::memcpy(out.data() + 16, &payload_bytes, 8);
    std::memcpy(out.data() + 24, sha256.data(), 32);
    return out;
  }

  // `what` names the input in errors (a file, an upload).
  static absl::StatusOr<SnapshotHeader> Decode(const std::string& bytes, const std::string& what) {
    if (bytes.size() < kSnapshotHeaderBytes) {
      return absl::InvalidArgumentError(absl::StrCat(what, ": ", bytes.size(),
                                                     " bytes; a snapshot has a ",
                                                     kSnapshotHeaderBytes, "-byte header"));
    }
    if (std::memcmp(bytes.data(), kSnapshotMagic, 8) != 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, " is not a hitpr snapshot (magic HITPRSNP missing)"));
    }
    SnapshotHeader h;
    std::memcpy(&h.format_version, bytes.data() + 8, 4);
    std::memcpy(&h.meta_bytes, bytes.data() + 12, 4);
    std::memcpy(&h.payload_bytes, bytes.data() + 16, 8);
    std::memcpy(h.sha256.data(), bytes.data() + 24, 32);
    if (h.format_version != kSnapshotFormatVersion) {
      return absl::FailedPreconditionError(
          absl::StrCat(what, ": snapshot format version ", h.format_version,
                       "; this build reads version ", kSnapshotFormatVersion));
    }
    if (h.meta_bytes > kMaxSnapshotMetaBytes) {
      return absl::InvalidArgumentError(absl::StrCat(what, ": meta of ", h.meta_bytes,
                                                     " bytes; at most ", kMaxSnapshotMetaBytes,
                                                     " expected"));
    }
    if (h.payload_bytes > (uint64_t{1} << 50)) {
      return absl::InvalidArgumentError(
          absl::StrCat(what, ": payload of ", h.payload_bytes, " bytes"));
    }
    return h;
  }
};

// Meta lines <-> key/value pairs (keys and values without '\n'; keys without '=').
inline std::string EncodeSnapshotMeta(const std::map<std::string, std::string>& meta) {
  std::string out;
  for (const auto& [k, v] : meta) absl::StrAppend(&out, k, "=", v, "\n");
  return out;
}

inline std::map<std::string, std::string> DecodeSnapshotMeta(const std::string& text) {
  std::map<std::string, std::string> out;
  for (absl::string_view line : absl::StrSplit(text, '\n', absl::SkipEmpty())) {
    std::pair<std::string, std::string> kv = absl::StrSplit(line, absl::MaxSplits('=', 1));
    out[kv.first] = kv.second;
  }
  return out;
}

}  // namespace hitpr
