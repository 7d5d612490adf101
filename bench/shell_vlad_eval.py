#!/usr/bin/python3
"""Scores hitpr-shell-vlad's descriptors (bench/shell_vlad.cc) under the published split.

Validation inside kitti-bev 00 frames 0-2,999 (no label is fitted here, only the codebook, on
those frames): the trainer's 55 revisit queries of frames 2,400-2,999, and every revisit
query of frames 0-2,999 (sliding database 100 frames back, 10 m); then zero-shot recall@1
under the BEVPlace protocol on 00 / 02 / 06 and under the KITTI revisit protocol on 00 / 02.
A row is the whole VLAD, or the inner and outer shells' VLADs at one cut side by side (each
unit norm, weighted, the whole unit norm), with the whole VLAD beside them where its weight
is not 0.

Usage: bench/shell_vlad_eval.py OUT_DIR   (run from the repository root)
"""
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from whitening_eval import bevplace, positions, unit, validation  # noqa: E402

CUTS = (0.25, 0.4, 0.55)  # bench/shell_vlad.cc's, in model units (the unit disc is 24.9 m)
DIM = 1280


def main():
    folder = sys.argv[1]
    x = {s: np.fromfile(f"{folder}/{s}.f32", dtype=np.float32).reshape(-1, 7, DIM)
         .astype(np.float64) for s in ("00", "02", "06")}
    p = {s: positions(s) for s in x}
    print("| shells | weights inner / outer / whole | val 2,400-2,999 | val 0-2,999 | "
          "00 BEVPlace | 02 BEVPlace | 06 BEVPlace | 00 KITTI revisit | 02 KITTI revisit |")
    print("|---|---|---|---|---|---|---|---|---|")
    rows = [(None, 0, 0, 1)] + [(c, wi, wo, ww) for c in range(len(CUTS))
                                for wi, wo, ww in ((1, 1, 0), (1, 1, 1), (0.5, 0.5, 1))]
    for cut, wi, wo, ww in rows:
        y = {}
        for s, v in x.items():
            cols = [ww * v[:, 0]] if ww else []
            if cut is not None:
                cols += [wi * v[:, 1 + 2 * cut], wo * v[:, 2 + 2 * cut]]
            y[s] = unit(np.concatenate(cols, 1))
        v1 = validation(y["00"][:3000], p["00"][:3000])
        v2 = validation(y["00"][:3000], p["00"][:3000], first=0)
        b = [bevplace(y[s], p[s], s) for s in ("00", "02", "06")]
        k = [validation(y[s], p[s], first=0, end=len(y[s])) for s in ("00", "02")]
        name = "none" if cut is None else f"cut {CUTS[cut]} ({CUTS[cut] * 24.9:.1f} m)"
        print(f"| {name} | {wi} / {wo} / {ww} | {v1:.1f} | {v2:.1f} | "
              + " | ".join(f"{r:.1f}" for r in b + k) + " |", flush=True)


if __name__ == "__main__":
    main()
