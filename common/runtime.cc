#include "common/runtime.h"

#include <malloc.h>
#include <unistd.h>

#include <cstdlib>

namespace hitpr {

void EnsurePassiveOpenMpWait(char** argv) {
  if (std::getenv("OMP_WAIT_POLICY") != nullptr) return;
  setenv("OMP_WAIT_POLICY", "PASSIVE", /*overwrite=*/0);
  execv("/proc/self/exe", argv);
  // exec failed (no /proc): carry on with the spinning default.
}

void ConfigureAllocatorForTensors() {
  mallopt(M_MMAP_THRESHOLD, 256 << 20);
  mallopt(M_TRIM_THRESHOLD, 1 << 30);
}

}  // namespace hitpr
