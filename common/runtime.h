#pragma once

namespace hitpr {

// LibTorch (OpenMP) and OpenBLAS (pthreads) each keep their own worker threads. With
// OpenMP's default spin-waiting, idle OpenMP workers burn the cores that OpenBLAS needs:
// measured on the 2-core CPU, the lite model ran at 7 clouds/s spinning and 20 clouds/s with
// OMP_WAIT_POLICY=PASSIVE. libgomp reads the variable once at load time, so binaries call
// this first thing in main(): when the variable is unset it sets PASSIVE and re-executes the
// program (same pid, same arguments). An explicit setting by the user is left alone.
void EnsurePassiveOpenMpWait(char** argv);

}  // namespace hitpr
