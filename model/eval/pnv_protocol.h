#pragma once

// The PointNetVLAD benchmark protocol (Uy & Lee, CVPR 2018), as its evaluation code does it,
// torch-free:
// - per ordered pair of runs (database run m, query run n, m != n), the true neighbours of a
//   query are the database submaps of run m within 25 m (northing/easting);
// - queries without one are skipped for that pair;
// - recall@1..25 counts the first hit; recall@1% uses the top max(round(|db_m| / 100), 1);
// - both are averaged without weights over all pairs that have at least one query.
// The database of a run is every submap of it; the queries are its test-region submaps.

#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"

namespace hitpr::model::eval {

struct PnvSubmap {
  int run = 0;
  int index = 0;  // within its run's database or query set
  std::string file;
  double northing = 0, easting = 0;
};

struct PnvSets {
  std::vector<std::vector<PnvSubmap>> database;  // [run][index]
  std::vector<std::vector<PnvSubmap>> queries;   // [run][index]
};

// Reads the evaluation sets in the CSV form of ../shared/data/oxford-pnv-eval
// (run_index,db_index|query_index,file,northing,easting[,positives]).
absl::StatusOr<PnvSets> LoadPnvSetsCsv(const std::string& database_csv,
                                       const std::string& query_csv);

// Builds the sets from a benchmark_datasets folder (oxford/<run>/pointcloud_locations_20m.csv):
// the database is every submap of a run, the queries those inside the four 150 m test squares
// of the benchmark's generate_test_sets.py. `runs` lists the run folder names in order.
absl::StatusOr<PnvSets> BuildPnvSetsFromBenchmark(const std::string& root,
                                                  const std::vector<std::string>& runs);
// True when (northing, easting) lies in one of the Oxford test squares.
bool InOxfordTestRegion(double northing, double easting);

// neighbours[n][q] maps a database run m (m != n) to the sorted indices of the submaps of run
// m within `radius` metres of query q of run n; runs with none are absent.
using PnvNeighbours = std::vector<std::vector<std::map<int, std::vector<int>>>>;
PnvNeighbours BuildPnvNeighbours(const PnvSets& sets, double radius = 25.0);

struct PnvRecall {
  std::vector<double> recall_at;  // [0] = recall@1 ... [24] = recall@25, percent
  double recall_one_percent = 0;  // percent
  int pairs = 0;                  // (m, n) pairs with at least one query
  long long evaluated = 0;        // query/run pairs with a true neighbour
};

// descriptors: [run] row-major [count, dim] for the database and the query sets.
PnvRecall EvaluatePnv(const PnvSets& sets, const PnvNeighbours& neighbours,
                      const std::vector<std::vector<float>>& database_desc,
                      const std::vector<std::vector<float>>& query_desc, int dim);

}  // namespace hitpr::model::eval
