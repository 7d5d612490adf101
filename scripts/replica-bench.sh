#!/usr/bin/env bash
# Runs `hitpr-server-bench replicas` (docs/replicas.md) against a throwaway PostgreSQL: initdb
# in a temporary folder (as the postgres user when run as root), a free port, fsync on (the
# default: acks wait for PostgreSQL's own durable commit), stopped and removed at the end.
#   scripts/replica-bench.sh [bench options, e.g. --places 100000 --samples 500]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN="$(ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -1)"
[ -x "$BIN/initdb" ] || { echo "replica-bench: PostgreSQL is not installed (scripts/install-deps.sh)" >&2; exit 1; }
BENCH="${HITPR_BUILD_DIR:-build}/bin/hitpr-server-bench"
[ -x "$BENCH" ] || { echo "replica-bench: build first (scripts/build.sh)" >&2; exit 1; }
DIR="$(mktemp -d /tmp/hitpr-replica-bench.XXXXXX)"
AS=()
if [ "$(id -u)" -eq 0 ]; then
  chown postgres "$DIR"
  AS=(runuser -u postgres --)
fi
PORT="$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')"
cleanup() { "${AS[@]}" "$BIN/pg_ctl" -D "$DIR/db" -m fast -w stop >/dev/null 2>&1 || true; rm -rf "$DIR"; }
trap cleanup EXIT
"${AS[@]}" "$BIN/initdb" -D "$DIR/db" -A trust -U hitpr -E UTF8 >"$DIR/initdb.log"
"${AS[@]}" "$BIN/pg_ctl" -D "$DIR/db" -l "$DIR/pg.log" -w \
  -o "-p $PORT -k $DIR -c listen_addresses=127.0.0.1 -c shared_buffers=512MB" start >/dev/null
echo "PostgreSQL $("$BIN/postgres" --version | awk '{print $3}') on 127.0.0.1:$PORT (fsync on)"
"$BENCH" replicas --store "postgresql://hitpr@127.0.0.1:$PORT/postgres" "$@"
