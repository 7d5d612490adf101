#include "server/auth.h"

#include <set>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"

namespace hitpr::server {

absl::StatusOr<Scope> ParseScope(absl::string_view s) {
  if (s == "read") return Scope::kRead;
  if (s == "write") return Scope::kWrite;
  if (s == "admin") return Scope::kAdmin;
  return absl::InvalidArgumentError(absl::StrCat("scope '", s, "'; expected read, write or admin"));
}

const char* ScopeName(Scope s) {
  switch (s) {
    case Scope::kRead:
      return "read";
    case Scope::kWrite:
      return "write";
    case Scope::kAdmin:
      return "admin";
  }
  return "?";
}

Scope RequiredScope(absl::string_view rpc) {
  static const std::set<absl::string_view> read = {
      "QueryPlace", "QueryByDescriptor", "ComputeDescriptor", "GetPlace", "GetStats", "ListMaps"};
  static const std::set<absl::string_view> write = {"AddPlace", "IngestPlaces", "DeletePlaces"};
  if (read.count(rpc)) return Scope::kRead;
  if (write.count(rpc)) return Scope::kWrite;
  return Scope::kAdmin;
}

bool ConstantTimeEquals(absl::string_view a, absl::string_view b) {
  // Walks the longer length whatever the content; differences (and the length) accumulate.
  const std::size_t n = std::max(a.size(), b.size());
  unsigned char diff = a.size() == b.size() ? 0 : 1;
  for (std::size_t i = 0; i < n; ++i) {
    const unsigned char x = i < a.size() ? static_cast<unsigned char>(a[i]) : 0;
    const unsigned char y = i < b.size() ? static_cast<unsigned char>(b[i]) : 0;
    diff |= static_cast<unsigned char>(x ^ y);
  }
  return diff == 0;
}

absl::StatusOr<TokenTable> TokenTable::Parse(absl::string_view text, absl::string_view source) {
  return Parse({{std::string(text), std::string(source)}});
}

absl::StatusOr<TokenTable> TokenTable::Parse(
    const std::vector<std::pair<std::string, std::string>>& sources) {
  TokenTable t;
  std::set<std::string> names;
  for (const auto& [text, source] : sources) {
    int line_no = 0;
    for (absl::string_view file_line : absl::StrSplit(text, '\n')) {
      ++line_no;
      int entry_no = 0;
      const bool several = file_line.find(';') != absl::string_view::npos;
      for (absl::string_view line : absl::StrSplit(file_line, ';')) {
        ++entry_no;
        if (auto hash = line.find('#'); hash != absl::string_view::npos)
          line = line.substr(0, hash);
        line = absl::StripAsciiWhitespace(line);
        if (line.empty()) continue;
        std::vector<absl::string_view> f =
            absl::StrSplit(line, absl::ByAnyChar(" \t"), absl::SkipEmpty());
        const std::string where = several ? absl::StrCat(source, ":", line_no, ": entry ", entry_no)
                                          : absl::StrCat(source, ":", line_no);
        if (f.size() != 3) {
          return absl::InvalidArgumentError(
              absl::StrCat(where, ": expected 'NAME SCOPE TOKEN', got ", f.size(),
                           f.size() == 1 ? " field" : " fields"));
        }
        auto scope = ParseScope(f[1]);
        if (!scope.ok())
          return absl::InvalidArgumentError(absl::StrCat(where, ": ", scope.status().message()));
        if (f[2].size() < 16) {
          return absl::InvalidArgumentError(absl::StrCat(where, " ('", f[0], "'): token has ",
                                                         f[2].size(),
                                                         " characters; at least 16 expected"));
        }
        for (char c : f[2]) {
          if (!absl::ascii_isalnum(static_cast<unsigned char>(c)) &&
              std::string("._~+/=-").find(c) == std::string::npos) {
            return absl::InvalidArgumentError(absl::StrCat(
                where, " ('", f[0], "'): token has a character outside [A-Za-z0-9._~+/=-]"));
          }
        }
        if (!names.insert(std::string(f[0])).second) {
          return absl::InvalidArgumentError(absl::StrCat(where, ": duplicate name '", f[0], "'"));
        }
        for (const Entry& e : t.entries_) {
          if (e.token == f[2]) {
            // The token itself is never printed; the names tell the operator which lines.
            return absl::InvalidArgumentError(
                absl::StrCat(where, " ('", f[0], "'): the same token as '", e.name,
                             "'; each token must be listed once, with one scope"));
          }
        }
        t.entries_.push_back({std::string(f[0]), *scope, std::string(f[2])});
      }
    }
  }
  return t;
}

absl::StatusOr<std::string> TokenTable::Authorize(absl::string_view authorization,
                                                  Scope need) const {
  if (authorization.empty()) {
    return absl::UnauthenticatedError("missing 'authorization: Bearer <token>' metadata");
  }
  absl::string_view token = authorization;
  if (!absl::ConsumePrefix(&token, "Bearer ") && !absl::ConsumePrefix(&token, "bearer ")) {
    return absl::UnauthenticatedError("authorization metadata: expected 'Bearer <token>'");
  }
  const Entry* found = nullptr;
  for (const Entry& e : entries_) {
    if (ConstantTimeEquals(token, e.token) && !found) found = &e;
  }
  if (!found) return absl::UnauthenticatedError("unknown token");
  if (static_cast<int>(found->scope) < static_cast<int>(need)) {
    return absl::PermissionDeniedError(absl::StrCat("token '", found->name, "' has scope ",
                                                    ScopeName(found->scope), "; this call needs ",
                                                    ScopeName(need)));
  }
  return found->name;
}

}  // namespace hitpr::server
