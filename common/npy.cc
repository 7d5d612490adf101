#include "common/npy.h"

#include <cstdint>
#include <cstring>
#include <regex>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr {

std::string EncodeNpy(const std::vector<float>& values, int rows, int cols) {
  std::string header =
      absl::StrCat("{'descr': '<f4', 'fortran_order': False, 'shape': (", rows, ", ", cols, "), }");
  // magic (6) + version (2) + header length (2) + header, padded with spaces so that the data
  // starts at a multiple of 64 bytes, the header ending in '\n'.
  while ((10 + header.size() + 1) % 64 != 0) header += ' ';
  header += '\n';
  std::string out("\x93NUMPY\x01\x00", 8);
  const uint16_t len = static_cast<uint16_t>(header.size());
  out.append(reinterpret_cast<const char*>(&len), 2);
  out += header;
  out.append(reinterpret_cast<const char*>(values.data()), values.size() * sizeof(float));
  return out;
}

absl::StatusOr<NpyMatrix> DecodeNpy(absl::string_view bytes, const std::string& what) {
  auto bad = [&](const std::string& why) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": ", why));
  };
  if (bytes.size() < 10 || bytes.substr(0, 6) != absl::string_view("\x93NUMPY", 6)) {
    return bad("not a .npy file (no \\x93NUMPY magic)");
  }
  if (bytes[6] != 1 || bytes[7] != 0) return bad("npy version: expected 1.0");
  uint16_t len = 0;
  std::memcpy(&len, bytes.data() + 8, 2);
  if (bytes.size() < 10u + len) return bad("header longer than the file");
  const std::string header(bytes.substr(10, len));
  std::smatch m;
  if (!std::regex_search(header, std::regex("'descr':\\s*'<f4'")))
    return bad("descr: expected '<f4' (float32)");
  if (!std::regex_search(header, std::regex("'fortran_order':\\s*False")))
    return bad("fortran_order: expected False");
  if (!std::regex_search(header, m,
                         std::regex("'shape':\\s*\\(\\s*(\\d+)\\s*,\\s*(\\d+)\\s*,?\\s*\\)"))) {
    return bad("shape: expected (rows, cols)");
  }
  int64_t rows = 0, cols = 0;
  if (!absl::SimpleAtoi(m[1].str(), &rows) || !absl::SimpleAtoi(m[2].str(), &cols) ||
      rows > (1 << 30) || cols > (1 << 20) || cols < 1) {
    return bad(absl::StrCat("shape (", m[1].str(), ", ", m[2].str(), "): out of range"));
  }
  const std::size_t data = bytes.size() - 10 - len;
  if (data != static_cast<std::size_t>(rows * cols) * sizeof(float)) {
    return bad(absl::StrCat("holds ", data, " data bytes; shape (", rows, ", ", cols, ") needs ",
                            rows * cols * 4));
  }
  NpyMatrix out;
  out.rows = static_cast<int>(rows);
  out.cols = static_cast<int>(cols);
  out.values.resize(static_cast<std::size_t>(rows * cols));
  std::memcpy(out.values.data(), bytes.data() + 10 + len, data);
  return out;
}

absl::StatusOr<NpyMatrix> ReadNpyFile(const std::string& path, const std::string& what,
                                      int min_rows) {
  auto bytes = ReadFileToString(path);
  if (!bytes.ok()) {
    return absl::Status(bytes.status().code(), absl::StrCat(what, ": ", bytes.status().message()));
  }
  HITPR_ASSIGN_OR_RETURN(auto m, DecodeNpy(*bytes, absl::StrCat(what, ": ", path)));
  if (m.rows < min_rows) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": ", path, " has ", m.rows, " rows, expected at least ", min_rows));
  }
  return m;
}

}  // namespace hitpr
