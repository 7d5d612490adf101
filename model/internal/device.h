#pragma once

// "auto" | "cpu" | "cuda" | "cuda:N" to a torch device; a CUDA device on a machine without
// one is an error, never a silent CPU fallback. Internal to model/ (torch).

#include <torch/torch.h>

#include <string>

#include "absl/status/statusor.h"

namespace hitpr::model::internal {

absl::StatusOr<torch::Device> ResolveDevice(const std::string& name);

}  // namespace hitpr::model::internal
