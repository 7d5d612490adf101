#include "model/eval/npy.h"

#include <cstdint>

#include "absl/strings/str_cat.h"

namespace hitpr::model::eval {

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

}  // namespace hitpr::model::eval
