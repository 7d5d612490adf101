#pragma once

// `hitpr map reembed --map M --model VERSION [--place-views N] [--watch]` and
// `hitpr job watch ID | list`
// (docs/lifecycle.md): background jobs on the server, followed with a progress bar.

#include <CLI/CLI.hpp>
#include <cstdint>
#include <string>

#include "client/map_client.h"

namespace hitpr::client {

struct JobArgs {
  CLI::App* reembed = nullptr;  // under `map`
  CLI::App* watch = nullptr;
  CLI::App* list = nullptr;
  std::string map;
  std::string model;
  int place_views = -1;  // reembed --place-views; -1: not given
  uint64_t id = 0;
  bool follow = false;  // reembed --watch
  double poll_s = 1;
};

// Adds `reembed` to the `map` command and the `job` command to `app`; returns `job`.
CLI::App* AddJobCommands(CLI::App& app, CLI::App& map, JobArgs& args);
// Runs whichever of them was parsed; -1 when none was.
int RunJob(MapClient& client, const JobArgs& args);

}  // namespace hitpr::client
