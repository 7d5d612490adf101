#pragma once

// hitpr-model bench as a library object: one network of a configuration on one device and
// precision, timed stage by stage (cells, short-range, long-range, aggregation, the polar
// spectrum, the local spectra) on random model-input clouds. Torch-free interface (pimpl);
// the library prints nothing. Not thread-safe: one caller runs it.

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "model/config.h"

namespace hitpr::model {

struct BenchOptions {
  HiTPRConfig config;
  std::string device = "auto";     // auto, cpu, cuda:N
  std::string precision = "fp32";  // fp32, bf16, fp16
  int threads = 0;                 // compute threads (0: LibTorch's default)
  int repeats = 5;                 // timed runs per batch size (one more warms up)
};

// Medians over the repeats, per cloud.
struct BenchRow {
  int batch = 0;
  double clouds_per_s = 0, ms_per_cloud = 0;
  double ms_cells = 0, ms_srt = 0, ms_lrt = 0, ms_aggregate = 0, ms_polar = 0, ms_local = 0;
  double gflops = 0;  // achieved: the analytic FLOP count over the time
};

class BenchRunner {
 public:
  // InvalidArgument naming the option for a bad device, precision, threads or repeats.
  static absl::StatusOr<std::unique_ptr<BenchRunner>> Create(const BenchOptions& options);
  ~BenchRunner();

  const std::string& device() const;  // as resolved ("cpu", "cuda:0")
  int threads() const;                // compute threads in use
  double gflop_per_cloud() const;     // CountFlops(config)
  double peak_gflops() const;         // best of large matmuls on the same device and precision
  // One batch size, 1..1024: `repeats` timed runs after a warm-up.
  absl::StatusOr<BenchRow> Run(int batch);

 private:
  struct Impl;
  explicit BenchRunner(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

}  // namespace hitpr::model
