#!/usr/bin/python3
"""Reads a `hitpr map export` folder with numpy (docs/lifecycle.md).

    /usr/bin/python3 python/read_export.py EXPORT_DIR

Prints the map, its places, the descriptors' shape and the first place's geometry points.
"""
import json
import struct
import sys

import numpy as np


def read_export(folder):
    manifest = json.load(open(f"{folder}/manifest.json"))
    assert manifest["format"] == "hitpr-map-export" and manifest["version"] == 1
    places = [json.loads(line) for line in open(f"{folder}/places.jsonl")]
    descriptors = np.load(f"{folder}/descriptors.npy")  # float32 [places, dim], row i = line i
    geometry = open(f"{folder}/geometry.bin", "rb").read()
    return manifest, places, descriptors, geometry


def decode_geometry(blob):
    """HPG1: magic, uint32 N, float32 quantum (metres), then N int16 x, y, z (sensor frame).
    HPG2 (a levelled map's place): the same with float32 w, x, y, z of the levelling rotation L
    after the quantum, and the points in the levelled frame; returned in the sensor frame
    (L^-1 p)."""
    magic, n, quantum = struct.unpack_from("<4sIf", blob)
    assert magic in (b"HPG1", b"HPG2")
    offset = 12 if magic == b"HPG1" else 28
    xyz = np.frombuffer(blob, dtype="<i2", count=3 * n, offset=offset).reshape(n, 3)
    xyz = xyz.astype(np.float64) * quantum
    if magic == b"HPG2":
        w, x, y, z = struct.unpack_from("<4f", blob, 12)
        rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        xyz = xyz @ rot  # rows times L = L^T p: back to the sensor frame
    return xyz.astype(np.float32)


if __name__ == "__main__":
    manifest, places, descriptors, geometry = read_export(sys.argv[1])
    print(f"map {manifest['map']}: {len(places)} places, descriptors {descriptors.shape} {descriptors.dtype}")
    print(f"norms {np.linalg.norm(descriptors, axis=1).min():.4f}..{np.linalg.norm(descriptors, axis=1).max():.4f}")
    first = next((p for p in places if p["geometry"]), None)
    if first:
        g = first["geometry"]
        pts = decode_geometry(geometry[g["offset"]:g["offset"] + g["bytes"]])
        print(f"place {first['id']}: {len(pts)} geometry points, extent {[round(float(v), 1) for v in np.ptp(pts, axis=0)]} m")
