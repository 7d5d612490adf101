#pragma once

#include <string>
#include <vector>

namespace hitpr::model::eval {

// A float32 .npy (NumPy format 1.0, little-endian, C order) of shape [rows, cols].
std::string EncodeNpy(const std::vector<float>& values, int rows, int cols);

}  // namespace hitpr::model::eval
