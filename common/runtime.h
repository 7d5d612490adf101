#pragma once

namespace hitpr {

// LibTorch (OpenMP) and OpenBLAS (pthreads) each keep their own worker threads. With
// OpenMP's default spin-waiting, idle OpenMP workers burn the cores that OpenBLAS needs:
// measured on the 2-core CPU, the lite model ran at 7 clouds/s spinning and 20 clouds/s with
// OMP_WAIT_POLICY=PASSIVE. libgomp reads the variable once at load time, so binaries call
// this first thing in main(): when the variable is unset it sets PASSIVE and re-executes the
// program (same pid, same arguments). An explicit setting by the user is left alone.
void EnsurePassiveOpenMpWait(char** argv);

// glibc serves allocations above its mmap threshold with fresh mmap()s whose pages fault in
// on first touch, and unmaps them on free. LibTorch's per-forward tensors of a few MB each
// hit that on every call: measured on the lite model, 63 ms per cloud against 24 ms once the
// threshold is raised (a big allocation early in a process raises it by accident, which is why
// benchmarks looked faster than servers). Raises the mmap threshold to 256 MB and the trim
// threshold to 1 GB, so freed tensor memory is reused instead. Process-wide; idempotent.
void ConfigureAllocatorForTensors();

}  // namespace hitpr
