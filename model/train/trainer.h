#pragma once

// hitpr-model train: HiTPR on kitti-bev / KITTI sequences, with PointNetVLAD tuples and the
// lazy quadruplet loss, or with batches of place pairs and an in-batch loss (loss.h). Internal to
// model/ (torch). Checkpoints every `checkpoint_every` steps (last.pt + optimizer state),
// validation recall every `eval_every` steps (best.pt kept), a CSV log, and --resume continues from
// last.pt with the same sampling sequence. An epoch is one pass over the training queries (queries
// / tuples_per_step steps): its end also checkpoints and validates.

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "model/config.h"

namespace hitpr::model::train {

// What a run reports as it goes; the library prints nothing (hitpr-model prints these).
struct TrainEvent {
  enum Kind {
    kNote,        // `text`: loading, caches, the device, a resume, a hard-negative refresh
    kProgress,    // every 10 steps: `step` of `steps`, mean `loss`, `lr`, `steps_per_s`
    kValidation,  // `recall1`, `recall1pct` (percent) at `step` on `text` (the sequence)
    kEpochEnd,    // `epoch` ended at `step`
  };
  Kind kind = kNote;
  std::string text;
  int step = 0, steps = 0, epoch = 0;
  double loss = 0, lr = 0, steps_per_s = 0;
  double recall1 = 0, recall1pct = 0;
};

struct TrainOptions {
  HiTPRConfig config;
  std::vector<std::string> train;  // "kitti-bev:PATH" or "kitti:PATH"
  std::string val;                 // same form; empty: no validation
  std::string out_dir;
  int steps = 10000;
  // Stop after this step (0 = at `steps`), checkpointed and validated, with the learning-rate
  // schedule still that of `steps`: a run cut where an earlier one peaked.
  int stop_at = 0;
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
  // Every this many steps (0: never) the weights are also kept as step-NNNNNN.pt, for
  // averaging a run's late checkpoints (`hitpr-model average`).
  int keep_every = 0;
  int eval_every = 1000;
  int exclude_window = 50;  // frames: temporal neighbours are no positives (single sequences)
  // Validation queries are the frames from this position of `val` on (its earlier frames are
  // database only): a leave-out validation over a range whose first part trains.
  int val_queries_from = 0;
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
  // NetVLAD pooling only: a new run (not a resume, not --init) fits the pooling's centres and
  // soft assignment by k-means on what the pooling takes from this many training clouds
  // (HiTPRNet::InitVlad), spread evenly over the training frames, and validates the result as
  // step 0 (0 = random centres, as PointNetVLAD).
  int vlad_init = 0;
  // Parameters whose names start with one of these prefixes (HiTPRNet's named_parameters, e.g.
  // "rvlad_words") keep their values: they get no gradient and are not in the optimiser. Each
  // prefix must name at least one parameter, and at least one parameter must stay trainable.
  std::vector<std::string> freeze;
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
  std::function<void(const TrainEvent&)> on_event;  // empty: nothing is reported
};

struct TrainStep {
  double loss = 0;  // of this step's batch
  double lr = 0;    // the learning rate it used
};

struct TrainValidation {
  double recall1 = 0, recall1pct = 0;  // percent
  bool best = false;                   // the best so far: best.pt now holds these weights
};

// One training run, a step at a time. Create loads the sequences, the network (from
// --init, or from last.pt when resuming: a damaged resume state is DataLoss, never a restart
// at step 0) and the optimizer. Step samples a batch (PointNetVLAD tuples, or place pairs for
// the in-batch losses), augments it and takes one optimizer step; Validate scores the
// validation sequence under the revisit protocol (keeping best.pt); Save writes last.pt and
// the optimizer state, from which a resume continues exactly.
class Trainer {
 public:
  static absl::StatusOr<std::unique_ptr<Trainer>> Create(const TrainOptions& options);
  ~Trainer();
  Trainer(const Trainer&) = delete;
  Trainer& operator=(const Trainer&) = delete;

  absl::StatusOr<TrainStep> Step();            // OutOfRange once `steps` are done
  absl::StatusOr<TrainValidation> Validate();  // FailedPrecondition without a validation set
  absl::Status Save();
  absl::Status Keep();  // writes the weights to step-NNNNNN.pt (this step's number)

  int step() const;         // steps done
  int epoch_steps() const;  // steps per pass over the training queries
  bool has_validation() const;
  bool vlad_fitted() const;  // this run fitted its NetVLAD centres (--vlad-init) at its start
  const std::string& log_path() const;  // train_log.csv (its header written by Create)

 private:
  struct Impl;
  explicit Trainer(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// The whole schedule: Create, then Step until `steps`, validating every `eval_every` steps
// and at each epoch's end, logging every 10 steps and checkpointing every `checkpoint_every`.
absl::Status Train(const TrainOptions& options);

}  // namespace hitpr::model::train
