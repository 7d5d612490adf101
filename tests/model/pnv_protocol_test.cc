#include "model/eval/pnv_protocol.h"

#include <gtest/gtest.h>

#include <set>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "common/strings.h"
#include "tests/test_support.h"

namespace hitpr::model::eval {
namespace {

// Two runs of three submaps along a line; run 1 is shifted 5 m. Queries = all submaps.
PnvSets TwoRuns() {
  PnvSets s;
  s.database.resize(2);
  for (int r = 0; r < 2; ++r)
    for (int i = 0; i < 3; ++i) s.database[r].push_back({r, i, "", 100.0 * i + 5 * r, 0});
  s.queries = s.database;
  return s;
}

TEST(PnvProtocolTest, NeighboursAndRecallOnAHandMadeCase) {
  PnvSets sets = TwoRuns();
  PnvNeighbours nb = BuildPnvNeighbours(sets);
  // Query i of run 1 has database submap i of run 0 (5 m away) as its only neighbour.
  ASSERT_EQ(nb[1][2].size(), 1u);
  EXPECT_EQ(nb[1][2].at(0), std::vector<int>({2}));
  EXPECT_EQ(nb[0][0].count(0), 0u);  // never its own run
  // 1-d descriptors: run 0 = (0, 1, 2); run 1 queries = (0.1, 2.2, 1.9): query 1 and 2 swapped.
  std::vector<std::vector<float>> db = {{0, 1, 2}, {0.1f, 1.1f, 2.1f}};
  std::vector<std::vector<float>> qd = {{0, 1, 2}, {0.1f, 2.2f, 1.9f}};
  PnvRecall r = EvaluatePnv(sets, nb, db, qd, 1);
  EXPECT_EQ(r.pairs, 2);
  EXPECT_EQ(r.evaluated, 6);
  // Pair (db 0, queries 1): query 1 (2.2) finds 2 before its place 1: recall@1 2/3, @2 3/3.
  // Pair (db 1, queries 0): every query's nearest is its place: 3/3.
  EXPECT_NEAR(r.recall_at[0], (200.0 / 3 + 100.0) / 2, 1e-9);
  EXPECT_NEAR(r.recall_at[1], 100.0, 1e-9);
  EXPECT_NEAR(r.recall_one_percent, r.recall_at[0], 1e-9);  // max(round(3/100), 1) = 1
}

// The official lists: parse "dbrun:idx;idx|..." of each query and compare with the rebuild.
TEST(PnvProtocolRealDataTest, RebuildsTheOfficialOxfordNeighbourListsExactly) {
  HITPR_REQUIRE_SHARED_DATA(data);
  const std::string dir = data + "/oxford-pnv-eval";
  auto sets =
      LoadPnvSetsCsv(dir + "/oxford_evaluation_database.csv", dir + "/oxford_evaluation_query.csv");
  ASSERT_TRUE(sets.ok()) << sets.status();
  ASSERT_EQ(sets->database.size(), 23u);
  std::size_t db = 0, q = 0;
  for (const auto& r : sets->database) db += r.size();
  for (const auto& r : sets->queries) q += r.size();
  EXPECT_EQ(db, 9492u);
  EXPECT_EQ(q, 3030u);
  PnvNeighbours nb = BuildPnvNeighbours(*sets);
  auto text = ReadFileToString(dir + "/oxford_evaluation_query.csv");
  ASSERT_TRUE(text.ok());
  std::vector<absl::string_view> lines = absl::StrSplit(*text, '\n', absl::SkipWhitespace());
  long long pairs = 0, mismatches = 0;
  for (std::size_t i = 1; i < lines.size(); ++i) {
    std::vector<absl::string_view> v = absl::StrSplit(lines[i], ',');
    int run = 0, idx = 0;
    ASSERT_TRUE(absl::SimpleAtoi(v[0], &run) && absl::SimpleAtoi(v[1], &idx));
    std::map<int, std::set<int>> official;
    if (v.size() > 5 && !v[5].empty()) {
      for (absl::string_view part : absl::StrSplit(v[5], '|', absl::SkipEmpty())) {
        std::vector<absl::string_view> kv = absl::StrSplit(part, ':');
        int m = 0;
        ASSERT_TRUE(absl::SimpleAtoi(kv[0], &m));
        for (absl::string_view s : absl::StrSplit(kv[1], ';', absl::SkipEmpty())) {
          int j = 0;
          ASSERT_TRUE(absl::SimpleAtoi(s, &j));
          official[m].insert(j);
        }
      }
    }
    std::map<int, std::set<int>> mine;
    for (const auto& [m, js] : nb[run][idx]) mine[m] = std::set<int>(js.begin(), js.end());
    pairs += static_cast<long long>(official.size());
    if (mine != official) ++mismatches;
  }
  EXPECT_EQ(pairs, 64798);
  EXPECT_EQ(mismatches, 0);
  long long rebuilt = 0;
  for (const auto& run : nb)
    for (const auto& query : run) rebuilt += static_cast<long long>(query.size());
  EXPECT_EQ(rebuilt, 64798);
}

// The query sets are exactly the database submaps inside the four test squares.
TEST(PnvProtocolRealDataTest, TestRegionRuleReproducesTheQuerySets) {
  HITPR_REQUIRE_SHARED_DATA(data);
  const std::string dir = data + "/oxford-pnv-eval";
  auto sets =
      LoadPnvSetsCsv(dir + "/oxford_evaluation_database.csv", dir + "/oxford_evaluation_query.csv");
  ASSERT_TRUE(sets.ok());
  for (std::size_t r = 0; r < sets->database.size(); ++r) {
    std::vector<std::string> in_region;
    for (const auto& s : sets->database[r])
      if (InOxfordTestRegion(s.northing, s.easting)) in_region.push_back(s.file);
    std::vector<std::string> queries;
    for (const auto& s : sets->queries[r]) queries.push_back(s.file);
    EXPECT_EQ(in_region, queries) << "run " << r;
  }
}

}  // namespace
}  // namespace hitpr::model::eval
