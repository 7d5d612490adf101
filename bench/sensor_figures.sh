#!/usr/bin/env bash
# The per-sensor figures of docs/sensors.md, on server defaults, every cloud
# sent raw through the API as a client would: a map of kitti-bev 00 frames 0-999 (HDL-64,
# Karlsruhe) plus the first scan of the VLP-16 loop pair; queries, each verified over its top 10:
#   - the VLP-16 loop pair's second scan (must find the first, verified) and the unrelated
#     VLP-16 scan (must not verify);
#   - the 15 raw HDL-64 scans of kitti-scans, whole and as other sensors would see them
#     (bench/sensor_views.py: 32 and 16 beams, 120- and 70-degree forward views);
#   - the 331 Ouster OS1-64 scans of ouster-mulran (Sejong: must never verify).
# Usage: bench/sensor_figures.sh [BUILD_DIR]   (needs ../shared/data; about 5 minutes)
set -euo pipefail
cd "$(dirname "$0")/.."
B="$(cd "${1:-build}" && pwd)/bin"
DATA="$(cd "${HITPR_SHARED_DATA:-../shared/data}" && pwd)"
work="$(mktemp -d /tmp/hitpr_sensor_figures.XXXXXX)"
port=$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$B/hitpr-server" --listen 127.0.0.1:$port --metrics-listen "" --data-dir "$work/data" > "$work/server.log" 2>&1 &
server=$!
trap 'kill $server 2>/dev/null; wait $server 2>/dev/null; rm -rf "$work"' EXIT
H=("$B/hitpr" --server 127.0.0.1:$port)
"${H[@]}" health --wait 120 > /dev/null
"${H[@]}" ingest --map city --format kitti-bev --limit 1000 "$DATA/kitti-bev/00" > /dev/null 2>&1
mkdir -p "$work/vlp16" && cp "$DATA/pcd/16line_1.pcd" "$work/vlp16/"
"${H[@]}" ingest --map city --format files "$work/vlp16" > /dev/null 2>&1
/usr/bin/python3 bench/sensor_views.py "$DATA/kitti-scans/sequences/00/velodyne" "$work/views" > /dev/null
q() { "${H[@]}" query --map city --k 10 --verify --json "$@" 2> /dev/null; }
q "$DATA/pcd/16line_2.pcd" > "$work/vlp_pair.jsonl"
q "$DATA/pcd/16line.pcd" > "$work/vlp_other.jsonl"
q "$DATA"/kitti-scans/sequences/00/velodyne/*.bin > "$work/hdl64.jsonl"
for v in beams32 beams16 fov120 fov70; do q "$work/views/$v"/*.bin > "$work/$v.jsonl"; done
# Narrow views again, verifying 50 candidates: a wedge's descriptor ranks its place lower, and
# verification moves a verified match first.
for v in fov120 fov70; do q --verify-k 50 "$work/views/$v"/*.bin > "$work/$v-k50.jsonl"; done
q "$DATA"/ouster-mulran/scans/*.pcd > "$work/ouster.jsonl"
/usr/bin/python3 - "$work" "$DATA/kitti-bev/00/pose.txt" <<'PY'
import json, math, os, sys
work, poses = sys.argv[1], sys.argv[2]
xy = [(float(l.split()[3]), float(l.split()[7])) for l in open(poses)]
def rows(name):
    return [json.loads(l) for l in open(os.path.join(work, name + ".jsonl"))]
def truth(q):
    name = os.path.basename(q["file"])
    return xy[int(name.split(".")[0])] if name[0].isdigit() and name.endswith(".bin") else None
print("| queries | sensor view | n | rank 1 right | rank 1 verified (right) | verified > 20 m away |")
print("|---|---|---|---|---|---|")
def report(label, view, name, same=None):
    rs = rows(name); right = ver = false = 0
    for r in rs:
        m = r["matches"]; t = truth(r)
        def near(p, d):
            if same is not None:
                return p["session"] == same
            return t is not None and math.hypot(p["position"][0] - t[0], p["position"][1] - t[1]) <= d
        right += near(m[0], 5)
        ver += m[0]["verified"] and near(m[0], 5)
        false += sum(1 for p in m if p["verified"] and not near(p, 20))
    print("| %s | %s | %d | %d | %d | %d |" % (label, view, len(rs), right, ver, false))
report("VLP-16 loop pair (16line_2 -> 16line_1)", "VLP-16, 360 deg", "vlp_pair", same="vlp16")
report("VLP-16 unrelated scan (16line)", "VLP-16, 360 deg", "vlp_other", same="none")
for view, label in [("hdl64", "HDL-64, 64 beams, 360 deg"), ("beams32", "32 beams, 360 deg"),
                    ("beams16", "16 beams, 360 deg"), ("fov120", "64 beams, 120 deg forward"),
                    ("fov70", "64 beams, 70 deg forward")]:
    report("kitti-scans 00, 15 raw scans", label, view)
for view, label in [("fov120-k50", "64 beams, 120 deg forward, 50 verified"),
                    ("fov70-k50", "64 beams, 70 deg forward, 50 verified")]:
    report("kitti-scans 00, 15 raw scans", label, view)
report("ouster-mulran, 331 scans (another city)", "Ouster OS1-64, 360 deg", "ouster", same="none")
PY
