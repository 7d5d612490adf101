#!/usr/bin/env bash
# Configures and builds hitpr into build/ (executables in build/bin/). Extra arguments go to
# CMake, e.g. scripts/build.sh -DHITPR_MODEL_ONLY=ON.
set -euo pipefail
cd "$(dirname "$0")/.."
# ccache: paths relative to the checkout, so another clone (CI) hits the same cache entries.
export CCACHE_BASEDIR="${CCACHE_BASEDIR:-$PWD}" CCACHE_NOHASHDIR="${CCACHE_NOHASHDIR:-1}"
BUILD_DIR="${HITPR_BUILD_DIR:-build}"
cmake -S . -B "$BUILD_DIR" -G Ninja -DCMAKE_BUILD_TYPE="${HITPR_BUILD_TYPE:-Release}" "$@" >/dev/null
# Two cores and ~2 GB per torch translation unit: the default parallelism is fine.
ninja -C "$BUILD_DIR"
