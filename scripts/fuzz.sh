#!/usr/bin/env bash
# Builds the libFuzzer targets in fuzz/ with clang (ASan + UBSan) into build-fuzz/ and runs
# each for SECONDS (default 60) from a corpus seeded with generated valid inputs.
#   scripts/fuzz.sh [SECONDS] [TARGET...]     targets: pcd bin preprocess request ros
# Crashes are written to build-fuzz/crashes/<target>/ and make the script fail. Add each, once
# fixed, to fuzz/regressions/<target>/: those inputs replay before every run.
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_EACH="${1:-60}"
shift || true
TARGETS=("$@")
[ "${#TARGETS[@]}" -gt 0 ] || TARGETS=(pcd bin preprocess request ros)
B="${HITPR_FUZZ_BUILD_DIR:-build-fuzz}"
CXX=clang++ cmake -S fuzz -B "$B" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
if ! ninja -C "$B" $(printf "fuzz_%s " "${TARGETS[@]}") > "$B/build.log" 2>&1; then
  tail -40 "$B/build.log" >&2
  exit 1
fi
# Seeds: small valid files of each kind.
seed="$B/seeds"
mkdir -p "$seed/pcd" "$seed/bin" "$seed/preprocess" "$seed/request" "$seed/ros"
printf '# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n1 2 3\n4 5 6\n-1 0.5 2\n' > "$seed/pcd/ascii.pcd"
/usr/bin/python3 - "$seed" <<'PY'
import struct, sys, random
d = sys.argv[1]
random.seed(1)
pts = [(random.uniform(-30, 30), random.uniform(-30, 30), random.uniform(-2, 3)) for _ in range(64)]
hdr = "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 64\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 64\nDATA binary\n"
open(f"{d}/pcd/binary.pcd", "wb").write(hdr.encode() + b"".join(struct.pack("<4f", *p, 0.5) for p in pts))
open(f"{d}/bin/kitti.bin", "wb").write(b"".join(struct.pack("<4f", *p, 0.1) for p in pts))
open(f"{d}/bin/pnv.bin", "wb").write(b"".join(struct.pack("<3d", *p) for p in pts[:8]))
for i, pipe in enumerate((0, 1, 2)):
    open(f"{d}/preprocess/seed{i}.raw", "wb").write(bytes([pipe, 0, 32]) + b"".join(struct.pack("<3f", *p) for p in pts))
# IngestRequest{sequence=1, place{cloud{layout=XYZ, num_points=2, data}, session="s"}} by hand.
def varint(v):
    out = b""
    while True:
        b = v & 0x7F
        v >>= 7
        out += bytes([b | (0x80 if v else 0)])
        if not v:
            return out
def field(num, wt, payload):
    key = varint(num << 3 | wt)
    return key + (varint(len(payload)) + payload if wt == 2 else payload)
cloud = field(1, 2, struct.pack("<6f", 1, 2, 3, 4, 5, 6)) + field(2, 0, varint(2)) + field(3, 0, varint(1))
attr = field(7, 2, field(1, 2, b"frame") + field(2, 2, b"42"))
place = field(1, 2, cloud) + field(3, 2, b"session") + attr + field(8, 2, b"s/42")
open(f"{d}/request/ingest.pb", "wb").write(field(1, 2, b"map") + field(2, 2, place) + field(3, 0, varint(1)))
desc = field(2, 2, struct.pack("<4f", 0.5, 0.5, 0.5, 0.5))
open(f"{d}/request/descriptor.pb", "wb").write(field(2, 2, desc))
# A ROS 1 PointCloud2 of two x y z float32 points (selector 0), and a ROS 1 Odometry (2).
def rstr(s):
    return struct.pack("<I", len(s)) + s
hdr = struct.pack("<III", 1, 100, 0) + rstr(b"lidar")
fields = struct.pack("<I", 3) + b"".join(rstr(n) + struct.pack("<IBI", o, 7, 1) for n, o in ((b"x", 0), (b"y", 4), (b"z", 8)))
body = struct.pack("<6f", 1, 2, 3, float("nan"), 5, 6)
msg = hdr + struct.pack("<II", 1, 2) + fields + bytes([0]) + struct.pack("<II", 12, 24) + rstr(body) + bytes([0])
open(f"{d}/ros/cloud_ros1.bin", "wb").write(bytes([0]) + msg)
odom = hdr + rstr(b"base_link") + struct.pack("<7d", 1, 2, 3, 0, 0, 0, 1) + bytes(36 * 8)
open(f"{d}/ros/odom_ros1.bin", "wb").write(bytes([2]) + odom)
PY
status=0
for t in "${TARGETS[@]}"; do
  corpus="$B/corpus/$t"
  crashes="$B/crashes/$t"
  mkdir -p "$corpus" "$crashes"
  log="$B/fuzz_$t.log"
  # Inputs that once crashed a target (fuzz/regressions/<target>/) replay first, each once.
  if [ -d "fuzz/regressions/$t" ] && [ -n "$(ls -A "fuzz/regressions/$t")" ]; then
    if ! "$B/bin/fuzz_$t" -runs=0 -rss_limit_mb=2048 "fuzz/regressions/$t" >"$B/replay_$t.log" 2>&1; then
      echo "fuzz_$t: a regression input crashes again; see $B/replay_$t.log" >&2
      tail -30 "$B/replay_$t.log" >&2
      status=1
    else
      echo "fuzz_$t: $(ls "fuzz/regressions/$t" | wc -l) regression input(s) replayed"
    fi
  fi
  echo "fuzz_$t: ${SECONDS_EACH} s"
  if ! "$B/bin/fuzz_$t" -max_total_time="$SECONDS_EACH" -max_len=65536 -rss_limit_mb=2048 \
       -artifact_prefix="$crashes/" "$corpus" "$seed/$t" >"$log" 2>&1; then
    echo "fuzz_$t: FAILED (crash or sanitizer report); see $log and $crashes/" >&2
    tail -30 "$log" >&2
    status=1
  fi
  grep -E "^#[0-9]+.*(DONE|pulse)" "$log" | tail -1 || true
done
exit $status
