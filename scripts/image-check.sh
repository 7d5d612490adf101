#!/usr/bin/env bash
# Builds the container image from the Dockerfile with buildah (no Docker engine needed) and
# checks it from outside, as a new user would run it:
#   1. a Debian bookworm base made by debootstrap, tagged as docker.io/library/debian:bookworm
#      and :bookworm-slim (so the Dockerfile builds unchanged, without a registry);
#   2. buildah bud --isolation chroot --network host --pull=never -t hitpr:check .
#   3. the server started from the image (buildah run, as the image's user) on a host folder as
#      its volume: health SERVING from outside, frames ingested from outside, a query finding
#      its own frame at rank 1, `hitpr health` inside the image (the HEALTHCHECK) SERVING;
#   4. SIGTERM: it drains and exits 0; started again on the same volume, the places are there.
# Prints the image size. Skips (exit 0) when buildah or debootstrap is absent; run as root.
#   scripts/image-check.sh [--keep]     (HITPR_IMAGE_WORK: work folder, default /var/tmp/hitpr-image)
set -euo pipefail
cd "$(dirname "$0")/.."
for tool in buildah debootstrap; do
  if ! command -v "$tool" >/dev/null 2>&1; then
    echo "image-check: $tool is not installed; skipped (apt-get install buildah debootstrap)"
    exit 0
  fi
done
[ "$(id -u)" -eq 0 ] || { echo "image-check: run as root (buildah mount, chroot isolation)" >&2; exit 1; }
KEEP=0
[ "${1:-}" = "--keep" ] && KEEP=1
WORK="${HITPR_IMAGE_WORK:-/var/tmp/hitpr-image}"
CLI="${HITPR_BUILD_DIR:-build}/bin/hitpr"
[ -x "$CLI" ] || { echo "image-check: build the client first (scripts/build.sh)" >&2; exit 1; }
mkdir -p "$WORK"
log() { echo "image-check: $*"; }
t_all=$(date +%s)

# 1. Base images.
if ! buildah inspect --type image docker.io/library/debian:bookworm >/dev/null 2>&1; then
  log "debootstrap --variant=minbase bookworm"
  rm -rf "$WORK/rootfs"
  debootstrap --variant=minbase bookworm "$WORK/rootfs" http://deb.debian.org/debian >"$WORK/debootstrap.log" 2>&1
  ctr=$(buildah from scratch)
  mnt=$(buildah mount "$ctr")
  tar -C "$WORK/rootfs" -c . | tar -C "$mnt" -x
  buildah umount "$ctr" >/dev/null
  buildah config --env PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin --cmd bash "$ctr"
  buildah commit -q "$ctr" localhost/debian:bookworm >/dev/null
  buildah rm "$ctr" >/dev/null
  buildah tag localhost/debian:bookworm docker.io/library/debian:bookworm docker.io/library/debian:bookworm-slim
  rm -rf "$WORK/rootfs"
fi

# 2. The image, from today's Dockerfile.
log "buildah bud (log: $WORK/build.log)"
t0=$(date +%s)
buildah bud --isolation chroot --network host --pull=never --layers -t hitpr:check . >"$WORK/build.log" 2>&1 \
  || { tail -30 "$WORK/build.log"; echo "image-check: FAILED: the image did not build" >&2; exit 1; }
build_s=$(( $(date +%s) - t0 ))
size=$(buildah images --format '{{.Size}}' localhost/hitpr:check | head -1)
log "built in ${build_s} s: localhost/hitpr:check, ${size}"

# 3. Run it from outside.
PORT=$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
DATA="$WORK/volume"
rm -rf "$DATA" && mkdir -p "$DATA" && chown 10001:10001 "$DATA"
ctr=$(buildah from --pull-never localhost/hitpr:check)
cleanup() {
  pkill -TERM -f "^hitpr-server-image-check-$PORT" 2>/dev/null || true
  sleep 1
  buildah rm "$ctr" >/dev/null 2>&1 || true
  [ "$KEEP" -eq 1 ] || buildah rmi -f localhost/hitpr:check >/dev/null 2>&1 || true
}
trap cleanup EXIT
start_server() {
  # The image's user (10001), environment and volume; only the listen port is changed, and the
  # process is named so that this script can find it.
  buildah run --isolation chroot --network host -v "$DATA:/var/lib/hitpr" "$ctr" -- \
    bash -c "exec -a hitpr-server-image-check-$PORT hitpr-server --listen 127.0.0.1:$PORT --metrics-listen ''" \
    >>"$WORK/server.log" 2>&1 &
  SERVER=$!
  for _ in $(seq 1 600); do
    if "$CLI" --server "127.0.0.1:$PORT" health >/dev/null 2>&1; then return 0; fi
    kill -0 "$SERVER" 2>/dev/null || { tail -20 "$WORK/server.log"; echo "image-check: FAILED: the server exited" >&2; exit 1; }
    sleep 0.5
  done
  echo "image-check: FAILED: not SERVING after 300 s" >&2
  exit 1
}
stop_server() {
  pkill -TERM -f "^hitpr-server-image-check-$PORT"
  local rc=0
  wait "$SERVER" || rc=$?
  [ "$rc" -eq 0 ] || { tail -20 "$WORK/server.log"; echo "image-check: FAILED: SIGTERM gave exit $rc, not 0" >&2; exit 1; }
  log "SIGTERM: drained, exit 0"
}
start_server
uid=$(ps -o uid= -p "$(pgrep -f "^hitpr-server-image-check-$PORT" | head -1)" | tr -d ' ')
log "SERVING from outside on 127.0.0.1:$PORT, as uid $uid"
[ "$uid" = "10001" ] || { echo "image-check: FAILED: the server runs as uid $uid, not 10001" >&2; exit 1; }
inside=$(buildah run --isolation chroot --network host "$ctr" -- env HITPR_SERVER="127.0.0.1:$PORT" hitpr health 2>&1)
log "hitpr health inside the image (the HEALTHCHECK): $inside"
echo "$inside" | grep -q SERVING || { echo "image-check: FAILED: the HEALTHCHECK command" >&2; exit 1; }

SEQ="../shared/data/kitti-bev/06"
want=50
if [ -d "$SEQ" ]; then
  "$CLI" --server "127.0.0.1:$PORT" ingest --map image-check --format kitti-bev --limit $want "$SEQ" >"$WORK/ingest.log" 2>&1
  # A fresh store numbers the places from 1 in frame order: frame 000009 is place 10.
  top=$("$CLI" --server "127.0.0.1:$PORT" query --map image-check --format kitti-bev --k 1 --json \
    "$SEQ/imgs/000009.png" | /usr/bin/python3 -c 'import json,sys; print(json.loads(sys.stdin.readline())["matches"][0]["place_id"])')
  frame=000009
  [ "$top" = "10" ] || { echo "image-check: FAILED: frame $frame found place $top at rank 1, not 10" >&2; exit 1; }
  log "ingested $want kitti-bev frames of 06 from outside; query of frame $frame: rank 1 = place $top (its own)"
else
  want=0
  log "../shared/data/kitti-bev/06 is absent: ingest and query skipped"
fi
stop_server

# 4. Again on the same volume.
start_server
n=$("$CLI" --server "127.0.0.1:$PORT" stats --json | /usr/bin/python3 -c 'import json,sys; print(sum(m["places"] for m in json.load(sys.stdin)["maps"] if m["name"] == "image-check"))')
log "restarted on the same volume: map image-check holds ${n:-0} places (want $want)"
[ "${n:-0}" -eq "$want" ] || { echo "image-check: FAILED: the places did not survive the restart" >&2; exit 1; }
stop_server
log "OK in $(( $(date +%s) - t_all )) s; image ${size}"
