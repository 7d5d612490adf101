#pragma once

#include <string>
#include "absl/strings/string_view.h"
#include <vector>

#include "absl/status/statusor.h"

namespace hitpr {

// Reads a whole file into memory. Errors name the path and the OS reason.
absl::StatusOr<std::string> ReadFileToString(const std::string& path);

// Writes `data` to `path` (truncating). Errors name the path and the OS reason.
absl::Status WriteStringToFile(const std::string& path, absl::string_view data);

// Parses a decimal number, rejecting trailing garbage; `what` names the field in errors.
absl::StatusOr<double> ParseDouble(absl::string_view text, absl::string_view what);
absl::StatusOr<long long> ParseInt(absl::string_view text, absl::string_view what);

// Splits on any run of ASCII whitespace, dropping empty pieces.
std::vector<absl::string_view> SplitWhitespace(absl::string_view text);

}  // namespace hitpr
