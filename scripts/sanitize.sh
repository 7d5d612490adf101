#!/usr/bin/env bash
# Builds the server, client and bag tests (and the PointCloud2 decoder's) with a sanitizer and
# runs them:
#   scripts/sanitize.sh address   AddressSanitizer + UndefinedBehaviorSanitizer (build-asan/)
#   scripts/sanitize.sh thread    ThreadSanitizer (build-tsan/)
# The system libraries (LibTorch, gRPC, FAISS, SQLite) are not instrumented; leak checking is
# off because they keep process-lifetime allocations that LeakSanitizer reports at exit.
set -euo pipefail
cd "$(dirname "$0")/.."
# ccache: paths relative to the checkout, so another clone (CI) hits the same cache entries.
export CCACHE_BASEDIR="${CCACHE_BASEDIR:-$PWD}" CCACHE_NOHASHDIR="${CCACHE_NOHASHDIR:-1}"
mode="${1:-address}"
case "$mode" in
  address) dir=build-asan ;;
  thread) dir=build-tsan ;;
  *) echo "usage: sanitize.sh address|thread" >&2; exit 2 ;;
esac
cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DHITPR_SANITIZE="$mode" >/dev/null
ninja -C "$dir" hitpr_server_test hitpr_client_test hitpr_bag_test hitpr_common_test hitpr-server hitpr
export ASAN_OPTIONS="detect_leaks=0:abort_on_error=0:halt_on_error=1:detect_odr_violation=0"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
# Suppressions: races inside uninstrumented system libraries only (see the file).
export TSAN_OPTIONS="halt_on_error=1:second_deadlock_stack=1:report_signal_unsafe=0:suppressions=$PWD/tests/tsan.supp"
# The suites of the server and the client (the model's own suite trains networks, which
# takes too long instrumented; the fuzz targets run under ASan in fuzz_smoke).
ctest --test-dir "$dir" --output-on-failure -j2 --timeout 900 -R '^(PointCloud2Test|BagTest|BagFormatTest|MessagesTest|TrajectoryTest|TfTreeTest|PoseFileTest|ChangeFollowerTest|CoreTest|ReembedTest|SnapshotTest|VerifyTest|StoreTest|IndexTest|IvfScanTest|BatcherTest|ServiceTest|StartupTest|ConfigTest|ServerConfigTest|MapClient|CliTest|SecureServerTest|MetricsTest|TokenTable|PostgresStoreTest|ReplicaTest|ReplicaFailoverTest|PlaceCacheTest)'
