#pragma once

// hitpr-model train: HiTPR on kitti-bev / KITTI sequences, with PointNetVLAD tuples and the
// lazy quadruplet loss, or with batches of place pairs and an in-batch loss (loss.h). Internal to
// model/ (torch). Checkpoints every `checkpoint_every` steps (last.pt + optimizer state),
// validation recall every `eval_every` steps (best.pt kept), a CSV log, and --resume continues from
// last.pt with the same sampling sequence. An epoch is one pass over the training queries (queries
// / tuples_per_step steps): its end also checkpoints and validates.

#include <string>
#include <vector>

#include "absl/status/status.h"
#include "model/config.h"

namespace hitpr::model::train {

struct TrainOptions {
  HiTPRConfig config;
  std::vector<std::string> train;  // "kitti-bev:PATH" or "kitti:PATH"
  std::string val;                 // same form; empty: no validation
  std::string out_dir;
  int steps = 10000;
  // "quadruplet": tuples_per_step PointNetVLAD tuples of 12 clouds per step. "multi-similarity"
  // or "batch-hard": batch_pairs (anchor, positive) pairs per step, every pair of the batch
  // used (loss.h); with hard-negative mining on, every second anchor is one of the previous
  // anchor's nearest negatives in descriptor space.
  std::string loss = "quadruplet";
  int tuples_per_step = 2;
  int batch_pairs = 8;
  double margin = 0.2;  // batch-hard
  // Where the preprocessed sequences (model-input clouds and cells) are kept between runs, so
  // that a resume does not preprocess every frame again; empty: not kept.
  std::string cache_dir;
  double lr = 5e-5;  // the paper's schedule: 5e-5 decaying to 1e-5
  double lr_final = 1e-5;
  int checkpoint_every = 200;
  int eval_every = 1000;
  int exclude_window = 50;  // frames: temporal neighbours are no positives (single sequences)
  double positive_radius = 10, negative_radius = 50;
  bool yaw_augment = true;   // a random rotation about z per training cloud
  double yaw_max_deg = 180;  // ... uniform in [-yaw_max_deg, yaw_max_deg] (180: any heading)
  double jitter = 0.0;       // Gaussian noise (normalised units) per coordinate
  // Point dropout: each training cloud loses a share of its points drawn uniformly from
  // [0, dropout]; they are replaced by copies of kept points (the count stays num_points)
  // and the cloud's cells are recomputed.
  double dropout = 0.0;
  // Initial weights (fine-tuning): a checkpoint of the same network (query_rotations and the
  // name may differ). Ignored when resuming.
  std::string init;
  // Hard-negative mining: every `hard_every` steps (0 = off) the training frames' descriptors
  // are refreshed (every query plus up to `hard_pool` other frames per sequence) and half of
  // each tuple's negatives are the query's nearest negatives in descriptor space. After a
  // resume the cache is rebuilt from the restored weights (so a resumed run with mining on
  // follows its own sequence of tuples from there).
  int hard_every = 0;
  int hard_pool = 2000;
  bool resume = false;
  uint64_t seed = 1;
  int threads = 0;
  std::string device = "auto";  // auto (CUDA when there is one), cpu, cuda:N
  int limit_frames = 0;         // per dataset, for quick runs and tests (0 = all)
  bool quiet = false;
};

absl::Status Train(const TrainOptions& options);

}  // namespace hitpr::model::train
