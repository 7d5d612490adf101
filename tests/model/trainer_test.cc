#include "model/train/trainer.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <map>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "common/strings.h"
#include "model/eval/runner.h"
#include "model/internal/checkpoint.h"
#include "pointcloud/bev.h"
#include "pointcloud/synthetic.h"
#include "tests/model/synthetic_sequence.h"
#include "tests/test_support.h"

namespace hitpr::model::train {
namespace {
using ::hitpr::testing::SyntheticSequence;

TrainOptions Tiny(const std::string& data, const std::string& out) {
  TrainOptions o;
  o.config = *NamedConfig("tiny");
  o.train = {data};
  o.out_dir = out;
  o.steps = 30;
  o.tuples_per_step = 1;
  o.lr = 1e-3;
  o.lr_final = 1e-3;
  o.checkpoint_every = 10;
  o.eval_every = 1000;
  o.exclude_window = 3;
  o.threads = 1;
  return o;
}

std::vector<double> LoggedLosses(const std::string& out) {
  auto text = ReadFileToString(out + "/train_log.csv");
  std::vector<double> losses;
  std::vector<std::string> lines = absl::StrSplit(*text, '\n', absl::SkipEmpty());
  for (std::size_t i = 1; i < lines.size(); ++i) {
    std::vector<std::string> v = absl::StrSplit(lines[i], ',');
    losses.push_back(std::stod(v[1]));
  }
  return losses;
}

// recall@1 (percent) of `checkpoint`'s descriptors on `data`, as `hitpr-model eval` gives it;
// `overrides`: inference-only config changes.
double EvalRecall(const std::string& data, const std::string& checkpoint,
                  const std::string& overrides = "") {
  eval::RunOptions ro;
  ro.dataset = data;  // "kitti-bev:PATH"
  ro.checkpoint = checkpoint;
  ro.device = "cpu";
  ro.methods = {"hitpr"};
  ro.threads = 1;
  ro.config_overrides = overrides;
  auto report = eval::Run(ro);
  EXPECT_TRUE(report.ok()) << report.status();
  return report.ok() ? 100 * report->methods[0].retrieval.recall_at[0] : -1;
}

// Largest absolute difference between the parameters of two checkpoints of one network.
float MaxParameterDiff(internal::LoadedCheckpoint& a, internal::LoadedCheckpoint& b) {
  auto pb = b.net->named_parameters();
  float max_diff = 0;
  for (const auto& p : a.net->named_parameters()) {
    max_diff = std::max(max_diff, (p.value() - pb[p.key()]).abs().max().item<float>());
  }
  return max_diff;
}

TEST(TrainerTest, ShortRunLowersTheLossAndResumeReproducesTheState) {
  const std::string dir = hitpr::testing::TempDir("trainer");
  const std::string data = SyntheticSequence(dir + "/seq");
  // Straight run of 30 steps.
  TrainOptions longer = Tiny(data, dir + "/long");
  longer.steps = 150;
  // The in-batch loss over 4 place pairs: every step compares 8 clouds with each other, which
  // the lazy quadruplet's 2 tuples per step are too noisy for in 150 steps (measured: no trend).
  longer.loss = "multi-similarity";
  longer.batch_pairs = 4;
  longer.config.yaw_invariant =
      YawInvariance::kAzimuth;  // yaw-invariant: turns cannot be what it fails to learn
  ASSERT_TRUE(Train(longer).ok());
  auto losses = LoggedLosses(dir + "/long");
  ASSERT_EQ(losses.size(), 15u);
  // Each logged loss is the mean of 10 steps: noisy, so compare the first and last five.
  const double first = (losses[0] + losses[1] + losses[2] + losses[3] + losses[4]) / 5;
  const double last = (losses[10] + losses[11] + losses[12] + losses[13] + losses[14]) / 5;
  // Seeded; measured 0.4435 -> 0.3482 on Debian 12's LibTorch 1.13.1+dfsg-4.
  EXPECT_LT(last, 0.9 * first) << "loss did not go down";
  TrainOptions straight = Tiny(data, dir + "/a");
  ASSERT_TRUE(Train(straight).ok());
  // The same run interrupted after 10 steps and resumed.
  TrainOptions part = Tiny(data, dir + "/b");
  part.steps = 10;
  ASSERT_TRUE(Train(part).ok());
  TrainOptions rest = Tiny(data, dir + "/b");
  rest.resume = true;
  ASSERT_TRUE(Train(rest).ok());
  auto a = internal::LoadCheckpoint(dir + "/a/last.pt");
  auto b = internal::LoadCheckpoint(dir + "/b/last.pt");
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->extra.at("step"), "30");
  EXPECT_EQ(b->extra.at("step"), "30");
  EXPECT_LT(MaxParameterDiff(*a, *b), 1e-5) << "resumed weights differ from the straight run";
}

// --stop-at ends a run early with the learning-rate schedule of its --steps: resumed to the
// end it reproduces the straight run, which a run of fewer --steps resumed does not (its
// schedule decayed faster).
TEST(TrainerTest, StopAtEndsTheRunWithTheScheduleOfItsSteps) {
  const std::string dir = hitpr::testing::TempDir("trainer_stop_at");
  const std::string data = SyntheticSequence(dir + "/seq");
  auto options = [&](const std::string& name) {
    TrainOptions o = Tiny(data, dir + "/" + name);
    o.lr = 1e-3;
    o.lr_final = 1e-4;
    o.steps = 24;
    return o;
  };
  ASSERT_TRUE(Train(options("straight")).ok());
  TrainOptions stopped = options("stopped");
  stopped.stop_at = 12;
  ASSERT_TRUE(Train(stopped).ok());
  auto at_stop = internal::LoadCheckpoint(dir + "/stopped/last.pt");
  ASSERT_TRUE(at_stop.ok());
  EXPECT_EQ(at_stop->extra.at("step"), "12");
  TrainOptions shorter = options("shorter");
  shorter.steps = 12;
  ASSERT_TRUE(Train(shorter).ok());
  for (const std::string name : {"stopped", "shorter"}) {
    TrainOptions rest = options(name);
    rest.resume = true;
    ASSERT_TRUE(Train(rest).ok()) << name;
  }
  auto straight = internal::LoadCheckpoint(dir + "/straight/last.pt");
  auto resumed = internal::LoadCheckpoint(dir + "/stopped/last.pt");
  auto other = internal::LoadCheckpoint(dir + "/shorter/last.pt");
  ASSERT_TRUE(straight.ok() && resumed.ok() && other.ok());
  EXPECT_EQ(resumed->extra.at("step"), "24");
  EXPECT_LT(MaxParameterDiff(*straight, *resumed), 1e-5);
  EXPECT_GT(MaxParameterDiff(*straight, *other), 1e-4);
}

// --keep-every keeps the weights at those steps; averaging them gives the element-wise mean of
// every parameter and batch-norm statistic, a file averaged with itself is itself (the same
// version hash), and a checkpoint of another configuration is refused by name.
TEST(TrainerTest, KeptCheckpointsAverageToTheirElementWiseMean) {
  const std::string dir = hitpr::testing::TempDir("trainer_keep");
  const std::string data = SyntheticSequence(dir + "/seq");
  TrainOptions o = Tiny(data, dir + "/run");
  o.steps = 20;
  o.keep_every = 5;
  ASSERT_TRUE(Train(o).ok());
  std::vector<std::string> kept;
  for (int step : {5, 10, 15, 20}) {
    kept.push_back(absl::StrFormat("%s/run/step-%06d.pt", dir, step));
    auto c = internal::LoadCheckpoint(kept.back());
    ASSERT_TRUE(c.ok()) << c.status();
    EXPECT_EQ(c->extra.at("step"), std::to_string(step));
  }
  EXPECT_FALSE(std::filesystem::exists(dir + "/run/step-000004.pt"));
  auto last = internal::LoadCheckpoint(dir + "/run/last.pt");
  auto at20 = internal::LoadCheckpoint(kept[3]);
  ASSERT_TRUE(last.ok() && at20.ok());
  EXPECT_EQ(last->version, at20->version);

  const std::vector<std::string> late = {kept[1], kept[2], kept[3]};
  auto mean = internal::AverageCheckpoints(late);
  ASSERT_TRUE(mean.ok()) << mean.status();
  EXPECT_EQ(mean->extra.at("averaged_from"), absl::StrJoin(late, ","));
  std::vector<std::map<std::string, torch::Tensor>> parts;
  for (const auto& path : late) {
    auto loaded = internal::LoadCheckpoint(path);
    ASSERT_TRUE(loaded.ok()) << loaded.status();
    parts.push_back(internal::NamedState(loaded->net));
  }
  int checked = 0, batch_norm = 0;
  for (const auto& [name, value] : internal::NamedState(mean->net)) {
    const torch::Tensor a = parts[0].at(name), b = parts[1].at(name), c = parts[2].at(name);
    if (!value.is_floating_point()) {
      EXPECT_TRUE(torch::equal(value, c)) << name;
      continue;
    }
    // The mean taken in double and rounded to float once, to the bit.
    const torch::Tensor want =
        ((a.to(torch::kFloat64) + b.to(torch::kFloat64) + c.to(torch::kFloat64)) / 3)
            .to(torch::kFloat32);
    EXPECT_TRUE(torch::equal(value, want)) << name;
    if (name.find("running_mean") != std::string::npos) ++batch_norm;
    // The checkpoints really differ, so the mean is not one of them.
    if (!torch::equal(a, c)) ++checked;
  }
  EXPECT_GT(checked, 10);
  EXPECT_GT(batch_norm, 0) << "no batch-norm statistics averaged";

  auto self = internal::AverageCheckpoints({kept[3], kept[3]});
  ASSERT_TRUE(self.ok());
  EXPECT_EQ(self->version, at20->version);

  TrainOptions other = Tiny(data, dir + "/other");
  other.steps = 5;
  other.keep_every = 5;
  other.config.yaw_invariant = YawInvariance::kIsotropic;
  ASSERT_TRUE(Train(other).ok());
  auto mixed = internal::AverageCheckpoints({kept[3], dir + "/other/step-000005.pt"});
  EXPECT_EQ(mixed.status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_THAT(std::string(mixed.status().message()), ::testing::HasSubstr("other/step-000005.pt"));
  EXPECT_EQ(internal::AverageCheckpoints({}).status().code(), absl::StatusCode::kInvalidArgument);
}

// A resume state that cannot be read is refused with the field named, never restarted at 0.
TEST(TrainerTest, ADamagedResumeStateIsRefused) {
  const std::string dir = hitpr::testing::TempDir("trainer_damaged");
  const std::string data = SyntheticSequence(dir + "/seq");
  TrainOptions part = Tiny(data, dir + "/run");
  part.steps = 10;
  ASSERT_TRUE(Train(part).ok());
  auto saved = internal::LoadCheckpoint(dir + "/run/last.pt");
  ASSERT_TRUE(saved.ok()) << saved.status();
  ASSERT_TRUE(internal::SaveCheckpoint(saved->net, dir + "/run/last.pt",
                                       {{"step", "ten"}, {"best_r1", "0"}, {"best_r1p", "0"}})
                  .ok());
  TrainOptions rest = Tiny(data, dir + "/run");
  rest.resume = true;
  const absl::Status s = Train(rest);
  EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << s;
  EXPECT_THAT(std::string(s.message()), ::testing::HasSubstr("'step' is 'ten'"));
  auto after = internal::LoadCheckpoint(dir + "/run/last.pt");
  ASSERT_TRUE(after.ok());
  EXPECT_EQ(after->extra.at("step"), "ten") << "the refused run overwrote the checkpoint";
}

TEST(TrainerTest, HardNegativeMiningRuns) {
  const std::string dir = hitpr::testing::TempDir("trainer_hard");
  const std::string data = SyntheticSequence(dir + "/seq");
  TrainOptions o = Tiny(data, dir + "/out");
  o.steps = 40;
  o.hard_every = 10;
  o.hard_pool = 20;
  ASSERT_TRUE(Train(o).ok());
  auto losses = LoggedLosses(dir + "/out");
  ASSERT_EQ(losses.size(), 4u);
  for (double l : losses) EXPECT_TRUE(std::isfinite(l));
  // Mining changes what is trained on: the same seeded run without it ends elsewhere (and
  // training is deterministic, so the difference is the mining's).
  TrainOptions plain = Tiny(data, dir + "/plain");
  plain.steps = 40;
  ASSERT_TRUE(Train(plain).ok());
  TrainOptions plain2 = Tiny(data, dir + "/plain2");
  plain2.steps = 40;
  ASSERT_TRUE(Train(plain2).ok());
  {
    auto mined = internal::LoadCheckpoint(dir + "/out/last.pt");
    auto a = internal::LoadCheckpoint(dir + "/plain/last.pt");
    auto b = internal::LoadCheckpoint(dir + "/plain2/last.pt");
    ASSERT_TRUE(mined.ok() && a.ok() && b.ok());
    EXPECT_EQ(MaxParameterDiff(*a, *b), 0) << "training is not deterministic";
    EXPECT_GT(MaxParameterDiff(*mined, *a), 1e-6) << "hard-negative mining changed nothing";
  }
  // Resume across a refresh point works (the cache is rebuilt from the restored weights).
  o.steps = 50;
  o.resume = true;
  ASSERT_TRUE(Train(o).ok());
  EXPECT_EQ(LoggedLosses(dir + "/out").size(), 5u);
}

// --init starts from another checkpoint's weights: with a vanishing learning rate the
// trained parameters stay those of the initial checkpoint; dropout (which recomputes cells)
// and a narrow yaw range run; a checkpoint of another network is refused.
TEST(TrainerTest, InitFromCheckpointAndAugmentations) {
  const std::string dir = hitpr::testing::TempDir("trainer_init");
  const std::string data = SyntheticSequence(dir + "/seq");
  TrainOptions first = Tiny(data, dir + "/first");
  first.steps = 10;
  ASSERT_TRUE(Train(first).ok());
  TrainOptions o = Tiny(data, dir + "/tuned");
  o.steps = 3;
  o.lr = o.lr_final = 1e-12;
  o.init = dir + "/first/last.pt";
  o.dropout = 0.5;
  o.yaw_max_deg = 10;
  o.config.query_rotations = 4;
  ASSERT_TRUE(Train(o).ok());
  auto a = internal::LoadCheckpoint(dir + "/first/last.pt");
  auto b = internal::LoadCheckpoint(dir + "/tuned/last.pt");
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(b->config.query_rotations, 4);
  EXPECT_LT(MaxParameterDiff(*a, *b), 1e-8) << "initial weights were not copied";
  for (double l : LoggedLosses(dir + "/tuned")) EXPECT_TRUE(std::isfinite(l));
  // Each augmentation changes what is trained on (training is deterministic: the same run
  // twice gives the same weights, as the mining test checks).
  auto weights_after = [&](const std::string& name, double dropout, bool yaw, double jitter) {
    TrainOptions t = Tiny(data, dir + "/" + name);
    t.steps = 3;
    t.dropout = dropout;
    t.yaw_augment = yaw;
    t.yaw_max_deg = 90;
    t.jitter = jitter;
    EXPECT_TRUE(Train(t).ok());
    return *internal::LoadCheckpoint(dir + "/" + name + "/last.pt");
  };
  auto none = weights_after("none", 0, false, 0);
  auto none2 = weights_after("none2", 0, false, 0);
  auto dropped = weights_after("dropout", 0.5, false, 0);
  auto turned = weights_after("yaw", 0, true, 0);
  auto jittered = weights_after("jitter", 0, false, 0.01);
  EXPECT_EQ(MaxParameterDiff(none2, none), 0) << "training is not deterministic";
  EXPECT_GT(MaxParameterDiff(dropped, none), 1e-6) << "point dropout did nothing";
  EXPECT_GT(MaxParameterDiff(turned, none), 1e-6) << "yaw augmentation did nothing";
  EXPECT_GT(MaxParameterDiff(jittered, none), 1e-6) << "jitter did nothing";
  TrainOptions other = Tiny(data, dir + "/other");
  other.config = *ApplyOverrides(*NamedConfig("tiny"), "d_global=32");
  other.init = dir + "/first/last.pt";
  EXPECT_EQ(Train(other).code(), absl::StatusCode::kInvalidArgument);
  // A CUDA device that is not there is an error, never a silent CPU fallback.
  TrainOptions gpu = Tiny(data, dir + "/gpu");
  gpu.device = "cuda:7";
  const auto code = Train(gpu).code();
  EXPECT_TRUE(code == absl::StatusCode::kFailedPrecondition ||
              code == absl::StatusCode::kInvalidArgument)
      << code;
}

// In-batch losses train (finite, falling loss with mining on); the sequence cache gives
// bit-identical training to preprocessing, and a corrupted cache file is detected and replaced.
TEST(TrainerTest, InBatchLossesAndTheSequenceCache) {
  const std::string dir = hitpr::testing::TempDir("trainer_inbatch");
  const std::string data = SyntheticSequence(dir + "/seq");
  TrainOptions ms = Tiny(data, dir + "/ms");
  ms.loss = "multi-similarity";
  ms.batch_pairs = 4;
  ms.steps = 60;
  ms.hard_every = 20;
  ms.hard_pool = 20;
  ms.cache_dir = dir + "/cache";
  ASSERT_TRUE(Train(ms).ok());
  auto losses = LoggedLosses(dir + "/ms");
  ASSERT_EQ(losses.size(), 6u);
  for (double l : losses) EXPECT_TRUE(std::isfinite(l) && l >= 0);
  std::vector<std::string> files;
  for (const auto& e : std::filesystem::directory_iterator(dir + "/cache"))
    files.push_back(e.path().string());
  ASSERT_EQ(files.size(), 1u) << "one cache file per dataset";
  // The same 10 steps without the cache, with it, and with a corrupted one.
  auto run = [&](const std::string& name, const std::string& cache) {
    TrainOptions o = Tiny(data, dir + "/" + name);
    o.loss = "batch-hard";
    o.batch_pairs = 3;
    o.steps = 10;
    o.cache_dir = cache;
    EXPECT_TRUE(Train(o).ok());
    return internal::LoadCheckpoint(dir + "/" + name + "/last.pt");
  };
  auto plain = run("plain", "");
  auto cached = run("cached", dir + "/cache");
  ASSERT_TRUE(plain.ok() && cached.ok());
  EXPECT_EQ(MaxParameterDiff(*plain, *cached), 0.f) << "training from the cache differs";
  const auto size = std::filesystem::file_size(files[0]);
  {
    std::fstream f(files[0], std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(static_cast<std::streamoff>(size / 2));
    char c = 0;
    f.read(&c, 1);
    f.seekp(static_cast<std::streamoff>(size / 2));
    c = static_cast<char>(c ^ 0x01);  // one bit in the middle of the payload
    f.write(&c, 1);
  }
  auto corrupt = run("corrupt", dir + "/cache");
  ASSERT_TRUE(corrupt.ok());
  EXPECT_EQ(MaxParameterDiff(*plain, *corrupt), 0.f) << "a corrupted cache was used";
  // ... and was rewritten whole.
  auto again = run("again", dir + "/cache");
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(MaxParameterDiff(*plain, *again), 0.f);
  EXPECT_EQ(std::filesystem::file_size(files[0]), size);
}

// With the polar spectrum in the configuration, the loss, the mining and the validation see
// the descriptor as the extractor makes it: the run differs from the same run without it, its
// checkpoints keep the spectrum's fields, and its logged validation is the fused descriptor's,
// the figure `eval` gives for its last checkpoint.
TEST(TrainerTest, ThePolarSpectrumTrainsBesideTheNetwork) {
  const std::string dir = hitpr::testing::TempDir("trainer_polar");
  const std::string data = SyntheticSequence(dir + "/seq", 3);  // revisits to validate on
  auto run = [&](const std::string& name, int rings) {
    TrainOptions o = Tiny(data, dir + "/" + name);
    o.config.yaw_invariant = YawInvariance::kIsotropic;
    o.config.polar.rings = rings;
    o.config.polar.orders = 3;
    o.config.polar.weight = 2.0;
    o.loss = "multi-similarity";
    o.batch_pairs = 4;
    o.steps = 4;  // nearly random weights: the spectrum's share shows
    o.hard_every = 2;
    o.hard_pool = 20;
    o.val = data;
    o.eval_every = 10;
    EXPECT_TRUE(Train(o).ok()) << name;
    return internal::LoadCheckpoint(dir + "/" + name + "/last.pt");
  };
  auto plain = run("plain", 0);
  auto polar = run("polar", 4);
  ASSERT_TRUE(plain.ok() && polar.ok());
  EXPECT_EQ(polar->config.polar.rings, 4);
  EXPECT_EQ(polar->config.descriptor_dim(), polar->config.d_global + 16);
  EXPECT_GT(MaxParameterDiff(*plain, *polar), 0.f) << "the loss did not see the spectrum";
  auto log = ReadFileToString(dir + "/polar/train_log.csv");
  ASSERT_TRUE(log.ok());
  std::vector<std::string> lines = absl::StrSplit(*log, '\n', absl::SkipEmpty());
  std::vector<std::string> last = absl::StrSplit(lines.back(), ',');
  ASSERT_EQ(last.size(), 6u) << lines.back();
  const double logged = std::stod(last[4]);
  // The same figure from the extractor's descriptors of the last checkpoint.
  EXPECT_NEAR(EvalRecall(data, dir + "/polar/last.pt"), logged, 1e-3);  // CSV rounding
  // ... and not the network's alone (which the check would otherwise not tell apart).
  const double alone = EvalRecall(data, dir + "/polar/last.pt", "polar_rings=0");
  EXPECT_GE(alone, 0);
  EXPECT_NE(alone, logged);
}

// --vlad-init: a new run fits its NetVLAD centres before the first step and logs their
// validation as step 0, the figure `eval` gives for those weights; the centres differ from the
// random ones of the same run without it; a resumed run does not fit them again.
TEST(TrainerTest, VladInitFitsTheCentresAndValidatesThemAsStepZero) {
  const std::string dir = hitpr::testing::TempDir("trainer_vlad_init");
  const std::string data = SyntheticSequence(dir + "/seq", 3);
  auto options = [&](const std::string& name, int init) {
    TrainOptions o = Tiny(data, dir + "/" + name);
    o.config = *ApplyOverrides(o.config,
                               "yaw_invariant=2,local_input=2,local_rings=3,"
                               "local_orders=2,pool=netvlad");
    o.loss = "multi-similarity";
    o.batch_pairs = 4;
    o.steps = 2;
    o.checkpoint_every = 1;
    o.val = data;
    o.eval_every = 100;
    o.vlad_init = init;
    return o;
  };
  ASSERT_TRUE(Train(options("fitted", 12)).ok());
  ASSERT_TRUE(Train(options("random", 0)).ok());
  auto log = ReadFileToString(dir + "/fitted/train_log.csv");
  ASSERT_TRUE(log.ok());
  std::vector<std::string> lines = absl::StrSplit(*log, '\n', absl::SkipEmpty());
  ASSERT_GE(lines.size(), 2u);
  std::vector<std::string> first = absl::StrSplit(lines[1], ',');
  ASSERT_EQ(first.size(), 6u) << lines[1];
  EXPECT_EQ(first[0], "0");
  const double logged = std::stod(first[4]);
  // best.pt holds the weights of the best validation: step 0's unless a step beat it.
  auto best = internal::LoadCheckpoint(dir + "/fitted/best.pt");
  ASSERT_TRUE(best.ok()) << best.status();
  if (best->extra["step"] == "0") {
    EXPECT_NEAR(EvalRecall(data, dir + "/fitted/best.pt"), logged, 1e-3);
  }
  auto fitted = internal::LoadCheckpoint(dir + "/fitted/last.pt");
  auto random = internal::LoadCheckpoint(dir + "/random/last.pt");
  ASSERT_TRUE(fitted.ok() && random.ok());
  EXPECT_GT((fitted->net->vlad_centres - random->net->vlad_centres).abs().max().item<float>(),
            0.1f);
  // A resume goes on from the checkpoint: no second fit, no second step-0 row.
  TrainOptions more = options("fitted", 12);
  more.steps = 3;
  more.resume = true;
  std::vector<std::string> notes;
  more.on_event = [&](const TrainEvent& e) { notes.push_back(e.text); };
  ASSERT_TRUE(Train(more).ok());
  for (const auto& n : notes) EXPECT_THAT(n, ::testing::Not(::testing::HasSubstr("k-means")));
  log = ReadFileToString(dir + "/fitted/train_log.csv");
  ASSERT_TRUE(log.ok());
  EXPECT_EQ(std::count(log->begin(), log->end(), '\n'), static_cast<long>(lines.size()) + 1);
  // Without a NetVLAD pooling it is refused before any work.
  TrainOptions bad = options("bad", 12);
  bad.config.pool = Pooling::kMax;
  EXPECT_EQ(Train(bad).code(), absl::StatusCode::kInvalidArgument);
}

// --freeze keeps the parameters it names at their values while the rest train; a prefix that
// names no parameter, or one that leaves nothing to train, is refused by name.
TEST(TrainerTest, FrozenParametersKeepTheirValues) {
  const std::string dir = hitpr::testing::TempDir("trainer_freeze");
  const std::string data = SyntheticSequence(dir + "/seq");
  TrainOptions start = Tiny(data, dir + "/start");
  start.steps = 1;
  ASSERT_TRUE(Train(start).ok());
  TrainOptions frozen = Tiny(data, dir + "/frozen");
  frozen.steps = 5;
  frozen.init = dir + "/start/last.pt";
  frozen.freeze = {"embed1."};
  ASSERT_TRUE(Train(frozen).ok());
  auto before = internal::LoadCheckpoint(dir + "/start/last.pt");
  auto after = internal::LoadCheckpoint(dir + "/frozen/last.pt");
  ASSERT_TRUE(before.ok() && after.ok());
  auto was = before->net->named_parameters();
  int kept = 0, moved = 0;
  for (const auto& p : after->net->named_parameters()) {
    const float diff = (p.value() - was[p.key()]).abs().max().item<float>();
    if (absl::StartsWith(p.key(), "embed1.")) {
      EXPECT_EQ(diff, 0.0f) << p.key();
      ++kept;
    } else {
      moved += diff > 1e-6f;
    }
  }
  EXPECT_GE(kept, 2);   // embed1's linear weight and bias (and its norm's)
  EXPECT_GE(moved, 4);  // the rest trained
  TrainOptions bad = frozen;
  bad.out_dir = dir + "/bad";
  bad.freeze = {"embed1.", "no_such_layer"};
  const absl::Status unknown = Train(bad);
  EXPECT_EQ(unknown.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(unknown.message()), ::testing::HasSubstr("no_such_layer"));
  bad.freeze = {""};  // every parameter
  const absl::Status all = Train(bad);
  EXPECT_EQ(all.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(all.message()), ::testing::HasSubstr("no parameter to train"));
}

TEST(TrainerTest, BadOptionsAreErrors) {
  TrainOptions o;
  o.config = *NamedConfig("tiny");
  EXPECT_FALSE(Train(o).ok());  // no dataset
  o.train = {"kitti-bev:/nonexistent"};
  o.out_dir = hitpr::testing::TempDir("trainer_bad");
  EXPECT_EQ(Train(o).code(), absl::StatusCode::kNotFound);
  TrainOptions bad = o;
  bad.loss = "contrastive";
  EXPECT_EQ(Train(bad).code(), absl::StatusCode::kInvalidArgument);
  bad = o;
  bad.loss = "batch-hard";
  bad.batch_pairs = 1;
  EXPECT_EQ(Train(bad).code(), absl::StatusCode::kInvalidArgument);
  bad.batch_pairs = 8;
  bad.margin = 0;
  EXPECT_EQ(Train(bad).code(), absl::StatusCode::kInvalidArgument);
  // Jitter with local spectra as the input (it would move points out of their columns).
  bad = o;
  bad.config = *ApplyOverrides(o.config, "yaw_invariant=2,local_input=1,local_rings=3");
  bad.jitter = 0.005;
  const absl::Status jittered = Train(bad);
  EXPECT_EQ(jittered.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(jittered.message()), ::testing::HasSubstr("--jitter"));
  bad.jitter = 0;
  EXPECT_EQ(Train(bad).code(), absl::StatusCode::kNotFound);  // only the missing data now
}

}  // namespace
}  // namespace hitpr::model::train
