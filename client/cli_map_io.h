#pragma once

// `hitpr map export --map M --out DIR` and `hitpr map import DIR --map M`: a documented,
// versioned folder for other tools (docs/lifecycle.md):
//   manifest.json    format "hitpr-map-export", version 1, the map's settings, counts, models
//   places.jsonl     one place per line, in id order (row i of descriptors.npy)
//   descriptors.npy  float32 [places, dim]
//   geometry.bin     the places' HPG1 / HPG2 geometry blobs, back to back (offsets in places.jsonl)
//   sources.bin      the places' HPM2 (or HPM1) model sources, back to back (offsets in
//   places.jsonl),
//                    so that an imported map can be re-embedded; absent in older exports
// The manifest is written last: a folder without one is an interrupted export.

#include <CLI/CLI.hpp>
#include <string>

#include "client/map_client.h"

namespace hitpr::client {

struct MapIoArgs {
  CLI::App* create = nullptr;
  CLI::App* exp = nullptr;
  CLI::App* imp = nullptr;
  CLI::App* sensors = nullptr;
  CLI::App* rebuild = nullptr;
  bool drop_invalid = false;  // rebuild
  bool retrain = false;       // rebuild
  std::string map;
  std::string sensor;        // create: a sensor profile (pointcloud/sensors.h)
  uint32_t verify_dof = 0;   // create: 4 or 6 (0: the profile's choice)
  uint32_t place_views = 0;  // create: views kept per place (0: none)
  std::string pipeline;      // create: empty = the server model's
  std::string index_type;    // create: empty = the server's default
  uint32_t pca_dim = 0;      // create: IVF codes after PCA to this many dimensions (0: off)
  std::string dir;
  bool no_geometry = false;
  bool no_source = false;
};

CLI::App* AddMapIoCommands(CLI::App& app, MapIoArgs& args);
int RunMapIo(MapClient& client, const MapIoArgs& args);

}  // namespace hitpr::client
