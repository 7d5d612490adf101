#pragma once

// hitpr-server configuration: embedded defaults, then a YAML file (--config FILE), then
// HITPR_* environment variables, then command-line flags (the flag wins). Only main() calls
// this; libraries take the resulting structs.

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/server_config.h"

namespace hitpr::server {

struct LoadedConfig {
  ServerConfig server;
  std::string log_level = "info";
  std::vector<std::pair<std::string, std::string>> effective;  // key -> value, for the log
  bool help_shown = false;
  std::string model_note;  // how the model was chosen (e.g. no default checkpoint found)
};

// `env` is the environment to read (tests pass their own); argv as given to main.
absl::StatusOr<LoadedConfig> LoadServerConfig(
    int argc, char** argv, const std::vector<std::pair<std::string, std::string>>& env);

}  // namespace hitpr::server
