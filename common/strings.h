#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace hitpr {

// Reads a whole file into memory. Errors name the path and the OS reason.
absl::StatusOr<std::string> ReadFileToString(const std::string& path);

// Writes `data` to `path` (truncating). Errors name the path and the OS reason.
absl::Status WriteStringToFile(const std::string& path, absl::string_view data);

// Parses a decimal number, rejecting trailing garbage; `what` names the field in errors.
absl::StatusOr<double> ParseDouble(absl::string_view text, absl::string_view what);
absl::StatusOr<long long> ParseInt(absl::string_view text, absl::string_view what);

// `text` between single quotes, safe for a log line and for an error message (always valid
// UTF-8 and one line): printable ASCII stays, a quote or backslash is escaped, every other
// byte (control characters, NUL, bytes of multi-byte characters) becomes \xNN. Longer input
// is cut at `max_bytes` bytes with "..." after the closing quote.
std::string Quoted(absl::string_view text, std::size_t max_bytes = 200);

// `text` with every byte outside printable ASCII as \xNN (and nothing else changed): what
// goes into a log line or an error message built from text of unknown origin.
std::string Escaped(absl::string_view text);

// True when `text` has a byte below 0x20 or 0x7f (newline, NUL, escape, ...).
bool HasControlCharacter(absl::string_view text);

// Splits on any run of ASCII whitespace, dropping empty pieces.
std::vector<absl::string_view> SplitWhitespace(absl::string_view text);

}  // namespace hitpr
