#!/usr/bin/env bash
# Starts a real hitpr-server (random tiny model) on a free loopback port, runs the Python
# example client against it, stops the server. Args: BUILD_DIR SOURCE_DIR.
set -euo pipefail
build="$1"; src="$2"
data="$(mktemp -d)"
port=$(/usr/bin/python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$build/bin/hitpr-server" --listen "127.0.0.1:$port" --data-dir "$data" --model random \
  --model-config tiny --threads 1 --metrics-listen "" > "$data/server.log" 2>&1 &
pid=$!
trap 'kill $pid 2>/dev/null || true; wait $pid 2>/dev/null || true; rm -rf "$data"' EXIT
for _ in $(seq 1 100); do
  "$build/bin/hitpr" --server "127.0.0.1:$port" health >/dev/null 2>&1 && break
  sleep 0.2
done
PYTHONPATH="$build/python" /usr/bin/python3 "$src/python/example_client.py" "127.0.0.1:$port"
