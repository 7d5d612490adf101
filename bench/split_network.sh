#!/usr/bin/env bash
# A network whose output is the descriptor (nothing appended), trained under the published
# split (scripts/train.sh split-local*: kitti-bev 00 frames 0-2,399, its checkpoint chosen on
# the revisit queries of frames 2,400-2,999), measured zero-shot: every frame of 00, 02 and 06
# embedded and evaluated under the BEVPlace protocol (00: database 0-2,999, queries from 3,200),
# the KITTI revisit protocol and F1max; the reverse revisits of 00 and 02 as their own rows; and
# the same network with random weights (seeds 1-3) on 02, the issue's "training makes it good".
# Usage: bench/split_network.sh [NETWORK.pt] [OUT_DIR]   (about 20 minutes on 1 thread)
#   NETWORK.pt: train-runs/split-local/best.pt; OUT_DIR: train-runs/split-network
# Embeddings already in OUT_DIR are reused; the figures are all written again.
# HITPR_SKIP_RANDOM=1 leaves the random-weight rows out.
set -euo pipefail
cd "$(dirname "$0")/.."
B="${HITPR_BUILD_DIR:-build}/bin"
DATA="${HITPR_SHARED_DATA:-../shared/data}/kitti-bev"
NET="${1:-train-runs/split-local/best.pt}"
OUT="${2:-train-runs/split-network}"
T="${HITPR_THREADS:-1}"
mkdir -p "$OUT"
cp "$B/hitpr-model" "$OUT/.hitpr-model" && M="$OUT/.hitpr-model"
for q in 00 02 06; do
  [ -f "$OUT/net-$q.npy" ] || "$M" embed --dataset "kitti-bev:$DATA/$q" --checkpoint "$NET" \
    --threads "$T" --out "$OUT/net-$q.npy"
done
: > "$OUT/figures.txt"
for q in 00 02 06; do for proto in bevplace kitti-revisit f1max; do
  echo "== seq $q protocol $proto" >> "$OUT/figures.txt"
  "$M" eval --dataset "kitti-bev:$DATA/$q" --descriptors "$OUT/net-$q.npy" --methods hitpr \
    --protocol "$proto" --threads "$T" >> "$OUT/figures.txt" 2>&1
done; done
for q in 00 02; do for proto in kitti-revisit bevplace; do
  echo "== seq $q protocol $proto-reverse" >> "$OUT/figures.txt"
  "$M" eval --dataset "kitti-bev:$DATA/$q" --descriptors "$OUT/net-$q.npy" --methods hitpr \
    --protocol "$proto" --reverse-only --threads "$T" >> "$OUT/figures.txt" 2>&1
done; done
# HITPR_SKIP_RANDOM=1: no random-weight rows (another seed of a network measured with them).
[ "${HITPR_SKIP_RANDOM:-0}" = 1 ] || for s in 1 2 3; do
  echo "== random seed $s seq 02 protocol bevplace" >> "$OUT/figures.txt"
  "$M" eval --dataset "kitti-bev:$DATA/02" --checkpoint "$NET" --methods random --seed "$s" \
    --protocol bevplace --threads "$T" >> "$OUT/figures.txt" 2>&1
done
echo "done $(date -u +%FT%TZ)" >> "$OUT/figures.txt"
