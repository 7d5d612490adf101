#!/usr/bin/env bash
# Copies every shared library that the given binaries load (ldd's full closure) into OUT_DIR,
# except the C/C++ runtime that every Debian image has (libc6, libgcc-s1, libstdc++6). The
# container's runtime stage ships this folder instead of installing packages with all their
# dependencies: only what the binaries load (tests/deploy/check_deploy.py checks the closure).
#   scripts/bundle-libs.sh OUT_DIR BINARY...
set -euo pipefail
[ $# -ge 2 ] || { echo "usage: bundle-libs.sh OUT_DIR BINARY..." >&2; exit 2; }
out="$1"
shift
mkdir -p "$out"
base='^(ld-linux-x86-64\.so|libc\.so|libm\.so|libdl\.so|libpthread\.so|librt\.so|libresolv\.so|libutil\.so|libgcc_s\.so|libstdc\+\+\.so)'
for bin in "$@"; do
  if ! ldd "$bin" >/dev/null 2>&1; then continue; fi   # a script, or not dynamic
  ldd "$bin" | while read -r name arrow path _; do
    if [ "$arrow" != "=>" ]; then continue; fi
    if [ "$path" = "not" ]; then echo "bundle-libs: $bin: $name not found" >&2; exit 1; fi
    if [[ "$name" =~ $base ]]; then continue; fi
    # Under the name the loader asks for (libblas.so.3 resolves through alternatives).
    [ -e "$out/$name" ] || cp -L "$path" "$out/$name"
  done
done
