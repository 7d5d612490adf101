#!/usr/bin/env bash
# GPU check for model/: builds common/, pointcloud/ and model/ alone (HITPR_MODEL_ONLY) against
# the LibTorch inside the machine's PyTorch, runs the model tests on CUDA, and benchmarks the
# paper and lite configurations at batch 1/16/64 in fp32 and bf16. Meant to finish in ~8 min.
#
# A GPU machine has PyTorch but not Debian's abseil/libpng/GoogleTest. Prepare them here first
# (this machine reaches Debian's archive; the GPU machine reaches nothing):
#   scripts/gpu-check.sh --prepare      # downloads the .debs into .gpu/debs (git-ignored)
# then run on the GPU machine with .gpu carried:
#   scripts/gpu-check.sh                # writes logs and bench JSON to $OUT (or ./gpu-out)
set -uo pipefail
cd "$(dirname "$0")/.."

if [ "${1:-}" = "--prepare" ]; then
  mkdir -p .gpu/debs
  (cd .gpu/debs && apt-get download libabsl-dev libabsl20220623 libgtest-dev libgmock-dev \
      libpng-dev libpng16-16 zlib1g-dev)
  ls -la .gpu/debs
  exit 0
fi

OUT="${OUT:-$PWD/gpu-out}"
mkdir -p "$OUT"
log() { echo "[gpu-check $(date +%T)] $*" | tee -a "$OUT/gpu-check.log"; }
PY=python3
TORCH_PREFIX=$($PY -c 'import torch; print(torch.utils.cmake_prefix_path)') || {
  log "no PyTorch on this machine"; exit 1; }
ABI=$($PY -c 'import torch; print(int(torch._C._GLIBCXX_USE_CXX11_ABI))')
log "torch $($PY -c 'import torch; print(torch.__version__, torch.version.cuda)') cxx11_abi=$ABI"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee -a "$OUT/gpu-check.log"
if [ "$ABI" != "1" ]; then
  log "this PyTorch uses the pre-C++11 string ABI; Debian's abseil cannot link with it"; exit 1
fi

DEPS=/tmp/hitpr-deps
rm -rf "$DEPS" && mkdir -p "$DEPS"
for deb in .gpu/debs/*.deb; do dpkg -x "$deb" "$DEPS"; done
export LD_LIBRARY_PATH="$DEPS/usr/lib/x86_64-linux-gnu:${LD_LIBRARY_PATH:-}"

BUILD=build-gpu
cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE=Release -DHITPR_MODEL_ONLY=ON \
  -DCMAKE_PREFIX_PATH="$TORCH_PREFIX;$DEPS/usr;$DEPS/usr/lib/x86_64-linux-gnu/cmake" \
  -DPNG_LIBRARY="$DEPS/usr/lib/x86_64-linux-gnu/libpng16.so" -DPNG_PNG_INCLUDE_DIR="$DEPS/usr/include" \
  -DZLIB_LIBRARY="$DEPS/usr/lib/x86_64-linux-gnu/libz.so" -DZLIB_INCLUDE_DIR="$DEPS/usr/include" \
  > "$OUT/cmake.log" 2>&1 || { log "cmake failed"; tail -30 "$OUT/cmake.log"; exit 1; }
cmake --build "$BUILD" -j "$(nproc)" --target hitpr_model_test hitpr-model > "$OUT/build.log" 2>&1 || {
  log "build failed"; tail -40 "$OUT/build.log"; exit 1; }
log "built"

HITPR_TEST_DEVICE=cuda:0 timeout 120 "$BUILD/bin/hitpr_model_test" > "$OUT/model-test-cuda.log" 2>&1
log "model tests on cuda:0: $(tail -1 "$OUT/model-test-cuda.log")"

for cfg in paper lite; do
  for prec in fp32 bf16; do
    timeout 150 "$BUILD/bin/hitpr-model" bench --config "$cfg" --device cuda:0 --precision "$prec" \
      --batch 1,16,64 --repeats 5 --json | tee -a "$OUT/bench.jsonl"
  done
done
log "done"
