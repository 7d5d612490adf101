#pragma once

// The KITTI revisit protocol (../shared/data/README.md), torch-free:
// - the database of query frame q is every frame j <= q - exclude (exclude = 100, 10 s);
// - a database frame is a true match when its x-y distance to q is at most `radius` (10 m);
// - the queries are the frames with at least one true match;
// - recall@N: share of queries whose N nearest descriptors (L2) contain a true match;
//   recall@1% uses N = max(round(frames / 100), 1).

#include <array>
#include <functional>
#include <vector>

namespace hitpr::model::eval {

struct RevisitOptions {
  int exclude = 100;
  double radius = 10.0;
  int max_n = 25;  // recall@1..max_n is reported
};

struct RevisitResult {
  int frames = 0;
  int queries = 0;
  int one_percent_n = 1;
  std::vector<double> recall_at;  // [0] = recall@1 ... [max_n - 1]
  double recall_one_percent = 0;
};

// `nearest(q, n)`: the n best database frames (indices 0 .. q - exclude) for query q, best
// first. Lets methods without an L2 descriptor (Scan Context) use the same protocol.
RevisitResult EvaluateRevisitWith(const std::vector<std::array<double, 3>>& positions,
                                  const std::function<std::vector<int>(int q, int n)>& nearest,
                                  const RevisitOptions& options = {});

// positions: [frames] x-y(-z) positions; descriptors: row-major [frames, dim]; nearest by L2.
RevisitResult EvaluateRevisit(const std::vector<std::array<double, 3>>& positions,
                              const std::vector<float>& descriptors, int dim,
                              const RevisitOptions& options = {});
// The same with other descriptors for the queries (e.g. of rotated clouds) than for the
// database frames. database_descriptors: [frames, dim]; query_descriptors: [frames * copies,
// dim], frame-major (row q * copies + c is copy c of frame q, e.g. the query turned by
// 360 c / copies degrees); a database frame's distance to q is its smallest over the copies.
RevisitResult EvaluateRevisit(const std::vector<std::array<double, 3>>& positions,
                              const std::vector<float>& query_descriptors,
                              const std::vector<float>& database_descriptors, int dim,
                              const RevisitOptions& options = {}, int copies = 1);

}  // namespace hitpr::model::eval
