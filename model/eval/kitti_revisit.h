#pragma once

// The KITTI revisit protocol (../shared/data/README.md), torch-free:
// - the database of query frame q is every frame j <= q - exclude (exclude = 100, 10 s);
// - a database frame is a true match when its x-y distance to q is at most `radius` (10 m);
// - the queries are the frames with at least one true match;
// - recall@N: share of queries whose N nearest descriptors (L2) contain a true match;
//   recall@1% uses N = max(round(frames / 100), 1).

#include <array>
#include <functional>
#include <string>
#include <utility>
#include <vector>

namespace hitpr::model::eval {

struct RevisitOptions {
  int exclude = 100;
  double radius = 10.0;
  int max_n = 25;  // recall@1..max_n is reported
  // A fixed split instead of the sliding database (the BEVPlace protocol): database = frames
  // [0, database_end), queries = frames >= query_begin; recall@1% then takes 1 % of the
  // database. -1: the sliding database of frames <= q - exclude (queries still only from
  // query_begin on: a leave-out of the first frames as queries).
  int database_end = -1;
  int query_begin = 0;
  // Reverse revisits only: with the frames' orientations (unit quaternions w, x, y, z, one per
  // position), a query counts only when its nearest true match is turned more than 90
  // degrees from it. Empty: every query.
  std::vector<std::array<double, 4>> reverse_orientations;
};

// The number of database frames of query q (the database is always frames 0 .. n - 1).
inline int DatabaseSize(const RevisitOptions& o, int q) {
  if (q < o.query_begin) return 0;
  return o.database_end >= 0 ? o.database_end : q - o.exclude + 1;
}

// The BEVPlace protocol (zjuluolun/BEVPlace2's tables): the first N frames are the database
// (00: 3000, 02: 3400, 05: 1000, 06: 600 — 0 for another name), queries are the frames from
// N + 200 on, a true match lies within 5 m.
int BevPlaceDatabaseFrames(const std::string& sequence);
RevisitOptions BevPlaceProtocol(int database_frames);

struct RevisitResult {
  int frames = 0;
  int queries = 0;
  int one_percent_n = 1;
  std::vector<double> recall_at;  // [0] = recall@1 ... [max_n - 1]
  double recall_one_percent = 0;
};

// `nearest(q, n)`: the n best database frames (indices 0 .. DatabaseSize(options, q) - 1)
// for query q, best first. Lets methods without an L2 descriptor (Scan Context) use the same
// protocol.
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

// The LoGG3D-Net revisit protocol: for query q the database is the frames <= q - exclude (30 s
// at 10 Hz); q is a revisit when one of them lies within `revisit_m`. The top-1 candidate at
// descriptor distance d is a detection at threshold t when d <= t: a true positive when it
// lies within revisit_m, a false positive when it lies beyond `far_m` (between the two it
// counts as neither); no detection is a false negative for a revisit, else a true negative.
struct F1Options {
  int exclude = 300;
  double revisit_m = 3.0;
  double far_m = 20.0;
};
struct PrPoint {
  double threshold, precision, recall;
};
struct F1Result {
  int queries = 0;  // frames with a database
  int revisits = 0;
  double f1max = 0, threshold = 0, precision = 0, recall = 0;  // at the F1-maximising threshold
  std::vector<PrPoint> curve;  // one point per distinct top-1 distance, ascending threshold
};
// top1[q] = (database frame, descriptor distance) of q's best candidate, or frame -1 for
// frames without a database.
F1Result EvaluateF1Max(const std::vector<std::array<double, 3>>& positions,
                       const std::vector<std::pair<int, double>>& top1,
                       const F1Options& options = {});
// The top-1 (frame, squared L2 distance) of every frame among frames <= q - exclude;
// query_descriptors as in EvaluateRevisit (copies per frame, best copy).
std::vector<std::pair<int, double>> Top1ByDescriptor(const std::vector<float>& query_descriptors,
                                                     const std::vector<float>& database_descriptors,
                                                     int dim, int exclude, int copies = 1);

}  // namespace hitpr::model::eval
