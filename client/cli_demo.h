#pragma once

// `hitpr demo [--kitti-bev SEQ_FOLDER] [--queries 20]`: builds a map from one drive (a synthetic
// street loop, or a kitti-bev sequence) and queries it with revisits, each verified, printing
// what it found against the ground truth.

#include <CLI/CLI.hpp>
#include <string>

#include "client/map_client.h"

namespace hitpr::client {

struct DemoArgs {
  std::string kitti_bev;  // empty: the synthetic loop
  int queries = 20;
};

CLI::App* AddDemoCommand(CLI::App& app, DemoArgs& args);
int RunDemo(MapClient& client, const DemoArgs& args);

}  // namespace hitpr::client
