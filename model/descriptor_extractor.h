#pragma once

// The descriptor facade: the only part of model/ that other folders see. No torch type
// appears here (pimpl), so including it costs nothing at compile time.
//
// Thread safety: Extract may be called from any thread; calls are serialised internally (the
// extractor owns one device and one set of reusable buffers). A server runs it from its
// batcher worker and batches requests itself.

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "common/point_cloud.h"
#include "model/config.h"

namespace hitpr::model {

struct DescriptorExtractorOptions {
  // Checkpoint written by hitpr-model train. Empty: a random-initialised network of
  // `config` (seeded by `seed`), for tests and for the random-weights baseline.
  std::string checkpoint;
  std::string config = "paper";  // only used without a checkpoint; a checkpoint has its own
  // "key=value,..." applied to `config` (see ApplyOverrides); with a checkpoint, only the
  // fields no weight depends on (InferenceOnlyChange: the polar spectrum, query_rotations).
  std::string config_overrides;
  // Without a checkpoint, for a configuration with local spectra (local_words > 0): the
  // checkpoint whose local-spectra codebook the random-initialised network takes (the random
  // baseline of a derived model keeps its fitted handcrafted part). Required then.
  std::string codebook_from;
  uint64_t seed = 1;
  // "auto" (the first CUDA device if there is one, else the CPU), "cpu" or "cuda:N". A CUDA
  // device on a machine without one is an error, never a silent CPU fallback.
  std::string device = "auto";
  int threads = 0;                 // CPU threads for LibTorch (and OpenMP); 0 = all cores
  std::string precision = "fp32";  // fp32; bf16 and fp16 on CUDA only
  int max_batch = 16;              // clouds per forward pass
  // Query-time rotation copies (HiTPRConfig::query_rotations); 0 keeps the checkpoint's.
  int query_rotations = 0;
};

// Row-major [count, dim] unit-norm descriptors.
struct Descriptors {
  int count = 0;
  int dim = 0;
  std::vector<float> values;
  const float* row(int i) const { return values.data() + static_cast<std::size_t>(i) * dim; }
};

class DescriptorExtractor {
 public:
  static absl::StatusOr<std::unique_ptr<DescriptorExtractor>> Create(
      const DescriptorExtractorOptions& options);
  ~DescriptorExtractor();
  DescriptorExtractor(const DescriptorExtractor&) = delete;
  DescriptorExtractor& operator=(const DescriptorExtractor&) = delete;

  // Each cloud must be model input: exactly config().num_points finite points (run a
  // preprocessing pipeline first). InvalidArgument names the cloud index and what is wrong.
  absl::StatusOr<Descriptors> Extract(absl::Span<const PointCloud> clouds);

  const HiTPRConfig& config() const;
  int dim() const { return config().descriptor_dim(); }
  std::string model_version() const;  // "<config>-<hash of config + weights>"
  std::string device() const;         // "cpu" or "cuda:N"
  int max_batch() const;

 private:
  struct Impl;
  explicit DescriptorExtractor(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
};

// Where the shipped default checkpoint lives: the installed or source-tree path of
// model/default/hitpr-default.pt (empty when none is found). The library reads no
// environment: the binaries' mains map HITPR_MODEL onto their options.
std::string DefaultCheckpointPath();

// Sets LibTorch intra-op and OpenMP thread counts together (LibTorch's first use otherwise
// resets OpenMP to one thread, which also throttles FAISS in the same process). 0 = all cores.
void SetComputeThreads(int threads);

}  // namespace hitpr::model
