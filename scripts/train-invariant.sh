#!/usr/bin/env bash
# The long training runs of the yaw-invariant variants (issue 12), resumable: run again after
# any stop and each continues from its last checkpoint (train-runs/inv-*-ms/last.pt, every 25
# steps). Both designs train with the same recipe (multi-similarity loss over batches of 8
# place pairs, hard negatives in the batch), one thread each, so that their validation curves
# (train-runs/inv-*-ms/train_log.csv, recall@1 on kitti-bev 06 every 100 steps) compare. The
# preprocessed frames are kept in train-runs/cache (both designs share them), so a resume
# starts training in seconds, not the ~25 min that preprocessing 00, 02 and 06 takes here.
#   scripts/train-invariant.sh [azimuth|isotropic|both|gem|bins|gem-bins|neg20|neg15|neg20-ft|principal|hard100|long|swa|pairs16|seed2|vlad|vlad-seed2|narrow|narrow-seed2|aug|aug-seed2|lr3|lr3-seed2|trunc|trunc-seed2|polar|polar-seed2]   (default both, in
#   the background). gem, bins and gem-bins are the isotropic design with GeM pooling (pool=1),
#   the piecewise-linear distance bias (pair_bins=16), or both (model/README.md); neg20 is the
#   isotropic design with every frame beyond 20 m (not 50 m) a negative (neg15: beyond 15 m); neg20-ft continues neg20's
#   best.pt with batches of 16 pairs and a learning rate from 3e-5 to 3e-6; principal is the
#   third design (yaw_invariant=3, model/README.md) with neg20's recipe; hard100 is neg20 with
#   the hard negatives mined again every 100 steps (not 400); long is neg20's recipe, meant for
#   many more steps (session 12: HITPR_TRAIN_STEPS=2400, the learning rate decaying over them);
#   swa is neg20's recipe keeping the weights every 25 steps (step-NNNNNN.pt) for averaging
#   (`hitpr-model average`, model/default/README.md); pairs16 is neg20's recipe with batches of
#   16 place pairs, hard negatives mined at step 200 (run with HITPR_TRAIN_STEPS=300: the same
#   clouds, and the same share of the run before the mining, as 600 steps of 8 pairs); seed2 is
#   neg20's recipe from another random start (--seed 2), to measure how much one run varies;
#   vlad and vlad-seed2 are neg20's recipe with NetVLAD aggregation (pool=2), seeds 1 and 2;
#   narrow and narrow-seed2 are neg20's recipe with half the attention and long-range widths
#   (d_attn, d_long, d_value 64 instead of 128), seeds 1 and 2; aug and aug-seed2 are neg20's
#   recipe with stronger augmentation (point dropout up to 30 %, not 10 %; jitter 0.01, not
#   0.005), seeds 1 and 2; lr3 and lr3-seed2 are neg20's recipe with three times the learning
#   rate (3e-4 decaying to 3e-5, not 1e-4 to 1e-5), seeds 1 and 2; trunc and trunc-seed2 are
#   neg20's recipe again on session 17's preprocessing (the BEV grid truncating toward zero, as
#   the kitti-bev generator's; kPreprocessVersion 3, so the cache is made anew), seeds 1 and 2;
#   polar and polar-seed2 are neg20's recipe with the shipped polar spectrum appended to the
#   descriptor the loss, the hard-negative mining and the validation see (session 18), so the
#   network learns beside it, seeds 1 and 2.
# Environment: HITPR_TRAIN_STEPS (6000; the learning rate decays over them), HITPR_TRAIN_THREADS
# (1 per run), HITPR_EVAL_EVERY (100 steps; one validation pass costs minutes here).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${HITPR_BUILD_DIR:-build}/bin/hitpr-model"
DATA="${HITPR_SHARED_DATA:-../shared/data}/kitti-bev"
which="${1:-both}"
STEPS="${HITPR_TRAIN_STEPS:-6000}" THREADS="${HITPR_TRAIN_THREADS:-1}" EVAL_EVERY="${HITPR_EVAL_EVERY:-100}"
mkdir -p train-runs
# Run a copy, so that rebuilding build/ while the runs go on cannot touch them.
cp "$BIN" train-runs/.hitpr-model.tmp && mv train-runs/.hitpr-model.tmp train-runs/hitpr-model
BIN=train-runs/hitpr-model
run() {  # NAME CONFIG-OVERRIDES [EXTRA TRAIN FLAGS]
  local resume=""
  [ -f "train-runs/inv-$1-ms/last.pt" ] && resume="--resume"
  # OpenBLAS keeps its own thread pool: one thread per run, or two runs oversubscribe 2 cores.
  OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS="$THREADS" nohup "$BIN" train --config lite --set "$2" \
    --train "kitti-bev:$DATA/00,kitti-bev:$DATA/02" --val "kitti-bev:$DATA/06" --out "train-runs/inv-$1-ms" \
    --steps "$STEPS" --loss multi-similarity --batch-pairs 8 --lr 1e-4 --lr-final 1e-5 --checkpoint-every 25 \
    --eval-every "$EVAL_EVERY" --hard-every 400 --hard-pool 1000 --dropout 0.1 --jitter 0.005 --threads "$THREADS" \
    --cache-dir train-runs/cache ${3:-} $resume >> "train-runs/inv-$1-ms.log" 2>&1 &
  echo "inv-$1-ms: pid $! ${resume:-(new run)}; log train-runs/inv-$1-ms.log"
}
case "$which" in
  azimuth) run azimuth yaw_invariant=1 ;;
  isotropic) run isotropic yaw_invariant=2 ;;
  both) run azimuth yaw_invariant=1; run isotropic yaw_invariant=2 ;;
  gem) run gem yaw_invariant=2,pool=1 ;;
  bins) run bins yaw_invariant=2,pair_bins=16 ;;
  gem-bins) run gem-bins yaw_invariant=2,pool=1,pair_bins=16 ;;
  neg20) run neg20 yaw_invariant=2 "--negative-radius 20" ;;
  neg15) run neg15 yaw_invariant=2 "--negative-radius 15" ;;
  neg20-ft) run neg20-ft yaw_invariant=2 \
    "--negative-radius 20 --init train-runs/inv-neg20-ms/best.pt --batch-pairs 16 --lr 3e-5 --lr-final 3e-6" ;;
  principal) run principal yaw_invariant=3 "--negative-radius 20" ;;
  hard100) run hard100 yaw_invariant=2 "--negative-radius 20 --hard-every 100" ;;
  long) run long yaw_invariant=2 "--negative-radius 20" ;;
  swa) run swa yaw_invariant=2 "--negative-radius 20 --keep-every 25" ;;
  seed2) run seed2 yaw_invariant=2 "--negative-radius 20 --seed 2" ;;
  vlad) run vlad yaw_invariant=2,pool=2 "--negative-radius 20" ;;
  vlad-seed2) run vlad-seed2 yaw_invariant=2,pool=2 "--negative-radius 20 --seed 2" ;;
  narrow) run narrow yaw_invariant=2,d_attn=64,d_long=64,d_value=64 "--negative-radius 20" ;;
  narrow-seed2) run narrow-seed2 yaw_invariant=2,d_attn=64,d_long=64,d_value=64 "--negative-radius 20 --seed 2" ;;
  aug) run aug yaw_invariant=2 "--negative-radius 20 --dropout 0.3 --jitter 0.01" ;;
  aug-seed2) run aug-seed2 yaw_invariant=2 "--negative-radius 20 --dropout 0.3 --jitter 0.01 --seed 2" ;;
  trunc) run trunc yaw_invariant=2 "--negative-radius 20" ;;
  trunc-seed2) run trunc-seed2 yaw_invariant=2 "--negative-radius 20 --seed 2" ;;
  polar) run polar yaw_invariant=2,polar_rings=8,polar_orders=10,polar_weight_pct=200 "--negative-radius 20" ;;
  polar-seed2) run polar-seed2 yaw_invariant=2,polar_rings=8,polar_orders=10,polar_weight_pct=200 "--negative-radius 20 --seed 2" ;;
  lr3) run lr3 yaw_invariant=2 "--negative-radius 20 --lr 3e-4 --lr-final 3e-5" ;;
  lr3-seed2) run lr3-seed2 yaw_invariant=2 "--negative-radius 20 --lr 3e-4 --lr-final 3e-5 --seed 2" ;;
  pairs16) run pairs16 yaw_invariant=2 "--negative-radius 20 --batch-pairs 16 --hard-every 200" ;;
  *) echo "usage: train-invariant.sh [azimuth|isotropic|both|gem|bins|gem-bins|neg20|neg15|neg20-ft|principal|hard100|long|swa|pairs16|seed2|vlad|vlad-seed2|narrow|narrow-seed2|aug|aug-seed2|lr3|lr3-seed2|trunc|trunc-seed2]" >&2; exit 2 ;;
esac
