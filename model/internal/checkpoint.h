#pragma once

// Checkpoint files: one LibTorch archive holding every parameter and buffer of a HiTPRNet
// (keys = the module's names with '.' written as '__'), the configuration as JSON
// ("hitpr__config") and the model version ("hitpr__version": config name + a 64-bit hash of
// the configuration and the weights). Internal to model/.

#include <map>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "model/config.h"
#include "model/internal/hitpr_net.h"

namespace hitpr::model::internal {

// Every parameter and buffer of `net` by its module name (the tensors themselves, not copies).
std::map<std::string, torch::Tensor> NamedState(HiTPRNet& net);

// Hash of the configuration JSON and every parameter/buffer (in name order), as
// "<config name>-<16 hex digits>".
std::string ModelVersion(HiTPRNet& net);

// Writes `net` (any device) with `extra` string entries (e.g. training metadata) to `path`
// atomically (write to a temporary, then rename).
absl::Status SaveCheckpoint(HiTPRNet& net, const std::string& path,
                            const std::map<std::string, std::string>& extra = {});

struct LoadedCheckpoint {
  HiTPRConfig config;
  HiTPRNet net{nullptr};
  std::string version;
  std::map<std::string, std::string> extra;
};

// Reads a checkpoint onto the CPU. Fails with the first key that is missing, unexpected, or
// of another shape than the configuration stored in the file implies. When `expected` is
// given, a checkpoint of another configuration is refused.
absl::StatusOr<LoadedCheckpoint> LoadCheckpoint(const std::string& path,
                                                const HiTPRConfig* expected = nullptr);

// The element-wise mean of the parameters and floating-point buffers (batch-norm running
// statistics included) of checkpoints of one configuration: weight averaging over one run's
// late checkpoints (Izmailov et al. 2018, "Averaging Weights Leads to Wider Optima"). Integer
// buffers take the last file's value; `extra` holds "averaged_from" (the files, comma-separated).
// Fails naming the file whose configuration differs from the first's, or that cannot be read.
absl::StatusOr<LoadedCheckpoint> AverageCheckpoints(const std::vector<std::string>& paths);

}  // namespace hitpr::model::internal
