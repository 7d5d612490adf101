#!/usr/bin/env bash
# Installs the client from this build into a temporary prefix and builds a consumer against it.
set -euo pipefail
build="$1"; src="$2"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
cmake --install "$build" --prefix "$tmp/prefix" --component Unspecified > "$tmp/install.log"
cmake -S "$src/tests/client/consumer" -B "$tmp/b" -G Ninja -DCMAKE_PREFIX_PATH="$tmp/prefix" > "$tmp/cfg.log" 2>&1 || { cat "$tmp/cfg.log"; exit 1; }
ninja -C "$tmp/b" > "$tmp/build.log" 2>&1 || { tail -30 "$tmp/build.log"; exit 1; }
"$tmp/b/consumer"
