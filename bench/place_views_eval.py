#!/usr/bin/python3
"""Recall@1 of queries against a map's places, by their descriptors alone and with the places'
views (docs/sensors.md, "Place views"), under the KITTI revisit protocol (the database of query
q: frames up to q - 100; a match within 10 m; the queries: frames with one).

  hitpr-model embed --dataset kitti-bev:SEQ --query-fov FOV --out Q.npy      # the queries
  hitpr-model embed --dataset kitti-bev:SEQ --out P.npy                       # the places
  hitpr-model embed --dataset kitti-bev:SEQ --place-views 8 --out V.npy       # their views
  place_views_eval.py SEQ/pose.txt Q.npy P.npy [V.npy 8]

Prints recall@1 by the places' descriptors ("places"), by their best view ("views") and by the
better of the two, as a map with place views scores a place ("both"). A query of zeros (a view
the pipeline could not use) counts as a miss."""
import sys

import numpy as np

if len(sys.argv) not in (4, 6):
    sys.exit(__doc__)
poses = np.loadtxt(sys.argv[1])
xy = poses[:, [3, 7]]
queries, places = np.load(sys.argv[2]), np.load(sys.argv[3])
n = queries.shape[0]
if places.shape[0] != n or poses.shape[0] < n:
    sys.exit("the queries, places and poses must be of the same frames")
scores = {"places": queries @ places.T}
if len(sys.argv) == 6:
    per = int(sys.argv[5])
    views = np.load(sys.argv[4]).reshape(n, per, -1)
    scores["views"] = np.einsum("qd,nvd->qnv", queries, views).max(axis=2)
    scores["both"] = np.maximum(scores["places"], scores["views"])
out = []
for name, s in scores.items():
    hits = total = 0
    for q in range(100, n):
        d = np.linalg.norm(xy[: q - 99] - xy[q], axis=1)
        if not (d <= 10).any():
            continue
        total += 1
        hits += bool(queries[q].any()) and d[np.argmax(s[q, : q - 99])] <= 10
    out.append("%s %.1f" % (name, 100.0 * hits / total))
print("recall@1 (%d queries): %s" % (total, ", ".join(out)))
