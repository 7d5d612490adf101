#!/usr/bin/env bash
# Installs every Debian 12 package hitpr needs and makes OpenBLAS the active BLAS/LAPACK.
# Idempotent; run as root (or with sudo). Fails loudly if any step does not take.
set -euo pipefail

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi

PACKAGES=(
  build-essential cmake ninja-build ccache pkg-config git
  libgrpc++-dev protobuf-compiler-grpc libprotobuf-dev protobuf-compiler
  libabsl-dev
  libtorch-dev
  libfaiss-dev
  libspdlog-dev libfmt-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  libcli11-dev libyaml-cpp-dev nlohmann-json3-dev libsqlite3-dev libpng-dev
  libopenblas0-pthread
  python3-grpcio python3-grpc-tools python3-numpy python3-yaml
  libcpp-httplib-dev openssl
  clang libclang-rt-14-dev
)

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
else
  echo "install-deps: all ${#PACKAGES[@]} packages already installed"
fi

# Debian's libtorch and faiss link libblas.so.3 / liblapack.so.3 through the alternatives
# system. The reference BLAS is ~30x slower than OpenBLAS for the same LibTorch matmul.
arch_triplet="$(dpkg-architecture -qDEB_HOST_MULTIARCH 2>/dev/null || gcc -dumpmachine)"
openblas_dir="/usr/lib/${arch_triplet}/openblas-pthread"
for lib in libblas.so.3 liblapack.so.3; do
  target="${openblas_dir}/${lib}"
  if [ ! -e "$target" ]; then
    echo "install-deps: ERROR: $target is missing; libopenblas0-pthread did not install" >&2
    exit 1
  fi
  $SUDO update-alternatives --set "${lib}-${arch_triplet}" "$target" >/dev/null
  active="$(readlink -f "/usr/lib/${arch_triplet}/${lib}")"
  if [ "$active" != "$(readlink -f "$target")" ]; then
    echo "install-deps: ERROR: ${lib} resolves to $active, expected OpenBLAS ($target)" >&2
    exit 1
  fi
done
echo "install-deps: BLAS/LAPACK -> OpenBLAS (pthread) verified"
