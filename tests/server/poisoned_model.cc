#include "tests/server/poisoned_model.h"

#include <limits>

#include "model/internal/checkpoint.h"

namespace hitpr::server::testing {

bool WriteNanModel(const std::string& path) {
  auto config = model::NamedConfig("tiny");
  if (!config.ok()) return false;
  model::internal::HiTPRNet net(*config);
  {
    torch::NoGradGuard no_grad;
    net->aggregate->lin->weight.fill_(std::numeric_limits<float>::quiet_NaN());
  }
  return model::internal::SaveCheckpoint(net, path).ok();
}

}  // namespace hitpr::server::testing
