#!/usr/bin/env bash
# Today's fused default re-made under the published split and measured zero-shot
# (model/default/README.md, "Under the published split"). Everything is trained, fitted or
# chosen on kitti-bev 00 frames 0-2,999 only:
#   - the network: the split-lite run (scripts/train.sh split-lite: trained on 00 frames
#     0-2,399, its checkpoint chosen on the revisit queries of frames 2,400-2,999);
#   - the polar spectrum and the local spectra with the shipped settings; the local spectra's
#     codebook fitted on 00 frames 0-2,999, once per seed (3 fits);
# then every frame of 00, 02 and 06 is embedded and evaluated under the BEVPlace protocol
# (00: database 0-2,999, queries from 3,200), the KITTI revisit protocol and F1max, for the
# fused descriptor and for its parts alone (columns of the same embedding, renormalised), and
# the network's part with random weights on 02, and the reverse revisits of 00 and 02.
# Usage: bench/split_default.sh [NETWORK.pt] [OUT_DIR]   (about 40 minutes on 1 thread)
# Only what is missing is fitted and embedded again; the figures are all written again.
#   NETWORK.pt: train-runs/split-lite/best.pt; OUT_DIR: train-runs/split-default
set -euo pipefail
cd "$(dirname "$0")/.."
B="${HITPR_BUILD_DIR:-build}/bin"
DATA="${HITPR_SHARED_DATA:-../shared/data}/kitti-bev"
NET="${1:-train-runs/split-lite/best.pt}"
OUT="${2:-train-runs/split-default}"
T="${HITPR_THREADS:-1}"
PY=/usr/bin/python3
mkdir -p "$OUT"
cp "$B/hitpr-model" "$OUT/.hitpr-model" && M="$OUT/.hitpr-model"
"$M" derive --checkpoint "$NET" --set polar_rings=8,polar_orders=10,polar_weight_pct=200 \
  --out "$OUT/polar.pt"
for s in 1 2 3; do
  [ -f "$OUT/seed$s.pt" ] || {
    "$M" derive --checkpoint "$OUT/polar.pt" \
      --set local_words=32,local_rings=5,local_orders=7,local_radius_pct=32,local_weight_pct=224 \
      --codebook-from "kitti-bev:$DATA/00#0-2999" --seed "$s" --out "$OUT/b$s.pt"
    "$M" derive --checkpoint "$OUT/b$s.pt" --set local_beta=1000 --out "$OUT/seed$s.pt"
  }
  for q in 00 02 06; do
    [ -f "$OUT/seed$s-$q.npy" ] || "$M" embed --dataset "kitti-bev:$DATA/$q" \
      --checkpoint "$OUT/seed$s.pt" --threads "$T" --out "$OUT/seed$s-$q.npy"
  done
done
# Parts alone: network 0-255, polar 256-343, local spectra 344-1623 (unit norm each before
# weighting, so a renormalised slice is the part itself).
for s in 1 2 3; do for q in 00 02 06; do
  "$PY" - "$OUT/seed$s-$q.npy" <<'PY'
import sys, numpy as np
p = sys.argv[1]; d = np.load(p)
for name, a, b in (("net", 0, 256), ("polar", 256, 344), ("local", 344, d.shape[1])):
    x = d[:, a:b].astype(np.float32)
    x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    np.save(p.replace(".npy", f".{name}.npy"), x)
PY
done; done
: > "$OUT/figures.txt"
for s in 1 2 3; do for q in 00 02 06; do for part in "" .net .polar .local; do
  for proto in bevplace kitti-revisit f1max; do
    echo "== seed $s seq $q part ${part:-.fused} protocol $proto" >> "$OUT/figures.txt"
    "$M" eval --dataset "kitti-bev:$DATA/$q" --descriptors "$OUT/seed$s-$q$part.npy" \
      --methods hitpr --protocol "$proto" --threads "$T" >> "$OUT/figures.txt" 2>&1
  done
done; done; done
# The network's part with random weights on 02 (fused with the same handcrafted parts).
for proto in bevplace kitti-revisit; do
  echo "== random seq 02 protocol $proto" >> "$OUT/figures.txt"
  "$M" eval --dataset "kitti-bev:$DATA/02" --checkpoint "$OUT/seed1.pt" --methods random \
    --protocol "$proto" --threads "$T" >> "$OUT/figures.txt" 2>&1
done
# Reverse revisits of 00 and 02 (the nearest true match turned more than 90 degrees), as their
# own row.
for s in 1 2 3; do for q in 00 02; do for part in "" .net .local; do
  for proto in kitti-revisit bevplace; do
    echo "== seed $s seq $q part ${part:-.fused} protocol $proto-reverse" >> "$OUT/figures.txt"
    "$M" eval --dataset "kitti-bev:$DATA/$q" --descriptors "$OUT/seed$s-$q$part.npy" \
      --methods hitpr --protocol "$proto" --reverse-only --threads "$T" >> "$OUT/figures.txt" 2>&1
  done
done; done; done
echo "done $(date -u +%FT%TZ)" >> "$OUT/figures.txt"
