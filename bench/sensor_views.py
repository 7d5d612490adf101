#!/usr/bin/python3
"""Sensor views of the raw KITTI HDL-64 scans (../shared/data/kitti-scans), for the per-sensor
figures of docs/sensors.md: each scan thinned to every 2nd or 4th of its 64 beams (a 32-
or 16-beam sensor on the same mount) and cut to a forward field of view (a solid-state sensor's
wedge). Beams are told apart by elevation: the HDL-64's 64 beams span about +2 to -24.9
degrees, in two blocks of 32 (upper 0.33, lower 0.5 degrees apart); a point's beam is its
elevation's rank among the 64 elevation bins of the scan's own histogram (the 64 densest
elevation modes), which needs no calibration file.
Usage: sensor_views.py SCANS_DIR OUT_DIR   (writes OUT_DIR/<view>/<frame>.bin, KITTI layout)"""
import os, sys

import numpy as np

src, out = sys.argv[1], sys.argv[2]
VIEWS = {"beams32": (2, 360), "beams16": (4, 360), "fov120": (1, 120), "fov70": (1, 70)}


def beams(xyz):
    """Beam index 0..63 (0 = highest) from the elevation's 64 modes."""
    el = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    hist, edges = np.histogram(el, bins=2000, range=(-26, 4))
    # The 64 peaks: local maxima of the histogram, the 64 highest.
    peaks = [i for i in range(1, len(hist) - 1) if hist[i] >= hist[i - 1] and hist[i] > hist[i + 1]]
    peaks = sorted(sorted(peaks, key=lambda i: -hist[i])[:64])
    centres = (edges[np.array(peaks)] + edges[np.array(peaks) + 1]) / 2
    order = np.argsort(-centres)  # highest first
    ranked = centres[order]
    return np.abs(el[:, None] - ranked[None, :]).argmin(axis=1), len(peaks)


for name in sorted(os.listdir(src)):
    if not name.endswith(".bin"):
        continue
    pts = np.fromfile(os.path.join(src, name), dtype=np.float32).reshape(-1, 4)
    ring, found = beams(pts[:, :3])
    az = np.degrees(np.arctan2(pts[:, 1], pts[:, 0]))
    for view, (every, fov) in VIEWS.items():
        keep = (ring % every == 0) & (np.abs(az) <= fov / 2)
        os.makedirs(os.path.join(out, view), exist_ok=True)
        pts[keep].tofile(os.path.join(out, view, name))
    print("%s: %d points, %d beams found; beams16 keeps %d, fov70 keeps %d"
          % (name, len(pts), found, int(((ring % 4) == 0).sum()), int((np.abs(az) <= 35).sum())))
