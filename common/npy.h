#pragma once

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace hitpr {

// A float32 .npy (NumPy format 1.0, little-endian, C order) of shape [rows, cols].
std::string EncodeNpy(const std::vector<float>& values, int rows, int cols);

struct NpyMatrix {
  int rows = 0, cols = 0;
  std::vector<float> values;  // rows * cols, row-major
};
// The inverse, for files of that one form (as EncodeNpy and NumPy write them); anything else
// (another dtype or order, a bad header, a size that does not match the shape) is an
// InvalidArgument naming `what` and the field.
absl::StatusOr<NpyMatrix> DecodeNpy(absl::string_view bytes, const std::string& what);

// Reads and decodes the file at `path`; errors start with `what` (e.g. the flag that named the
// file): NotFound for a missing file, InvalidArgument for one that cannot be read or decoded, and
// InvalidArgument when it has fewer than `min_rows` rows.
absl::StatusOr<NpyMatrix> ReadNpyFile(const std::string& path, const std::string& what,
                                      int min_rows = 0);

}  // namespace hitpr
