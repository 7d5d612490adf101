#include "client/cli_common.h"

#include <cmath>
#include <cstdio>

#include "absl/strings/str_cat.h"

namespace hitpr::client {

// The pipeline the server's model takes BEV-style input in ("bev" from a server that does
// not say).
std::string ModelBevPipeline(MapClient& client) {
  auto stats = client.GetStats();
  return stats.ok() && !stats->bev_pipeline().empty() ? stats->bev_pipeline() : "bev";
}

absl::StatusOr<v1::MapInfo> EnsureMap(MapClient& client, const std::string& map,
                                      const std::string& pipeline, const std::string& sensor) {
  v1::MapSettings settings;
  settings.set_pipeline(pipeline);
  settings.set_sensor(sensor);
  auto created = client.CreateMap(map, settings);
  if (created.ok()) {
    std::fprintf(stderr, "created map '%s' (pipeline %s%s%s)\n", map.c_str(),
                 created->settings().pipeline().c_str(), sensor.empty() ? "" : ", sensor ",
                 sensor.c_str());
    return created;
  }
  if (created.status().code() != absl::StatusCode::kAlreadyExists) return created.status();
  auto maps = client.ListMaps();
  if (!maps.ok()) return maps.status();
  for (const auto& m : maps->maps())
    if (m.name() == map) return m;
  return absl::NotFoundError(absl::StrCat("map '", map, "' vanished"));
}

// A match's verification as the CLI prints it.
const char* Verdict(const v1::Match& m) {
  switch (m.verification()) {
    case v1::Match::VERIFICATION_VERIFIED:
      return "verified";
    case v1::Match::VERIFICATION_REJECTED:
      return "rejected";
    case v1::Match::VERIFICATION_NOT_VERIFIABLE:
      return "no-geometry";
    case v1::Match::VERIFICATION_NOT_CHECKED:
      return "not-checked";
    default:
      return "-";
  }
}

// The heading (radians) of a unit quaternion (w, x, y, z).
double YawOfQuaternion(double w, double x, double y, double z) {
  return std::atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
}

double YawDegrees(const v1::Orientation& q) {
  return YawOfQuaternion(q.w(), q.x(), q.y(), q.z()) * 180 / M_PI;
}

}  // namespace hitpr::client
