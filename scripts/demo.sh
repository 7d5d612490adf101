#!/usr/bin/env bash
# README command (1): install the dependencies, build, start hitpr-server on its embedded
# defaults, run `hitpr demo` against it (a synthetic street drive that loops back: lap 1 is
# mapped, lap 2 queries it), then stop the server with SIGTERM (it drains and exits 0).
# No real data is needed. With ../shared/data present, also a kitti-bev demo on sequence 06.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
bash scripts/build.sh
BIN=build/bin

# The point-cloud tool on a generated scan.
work="$(mktemp -d)"
"$BIN/hitpr-cloud" synth "$work/scan.bin" --x 40 --y 0
"$BIN/hitpr-cloud" info "$work/scan.bin"
"$BIN/hitpr-cloud" prep "$work/scan.bin" "$work/scan_pnv.bin" --pipeline pnv

# The server on defaults (127.0.0.1:50051, ./hitpr-data, default model, device auto).
"$BIN/hitpr-server" > "$work/server.log" 2>&1 &
server=$!
cleanup() {
  if kill -0 "$server" 2>/dev/null; then kill -TERM "$server"; wait "$server" || true; fi
  rm -rf "$work"
}
trap cleanup EXIT
for _ in $(seq 1 150); do
  "$BIN/hitpr" health >/dev/null 2>&1 && break
  if ! kill -0 "$server" 2>/dev/null; then cat "$work/server.log"; exit 1; fi
  sleep 0.2
done
"$BIN/hitpr" health
"$BIN/hitpr" demo --queries 15
if [ -d ../shared/data/kitti-bev/06 ]; then
  "$BIN/hitpr" demo --kitti-bev ../shared/data/kitti-bev/06 --queries 20
fi
"$BIN/hitpr" stats
kill -TERM "$server"
wait "$server"
echo "hitpr-server drained and exited with status $?"
grep -E "ready in|rebuilt|drain|stopped" "$work/server.log" || true
