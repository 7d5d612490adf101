#include "model/eval/kitti_revisit.h"

#include <gtest/gtest.h>

namespace hitpr::model::eval {
namespace {

// A hand-made drive: frames 0..9 every 20 m along x, then frames 10..14 revisit the places of
// frames 0..4 (1 m away), so each revisit has exactly one true match. exclude = 5.
TEST(RevisitTest, HandMadeCase) {
  std::vector<std::array<double, 3>> pos;
  for (int i = 0; i < 10; ++i) pos.push_back({20.0 * i, 0, 0});
  for (int i = 0; i < 5; ++i) pos.push_back({20.0 * i + 1, 0, 0});  // revisits of 0..4
  // 1-d descriptors: revisits 10, 11, 12 look like their place; 13 looks like frame 7; 14 like 9.
  std::vector<float> d(15);
  for (int i = 0; i < 10; ++i) d[i] = static_cast<float>(i);
  d[10] = 0.1f;
  d[11] = 1.1f;
  d[12] = 2.1f;
  d[13] = 7.f;   // database 0..8; ranks 7, 6, 8, 5, 4, 3: its place (3) comes 6th
  d[14] = 8.9f;  // database 0..9; ranks 9, 8, 7, 6, 5, 4: its place (4) comes 6th
  RevisitOptions o;
  o.exclude = 5;
  o.max_n = 6;
  RevisitResult r = EvaluateRevisit(pos, d, 1, o);
  EXPECT_EQ(r.frames, 15);
  // Queries: frames 10..14 (frames 5..9 have no earlier frame within 10 m).
  EXPECT_EQ(r.queries, 5);
  EXPECT_DOUBLE_EQ(r.recall_at[0], 3.0 / 5);
  EXPECT_DOUBLE_EQ(r.recall_at[4], 3.0 / 5);
  EXPECT_DOUBLE_EQ(r.recall_at[5], 5.0 / 5);
  EXPECT_EQ(r.one_percent_n, 1);
  EXPECT_DOUBLE_EQ(r.recall_one_percent, 3.0 / 5);
}

TEST(RevisitTest, DatabaseExcludesRecentFrames) {
  // Standing still: every frame is within 10 m of every other, but only frames at least
  // `exclude` earlier count, so the first `exclude` frames are no queries.
  std::vector<std::array<double, 3>> pos(250, {0, 0, 0});
  std::vector<float> d(250, 1.f);
  RevisitResult r = EvaluateRevisit(pos, d, 1, RevisitOptions{});
  EXPECT_EQ(r.queries, 150);
  EXPECT_DOUBLE_EQ(r.recall_at[0], 1.0);
  EXPECT_EQ(r.one_percent_n, 3);  // round(250 / 100)
}

}  // namespace
}  // namespace hitpr::model::eval
