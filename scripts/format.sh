#!/usr/bin/env bash
# Formats (or with --check, verifies) every C++ source with the committed .clang-format.
set -euo pipefail
cd "$(dirname "$0")/.."
mode=(-i)
[ "${1:-}" = "--check" ] && mode=(--dry-run --Werror)
git ls-files '*.h' '*.cc' | xargs -r clang-format "${mode[@]}"
