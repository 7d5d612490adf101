#!/usr/bin/env bash
# The per-sensor figures of docs/sensors.md, on server defaults, every cloud
# sent raw through the API as a client would: a map of kitti-bev 00 frames 0-999 (HDL-64,
# Karlsruhe) plus the first scan of the VLP-16 loop pair; queries, each verified over its top 10:
#   - the VLP-16 loop pair's second scan (must find the first, verified) and the unrelated
#     VLP-16 scan (must not verify);
#   - the 15 raw HDL-64 scans of kitti-scans, whole and as other sensors would see them
#     (bench/sensor_views.py: 32 and 16 beams, 120- and 70-degree forward views, tilted by
#     about 10 and 20 degrees), the tilted ones against a 4-degree and a 6-degree map of the
#     same frames (the second: `map create --verify-dof 6`), the narrow ones also against a
#     map of the same frames that keeps 8 place views (`map create --place-views 8`);
#   - the 331 Ouster OS1-64 scans of ouster-mulran (Sejong: must never verify).
# Usage: bench/sensor_figures.sh [BUILD_DIR]   (needs ../shared/data; about 20 minutes)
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
"${H[@]}" map create --map city6 --verify-dof 6 > /dev/null
"${H[@]}" ingest --map city6 --format kitti-bev --limit 1000 "$DATA/kitti-bev/00" > /dev/null 2>&1
"${H[@]}" map create --map cityv --place-views 8 > /dev/null
"${H[@]}" ingest --map cityv --format kitti-bev --limit 1000 "$DATA/kitti-bev/00" > /dev/null 2>&1
/usr/bin/python3 bench/sensor_views.py "$DATA/kitti-scans/sequences/00/velodyne" "$work/views" > /dev/null
q() { "${H[@]}" query --map city --k 10 --verify --json "$@" 2> /dev/null; }
q "$DATA/pcd/16line_2.pcd" > "$work/vlp_pair.jsonl"
q "$DATA/pcd/16line.pcd" > "$work/vlp_other.jsonl"
q "$DATA"/kitti-scans/sequences/00/velodyne/*.bin > "$work/hdl64.jsonl"
for v in beams32 beams16 fov120 fov70 tilt10 tilt20; do q "$work/views/$v"/*.bin > "$work/$v.jsonl"; done
# Tilted scans against the 6-degree map, whose queries are levelled by their ground plane.
for v in tilt10 tilt20; do
  "${H[@]}" query --map city6 --k 10 --verify --json "$work/views/$v"/*.bin 2> /dev/null > "$work/$v-6dof.jsonl"
done
"${H[@]}" query --map city6 --k 10 --verify --json "$DATA"/kitti-scans/sequences/00/velodyne/*.bin 2> /dev/null > "$work/hdl64-6dof.jsonl"
# Narrow views against the map with place views (and whole scans, which its views must not cost).
for v in fov120 fov70; do
  "${H[@]}" query --map cityv --k 10 --verify --json "$work/views/$v"/*.bin 2> /dev/null > "$work/$v-views.jsonl"
done
"${H[@]}" query --map cityv --k 10 --verify --json "$DATA"/kitti-scans/sequences/00/velodyne/*.bin 2> /dev/null > "$work/hdl64-views.jsonl"
# Narrow views again, verifying 50 candidates: a wedge's descriptor ranks its place lower, and
# verification moves a verified match first.
for v in fov120 fov70; do q --verify-k 50 "$work/views/$v"/*.bin > "$work/$v-k50.jsonl"; done
q "$DATA"/ouster-mulran/scans/*.pcd > "$work/ouster.jsonl"
/usr/bin/python3 - "$work" "$DATA/kitti-bev/00/pose.txt" <<'PY'
import json, math, os, sys
work, poses = sys.argv[1], sys.argv[2]
tilts = json.load(open(os.path.join(work, "views", "tilts.json")))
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
for view, label in [("tilt10", "64 beams, tilted 10 deg, 4-DoF map"),
                    ("tilt20", "64 beams, tilted 20 deg, 4-DoF map"),
                    ("hdl64-6dof", "64 beams, level, 6-DoF map"),
                    ("tilt10-6dof", "64 beams, tilted 10 deg, 6-DoF map"),
                    ("tilt20-6dof", "64 beams, tilted 20 deg, 6-DoF map"),
                    ("hdl64-views", "HDL-64, 64 beams, 360 deg, map with 8 place views"),
                    ("fov120-views", "64 beams, 120 deg forward, map with 8 place views"),
                    ("fov70-views", "64 beams, 70 deg forward, map with 8 place views")]:
    report("kitti-scans 00, 15 raw scans", label, view)


def qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


print()
print("| 15 raw scans, 6-DoF map | verified at rank 1 on their own frame | rotation error, median / max (deg) | position error, median / max (m) |")
print("|---|---|---|---|")
tilts["hdl64"] = {"roll_deg": 0, "pitch_deg": 0, "back": (1.0, 0.0, 0.0, 0.0)}
for view in ["hdl64", "tilt10", "tilt20"]:
    back = tilts[view]["back"]
    inv = (back[0], -back[1], -back[2], -back[3])
    rot, pos = [], []
    for r in rows(view + "-6dof"):
        m, t = r["matches"][0], truth(r)
        # The place is the query's own frame: the relative pose is then R^-1, no shift.
        if not m["verified"] or t is None or math.hypot(m["position"][0] - t[0], m["position"][1] - t[1]) > 0.5:
            continue
        e = qmul(m["relative_pose"]["orientation"], inv)
        rot.append(math.degrees(2 * math.acos(min(1.0, abs(e[0])))))
        pos.append(math.sqrt(sum(v * v for v in m["relative_pose"]["position"])))
    rot.sort(); pos.sort()
    fmt = lambda v: "%.2f / %.2f" % (v[len(v) // 2], v[-1]) if v else "-"
    print("| %s (roll %g, pitch %g deg) | %d | %s | %s |" % (view, tilts[view]["roll_deg"], tilts[view]["pitch_deg"], len(rot), fmt(rot), fmt(pos)))
PY
