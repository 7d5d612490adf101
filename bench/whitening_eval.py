#!/usr/bin/python3
"""Learned whitening of a descriptor under the published split, measured zero-shot.

A closed-form discriminative projection (Mikolajczyk & Matas 2007; Radenovic et al. 2018,
"learned whitening"): with m the mean of the training descriptors, C_S the covariance of the
differences of matching pairs (frames within 10 m) shrunk by lambda * tr(C_S) / D * I, and
W_1 = C_S^-1/2, the projection keeps the `dim` leading principal axes V of the whitened
training descriptors W_1 (x - m): y = V^T W_1 (x - m), L2-normalised. `--pca` is plain
PCA-whitening instead (C_S replaced by the descriptors' own covariance). Fitted on kitti-bev
00 frames 0-2,399, validated on the revisit queries of frames 2,400-2,999 against frames
0-2,999 (the trainer's rule: sliding database 100 frames back, 10 m), reported under the
BEVPlace protocol on 00 (database 0-2,999, queries from 3,200), 02 and 06.

Usage: bench/whitening_eval.py DIR [FIRST LAST]
  DIR holds 00.npy, 02.npy, 06.npy (`hitpr-model embed` of every frame); columns FIRST..LAST-1
  of them are the descriptor (the fused default's local spectra: 344 1624), renormalised.
"""
import sys

import numpy as np

DATA = "../shared/data/kitti-bev"
BEVPLACE_DATABASE = {"00": 3000, "02": 3400, "06": 600}


def positions(seq):
    p = np.loadtxt(f"{DATA}/{seq}/pose.txt")
    return p[:, [3, 7, 11]]


def unit(x):
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)


def validation(x, p, first=2400, end=3000, exclude=100, radius=10.0):
    hits = n = 0
    for q in range(first, end):
        db = q - exclude + 1
        d = np.linalg.norm(p[:db] - p[q], axis=1)
        if db <= 0 or d.min() > radius:
            continue
        n += 1
        hits += d[np.argmax(x[:db] @ x[q])] <= radius
    return 100.0 * hits / n


def bevplace(x, p, seq):
    n_db = BEVPLACE_DATABASE[seq]
    hits = n = 0
    for q in range(n_db + 200, len(x)):
        d = np.linalg.norm(p[:n_db] - p[q], axis=1)
        if d.min() > 5:
            continue
        n += 1
        hits += d[np.argmax(x[:n_db] @ x[q])] <= 5
    return 100.0 * hits / n


def fit(x, p, shrink, dim, pca, radius=10.0):
    m = x.mean(0)
    xc = x - m
    if pca:
        c = xc.T @ xc / len(x)
    else:
        i, j = [], []
        for a in range(len(p)):
            b = np.nonzero(np.linalg.norm(p[a + 1:] - p[a], axis=1) <= radius)[0] + a + 1
            i += [a] * len(b)
            j += list(b)
        diff = x[i] - x[j]
        c = diff.T @ diff / len(i)
    c = c + shrink * np.trace(c) / len(c) * np.eye(len(c))
    w, v = np.linalg.eigh(c)
    w1 = (v / np.sqrt(w)) @ v.T
    y = xc @ w1.T
    w2, v2 = np.linalg.eigh(y.T @ y / len(y))
    return m, v2[:, np.argsort(w2)[::-1][:dim]].T @ w1


def main():
    folder = sys.argv[1]
    first, last = (int(sys.argv[2]), int(sys.argv[3])) if len(sys.argv) > 3 else (0, None)
    x = {s: unit(np.load(f"{folder}/{s}.npy")[:, first:last].astype(np.float64))
         for s in BEVPLACE_DATABASE}
    p = {s: positions(s) for s in x}

    def row(name, y):
        v = validation(y["00"][:3000], p["00"][:3000])
        r = " | ".join(f"{bevplace(y[s], p[s], s):.1f}" for s in ("00", "02", "06"))
        print(f"| {name} | {v:.1f} | {r} |", flush=True)

    print("| projection | val (00 2,400-2,999) | 00 BEVPlace | 02 BEVPlace | 06 BEVPlace |")
    print("|---|---|---|---|---|")
    row("none", x)
    for pca in (False, True):
        for shrink in (0.01, 0.1, 1.0):
            for dim in (128, 256, 512):
                m, w = fit(x["00"][:2400], p["00"][:2400], shrink, dim, pca)
                row(f"{'PCA' if pca else 'learned'}, shrink {shrink}, {dim} dims",
                    {s: unit((v - m) @ w.T) for s, v in x.items()})


if __name__ == "__main__":
    main()
