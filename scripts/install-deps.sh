#!/usr/bin/env bash
# Installs every Debian 12 package hitpr needs and makes OpenBLAS the active BLAS/LAPACK.
# Idempotent; run as root (or with sudo). Fails loudly if any step does not take.
set -euo pipefail

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

# --runtime: only what the built binaries load (the container's runtime stage); the build
# and test packages otherwise. tests/deploy/check_deploy.py checks RUNTIME_PACKAGES against
# the shared libraries the binaries really need.
RUNTIME_PACKAGES=(
  libtorch1.13 libgrpc++1.51 libgrpc29 libprotobuf32 libabsl20220623
  libspdlog1.10 libfmt9 libyaml-cpp0.7 libsqlite3-0 libpng16-16 libcpp-httplib0.11 libssl3
  libopenblas0-openmp libgomp1 libstdc++6 libpq5
  liblz4-1 libzstd1 zlib1g
  librosbag4d librosbag-storage4d libroscpp-serialization0d librostime1d libcpp-common0d
)

PACKAGES=(
  build-essential cmake ninja-build ccache pkg-config git
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libabsl-dev
  libtorch-dev
  libfaiss-dev
  libspdlog-dev libfmt-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  libcli11-dev libyaml-cpp-dev nlohmann-json3-dev libsqlite3-dev libpng-dev
  libopenblas0-openmp
  python3-grpcio python3-grpc-tools python3-numpy python3-yaml
  libcpp-httplib-dev openssl libssl-dev
  libeigen3-dev libnanoflann-dev
  libpq-dev postgresql
  clang libclang-rt-14-dev clang-format
  liblz4-dev libzstd-dev zlib1g-dev sqlite3
  # ROS 1 (Debian's): bags through librosbag, the hitpr_ros node and its test (roscore), and
  # the independent bag writer of the tests (python3-rosbag with the message modules).
  librosbag-dev libroscpp-dev ros-core libsensor-msgs-dev libnav-msgs-dev libgeometry-msgs-dev
  libstd-msgs-dev ros-message-generation catkin python3-genmsg python3-gencpp
  python3-rosbag python3-sensor-msgs python3-nav-msgs python3-geometry-msgs python3-tf2-msgs
)

if [ "${1:-}" = "--runtime" ]; then
  PACKAGES=("${RUNTIME_PACKAGES[@]}")
elif [ "${1:-}" = "--list-runtime" ]; then
  echo "${RUNTIME_PACKAGES[@]}"
  exit 0
elif [ -n "${1:-}" ]; then
  echo "usage: install-deps.sh [--runtime | --list-runtime]" >&2
  exit 2
fi

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -gt 0 ]; then
  echo "install-deps: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  # A fresh machine has no package lists yet; refresh them once.
  $SUDO apt-get update -q
  $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
  if [ "${1:-}" = "--runtime" ]; then $SUDO rm -rf /var/lib/apt/lists/*; fi
else
  echo "install-deps: all ${#PACKAGES[@]} packages already installed"
fi

# Debian's libtorch and faiss link libblas.so.3 / liblapack.so.3 (and libtorch libopenblas.so.0)
# through the alternatives system. The reference BLAS is ~30x slower than OpenBLAS for the same
# LibTorch matmul. The OpenMP build of OpenBLAS, not the pthread one: it shares libgomp's
# threads with LibTorch, FAISS and hitpr's own loops, where the pthread build's pool spins on
# the cores they need (measured: the default model's forward pass 42.7 -> 35.3 ms at batch 1 on
# 2 cores, docs/benchmarks.md), and it runs single-threaded inside their parallel regions.
arch_triplet="$(dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || gcc -dumpmachine 2>/dev/null || echo "$(uname -m)-linux-gnu")"
openblas_dir="/usr/lib/${arch_triplet}/openblas-openmp"
for lib in libblas.so.3 liblapack.so.3 libopenblas.so.0; do
  target="${openblas_dir}/${lib}"
  if [ ! -e "$target" ]; then
    echo "install-deps: ERROR: $target is missing; libopenblas0-openmp did not install" >&2
    exit 1
  fi
  $SUDO update-alternatives --set "${lib}-${arch_triplet}" "$target" >/dev/null
  active="$(readlink -f "/usr/lib/${arch_triplet}/${lib}")"
  if [ "$active" != "$(readlink -f "$target")" ]; then
    echo "install-deps: ERROR: ${lib} resolves to $active, expected OpenBLAS ($target)" >&2
    exit 1
  fi
done
echo "install-deps: BLAS/LAPACK -> OpenBLAS (OpenMP) verified"

# The tests' independent ROS 2 bag writers (npm: @mcap/core, @foxglove/rosmsg2-serialization,
# @foxglove/cdr), pinned by tests/bag/writers/package-lock.json. Node and npm come with the
# machine, not from Debian here; without them the bag tests that need these writers skip.
writers="$(cd "$(dirname "$0")/.." && pwd)/tests/bag/writers"
if [ "${1:-}" = "" ] && [ -f "$writers/package-lock.json" ]; then  # not in the image's build stage
  if command -v npm > /dev/null 2>&1; then
    if [ ! -d "$writers/node_modules/@mcap/core" ]; then
      (cd "$writers" && npm ci --no-audit --no-fund --loglevel=error)
    fi
    echo "install-deps: test bag writers in $writers/node_modules"
  else
    echo "install-deps: WARNING: no npm; the ROS 2 bag tests will skip" >&2
  fi
fi
