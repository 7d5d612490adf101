#include "model/eval/runner.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <optional>
#include <string>
#include <vector>

#include "common/npy.h"
#include "common/strings.h"
#include "model/internal/checkpoint.h"
#include "model/internal/hitpr_net.h"
#include "tests/model/synthetic_sequence.h"
#include "tests/test_support.h"

namespace hitpr::model::eval {
namespace {

using ::testing::HasSubstr;

// The tiny network with random weights (seed 1), one pass per query.
RunOptions Tiny(const std::string& data, const std::string& protocol) {
  RunOptions o;
  o.dataset = data;
  o.protocol = protocol;
  o.methods = {"hitpr"};
  o.config = "tiny";
  o.threads = 1;
  o.query_rotations = 1;
  return o;
}

// The descriptors of every frame, as `hitpr-model embed` writes them.
std::string Embed(const std::string& data, std::optional<uint64_t> yaw_seed, const std::string& out,
                  double fov_deg = 360) {
  DescriptorExtractorOptions options;
  options.config = "tiny";
  options.threads = 1;
  auto extractor = DescriptorExtractor::Create(options);
  EXPECT_TRUE(extractor.ok()) << extractor.status();
  auto ds = pointcloud::OpenDataset(pointcloud::DatasetFormat::kKittiBev, data.substr(10));
  EXPECT_TRUE(ds.ok()) << ds.status();
  auto d = EmbedDataset(**extractor, *ds, 0, yaw_seed, nullptr, 1, {}, fov_deg);
  EXPECT_TRUE(d.ok()) << d.status();
  const int dim = (*extractor)->dim();
  EXPECT_TRUE(WriteStringToFile(out, EncodeNpy(*d, static_cast<int>(d->size()) / dim, dim)).ok());
  return out;
}

// Scoring descriptors read from `embed`'s files gives what embedding them in the run gives,
// under every protocol, upright and with turned queries.
TEST(RunnerTest, DescriptorsFromFilesScoreAsEmbeddedOnes) {
  const std::string dir = testing::TempDir("runner_files");
  // Three laps: the third lap's frames have matches 100 frames back, so that there are queries
  // enough (two laps leave one) for the scores below to compare something.
  const std::string data = testing::SyntheticSequence(dir + "/seq", 3.f);
  const std::string db = Embed(data, std::nullopt, dir + "/d.npy");
  const std::string turned = Embed(data, 7, dir + "/q.npy");
  for (const char* protocol : {"kitti-revisit", "f1max"}) {
    std::vector<double> upright;  // the network is not turn-invariant: turned queries differ
    for (const bool rotate : {false, true}) {
      SCOPED_TRACE(absl::StrCat(protocol, rotate ? " turned" : ""));
      RunOptions embedded = Tiny(data, protocol);
      if (rotate) embedded.rotate_queries = 7;
      RunOptions files = embedded;
      files.descriptors = db;
      if (rotate) files.query_descriptors = turned;
      auto a = eval::Run(embedded);
      auto b = eval::Run(files);
      ASSERT_TRUE(a.ok()) << a.status();
      ASSERT_TRUE(b.ok()) << b.status();
      const auto &ra = a->methods.at(0), &rb = b->methods.at(0);
      EXPECT_THAT(rb.label, HasSubstr("d.npy"));
      ASSERT_GT(ra.retrieval.queries, 0);
      if (!rotate) {
        upright = ra.retrieval.recall_at;
        ASSERT_GT(upright.back(), 0);  // a comparison of something
      } else {
        ASSERT_NE(ra.retrieval.recall_at, upright);  // the turned rows are the ones scored
      }
      EXPECT_EQ(ra.retrieval.queries, rb.retrieval.queries);
      EXPECT_EQ(ra.retrieval.recall_at, rb.retrieval.recall_at);
      EXPECT_EQ(ra.retrieval.recall_one_percent, rb.retrieval.recall_one_percent);
      EXPECT_EQ(ra.f1.f1max, rb.f1.f1max);
      EXPECT_EQ(ra.f1.threshold, rb.f1.threshold);
    }
  }
}

// Queries seen over a forward wedge (--query-fov): the views' rows from `embed --query-fov`
// score as the views embedded in the run; they are not the whole frames' rows, and a view too
// sparse for the pipeline is a row of zeros.
TEST(RunnerTest, ForwardViewsFromFilesScoreAsEmbeddedOnes) {
  const std::string dir = testing::TempDir("runner_views");
  const std::string data = testing::SyntheticSequence(dir + "/seq", 3.f);
  const std::string db = Embed(data, std::nullopt, dir + "/d.npy");
  const std::string views = Embed(data, std::nullopt, dir + "/v.npy", 120);
  auto whole = ReadNpyFile(db, "d");
  auto wedge = ReadNpyFile(views, "v");
  ASSERT_TRUE(whole.ok() && wedge.ok());
  ASSERT_EQ(whole->values.size(), wedge->values.size());
  EXPECT_NE(whole->values, wedge->values);
  RunOptions embedded = Tiny(data, "kitti-revisit");
  embedded.query_fov_deg = 120;
  RunOptions files = embedded;
  files.descriptors = db;
  files.query_descriptors = views;
  auto a = eval::Run(embedded);
  auto b = eval::Run(files);
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_TRUE(b.ok()) << b.status();
  ASSERT_GT(a->methods.at(0).retrieval.queries, 0);
  EXPECT_EQ(a->methods.at(0).retrieval.recall_at, b->methods.at(0).retrieval.recall_at);
  // Without the views' rows, or with them but no field of view, it is refused.
  files.query_descriptors.clear();
  auto c = eval::Run(files);
  ASSERT_FALSE(c.ok());
  EXPECT_THAT(c.status().message(), HasSubstr("--query-fov DEG needs --query-descriptors"));
  files.query_descriptors = views;
  files.query_fov_deg = 360;
  c = eval::Run(files);
  ASSERT_FALSE(c.ok());
  EXPECT_THAT(c.status().message(), HasSubstr("--query-descriptors needs --rotate-queries"));
  files.query_fov_deg = 0;
  c = eval::Run(files);
  ASSERT_FALSE(c.ok());
  EXPECT_THAT(c.status().message(), HasSubstr("--query-fov = 0; expected degrees in (0, 360]"));
  // A 1-degree view keeps too few points: zeros, not a failure.
  auto sliver = ReadNpyFile(Embed(data, std::nullopt, dir + "/s.npy", 1), "s");
  ASSERT_TRUE(sliver.ok());
  ASSERT_EQ(sliver->values.size(), whole->values.size());
  for (float v : sliver->values) ASSERT_EQ(v, 0.f);
}

TEST(RunnerTest, DescriptorFilesAreCheckedAndNamed) {
  const std::string dir = testing::TempDir("runner_bad_files");
  const std::string data = testing::SyntheticSequence(dir + "/seq");
  const std::string db = Embed(data, std::nullopt, dir + "/d.npy");
  auto expect_error = [&](RunOptions o, absl::StatusCode code, const std::string& text) {
    auto r = eval::Run(o);
    ASSERT_FALSE(r.ok());
    EXPECT_EQ(r.status().code(), code) << r.status();
    EXPECT_THAT(r.status().message(), HasSubstr(text));
  };
  RunOptions o = Tiny(data, "kitti-revisit");
  o.descriptors = dir + "/missing.npy";
  expect_error(o, absl::StatusCode::kNotFound, "--descriptors: ");
  // Fewer rows than frames.
  ASSERT_TRUE(WriteStringToFile(dir + "/short.npy", EncodeNpy({1, 2, 3, 4}, 2, 2)).ok());
  o.descriptors = dir + "/short.npy";
  expect_error(o, absl::StatusCode::kInvalidArgument, "2 rows, expected at least");
  ASSERT_TRUE(WriteStringToFile(dir + "/junk.npy", "not numpy").ok());
  o.descriptors = dir + "/junk.npy";
  expect_error(o, absl::StatusCode::kInvalidArgument, "--descriptors: " + dir + "/junk.npy");
  // Turned queries need their own rows, and those rows the database's width.
  o.descriptors = db;
  o.rotate_queries = 7;
  expect_error(o, absl::StatusCode::kInvalidArgument, "needs --query-descriptors");
  auto wide = ReadNpyFile(db, "d");
  ASSERT_TRUE(wide.ok());
  std::vector<float> values(static_cast<std::size_t>(wide->rows) * (wide->cols + 1), 0.5f);
  ASSERT_TRUE(
      WriteStringToFile(dir + "/wide.npy", EncodeNpy(values, wide->rows, wide->cols + 1)).ok());
  o.query_descriptors = dir + "/wide.npy";
  expect_error(o, absl::StatusCode::kInvalidArgument, "--query-descriptors: ");
  o.rotate_queries.reset();
  expect_error(o, absl::StatusCode::kInvalidArgument, "--query-descriptors needs --rotate-queries");
  o.query_descriptors.clear();
  o.query_rotations = 8;
  expect_error(o, absl::StatusCode::kInvalidArgument, "--query-rotations must be 1");
  o.query_rotations = 1;
  o.methods = {"scancontext"};
  expect_error(o, absl::StatusCode::kInvalidArgument, "add hitpr to --methods");
  o.methods = {"hitpr"};
  o.protocol = "pnv";
  expect_error(o, absl::StatusCode::kInvalidArgument, "not for the pnv protocol");
}

// "random" is the checkpoint's network with random weights: its configuration (here a
// yaw-invariant tiny network with a polar spectrum), whether or not hitpr is evaluated too, in
// either order, and by embedding or from descriptor files.
TEST(RunnerTest, RandomIsTheCheckpointsNetwork) {
  const std::string dir = testing::TempDir("runner_random");
  const std::string data = testing::SyntheticSequence(dir + "/seq");
  auto config = ApplyOverrides(*NamedConfig("tiny"), "yaw_invariant=2,polar_rings=4");
  ASSERT_TRUE(config.ok()) << config.status();
  internal::HiTPRNet net(*config);
  const std::string checkpoint = dir + "/net.pt";
  ASSERT_TRUE(internal::SaveCheckpoint(net, checkpoint).ok());
  const std::string db = Embed(data, std::nullopt, dir + "/d.npy");
  for (const std::vector<std::string>& methods :
       {std::vector<std::string>{"random"}, {"random", "hitpr"}, {"hitpr", "random"}}) {
    for (const bool files : {false, true}) {
      if (files && methods.size() == 1) continue;  // descriptor files stand in for hitpr
      RunOptions o = Tiny(data, "kitti-revisit");
      o.methods = methods;
      o.checkpoint = checkpoint;
      if (files) o.descriptors = db;
      auto r = eval::Run(o);
      ASSERT_TRUE(r.ok()) << r.status();
      int randoms = 0;
      for (const auto& row : r->methods) {
        if (row.label.rfind("random ", 0) != 0) continue;
        ++randoms;
        EXPECT_THAT(row.label, HasSubstr("tiny+yaw_invariant=2,polar_rings=4")) << methods[0];
      }
      EXPECT_EQ(randoms, 1) << methods[0] << " " << files;
    }
  }
}

}  // namespace
}  // namespace hitpr::model::eval
