#pragma once

// Scan Context (Kim & Kim, IROS 2018) as the handcrafted baseline: a rings x sectors polar
// grid over `max_range` metres, each bin holding the maximum point height (0 when empty);
// the distance of two descriptors is the best over all sector shifts of the mean cosine
// distance between corresponding sector columns (columns empty in either are skipped).

#include <vector>

#include "common/point_cloud.h"

namespace hitpr::model::eval {

struct ScanContextOptions {
  int rings = 20;
  int sectors = 60;
  double max_range = 30.0;
  // Heights are taken relative to this z (bins hold max(z - base, 0)); the lifted kitti-bev
  // clouds start at 0.
  double base_z = 0.0;
};

struct ScanContext {
  int rings = 0, sectors = 0;
  std::vector<float> bins;  // [rings, sectors], row-major
};

ScanContext MakeScanContext(const PointCloud& cloud, const ScanContextOptions& options = {});

// min over shifts s of mean_j (1 - cos(column_j(a), column_{j+s}(b))); 1 when no column is
// non-empty in both.
double ScanContextDistance(const ScanContext& a, const ScanContext& b);

// Pairwise distances are too slow to pass through descriptor L2 search, so the revisit
// protocol gets a direct nearest-neighbour function: for query q, the `n` best database frames
// among 0 .. q - exclude, best first.
// The n best of frames 0 .. db - 1 for frame q, best first.
std::vector<int> ScanContextNearest(const std::vector<ScanContext>& all, int q, int db, int n);

}  // namespace hitpr::model::eval
