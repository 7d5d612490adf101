#!/usr/bin/env bash
# README command (2): install the dependencies, build, and run every test.
# Tests that need ../shared/data skip themselves when it is absent.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
bash scripts/build.sh
ctest --test-dir "${HITPR_BUILD_DIR:-build}" --output-on-failure -j2 --timeout 900
