#!/usr/bin/env bash
# Long training runs, resumable: run the same command again after any stop and the run goes on
# from its last checkpoint (train-runs/RECIPE/last.pt, every 25 steps). Runs in the background;
# its log is train-runs/RECIPE.log, its validation curve train-runs/RECIPE/train_log.csv.
#   scripts/train.sh RECIPE
# Recipes:
#   split-lite   the lite network alone (isotropic, yaw-invariant; its output is the
#                descriptor) on the published split: trained on kitti-bev 00 frames 0-2399,
#                validated on the queries of frames 2400-2999 against 00 frames 0-2999 (a
#                leave-out inside the first 3,000 frames; 02 and 06 are never seen).
#   split-paper  the paper's configuration (2.72 M parameters, absolute coordinates, the "bev"
#                pipeline) on the same split.
#   split-local  the lite network with local spectra as its input (local_input: each point
#                enters with its column's local spectrum, 5 rings, orders 0-7, 8 m), max-pooled;
#                its output is the descriptor; the published split as split-lite. No jitter
#                (it would break the columns the spectra are taken on).
#   split-local-vlad  split-local with NetVLAD pooling.
#   split-local-skip  split-local-vlad with each cell centre's spectrum beside the transformers'
#                output at the pooling (local_input=2).
#   split-local-skip-easy  split-local-skip without hard negatives (in-batch negatives only).
#   split-local-shift  split-local-skip with points entering as (height, spectrum) only, no
#                ranges from the sensor (local_input=3).
#   split-local-skip-kmeans, split-local-vlad-kmeans  split-local-skip and split-local-vlad with
#                the NetVLAD centres fitted by k-means on 200 training clouds (--vlad-init;
#                on the centres' spectra for skip, on every pooled feature for vlad).
#   split-local-rvlad  the lite network with local spectra as its input and the residual VLAD
#                as its pooling (pool=rvlad: the cells' spectra plus a learned map of the
#                transformers' output, the words fitted by k-means on 200 training clouds).
#   kitti-0206   the recipe of the shipped network: lite, isotropic, trained on 00 + 02,
#                validated on 06 (every frame beyond 20 m a negative).
# Every recipe: multi-similarity loss over batches of 8 place pairs, hard negatives mined every
# 400 steps, point dropout up to 10 %, jitter 0.005 (none for split-local*), learning rate 1e-4 decaying to 1e-5 over
# HITPR_TRAIN_STEPS. The preprocessed frames are kept in train-runs/cache, so a resume starts
# in seconds.
# Environment: HITPR_TRAIN_STEPS (6000), HITPR_TRAIN_THREADS (1), HITPR_EVAL_EVERY (200),
# HITPR_TRAIN_INIT (a checkpoint a new run starts from), HITPR_TRAIN_SEED (1; another seed runs
# in train-runs/RECIPE-seedN), HITPR_TRAIN_STOP_AT (0; a step after whose checkpoint the run
# stops, keeping the schedule of HITPR_TRAIN_STEPS), HITPR_TRAIN_LR (1e-4: the first learning
# rate; it decays to a tenth of it), HITPR_TRAIN_RUN (the run's folder name under train-runs/,
# for another setting of the same recipe), HITPR_TRAIN_FREEZE (parameter-name prefixes that keep
# their values, e.g. rvlad_words,rvlad_log_beta: `train --freeze`).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="${HITPR_BUILD_DIR:-build}/bin/hitpr-model"
DATA="${HITPR_SHARED_DATA:-../shared/data}/kitti-bev"
recipe="${1:-}"
STEPS="${HITPR_TRAIN_STEPS:-6000}" THREADS="${HITPR_TRAIN_THREADS:-1}" EVAL_EVERY="${HITPR_EVAL_EVERY:-200}"
SPLIT=(--train "kitti-bev:$DATA/00#0-2399" --val "kitti-bev:$DATA/00#0-2999" --val-queries-from 2400
  --exclude-window 0)
JITTER=0.005 HARD=400 VLADINIT=0
LOCAL=yaw_invariant=2,local_input=1,local_rings=5,local_orders=7,local_radius_pct=32
case "$recipe" in
  split-lite) config=(--config lite --set yaw_invariant=2) data=("${SPLIT[@]}") ;;
  split-local) config=(--config lite --set "$LOCAL") data=("${SPLIT[@]}") JITTER=0 ;;
  split-local-vlad) config=(--config lite --set "$LOCAL,pool=netvlad") data=("${SPLIT[@]}") JITTER=0 ;;
  split-local-skip) config=(--config lite --set "${LOCAL/local_input=1/local_input=2},pool=netvlad")
    data=("${SPLIT[@]}") JITTER=0 ;;
  split-local-shift) config=(--config lite --set "${LOCAL/local_input=1/local_input=3},pool=netvlad")
    data=("${SPLIT[@]}") JITTER=0 ;;
  split-local-skip-easy) config=(--config lite --set "${LOCAL/local_input=1/local_input=2},pool=netvlad")
    data=("${SPLIT[@]}") JITTER=0 HARD=0 ;;
  split-local-skip-kmeans) config=(--config lite --set "${LOCAL/local_input=1/local_input=2},pool=netvlad")
    data=("${SPLIT[@]}") JITTER=0 VLADINIT=200 ;;
  split-local-vlad-kmeans) config=(--config lite --set "$LOCAL,pool=netvlad") data=("${SPLIT[@]}")
    JITTER=0 VLADINIT=200 ;;
  split-local-rvlad) config=(--config lite --set "$LOCAL,pool=rvlad") data=("${SPLIT[@]}")
    JITTER=0 VLADINIT=200 ;;
  split-paper) config=(--config paper) data=("${SPLIT[@]}") ;;
  kitti-0206) config=(--config lite --set yaw_invariant=2)
    data=(--train "kitti-bev:$DATA/00,kitti-bev:$DATA/02" --val "kitti-bev:$DATA/06") ;;
  *) echo "usage: scripts/train.sh split-lite|split-local|split-local-vlad|split-local-skip|split-local-skip-easy|split-local-shift|split-local-skip-kmeans|split-local-vlad-kmeans|split-local-rvlad|split-paper|kitti-0206" >&2
    exit 2 ;;
esac
SEED="${HITPR_TRAIN_SEED:-1}" STOP_AT="${HITPR_TRAIN_STOP_AT:-0}"
LR="${HITPR_TRAIN_LR:-1e-4}"
LR_FINAL=$(awk -v lr="$LR" 'BEGIN { printf "%g", lr / 10 }')
run="${HITPR_TRAIN_RUN:-$recipe}"
[ "$SEED" != 1 ] && run="$run-seed$SEED"
mkdir -p train-runs
# Run a copy, so that rebuilding build/ while the run goes on cannot touch it.
cp "$BIN" "train-runs/.hitpr-model.$run.tmp" && mv "train-runs/.hitpr-model.$run.tmp" "train-runs/hitpr-model.$run"
freeze=()
[ -n "${HITPR_TRAIN_FREEZE:-}" ] && freeze=(--freeze "$HITPR_TRAIN_FREEZE")
resume=()
[ -f "train-runs/$run/last.pt" ] && resume=(--resume)
# HITPR_TRAIN_INIT=CKPT: a new run starts from those weights (a fresh optimiser and schedule).
[ -z "${resume[*]}" ] && [ -n "${HITPR_TRAIN_INIT:-}" ] && resume=(--init "$HITPR_TRAIN_INIT")
OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS="$THREADS" nohup "train-runs/hitpr-model.$run" train "${config[@]}" \
  "${data[@]}" --out "train-runs/$run" --steps "$STEPS" --loss multi-similarity --batch-pairs 8 \
  --lr "$LR" --lr-final "$LR_FINAL" --checkpoint-every 25 --eval-every "$EVAL_EVERY" --hard-every "$HARD" \
  --hard-pool 1000 --dropout 0.1 --jitter "$JITTER" --negative-radius 20 --threads "$THREADS" \
  --cache-dir train-runs/cache --vlad-init "$VLADINIT" --seed "$SEED" --stop-at "$STOP_AT" \
  "${freeze[@]}" "${resume[@]}" >> "train-runs/$run.log" 2>&1 &
echo "$run: pid $! ${resume[*]:-(new run)}; log train-runs/$run.log"
