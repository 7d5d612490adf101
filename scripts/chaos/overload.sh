#!/usr/bin/env bash
# Overload: the server on its defaults (shipped model) is measured unloaded with one closed-
# loop worker, then offered 10x that rate with `hitpr bench --rate`; prints both bench
# reports, the server's rejection counters and its peak RSS. 127.0.0.1 only; ~1 minute.
#   scripts/chaos/overload.sh BUILD_DIR KITTI_BEV_SEQUENCE [SECONDS]
set -euo pipefail
B="$1"; SEQ="$2"; DUR="${3:-15}"
DATA="$(mktemp -d /tmp/hitpr_overload.XXXXXX)"
PORT=$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
export HITPR_SERVER="127.0.0.1:$PORT"
"$B/bin/hitpr-server" --listen "$HITPR_SERVER" --data-dir "$DATA" --metrics-listen "" --log-level error &
PID=$!
trap 'kill -TERM $PID 2>/dev/null || true; wait $PID 2>/dev/null || true; rm -rf "$DATA"' EXIT
for _ in $(seq 1 600); do "$B/bin/hitpr" health >/dev/null 2>&1 && break; sleep 0.1; done
"$B/bin/hitpr" ingest --map ov --format kitti-bev --limit 300 "$SEQ" >/dev/null
echo "== unloaded: 1 closed-loop worker, ${DUR} s"
"$B/bin/hitpr" bench --map ov --format kitti-bev --concurrency 1 --duration "$DUR" "$SEQ" | tee /tmp/hitpr_unloaded.txt
CAP=$(grep -oE '[0-9.]+ ok/s' /tmp/hitpr_unloaded.txt | grep -oE '^[0-9.]+')
RATE=$(/usr/bin/python3 -c "print(round(10 * $CAP, 1))")
echo "== overload: ${RATE} req/s offered (10x ${CAP}), 64 workers, ${DUR} s"
"$B/bin/hitpr" --deadline-ms 2000 bench --map ov --format kitti-bev --concurrency 64 --rate "$RATE" --duration "$DUR" "$SEQ"
"$B/bin/hitpr" stats
grep -E 'VmHWM|VmRSS' /proc/$PID/status
