#pragma once

// Training tuples as PointNetVLAD builds them (torch-free):
// - positives of frame i: frames within `positive_radius` (10 m) of it, itself excluded, and
//   for single-sequence data (KITTI) also the frames within `exclude_window` of it in time,
//   which would be trivially similar scans of the same pass;
// - negatives: frames farther than `negative_radius` (50 m);
// - a tuple: the query, `num_positives` positives, `num_negatives` negatives and the "other
//   negative": a frame that is no positive of the query nor of any chosen negative.

#include <array>
#include <cstdint>
#include <random>
#include <vector>

namespace hitpr::model::train {

struct TupleOptions {
  double positive_radius = 10.0;
  double negative_radius = 50.0;
  int exclude_window = 0;  // frames; 0 keeps temporal neighbours as positives (PNV)
  int num_positives = 2;
  int num_negatives = 8;
};

struct Tuple {
  int query = 0;
  std::vector<int> positives;
  std::vector<int> negatives;
  int other_negative = -1;
};

class TupleMiner {
 public:
  // positions: x-y(-z) per frame (metres).
  TupleMiner(std::vector<std::array<double, 3>> positions, const TupleOptions& options);

  const std::vector<int>& positives(int i) const { return positives_[i]; }
  // Frames that can be queries: at least num_positives positives and num_negatives negatives
  // (a tuple is never short of either).
  const std::vector<int>& queries() const { return queries_; }
  bool IsNegative(int i, int j) const;
  // For in-batch losses: 1 when frames i and j show the same place (within positive_radius;
  // temporal neighbours included, i == j too), -1 when they are farther apart than
  // negative_radius, 0 in between.
  int Relation(int i, int j) const;

  // A random tuple for `query`. With `hard_negatives` non-empty (candidates ranked hardest
  // first, e.g. nearest in descriptor space), half of the negatives come from them.
  Tuple Sample(int query, std::mt19937_64& rng, const std::vector<int>& hard_negatives = {}) const;

 private:
  double Dist2(int i, int j) const;
  std::vector<std::array<double, 3>> positions_;
  TupleOptions options_;
  std::vector<std::vector<int>> positives_;
  std::vector<int> queries_;
};

}  // namespace hitpr::model::train
