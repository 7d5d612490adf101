#pragma once

// Point cell generation (HiTPR Sec. III-A) on the CPU: farthest point sampling picks the cell
// centres, and each cell is its centre plus the k nearest other points of the cloud.
// Torch-free so that it is testable and usable by data loaders without LibTorch.
//
// Determinism, order independence and turns: FPS starts from the point farthest from the
// origin (the centroid of PNV-normalised input, the sensor of sensor-normalised input);
// squared distances within 1e-6 (relative, FPS) or 2^-20 (kNN) of each other are ties, broken
// by a hash of what a turn about z keeps (range and height), then by the coordinates, never by
// index. A permuted cloud gives the same cells; a cloud turned about z gives the same cells
// (up to quantisation boundary cases) where plain float comparisons would break the exact
// ties of gridded clouds differently in each heading.
//
// Cost: FPS is n x num_cells distance updates (the running maximum in the same pass); the kNN
// searches a grid of about four points a cell ring by ring about each centre, stopping when no
// point outside can be nearer than the k-th so far: the same neighbours as sorting every
// distance (ComputeCellsReference; tested on random, gridded, degenerate and real clouds), at
// a fraction of the work (20 real 06 model inputs of 4,096 points, 512 cells of 16, one core:
// median 3.9 ms instead of 12.4).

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
