#!/usr/bin/env bash
# Installs the client from this build into a temporary prefix and builds a consumer against it;
# the installed client ships no verification code (pointcloud/registration.h is the server's).
set -euo pipefail
build="$1"; src="$2"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
cmake --install "$build" --prefix "$tmp/prefix" --component Unspecified > "$tmp/install.log"
if [ -e "$tmp/prefix/include/pointcloud/registration.h" ]; then
  echo "the installed client ships pointcloud/registration.h"; exit 1
fi
lib="$(find "$tmp/prefix" -name 'libhitpr_pointcloud.a' | head -1)"
[ -n "$lib" ] || { echo "libhitpr_pointcloud.a was not installed"; exit 1; }
if nm -C "$lib" | grep -q 'hitpr::pointcloud::Register('; then
  echo "the installed libhitpr_pointcloud.a holds the registration code"; exit 1
fi
cmake -S "$src/tests/client/consumer" -B "$tmp/b" -G Ninja -DCMAKE_PREFIX_PATH="$tmp/prefix" > "$tmp/cfg.log" 2>&1 || { cat "$tmp/cfg.log"; exit 1; }
ninja -C "$tmp/b" > "$tmp/build.log" 2>&1 || { tail -30 "$tmp/build.log"; exit 1; }
"$tmp/b/consumer"
