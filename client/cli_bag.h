#pragma once

// `hitpr ingest|query --format rosbag|rosbag2`: a bag's clouds as places (bag/source.h), with
// the flags both subcommands share.

#include <CLI/CLI.hpp>
#include <functional>
#include <string>
#include <vector>

#include "client/map_client.h"

namespace hitpr::client {

struct BagArgs {
  std::string topic, pose_topic, frame, base_frame, poses, poses_format = "tum";
  double max_pose_gap = 0.2, every_m = 0, every_deg = 0;
};

// --topic, --pose-topic, --frame, --base-frame, --poses, --poses-format, --max-pose-gap,
// --every-m, --every-deg.
void AddBagOptions(CLI::App* command, BagArgs* args);

struct BagIngestArgs {
  std::string map, session, format, path, pipeline, sensor;
  int limit = 0;
  BagArgs bag;
};

// Streams the bag's places into `map`: each with its pose, stamp and the idempotency key
// "<session>/<topic>@<stamp_ns>" (session: the bag's file name by default), so that a rerun
// adds nothing twice. Prints a summary; exit status 0 only when every cloud was added or
// skipped by rule (spacing, no pose).
int IngestBag(MapClient& client, const BagIngestArgs& args);

// Calls `query(label, cloud)` for every place of each bag in `paths` (at most `limit` per bag,
// 0 = all); label "<bag>:<topic>@<stamp_ns>". Returns the first non-zero status of a query, 2
// for a bag that cannot be read.
int QueryBag(const BagArgs& args, const std::string& format, const std::vector<std::string>& paths,
             int limit, const std::function<int(const std::string&, v1::PointCloud)>& query);

}  // namespace hitpr::client
