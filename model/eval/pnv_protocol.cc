#include "model/eval/pnv_protocol.h"

#include <algorithm>
#include <cmath>
#include <numeric>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr::model::eval {

namespace {

absl::Status ReadSet(const std::string& path, std::vector<std::vector<PnvSubmap>>* out) {
  HITPR_ASSIGN_OR_RETURN(std::string text, ReadFileToString(path));
  std::vector<absl::string_view> lines = absl::StrSplit(text, '\n', absl::SkipWhitespace());
  if (lines.empty()) return absl::InvalidArgumentError(absl::StrCat(path, ": empty"));
  for (std::size_t i = 1; i < lines.size(); ++i) {
    std::vector<absl::string_view> v = absl::StrSplit(lines[i], ',');
    PnvSubmap s;
    if (v.size() < 5 || !absl::SimpleAtoi(v[0], &s.run) || !absl::SimpleAtoi(v[1], &s.index) ||
        !absl::SimpleAtod(v[3], &s.northing) ||
        !absl::SimpleAtod(absl::StripAsciiWhitespace(v[4]), &s.easting) || s.run < 0 ||
        s.run > 10000 || s.index < 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(path, ": line ", i + 1, ": expected run_index,index,file,northing,easting"));
    }
    s.file = std::string(v[2]);
    if (static_cast<int>(out->size()) <= s.run) out->resize(s.run + 1);
    auto& run = (*out)[s.run];
    if (s.index != static_cast<int>(run.size())) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": line ", i + 1, ": index ", s.index,
                                                     " of run ", s.run, " out of order (expected ",
                                                     run.size(), ")"));
    }
    run.push_back(std::move(s));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<PnvSets> LoadPnvSetsCsv(const std::string& database_csv,
                                       const std::string& query_csv) {
  PnvSets sets;
  HITPR_RETURN_IF_ERROR(ReadSet(database_csv, &sets.database));
  HITPR_RETURN_IF_ERROR(ReadSet(query_csv, &sets.queries));
  sets.queries.resize(std::max(sets.queries.size(), sets.database.size()));
  sets.database.resize(sets.queries.size());
  return sets;
}

bool InOxfordTestRegion(double northing, double easting) {
  // The four test squares of PointNetVLAD's generate_test_sets.py (centres, 150 m half-width).
  static const double kCentres[4][2] = {{5735712.768124, 620084.402381},
                                        {5735611.299219, 620540.270327},
                                        {5735237.358209, 620543.094379},
                                        {5734749.303802, 619932.693364}};
  constexpr double kHalf = 150;
  for (const auto& c : kCentres) {
    if (northing > c[0] - kHalf && northing < c[0] + kHalf && easting > c[1] - kHalf &&
        easting < c[1] + kHalf) {
      return true;
    }
  }
  return false;
}

absl::StatusOr<PnvSets> BuildPnvSetsFromBenchmark(const std::string& root,
                                                  const std::vector<std::string>& runs) {
  PnvSets sets;
  for (std::size_t r = 0; r < runs.size(); ++r) {
    const std::string csv =
        absl::StrCat(root, "/oxford/", runs[r], "/pointcloud_locations_20m.csv");
    HITPR_ASSIGN_OR_RETURN(std::string text, ReadFileToString(csv));
    std::vector<absl::string_view> lines = absl::StrSplit(text, '\n', absl::SkipWhitespace());
    sets.database.emplace_back();
    sets.queries.emplace_back();
    for (std::size_t i = 1; i < lines.size(); ++i) {
      std::vector<absl::string_view> v = absl::StrSplit(lines[i], ',');
      PnvSubmap s;
      s.run = static_cast<int>(r);
      if (v.size() < 3 || !absl::SimpleAtod(v[1], &s.northing) ||
          !absl::SimpleAtod(absl::StripAsciiWhitespace(v[2]), &s.easting)) {
        return absl::InvalidArgumentError(
            absl::StrCat(csv, ": line ", i + 1, ": expected timestamp,northing,easting"));
      }
      s.file = absl::StrCat("oxford/", runs[r], "/pointcloud_20m/",
                            absl::StripAsciiWhitespace(v[0]), ".bin");
      s.index = static_cast<int>(sets.database.back().size());
      sets.database.back().push_back(s);
      if (InOxfordTestRegion(s.northing, s.easting)) {
        s.index = static_cast<int>(sets.queries.back().size());
        sets.queries.back().push_back(s);
      }
    }
  }
  return sets;
}

PnvNeighbours BuildPnvNeighbours(const PnvSets& sets, double radius) {
  const double r2 = radius * radius;
  PnvNeighbours out(sets.queries.size());
  for (std::size_t n = 0; n < sets.queries.size(); ++n) {
    out[n].resize(sets.queries[n].size());
    for (std::size_t q = 0; q < sets.queries[n].size(); ++q) {
      const PnvSubmap& query = sets.queries[n][q];
      for (std::size_t m = 0; m < sets.database.size(); ++m) {
        if (m == n) continue;
        std::vector<int> hits;
        for (const PnvSubmap& d : sets.database[m]) {
          const double dn = d.northing - query.northing, de = d.easting - query.easting;
          if (dn * dn + de * de <= r2) hits.push_back(d.index);
        }
        if (!hits.empty()) out[n][q][static_cast<int>(m)] = std::move(hits);
      }
    }
  }
  return out;
}

PnvRecall EvaluatePnv(const PnvSets& sets, const PnvNeighbours& neighbours,
                      const std::vector<std::vector<float>>& database_desc,
                      const std::vector<std::vector<float>>& query_desc, int dim) {
  constexpr int kN = 25;
  PnvRecall result;
  std::vector<double> sum(kN, 0.0);
  double sum_one = 0;
  std::vector<std::pair<float, int>> dist;
  for (std::size_t m = 0; m < sets.database.size(); ++m) {
    const int db = static_cast<int>(sets.database[m].size());
    if (db == 0) continue;
    const int one_percent = std::max(static_cast<int>(std::lround(db / 100.0)), 1);
    for (std::size_t n = 0; n < sets.queries.size(); ++n) {
      if (m == n) continue;
      std::vector<int> hits(kN, 0);
      int one = 0, evaluated = 0;
      for (std::size_t q = 0; q < sets.queries[n].size(); ++q) {
        auto it = neighbours[n][q].find(static_cast<int>(m));
        if (it == neighbours[n][q].end()) continue;
        ++evaluated;
        const float* qd = query_desc[n].data() + q * dim;
        dist.resize(db);
        for (int j = 0; j < db; ++j) {
          const float* dd = database_desc[m].data() + static_cast<std::size_t>(j) * dim;
          float s = 0;
          for (int k = 0; k < dim; ++k) s += (qd[k] - dd[k]) * (qd[k] - dd[k]);
          dist[j] = {s, j};
        }
        const int top = std::min(std::max(kN, one_percent), db);
        std::partial_sort(dist.begin(), dist.begin() + top, dist.end());
        const std::vector<int>& truth = it->second;
        auto is_true = [&](int j) { return std::binary_search(truth.begin(), truth.end(), j); };
        for (int rank = 0; rank < std::min(kN, top); ++rank) {
          if (is_true(dist[rank].second)) {
            ++hits[rank];
            break;
          }
        }
        for (int rank = 0; rank < std::min(one_percent, top); ++rank) {
          if (is_true(dist[rank].second)) {
            ++one;
            break;
          }
        }
      }
      if (evaluated == 0) continue;
      ++result.pairs;
      result.evaluated += evaluated;
      double cum = 0;
      for (int i = 0; i < kN; ++i) {
        cum += hits[i];
        sum[i] += 100.0 * cum / evaluated;
      }
      sum_one += 100.0 * one / evaluated;
    }
  }
  for (int i = 0; i < kN; ++i) result.recall_at.push_back(result.pairs ? sum[i] / result.pairs : 0);
  result.recall_one_percent = result.pairs ? sum_one / result.pairs : 0;
  return result;
}

}  // namespace hitpr::model::eval
