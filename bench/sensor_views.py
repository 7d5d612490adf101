#!/usr/bin/python3
"""Sensor views of the raw KITTI HDL-64 scans (../shared/data/kitti-scans), for the per-sensor
figures of docs/sensors.md: each scan thinned to every 2nd or 4th of its 64 beams (a 32-
or 16-beam sensor on the same mount) and cut to a forward field of view (a solid-state sensor's
wedge), and whole scans tilted by a roll and a pitch (a handheld rig or a legged robot: the
points turned by R = Rx(roll) Ry(pitch), written to OUT_DIR/tilts.json as the quaternion w, x,
y, z that takes the tilted scan back to the sensor's own frame, R^-1). Beams are told apart by elevation: the HDL-64's 64 beams span about +2 to -24.9
degrees, in two blocks of 32 (upper 0.33, lower 0.5 degrees apart); a point's beam is its
elevation's rank among the 64 elevation bins of the scan's own histogram (the 64 densest
elevation modes), which needs no calibration file.
Usage: sensor_views.py SCANS_DIR OUT_DIR   (writes OUT_DIR/<view>/<frame>.bin, KITTI layout)"""
import json, math, os, sys

import numpy as np

src, out = sys.argv[1], sys.argv[2]
VIEWS = {"beams32": (2, 360), "beams16": (4, 360), "fov120": (1, 120), "fov70": (1, 70)}
# Roll and pitch in degrees: about 10 and 20 degrees off level in all.
TILTS = {"tilt10": (6.0, -8.0), "tilt20": (12.0, -16.0)}


def tilt(roll_deg, pitch_deg):
    """R = Rx(roll) Ry(pitch), and the unit quaternion (w, x, y, z) of R^-1."""
    a, b = math.radians(roll_deg), math.radians(pitch_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    # R^-1 = Ry(-pitch) Rx(-roll): the product of the two half-angle quaternions.
    qy = (math.cos(-b / 2), 0.0, math.sin(-b / 2), 0.0)
    qx = (math.cos(-a / 2), math.sin(-a / 2), 0.0, 0.0)
    w1, x1, y1, z1 = qy
    w2, x2, y2, z2 = qx
    q = (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)
    return rx @ ry, q


os.makedirs(out, exist_ok=True)
with open(os.path.join(out, "tilts.json"), "w") as f:
    json.dump({v: {"roll_deg": r, "pitch_deg": p, "back": tilt(r, p)[1]} for v, (r, p) in TILTS.items()}, f)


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
    for view, (roll, pitch) in TILTS.items():
        turned = pts.copy()
        turned[:, :3] = (pts[:, :3].astype(np.float64) @ tilt(roll, pitch)[0].T).astype(np.float32)
        os.makedirs(os.path.join(out, view), exist_ok=True)
        turned.tofile(os.path.join(out, view, name))
    print("%s: %d points, %d beams found; beams16 keeps %d, fov70 keeps %d"
          % (name, len(pts), found, int(((ring % 4) == 0).sum()), int((np.abs(az) <= 35).sum())))
