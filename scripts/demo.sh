#!/usr/bin/env bash
# README command (1): install the dependencies, build, and run the main job on embedded
# defaults. At this stage the main job is the point-cloud tool on a synthetic street scan
# that the project generates itself (no real data is needed or shipped).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install-deps.sh
bash scripts/build.sh
BIN=build/bin
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
"$BIN/hitpr-cloud" synth "$work/scan.bin" --x 40 --y 0
"$BIN/hitpr-cloud" info "$work/scan.bin"
"$BIN/hitpr-cloud" prep "$work/scan.bin" "$work/scan_pnv.bin" --pipeline pnv
"$BIN/hitpr-cloud" info "$work/scan_pnv.bin"
"$BIN/hitpr-cloud" prep "$work/scan.bin" "$work/scan_bev.png" --pipeline bev
"$BIN/hitpr-cloud" convert "$work/scan.bin" "$work/scan.pcd"
"$BIN/hitpr-cloud" info "$work/scan.pcd"
