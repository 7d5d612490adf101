#pragma once

// Point cell generation (HiTPR Sec. III-A) on the CPU: farthest point sampling picks the cell
// centres, and each cell is its centre plus the k nearest other points of the cloud.
// Torch-free so that it is testable and usable by data loaders without LibTorch.
//
// Determinism and order independence: FPS starts from the point farthest from the centroid
// and every arg-max / nearest-neighbour tie is broken by the points' coordinates
// (lexicographically), never by their index, so a permuted cloud gives cells with the same
// coordinates in the same order.

#include <cstdint>
#include <vector>

namespace hitpr::model {

struct Cells {
  int num_cells = 0;
  int k = 0;
  std::vector<int32_t> centers;    // [num_cells] indices into the cloud
  std::vector<int32_t> neighbors;  // [num_cells, k] indices, nearest first
};

// `xyz`: [n, 3] float32 row-major. Requires n >= k + 1 and 1 <= num_cells <= n (checked by
// the caller; violated preconditions abort in debug builds only).
Cells ComputeCells(const float* xyz, int n, int num_cells, int k);

// Brute-force reference (sorting every distance), for tests.
Cells ComputeCellsReference(const float* xyz, int n, int num_cells, int k);

}  // namespace hitpr::model
