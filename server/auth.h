#pragma once

// Bearer-token authorisation (torch-free, gRPC-free). A token has a name (for logs; the
// token itself is never logged) and a scope; scopes are ordered: read < write < admin.
//   read:  QueryPlace, QueryByDescriptor, ComputeDescriptor, GetPlace, GetStats, ListMaps
//   write: AddPlace, IngestPlaces, DeletePlaces (and everything read may do)
//   admin: CreateMap, DeleteMap, RebuildMap, ExportPlaces, the snapshot and job RPCs
//          (ReembedMap, GetJob, ListJobs), and any RPC
//          not named here (and everything write may do)
// Token table text, one token per line ('#' starts a comment; blank lines are skipped):
//   NAME SCOPE TOKEN        e.g.  robot-17 read 4f9c...e1
// From the environment the same entries may be separated by ';' on one line.

#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace hitpr::server {

enum class Scope { kRead = 1, kWrite = 2, kAdmin = 3 };

absl::StatusOr<Scope> ParseScope(absl::string_view s);
const char* ScopeName(Scope s);

// The scope an RPC of hitpr.v1.MapServer needs (its method name, e.g. "QueryPlace").
// Unknown names need admin.
Scope RequiredScope(absl::string_view rpc);

// Equal-length-independent constant-time comparison: the time depends on the lengths only.
bool ConstantTimeEquals(absl::string_view a, absl::string_view b);

class TokenTable {
 public:
  struct Entry {
    std::string name;
    Scope scope;
    std::string token;
  };

  // `source` names the input in errors (a file path or an environment variable), with the line
  // (and the entry, for ';'-separated lines). Tokens must be at least 16 characters of
  // [A-Za-z0-9._~+/=-]; names must be unique, and so must tokens (one token, one scope).
  static absl::StatusOr<TokenTable> Parse(absl::string_view text, absl::string_view source);
  // Several sources (text, source name) into one table, uniqueness checked across them.
  static absl::StatusOr<TokenTable> Parse(
      const std::vector<std::pair<std::string, std::string>>& sources);

  bool empty() const { return entries_.empty(); }
  std::size_t size() const { return entries_.size(); }

  // `authorization`: the request's authorization metadata value (empty when absent).
  // UNAUTHENTICATED when missing, malformed or unknown; PERMISSION_DENIED when the token's
  // scope is below `need`. On success returns the token's name. Every configured token is
  // compared (no early exit), each in constant time.
  absl::StatusOr<std::string> Authorize(absl::string_view authorization, Scope need) const;

 private:
  std::vector<Entry> entries_;
};

}  // namespace hitpr::server
