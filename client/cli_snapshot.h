#pragma once

// `hitpr snapshot save|create|download|restore|list|delete` (docs/lifecycle.md).

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

#include "client/map_client.h"

namespace hitpr::client {

struct SnapshotArgs {
  CLI::App* save = nullptr;
  CLI::App* create = nullptr;
  CLI::App* download = nullptr;
  CLI::App* restore = nullptr;
  CLI::App* list = nullptr;
  CLI::App* remove = nullptr;
  std::string map;                // save / create: one map ("" = all)
  std::vector<std::string> maps;  // restore: these maps ("" = all)
  std::string out;                // save / download
  std::string file;               // restore
  std::string id;                 // download / delete
  bool replace = false;
  bool json = false;
};

// Adds `snapshot` and its subcommands to `app`; returns the `snapshot` command.
CLI::App* AddSnapshotCommands(CLI::App& app, SnapshotArgs& args);
int RunSnapshot(MapClient& client, const SnapshotArgs& args);

// Checks a downloaded snapshot file: its header and its SHA-256 (the server checks them again
// before a restore). OK, or what is wrong.
absl::Status VerifySnapshotFile(const std::string& path);

}  // namespace hitpr::client
