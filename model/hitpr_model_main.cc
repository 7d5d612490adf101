// hitpr-model: model tools. Builds with LibTorch + CMake alone (no CLI11 on GPU machines),
// hence the small hand-written argument parser.
//   hitpr-model info  --config C
//   hitpr-model bench --config C [--device D] [--batch 1,4,16] [--repeats 5] [--threads T]
//                     [--precision fp32|bf16|fp16] [--json]

#include <torch/cuda.h>
#include <torch/torch.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "common/npy.h"
#include "common/runtime.h"
#include "common/status.h"
#include "common/strings.h"
#include "model/bench_runner.h"
#include "model/config.h"
#include "model/descriptor_extractor.h"
#include "model/eval/kitti_revisit.h"
#include "model/eval/plot.h"
#include "model/eval/pnv_protocol.h"
#include "model/eval/runner.h"
#include "model/eval/scan_context.h"
#include "model/internal/checkpoint.h"
#include "model/internal/hitpr_net.h"
#include "model/local_spectra.h"
#include "model/polar_spectrum.h"
#include "model/train/trainer.h"
#include "pointcloud/dataset.h"
#include "pointcloud/preprocess.h"

namespace hitpr::model {
namespace {

// --checkpoint's default: $HITPR_MODEL when it names a file (as for hitpr-server, where
// 'default' and 'random' are keywords), else the shipped checkpoint.
std::string DefaultCheckpoint() {
  if (const char* env = std::getenv("HITPR_MODEL");
      env && *env && std::string(env) != "default" && std::string(env) != "random") {
    return env;
  }
  return DefaultCheckpointPath();
}

// The options a command takes: the one list that both parses its arguments and refuses any
// other (Commands(), below), so that a flag cannot be documented and read but refused.
struct CommandSpec {
  std::string name;
  std::vector<std::string> options;   // --key VALUE (or --key=VALUE)
  std::vector<std::string> switches;  // --flag, without a value
};

struct Args {
  std::string command;
  std::map<std::string, std::string> values;
  std::vector<std::string> flags;
  const CommandSpec* spec = nullptr;  // what the command declared; every read must be in it

  // A read of an option the command does not declare is a bug of this file: it throws, so
  // that it fails the command's tests instead of ignoring what a user typed.
  void Declared(const std::string& key, bool is_switch) const {
    if (spec == nullptr) return;
    const auto& list = is_switch ? spec->switches : spec->options;
    if (std::find(list.begin(), list.end(), key) == list.end()) {
      throw std::logic_error(absl::StrCat("command '", spec->name, "' reads ",
                                          is_switch ? "switch " : "option ", key,
                                          " without declaring it"));
    }
  }
  bool Has(const std::string& flag) const {
    Declared(flag, /*is_switch=*/true);
    return std::find(flags.begin(), flags.end(), flag) != flags.end();
  }
  bool Given(const std::string& key) const {
    Declared(key, /*is_switch=*/false);
    return values.count(key) > 0;
  }
  std::string Get(const std::string& key, const std::string& def) const {
    Declared(key, /*is_switch=*/false);
    auto it = values.find(key);
    return it == values.end() ? def : it->second;
  }
  // --key as an integer in [lo, hi] (`def` when absent); anything else is an error naming the
  // flag, the value given and what was expected (never a silent 0).
  template <typename T>
  bool Int(const std::string& key, T def, T lo, T hi, T* out, std::string* error) const {
    Declared(key, /*is_switch=*/false);
    *out = def;
    auto it = values.find(key);
    if (it == values.end()) return true;
    if (!absl::SimpleAtoi(it->second, out) || *out < lo || *out > hi) {
      *error = absl::StrCat("--", key, " = '", it->second, "'; expected an integer in [", lo, ", ",
                            hi, "]");
      return false;
    }
    return true;
  }
  // --key as a finite number in [lo, hi], likewise.
  bool Real(const std::string& key, double def, double lo, double hi, double* out,
            std::string* error) const {
    Declared(key, /*is_switch=*/false);
    *out = def;
    auto it = values.find(key);
    if (it == values.end()) return true;
    if (!absl::SimpleAtod(it->second, out) || !std::isfinite(*out) || *out < lo || *out > hi) {
      *error = absl::StrCat("--", key, " = '", it->second, "'; expected a number in [", lo, ", ",
                            hi, "]");
      return false;
    }
    return true;
  }
};

constexpr const char* kUsage =
    "usage: hitpr-model <command> [options]\n"
    "  (--set key=value,... overrides configuration fields; with a checkpoint, only those no\n"
    "  weight depends on: query_rotations, polar_* and local_*. Every command takes --help,\n"
    "  and --check-args, which prints the arguments as the command reads them and runs\n"
    "  nothing; any option a command does not list is refused)\n"
    "  info  --config C [--set S]       parameters and GFLOP per cloud of a configuration\n"
    "  bench --config C [--set S] [--device auto|cpu|cuda:N] [--batch 1,4,16] [--repeats 5]\n"
    "        [--threads T] [--precision fp32|bf16|fp16] [--json]\n"
    "                                   throughput and a per-stage time split\n"
    "  eval  --dataset kitti-bev:PATH|kitti:PATH|pnv:BENCHMARK_ROOT [--methods "
    "hitpr,random,scancontext]\n"
    "        [--method M]   (the same as --methods)\n"
    "        [--checkpoint FILE] [--config C [--set S]] [--seed S] [--plot FILE.png]\n"
    "        [--protocol kitti-revisit|bevplace|f1max|pnv] [--db-frames N] [--pr-plot FILE.png]\n"
    "        [--threads T] [--limit N] [--rotate-queries SEED] [--device D]\n"
    "        [--query-rotations N] [--query-fov DEG]   (default checkpoint: the shipped model;\n"
    "        --config C alone: C with random weights)\n"
    "        [--csv FILE] [--descriptors D.npy [--query-descriptors Q.npy]] [--reverse-only]\n"
    "                                   embeds every frame and reports recall@1 / @1%\n"
    "                                   (hitpr's rows read from D.npy, an `embed` output, when\n"
    "                                   given; turned queries: Q.npy from `embed --rotate-queries\n"
    "                                   SEED` with this --rotate-queries SEED, views: from `embed\n"
    "                                   --query-fov DEG` with this --query-fov DEG)\n"
    "  embed --dataset kitti-bev:PATH[#FIRST-LAST]|kitti:PATH [--checkpoint C] [--threads T]\n"
    "        [--limit N] [--rotate-queries SEED] [--query-fov DEG] [--config C] [--set S]\n"
    "        [--device D] [--place-views N [--place-view-fov DEG]] --out FILE.npy\n"
    "                                   (--config C alone: C with random weights)\n"
    "                                   descriptors of every frame as float32 [N, D] (every\n"
    "                                   frame turned by a random yaw with --rotate-queries;\n"
    "                                   only its points within +-DEG/2 of forward with\n"
    "                                   --query-fov, as a forward-looking sensor sees it;\n"
    "                                   N rows per frame with --place-views N: the place views\n"
    "                                   a map with that setting keeps, DEG (90) wide)\n"
    "  average --checkpoints A.pt,B.pt,... --out FILE.pt\n"
    "                                   the mean of one configuration's weights (a run's late\n"
    "                                   step-NNNNNN.pt files)\n"
    "  derive --checkpoint A.pt --set polar_rings=8,... --out FILE.pt\n"
    "         [--codebook-from kitti-bev:PATH[,kitti-bev:PATH]] [--codebook-frames 600]\n"
    "         [--codebook-features 50000] [--codebook-restarts 4] [--seed 1]\n"
    "                                   the same weights with other inference-only fields (the\n"
    "                                   polar spectrum polar_rings / polar_orders /\n"
    "                                   polar_weight_pct, the local spectra local_words /\n"
    "                                   local_rings / local_orders / local_radius_pct /\n"
    "                                   local_weight_pct / local_beta, query_rotations);\n"
    "                                   --codebook-from fits the local spectra's k-means\n"
    "                                   codebook on those frames (needed when local_words\n"
    "                                   is set or changed)\n"
    "  plot-log --log train_log.csv --out FILE.png\n"
    "                                   the validation curve of a training run\n"
    "  train --train kitti-bev:PATH[,kitti-bev:PATH] [--val kitti-bev:PATH] --out DIR\n"
    "        [--config C] [--set S] [--steps 10000] [--tuples-per-step 2] [--lr 5e-5]\n"
    "        [--lr-final 1e-5] [--loss quadruplet|multi-similarity|batch-hard] [--batch-pairs 8]\n"
    "        [--margin 0.2] [--keep-every 0] [--limit N]\n"
    "        [--checkpoint-every 200] [--eval-every 1000] [--exclude-window 50] [--jitter 0]\n"
    "        [--negative-radius 50]   (metres; positives are within 10 m)\n"
    "        [--no-yaw] [--yaw-max 180] [--dropout 0] [--hard-every 0] [--hard-pool 2000]\n"
    "        [--init CKPT] [--query-rotations 1] [--seed 1] [--threads T] [--device "
    "auto|cpu|cuda:N]\n"
    "        [--cache-dir DIR] [--resume] [--val-queries-from F] [--vlad-init CLOUDS] [--stop-at "
    "S]\n"
    "        [--freeze PREFIXES]\n"
    "        (datasets take a frame range, kitti-bev:PATH#FIRST-LAST; --val-queries-from F\n"
    "        validates only the queries from the validation dataset's F-th frame on;\n"
    "        --vlad-init N fits a NetVLAD (or rvlad) pooling's centres by k-means on N training "
    "clouds\n"
    "        and validates them as step 0; --stop-at S ends the run after step S, with the\n"
    "        learning-rate schedule of --steps; --freeze P1,P2 keeps the parameters whose names\n"
    "        start with those prefixes at their values, e.g. rvlad_words,rvlad_log_beta)\n"
    "        (an epoch = queries / (tuples-per-step or batch-pairs) steps; its end checkpoints "
    "and\n"
    "        validates; --cache-dir keeps the preprocessed frames for the next run)\n"
    "configurations: paper, paper-s8, lite, tiny\n"
    "exit status: 0 done; 2 the arguments, or an input they name, are invalid or missing; 1 the\n"
    "work failed (unreadable or damaged data, a full disk)\n";

// The one mapping of a Status to an exit code: 0 for OK; 2 when the command line, or an input
// it names, is invalid (InvalidArgument, NotFound, FailedPrecondition: fix the arguments); 1
// when the work itself failed (unreadable or damaged data, a full disk, a bug).
int ExitCode(const absl::Status& s) {
  switch (s.code()) {
    case absl::StatusCode::kOk:
      return 0;
    case absl::StatusCode::kInvalidArgument:
    case absl::StatusCode::kNotFound:
    case absl::StatusCode::kFailedPrecondition:
      return 2;
    default:
      return 1;
  }
}

// Prints "hitpr-model: [what: ]message" and returns the status's exit code.
int Fail(const absl::Status& s, const char* what = nullptr) {
  std::cerr << "hitpr-model: " << (what ? absl::StrCat(what, ": ") : std::string()) << s.message()
            << "\n";
  return ExitCode(s);
}

// An error in the arguments: the message, then the usage.
int Usage(const std::string& error) {
  if (!error.empty()) std::cerr << "hitpr-model: " << error << "\n";
  std::cerr << kUsage;
  return ExitCode(absl::InvalidArgumentError(error));
}

// Parses argv[2..] against `spec`: a declared switch, or a declared option with its value;
// anything else is an error naming it.
bool ParseArgs(int argc, char** argv, const CommandSpec& spec, Args* args, std::string* error) {
  args->spec = &spec;
  for (int i = 2; i < argc; ++i) {
    const std::string a = argv[i];
    if (a.rfind("--", 0) != 0) {
      *error = "unexpected argument '" + a + "'";
      return false;
    }
    if (a == "--help" || a == "--check-args" ||
        std::find(spec.switches.begin(), spec.switches.end(), a) != spec.switches.end()) {
      args->flags.push_back(a);
      continue;
    }
    const auto eq = a.find('=');
    const std::string key = eq == std::string::npos ? a.substr(2) : a.substr(2, eq - 2);
    if (std::find(spec.options.begin(), spec.options.end(), key) == spec.options.end()) {
      *error = "'" + spec.name + "' takes no option --" + key;
      return false;
    }
    if (eq != std::string::npos) {
      args->values[key] = a.substr(eq + 1);
    } else if (i + 1 < argc) {
      args->values[key] = argv[++i];
    } else {
      *error = "option " + a + " needs a value";
      return false;
    }
  }
  return true;
}

absl::StatusOr<HiTPRConfig> ConfigFromArgs(const Args& args) {
  auto config = NamedConfig(args.Get("config", "paper"));
  if (!config.ok()) return config.status();
  return ApplyOverrides(*config, args.Get("set", ""));
}

int Info(const Args& args) {
  auto config = ConfigFromArgs(args);
  if (!config.ok()) return Usage(std::string(config.status().message()));
  torch::manual_seed(1);
  internal::HiTPRNet net(*config);
  int64_t params = 0;
  for (const auto& p : net->parameters()) params += p.numel();
  const FlopCount f = CountFlops(*config);
  std::printf("config: %s\n%s\n", config->name.c_str(), config->ToJson().c_str());
  std::printf("parameters: %lld\n", static_cast<long long>(params));
  std::printf("gflop_per_cloud: %.3f\n", f.total_gflop());
  std::printf("macs: embed %.3fG, srt %.3fG (pairwise MLPs %.3fG), lrt %.3fG, aggregate %.3fG\n",
              f.embed / 1e9, f.srt / 1e9, f.srt_pairwise / 1e9, f.lrt / 1e9, f.aggregate / 1e9);
  return 0;
}

// `bench`: the flags into BenchOptions, a BenchRunner, one printed row per batch size.
int Bench(const Args& args) {
  auto config = ConfigFromArgs(args);
  if (!config.ok()) return Usage(std::string(config.status().message()));
  std::vector<int> batches;
  for (absl::string_view s : absl::StrSplit(args.Get("batch", "1,4,16"), ',')) {
    int b;
    if (!absl::SimpleAtoi(s, &b) || b < 1 || b > 1024) {
      return Usage(absl::StrCat("--batch: '", s, "' is not a batch size in 1..1024"));
    }
    batches.push_back(b);
  }
  BenchOptions o;
  o.config = *config;
  std::string flag_error;
  if (!args.Int("repeats", 5, 1, 1 << 20, &o.repeats, &flag_error) ||
      !args.Int("threads", 0, 0, 1024, &o.threads, &flag_error)) {
    return Usage(flag_error);
  }
  o.device = args.Get("device", "auto");
  o.precision = args.Get("precision", "fp32");
  const bool json = args.Has("--json");
  auto runner = BenchRunner::Create(o);
  if (!runner.ok()) return Fail(runner.status());
  BenchRunner& r = **runner;
  if (!json) {
    std::printf("config %s on %s (%s, %d threads): %.2f GFLOP per cloud, sgemm peak %.1f GFLOP/s\n",
                config->name.c_str(), r.device().c_str(), o.precision.c_str(), r.threads(),
                r.gflop_per_cloud(), r.peak_gflops());
    std::printf("%6s %10s %10s %9s %9s %9s %9s %9s %9s %9s %7s\n", "batch", "clouds/s", "ms/cloud",
                "cells", "srt", "lrt", "agg", "polar", "local", "GFLOP/s", "peak%");
  }
  for (int b : batches) {
    auto row = r.Run(b);
    if (!row.ok()) return Fail(row.status());
    const BenchRow& x = *row;
    if (json) {
      std::printf(
          "{\"config\": \"%s\", \"device\": \"%s\", \"precision\": \"%s\", \"threads\": %d, "
          "\"batch\": %d, \"repeats\": %d, \"clouds_per_s\": %.3f, \"ms_per_cloud\": %.3f, "
          "\"ms_cells\": %.3f, \"ms_srt\": %.3f, \"ms_lrt\": %.3f, \"ms_aggregate\": %.3f, "
          "\"ms_polar\": %.3f, \"ms_local\": %.3f, "
          "\"gflop_per_cloud\": %.4f, \"gflops\": %.2f, \"peak_gflops\": %.2f, "
          "\"peak_share\": %.4f}\n",
          config->name.c_str(), r.device().c_str(), o.precision.c_str(), r.threads(), b, o.repeats,
          x.clouds_per_s, x.ms_per_cloud, x.ms_cells, x.ms_srt, x.ms_lrt, x.ms_aggregate,
          x.ms_polar, x.ms_local, r.gflop_per_cloud(), x.gflops, r.peak_gflops(),
          x.gflops / r.peak_gflops());
    } else {
      std::printf("%6d %10.2f %10.2f %9.2f %9.2f %9.2f %9.2f %9.2f %9.2f %9.1f %6.1f%%\n", b,
                  x.clouds_per_s, x.ms_per_cloud, x.ms_cells, x.ms_srt, x.ms_lrt, x.ms_aggregate,
                  x.ms_polar, x.ms_local, x.gflops, 100 * x.gflops / r.peak_gflops());
    }
    std::fflush(stdout);
  }
  return 0;
}

// Progress of an embedding on stderr (a carriage-return line).
void PrintEmbedProgress(std::size_t done, std::size_t total, double per_s) {
  std::fprintf(stderr, "\rembedding %zu/%zu, %.1f/s, ETA %.0f s   ", done, total, per_s,
               per_s > 0 ? (total - done) / per_s : 0.0);
  if (done == total) std::fprintf(stderr, "\n");
}

// --checkpoint of embed and eval: the one given; with --config alone, none (that
// configuration's network with random weights, as info and bench take it); else the default.
// A checkpoint beside --config is refused rather than one of them ignored: a checkpoint
// carries its own configuration.
bool CheckpointArg(const Args& args, std::string* checkpoint, std::string* error) {
  const bool config = args.Given("config");
  *checkpoint = args.Get("checkpoint", config ? "" : DefaultCheckpoint());
  if (config && !checkpoint->empty()) {
    *error = absl::StrCat("--config ", args.Get("config", ""), " with --checkpoint ", *checkpoint,
                          ": a checkpoint carries its own configuration (--config alone is that "
                          "configuration with random weights; --set changes a checkpoint's "
                          "inference-only fields)");
    return false;
  }
  return true;
}

// --rotate-queries SEED (embed and eval): false when the seed is not a non-negative integer.
constexpr const char* kRotateQueriesUsage =
    "--rotate-queries SEED: expected a non-negative integer";
bool ParseRotateQueries(const Args& args, std::optional<uint64_t>* seed) {
  if (!args.Given("rotate-queries")) return true;
  uint64_t r = 0;
  if (!absl::SimpleAtoi(args.Get("rotate-queries", ""), &r)) return false;
  *seed = r;
  return true;
}

int Embed(const Args& args) {
  const std::string spec = args.Get("dataset", "");
  const auto colon = spec.find(':');
  if (colon == std::string::npos) return Usage("--dataset FORMAT:PATH is required");
  if (!args.Given("out")) return Usage("--out FILE.npy is required");
  auto parsed = pointcloud::ParseDatasetSpec(spec);
  if (!parsed.ok()) return Usage(std::string(parsed.status().message()));
  // pnv:ROOT of a benchmark_datasets folder: every run under ROOT/oxford, in name order.
  std::vector<std::string> paths = {parsed->path};
  if (parsed->format == pointcloud::DatasetFormat::kPnv) {
    std::error_code ec;
    std::vector<std::string> runs;
    for (const auto& e : std::filesystem::directory_iterator(paths[0] + "/oxford", ec)) {
      if (std::filesystem::is_directory(e.path())) runs.push_back(e.path().string());
    }
    if (!ec && !runs.empty()) {
      std::sort(runs.begin(), runs.end());
      paths = runs;
    }
  }
  std::vector<pointcloud::Dataset> datasets;
  for (const auto& p : paths) {
    pointcloud::DatasetSpec one = *parsed;
    one.path = p;
    auto dataset = pointcloud::OpenDatasetSpec(one);
    if (!dataset.ok()) {
      return Fail(dataset.status());
    }
    datasets.push_back(std::move(*dataset));
  }
  DescriptorExtractorOptions options;
  if (std::string error; !CheckpointArg(args, &options.checkpoint, &error)) return Usage(error);
  if (options.checkpoint.empty()) {
    options.config = args.Get("config", "lite");
    options.config_overrides = args.Get("set", "");
    std::fprintf(stderr,
                 "hitpr-model: no checkpoint (--config alone, or none given and none installed); "
                 "random-initialised %s%s%s\n",
                 options.config.c_str(), options.config_overrides.empty() ? "" : " with ",
                 options.config_overrides.c_str());
  } else {
    // Only the fields no weight depends on (the polar spectrum, query_rotations).
    options.config_overrides = args.Get("set", "");
  }
  options.device = args.Get("device", "auto");
  {
    std::string flag_error;
    if (!args.Int("threads", 0, 0, 1024, &options.threads, &flag_error)) return Usage(flag_error);
  }
  auto extractor = DescriptorExtractor::Create(options);
  if (!extractor.ok()) {
    return Fail(extractor.status());
  }
  int limit = 0, place_views = 0;
  double fov = 360, place_view_fov = 90;
  std::string flag_error;
  if (!args.Int("limit", 0, 0, 1 << 30, &limit, &flag_error) ||
      !args.Real("query-fov", 360, 1, 360, &fov, &flag_error) ||
      !args.Int("place-views", 0, 0, 16, &place_views, &flag_error) ||
      !args.Real("place-view-fov", 90, 1, 360, &place_view_fov, &flag_error)) {
    return Usage(flag_error);
  }
  if (place_views > 0 && (fov < 360 || args.Given("rotate-queries"))) {
    return Usage(
        "--place-views describes the whole frames' views; not with --query-fov or "
        "--rotate-queries");
  }
  // --rotate-queries SEED: every frame turned about the sensor's vertical axis by a random yaw,
  // drawn as `eval --rotate-queries SEED` draws its query yaws (one per frame, in order).
  std::optional<uint64_t> rotate;
  if (!ParseRotateQueries(args, &rotate)) return Usage(kRotateQueriesUsage);
  std::vector<float> all;
  const int dim = (*extractor)->dim();
  for (std::size_t i = 0; i < datasets.size(); ++i) {
    auto d = eval::EmbedDataset(**extractor, datasets[i], limit, rotate, nullptr, 1,
                                PrintEmbedProgress, fov, place_views, place_view_fov);
    if (!d.ok()) {
      return Fail(d.status());
    }
    if (datasets.size() > 1) {
      std::printf("rows %zu-%zu: %s\n", all.size() / dim, (all.size() + d->size()) / dim - 1,
                  paths[i].c_str());
    }
    all.insert(all.end(), d->begin(), d->end());
  }
  const int rows = static_cast<int>(all.size() / dim);
  if (auto s = WriteStringToFile(args.Get("out", ""), EncodeNpy(all, rows, dim)); !s.ok()) {
    return Fail(s);
  }
  std::printf("wrote %d x %d descriptors (%s) to %s\n", rows, dim,
              (*extractor)->model_version().c_str(), args.Get("out", "").c_str());
  return 0;
}

// Prints a PointNetVLAD-protocol report (and its CSV).
int PrintPnvReport(const Args& args, const std::string& root, const eval::Report& r) {
  const std::string& model = r.methods[0].label;
  std::printf("PointNetVLAD protocol on %s: %zu runs, %d run pairs, %lld query/run pairs\n",
              root.c_str(), r.runs, r.pairs, r.evaluated);
  std::printf("  %-40s %9s %10s\n", "method", "recall@1", "recall@1%");
  std::printf("  %-40s %9.1f %10.1f\n", model.c_str(), r.recall_at.empty() ? 0.0 : r.recall_at[0],
              r.recall_one_percent);
  if (args.Given("csv")) {
    std::string csv = "method,dataset,n,recall\n";
    for (std::size_t i = 0; i < r.recall_at.size(); ++i)
      absl::StrAppend(&csv, model, ",pnv:", root, ",", i + 1, ",", r.recall_at[i], "\n");
    absl::StrAppend(&csv, model, ",pnv:", root, ",1%,", r.recall_one_percent, "\n");
    if (auto st = WriteStringToFile(args.Get("csv", ""), csv); !st.ok()) {
      return Fail(st);
    }
  }
  return 0;
}

// `eval`: the flags into eval::RunOptions, eval::Run, then the table, plots and CSV.
int Eval(const Args& args) {
  eval::RunOptions o;
  o.dataset = args.Get("dataset", "");
  const auto colon = o.dataset.find(':');
  if (colon == std::string::npos) return Usage("--dataset FORMAT:PATH is required");
  o.protocol = args.Get("protocol", "");
  const bool pnv =
      o.protocol == "pnv" || (o.protocol.empty() && o.dataset.substr(0, colon) == "pnv");
  std::string flag_error;
  int seed = 1;
  if (!args.Int("limit", 0, 0, 1 << 30, &o.limit, &flag_error) ||
      !args.Int("threads", 0, 0, 1024, &o.threads, &flag_error) ||
      !args.Int("seed", 1, std::numeric_limits<int>::min(), std::numeric_limits<int>::max(), &seed,
                &flag_error) ||
      !args.Int("db-frames", 0, 1, 1 << 30, &o.db_frames, &flag_error) ||
      !args.Int("query-rotations", 0, 1, 360, &o.query_rotations, &flag_error) ||
      !args.Real("query-fov", 360, 1, 360, &o.query_fov_deg, &flag_error)) {
    return Usage(flag_error);
  }
  o.seed = static_cast<uint64_t>(seed);
  if (!ParseRotateQueries(args, &o.rotate_queries)) return Usage(kRotateQueriesUsage);
  // Methods: the model (a checkpoint), the same network with random weights, Scan Context.
  const std::string methods =
      args.Get("methods", args.Get("method", pnv ? "hitpr" : "hitpr,random,scancontext"));
  o.methods = absl::StrSplit(methods, ',', absl::SkipEmpty());
  if (!CheckpointArg(args, &o.checkpoint, &flag_error)) return Usage(flag_error);
  o.config = args.Get("config", "lite");
  o.config_overrides = args.Get("set", "");
  o.device = args.Get("device", "auto");
  o.descriptors = args.Get("descriptors", "");
  o.query_descriptors = args.Get("query-descriptors", "");
  o.reverse_only = args.Has("--reverse-only");
  o.progress = PrintEmbedProgress;
  auto report = eval::Run(o);
  if (!report.ok()) return Fail(report.status());
  const std::string& spec = o.dataset;
  if (report->pnv) return PrintPnvReport(args, spec.substr(colon + 1), *report);
  const auto& rows = report->methods;
  const auto& rotate = o.rotate_queries;
  std::printf(
      "%s on %s%s%s: %d frames, %d queries, top 1%% = %d\n", report->title.c_str(), spec.c_str(),
      rotate ? absl::StrCat(" (queries rotated by random yaw, seed ", *rotate, ")").c_str() : "",
      o.query_fov_deg < 360
          ? absl::StrCat(" (queries seen over ", o.query_fov_deg, " degrees forward)").c_str()
          : "",
      rows[0].retrieval.frames, rows[0].retrieval.queries, rows[0].retrieval.one_percent_n);
  std::printf("  %-40s %9s %10s %9s %9s\n", "method", "recall@1", "recall@1%", "recall@5",
              "time (s)");
  for (const auto& row : rows) {
    std::printf("  %-40s %9.1f %10.1f %9.1f %9.1f\n", row.label.c_str(),
                100 * row.retrieval.recall_at[0], 100 * row.retrieval.recall_one_percent,
                100 * row.retrieval.recall_at[4], row.seconds);
  }
  if (report->f1) {
    std::printf("  %-40s %9s %10s %9s %9s  (%d queries, %d revisits)\n", "method", "F1max",
                "precision", "recall", "threshold", rows[0].f1.queries, rows[0].f1.revisits);
    for (const auto& row : rows) {
      std::printf("  %-40s %9.3f %10.3f %9.3f %9.4g\n", row.label.c_str(), row.f1.f1max,
                  row.f1.precision, row.f1.recall, row.f1.threshold);
    }
  }
  if (args.Given("pr-plot")) {
    if (!report->f1) return Usage("--pr-plot needs --protocol f1max");
    std::vector<eval::Curve> curves;
    for (const auto& row : rows) {
      eval::Curve c{absl::StrCat(row.label, " F1 ", absl::StrFormat("%.3f", row.f1.f1max)), {}, {}};
      for (const auto& p : row.f1.curve) {
        c.x.push_back(100 * p.recall);
        c.y.push_back(100 * p.precision);
      }
      curves.push_back(std::move(c));
    }
    auto png =
        eval::PlotCurvesPng(curves,
                            absl::StrCat("PRECISION-RECALL ", spec.substr(spec.rfind('/') + 1),
                                         rotate ? " ROTATED" : ""),
                            "RECALL %", "PRECISION %");
    if (!png.ok() || !WriteStringToFile(args.Get("pr-plot", ""), *png).ok()) {
      return Fail(
          absl::UnavailableError(absl::StrCat("cannot write the plot ", args.Get("pr-plot", ""))));
    }
  }
  if (args.Given("csv")) {
    std::string csv = "method,dataset,rotated,n,recall\n";
    for (const auto& row : rows) {
      for (std::size_t i = 0; i < row.retrieval.recall_at.size(); ++i) {
        absl::StrAppend(&csv, row.label, ",", spec, ",", rotate ? 1 : 0, ",", i + 1, ",",
                        100 * row.retrieval.recall_at[i], "\n");
      }
      absl::StrAppend(&csv, row.label, ",", spec, ",", rotate ? 1 : 0, ",1%,",
                      100 * row.retrieval.recall_one_percent, "\n");
    }
    if (auto st = WriteStringToFile(args.Get("csv", ""), csv); !st.ok()) {
      return Fail(st);
    }
  }
  if (args.Given("plot")) {
    std::vector<eval::Series> series;
    for (const auto& row : rows) {
      eval::Series s{row.label, {}};
      for (double v : row.retrieval.recall_at) s.recall.push_back(100 * v);
      series.push_back(std::move(s));
    }
    auto png = eval::PlotRecallPng(
        series,
        absl::StrCat("RECALL@N ", spec.substr(spec.rfind('/') + 1), rotate ? " ROTATED" : ""));
    if (!png.ok() || !WriteStringToFile(args.Get("plot", ""), *png).ok()) {
      return Fail(
          absl::UnavailableError(absl::StrCat("cannot write the plot ", args.Get("plot", ""))));
    }
  }
  return 0;
}

// The validation curve of a training log (train_log.csv: step, loss, lr, elapsed_s,
// val_recall1, val_recall1pct) as a PNG: recall@1 and recall@1% against step.
int PlotLog(const Args& args) {
  const std::string log = args.Get("log", ""), out = args.Get("out", "");
  if (log.empty() || out.empty())
    return Usage("plot-log needs --log train_log.csv and --out FILE.png");
  std::ifstream in(log);
  if (!in) {
    return Fail(absl::NotFoundError(absl::StrCat("cannot read ", log)));
  }
  eval::Curve r1{"RECALL@1", {}, {}}, r1pct{"RECALL@1%", {}, {}};
  std::string line;
  std::getline(in, line);
  if (line.rfind("step,loss,lr,elapsed_s,val_recall1,val_recall1pct", 0) != 0) {
    return Fail(absl::InvalidArgumentError(absl::StrCat(
        log, ": header '", line, "'; expected step,loss,lr,elapsed_s,val_recall1,val_recall1pct")));
  }
  double last_step = 0;
  for (int n = 2; std::getline(in, line); ++n) {
    std::vector<std::string> v = absl::StrSplit(line, ',');
    double step, a, b;
    if (v.size() < 6 || !absl::SimpleAtod(v[0], &step)) {
      return Fail(absl::InvalidArgumentError(
          absl::StrCat(log, ":", n, ": expected 6 comma-separated fields")));
    }
    last_step = std::max(last_step, step);
    if (v[4].empty()) continue;  // no validation at this step
    if (!absl::SimpleAtod(v[4], &a) || !absl::SimpleAtod(v[5], &b)) {
      return Fail(absl::InvalidArgumentError(
          absl::StrCat(log, ":", n, ": recall values '", v[4], "', '", v[5], "' are not numbers")));
    }
    r1.x.push_back(step);
    r1.y.push_back(a);
    r1pct.x.push_back(step);
    r1pct.y.push_back(b);
  }
  if (r1.x.empty()) {
    return Fail(absl::InvalidArgumentError(absl::StrCat(log, ": no validation rows")));
  }
  auto png = eval::PlotCurvesPng({r1, r1pct}, "VALIDATION", "TRAINING STEP", "RECALL %", last_step);
  if (!png.ok()) {
    return Fail(png.status());
  }
  std::ofstream(out, std::ios::binary) << *png;
  std::printf("wrote %s (%zu validation points, steps up to %.0f)\n", out.c_str(), r1.x.size(),
              last_step);
  return 0;
}

int Average(const Args& args) {
  const std::string out = args.Get("out", "");
  std::vector<std::string> paths =
      absl::StrSplit(args.Get("checkpoints", ""), ',', absl::SkipEmpty());
  if (out.empty() || paths.empty()) return Usage("average: --checkpoints and --out are required");
  auto averaged = internal::AverageCheckpoints(paths);
  if (!averaged.ok()) {
    return Fail(averaged.status(), "average");
  }
  if (auto s = internal::SaveCheckpoint(averaged->net, out, averaged->extra); !s.ok()) {
    return Fail(s, "average");
  }
  std::printf("wrote %s: the mean of %zu checkpoints, version %s\n", out.c_str(), paths.size(),
              averaged->version.c_str());
  return 0;
}

// A trained checkpoint with other inference-only fields (the polar spectrum, query_rotations):
// the same weights, a new configuration and version.
int Derive(const Args& args) {
  const std::string in = args.Get("checkpoint", ""), out = args.Get("out", "");
  const std::string set = args.Get("set", "");
  if (in.empty() || out.empty() || set.empty())
    return Usage("derive: --checkpoint, --set and --out are required");
  auto loaded = internal::LoadCheckpoint(in);
  if (!loaded.ok()) {
    return Fail(loaded.status(), "derive");
  }
  auto changed = ApplyOverrides(loaded->config, set);
  const std::string codebook_from = args.Get("codebook-from", "");
  absl::Status s = changed.ok() ? absl::OkStatus() : changed.status();
  if (s.ok() && !codebook_from.empty() && changed->local.words == 0)
    s = absl::InvalidArgumentError("--codebook-from needs local_words > 0");
  if (s.ok() && codebook_from.empty()) s = loaded->net->SetInferenceConfig(*changed);
  if (!s.ok()) {
    return Fail(absl::InvalidArgumentError(absl::StrCat("--set ", set, ": ", s.message())),
                "derive");
  }
  std::string fitted;
  if (!codebook_from.empty()) {
    // The local spectra's codebook, fitted on the model inputs of these datasets' frames.
    std::vector<pointcloud::Dataset> datasets;
    for (absl::string_view spec : absl::StrSplit(codebook_from, ',', absl::SkipEmpty())) {
      auto dataset = pointcloud::OpenDatasetSpec(spec);
      if (!dataset.ok()) {
        return Fail(dataset.status(), "derive");
      }
      datasets.push_back(std::move(*dataset));
    }
    std::string flag_error;
    int frames = 0, max_features = 0, restarts = 0;
    uint64_t seed = 1;
    if (!args.Int("codebook-frames", 600, 1, 1 << 24, &frames, &flag_error) ||
        !args.Int("codebook-restarts", 4, 1, 1000, &restarts, &flag_error) ||
        !args.Int("codebook-features", 50000, 1, 1 << 26, &max_features, &flag_error) ||
        !args.Int("seed", uint64_t{1}, uint64_t{0}, std::numeric_limits<uint64_t>::max(), &seed,
                  &flag_error)) {
      return Usage(absl::StrCat("derive: ", flag_error));
    }
    double inertia = 0;
    auto codebook = eval::FitLocalCodebook(
        *changed, datasets, frames, static_cast<std::size_t>(max_features), seed, restarts,
        &inertia, [](std::size_t done, std::size_t total, double fps) {
          std::fprintf(stderr, "\rcodebook: %zu/%zu frames, %.0f frames/s   ", done, total, fps);
        });
    std::fprintf(stderr, "\n");
    s = codebook.ok() ? loaded->net->SetLocalCodebook(*changed, *codebook) : codebook.status();
    if (!s.ok()) {
      return Fail(s, "derive");
    }
    std::size_t available = 0;
    for (const auto& d : datasets) available += d.frames.size();
    fitted = absl::StrCat(", a ", changed->local.words, "-word codebook fitted on ",
                          std::min<std::size_t>(frames, available), " frames of ", codebook_from,
                          " (best of ", restarts, " k-means runs from seed ", seed, ", inertia ",
                          absl::StrFormat("%.1f", inertia), ")");
  }
  std::map<std::string, std::string> extra = loaded->extra;
  extra["derived_from"] = absl::StrCat(loaded->version, " (", in, ") with ", set, fitted);
  if (s = internal::SaveCheckpoint(loaded->net, out, extra); !s.ok()) {
    return Fail(s, "derive");
  }
  std::printf("wrote %s: %s's weights%s, configuration %s, version %s\n", out.c_str(),
              loaded->version.c_str(), fitted.c_str(), loaded->net->config().ToJson().c_str(),
              internal::ModelVersion(loaded->net).c_str());
  return 0;
}

int TrainCommand(const Args& args) {
  auto config = ConfigFromArgs(args);
  if (!config.ok()) return Usage(std::string(config.status().message()));
  train::TrainOptions o;
  o.config = *config;
  for (absl::string_view t : absl::StrSplit(args.Get("train", ""), ',', absl::SkipEmpty()))
    o.train.emplace_back(t);
  o.val = args.Get("val", "");
  o.out_dir = args.Get("out", "");
  // Every numeric flag is checked, and a bad one is named with its value.
  std::string flag_error;
  uint64_t seed = 1;
  const bool ok = args.Int("steps", 10000, 1, 1 << 30, &o.steps, &flag_error) &&
                  args.Int("tuples-per-step", 2, 1, 1024, &o.tuples_per_step, &flag_error) &&
                  args.Int("batch-pairs", 8, 2, 1024, &o.batch_pairs, &flag_error) &&
                  args.Real("margin", 0.2, 1e-9, 4.0, &o.margin, &flag_error) &&
                  args.Real("lr", 5e-5, 1e-12, 10.0, &o.lr, &flag_error) &&
                  args.Real("lr-final", 1e-5, 1e-12, 10.0, &o.lr_final, &flag_error) &&
                  args.Int("checkpoint-every", 200, 1, 1 << 30, &o.checkpoint_every, &flag_error) &&
                  args.Int("keep-every", 0, 0, 1 << 30, &o.keep_every, &flag_error) &&
                  args.Int("eval-every", 1000, 1, 1 << 30, &o.eval_every, &flag_error) &&
                  args.Int("exclude-window", 50, 0, 1 << 30, &o.exclude_window, &flag_error) &&
                  args.Int("val-queries-from", 0, 0, 1 << 30, &o.val_queries_from, &flag_error) &&
                  args.Real("jitter", 0.0, 0.0, 1.0, &o.jitter, &flag_error) &&
                  args.Real("negative-radius", 50.0, 10.0, 1e6, &o.negative_radius, &flag_error) &&
                  args.Int("threads", 0, 0, 1024, &o.threads, &flag_error) &&
                  args.Int("limit", 0, 0, 1 << 30, &o.limit_frames, &flag_error) &&
                  args.Int("hard-every", 0, 0, 1 << 30, &o.hard_every, &flag_error) &&
                  args.Int("hard-pool", 2000, 1, 1 << 30, &o.hard_pool, &flag_error) &&
                  args.Real("yaw-max", 180.0, 0.0, 180.0, &o.yaw_max_deg, &flag_error) &&
                  args.Real("dropout", 0.0, 0.0, 0.999, &o.dropout, &flag_error) &&
                  args.Int("vlad-init", 0, 0, 1 << 20, &o.vlad_init, &flag_error) &&
                  args.Int("stop-at", 0, 0, 1 << 30, &o.stop_at, &flag_error) &&
                  args.Int("query-rotations", 1, 1, 360, &o.config.query_rotations, &flag_error) &&
                  args.Int("seed", uint64_t{1}, uint64_t{0}, std::numeric_limits<uint64_t>::max(),
                           &seed, &flag_error);
  if (!ok) return Usage(absl::StrCat("train: ", flag_error));
  o.seed = seed;
  o.yaw_augment = !args.Has("--no-yaw");
  o.init = args.Get("init", "");
  for (absl::string_view f : absl::StrSplit(args.Get("freeze", ""), ',', absl::SkipEmpty()))
    o.freeze.emplace_back(f);
  o.loss = args.Get("loss", "quadruplet");
  o.cache_dir = args.Get("cache-dir", "");
  o.device = args.Get("device", "auto");
  o.resume = args.Has("--resume");
  o.on_event = [](const train::TrainEvent& e) {
    switch (e.kind) {
      case train::TrainEvent::kNote:
        std::fprintf(stderr, "\n%s\n", e.text.c_str());
        break;
      case train::TrainEvent::kProgress:
        std::fprintf(stderr, "\rstep %d/%d loss %.4f lr %.2e %.2f steps/s ETA %.0f min   ", e.step,
                     e.steps, e.loss, e.lr, e.steps_per_s,
                     (e.steps - e.step) / std::max(e.steps_per_s, 1e-9) / 60);
        break;
      case train::TrainEvent::kValidation:
        std::fprintf(stderr, "\nstep %d: validation recall@1 %.1f recall@1%% %.1f on %s\n", e.step,
                     e.recall1, e.recall1pct, e.text.c_str());
        break;
      case train::TrainEvent::kEpochEnd:
        std::fprintf(stderr, "\nend of epoch %d (step %d)\n", e.epoch, e.step);
        break;
    }
  };
  auto s = train::Train(o);
  std::fprintf(stderr, "\n");
  if (!s.ok()) {
    return Fail(s);
  }
  return 0;
}

// Every command with the options it takes (the documentation is kUsage; a test checks that
// the two list the same flags).
struct Command {
  CommandSpec spec;
  int (*run)(const Args&);
};

const std::vector<Command>& Commands() {
  static const std::vector<Command> commands = {
      {{"info", {"config", "set"}, {}}, Info},
      {{"plot-log", {"log", "out"}, {}}, PlotLog},
      {{"average", {"checkpoints", "out"}, {}}, Average},
      {{"derive",
        {"checkpoint", "out", "set", "codebook-from", "codebook-frames", "codebook-features",
         "codebook-restarts", "seed"},
        {}},
       Derive},
      {{"bench",
        {"config", "set", "batch", "device", "precision", "repeats", "threads"},
        {"--json"}},
       Bench},
      {{"embed",
        {"checkpoint", "config", "dataset", "device", "limit", "out", "place-views",
         "place-view-fov", "query-fov", "rotate-queries", "set", "threads"},
        {}},
       Embed},
      {{"eval",
        {"checkpoint",
         "config",
         "csv",
         "dataset",
         "db-frames",
         "descriptors",
         "device",
         "limit",
         "method",
         "methods",
         "plot",
         "pr-plot",
         "protocol",
         "query-descriptors",
         "query-fov",
         "query-rotations",
         "rotate-queries",
         "seed",
         "set",
         "threads"},
        {"--reverse-only"}},
       Eval},
      {{"train",
        {"batch-pairs",
         "cache-dir",
         "checkpoint-every",
         "config",
         "set",
         "device",
         "dropout",
         "eval-every",
         "exclude-window",
         "freeze",
         "hard-every",
         "hard-pool",
         "init",
         "jitter",
         "keep-every",
         "limit",
         "loss",
         "lr",
         "lr-final",
         "margin",
         "negative-radius",
         "out",
         "query-rotations",
         "seed",
         "steps",
         "stop-at",
         "threads",
         "train",
         "tuples-per-step",
         "val",
         "val-queries-from",
         "vlad-init",
         "yaw-max"},
        {"--resume", "--no-yaw"}},
       TrainCommand},
  };
  return commands;
}

}  // namespace
}  // namespace hitpr::model

int main(int argc, char** argv) {
  hitpr::EnsurePassiveOpenMpWait(argv);
  using namespace hitpr::model;
  if (argc < 2) return Usage("no command");
  const std::string command = argv[1];
  if (command == "--help" || command == "help") return Usage("") && 0;
  const auto& commands = Commands();
  auto it = std::find_if(commands.begin(), commands.end(),
                         [&](const Command& c) { return c.spec.name == command; });
  if (it == commands.end()) return Usage("unknown command '" + command + "'");
  Args args;
  args.command = command;
  std::string error;
  if (!ParseArgs(argc, argv, it->spec, &args, &error)) return Usage(error);
  if (std::find(args.flags.begin(), args.flags.end(), "--help") != args.flags.end())
    return Usage("") && 0;
  if (std::find(args.flags.begin(), args.flags.end(), "--check-args") != args.flags.end()) {
    // The arguments as the command would read them; nothing runs.
    for (const auto& [key, value] : args.values)
      std::printf("--%s %s\n", key.c_str(), value.c_str());
    for (const auto& flag : args.flags)
      if (flag != "--check-args") std::printf("%s\n", flag.c_str());
    return 0;
  }
  try {
    return it->run(args);
  } catch (const std::exception& e) {
    return Fail(absl::InternalError(e.what()));
  }
}
