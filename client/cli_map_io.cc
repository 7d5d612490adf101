#include "client/cli_map_io.h"

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "client/cli_common.h"
#include "common/npy.h"
#include "common/status.h"
#include "pointcloud/sensors.h"

namespace hitpr::client {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr int kFormatVersion = 1;

json SettingsJson(const v1::MapSettings& s) {
  return {{"pipeline", s.pipeline()},
          {"index_type", s.index_type()},
          {"hnsw_m", s.hnsw_m()},
          {"ivf_nlist", s.ivf_nlist()},
          {"ivf_nprobe", s.ivf_nprobe()},
          {"pca_dim", s.pca_dim()},
          {"store_geometry", s.store_geometry()},
          {"store_source", s.store_source()},
          {"verify_min_fitness", s.verify_min_fitness()},
          {"verify_max_rmse", s.verify_max_rmse()},
          {"verify_max_ambiguity", s.verify_max_ambiguity()},
          {"verify_min_overlap", s.verify_min_overlap()},
          {"sensor", s.sensor()},
          {"verify_dof", s.verify_dof()},
          {"place_views", s.place_views()}};
}

v1::MapSettings SettingsFromJson(const json& j) {
  v1::MapSettings s;
  s.set_pipeline(j.value("pipeline", ""));
  s.set_index_type(j.value("index_type", ""));
  s.set_hnsw_m(j.value("hnsw_m", 0u));
  s.set_ivf_nlist(j.value("ivf_nlist", 0u));
  s.set_ivf_nprobe(j.value("ivf_nprobe", 0u));
  s.set_pca_dim(j.value("pca_dim", 0u));
  s.set_store_geometry(j.value("store_geometry", true));
  s.set_store_source(j.value("store_source", true));
  s.set_verify_min_fitness(j.value("verify_min_fitness", 0.0));
  s.set_verify_max_rmse(j.value("verify_max_rmse", 0.0));
  s.set_verify_max_ambiguity(j.value("verify_max_ambiguity", 0.0));
  s.set_verify_min_overlap(j.value("verify_min_overlap", 0.0));
  s.set_sensor(j.value("sensor", ""));
  s.set_verify_dof(j.value("verify_dof", 0u));
  s.set_place_views(j.value("place_views", 0u));
  return s;
}

// A place's blob (geometry, model source) in its side file: appended to `file`, and in
// places.jsonl as {"offset", "bytes"}, or null when the place has none.
json AppendBlob(const std::string& blob, std::ofstream& file, uint64_t& file_bytes) {
  if (blob.empty()) return nullptr;
  json ref = {{"offset", file_bytes}, {"bytes", blob.size()}};
  file.write(blob.data(), static_cast<std::streamsize>(blob.size()));
  file_bytes += blob.size();
  return ref;
}

// The blob a place's {"offset", "bytes"} names in `file` (`file_name`); "" for null.
absl::StatusOr<std::string> BlobAt(const json& ref, const std::string& file, const char* file_name,
                                   const std::string& where) {
  if (ref.is_null()) return std::string();
  const uint64_t off = ref.at("offset"), n = ref.at("bytes");
  if (off > file.size() || n > file.size() - off) {
    return absl::InvalidArgumentError(absl::StrCat(where, ": [", off, ", +", n, ") is beyond ",
                                                   file_name, " (", file.size(), " bytes)"));
  }
  return file.substr(off, n);
}

json PlaceJson(const v1::Place& p, uint64_t row) {
  json j = {{"row", row},
            {"id", p.id()},
            {"session", p.session()},
            {"timestamp", p.timestamp()},
            {"idempotency_key", p.idempotency_key()},
            {"model_version", p.model_version()},
            {"attributes", json::object()}};
  for (const auto& [k, v] : p.attributes()) j["attributes"][k] = v;
  if (p.has_pose()) {
    const auto& q = p.pose();
    j["pose"] = {
        {"position", {q.position().x(), q.position().y(), q.position().z()}},
        {"orientation",
         {q.orientation().w(), q.orientation().x(), q.orientation().y(), q.orientation().z()}}};
  } else {
    j["pose"] = nullptr;
  }
  return j;
}

absl::Status WriteFile(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  out.close();
  if (!out) return absl::FailedPreconditionError(absl::StrCat("writing ", path, " failed"));
  return absl::OkStatus();
}

int Export(MapClient& client, const MapIoArgs& a) {
  auto maps = client.ListMaps();
  if (!maps.ok()) return Fail(maps.status());
  const v1::MapInfo* info = nullptr;
  for (const auto& m : maps->maps())
    if (m.name() == a.map) info = &m;
  if (!info) return Fail(absl::NotFoundError(absl::StrCat("map '", a.map, "' does not exist")));
  std::error_code ec;
  fs::create_directories(a.dir, ec);
  if (ec) return Fail(absl::FailedPreconditionError(absl::StrCat(a.dir, ": ", ec.message())));
  fs::remove(a.dir + "/manifest.json", ec);  // the folder is incomplete until the end
  std::ofstream places(a.dir + "/places.jsonl", std::ios::trunc);
  std::ofstream geometry(a.dir + "/geometry.bin", std::ios::binary | std::ios::trunc);
  std::ofstream sources(a.dir + "/sources.bin", std::ios::binary | std::ios::trunc);
  std::vector<float> descriptors;
  std::set<std::string> versions;
  uint64_t rows = 0, geometry_bytes = 0, source_bytes = 0;
  int dim = static_cast<int>(info->descriptor_dim());
  Progress bar("export " + a.map, info->num_places());
  absl::Status bad;
  auto s =
      client.ExportPlaces(a.map, !a.no_geometry, !a.no_source, [&](const v1::ExportedPlace& p) {
        if (p.descriptor_values_size() != dim) {
          if (bad.ok())
            bad = absl::DataLossError(
                absl::StrCat("place ", p.place().id(), " has ", p.descriptor_values_size(),
                             " descriptor values; the map's model has ", dim));
          return;
        }
        json j = PlaceJson(p.place(), rows);
        j["geometry"] = AppendBlob(p.geometry(), geometry, geometry_bytes);
        j["source"] = AppendBlob(p.source(), sources, source_bytes);
        places << j.dump(-1, ' ', false, json::error_handler_t::replace) << "\n";
        descriptors.insert(descriptors.end(), p.descriptor_values().begin(),
                           p.descriptor_values().end());
        versions.insert(p.place().model_version());
        bar.Update(++rows);
      });
  if (!s.ok()) return Fail(s);
  if (!bad.ok()) return Fail(bad);
  places.close();
  geometry.close();
  sources.close();
  if (!places || !geometry || !sources)
    return Fail(absl::FailedPreconditionError(absl::StrCat("writing into ", a.dir, " failed")));
  if (auto w = WriteFile(a.dir + "/descriptors.npy",
                         EncodeNpy(descriptors, static_cast<int>(rows), dim));
      !w.ok()) {
    return Fail(w);
  }
  const json manifest = {
      {"format", "hitpr-map-export"},
      {"version", kFormatVersion},
      {"map", a.map},
      {"settings", SettingsJson(info->settings())},
      {"places", rows},
      {"descriptor_dim", dim},
      {"model_versions", versions},
      {"exported_at",
       std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count()},
      {"files",
       {{"places", "places.jsonl"},
        {"descriptors", "descriptors.npy"},
        {"geometry", "geometry.bin"},
        {"sources", "sources.bin"}}},
  };
  if (auto w = WriteFile(a.dir + "/manifest.json", manifest.dump(2) + "\n"); !w.ok())
    return Fail(w);
  bar.Update(info->num_places());
  std::printf(
      "exported map '%s': %llu places, %d-dimensional descriptors, %llu bytes of geometry, %llu "
      "bytes of model sources, to %s\n",
      a.map.c_str(), static_cast<unsigned long long>(rows), dim,
      static_cast<unsigned long long>(geometry_bytes),
      static_cast<unsigned long long>(source_bytes), a.dir.c_str());
  return 0;
}

absl::StatusOr<std::string> ReadAll(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat(path, " cannot be read"));
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

// The folder's places as PlaceInputs, checked against its manifest.
absl::StatusOr<std::vector<v1::PlaceInput>> ReadExport(const std::string& dir, json* manifest_out) {
  auto text = ReadAll(dir + "/manifest.json");
  if (!text.ok()) {
    return absl::NotFoundError(
        absl::StrCat(dir, "/manifest.json cannot be read: not an export, or an interrupted one"));
  }
  json manifest = json::parse(*text, nullptr, false);
  if (manifest.is_discarded() || manifest.value("format", "") != "hitpr-map-export") {
    return absl::InvalidArgumentError(
        absl::StrCat(dir, "/manifest.json: expected format \"hitpr-map-export\""));
  }
  if (manifest.value("version", 0) != kFormatVersion) {
    return absl::FailedPreconditionError(
        absl::StrCat(dir, "/manifest.json: version ", manifest.value("version", 0),
                     "; this hitpr reads version ", kFormatVersion));
  }
  auto npy_bytes = ReadAll(dir + "/descriptors.npy");
  if (!npy_bytes.ok()) return npy_bytes.status();
  auto npy = DecodeNpy(*npy_bytes, dir + "/descriptors.npy");
  if (!npy.ok()) return npy.status();
  auto geometry = ReadAll(dir + "/geometry.bin");
  if (!geometry.ok()) return geometry.status();
  // Exports from before model sources have no sources.bin (and no "source" in a place).
  std::string sources;
  if (manifest.contains("files") && manifest["files"].contains("sources")) {
    auto read = ReadAll(dir + "/sources.bin");
    if (!read.ok()) return read.status();
    sources = std::move(*read);
  }
  std::ifstream lines(dir + "/places.jsonl");
  std::vector<v1::PlaceInput> out;
  std::string line;
  const std::string source = manifest.value("map", "");
  for (int row = 0; std::getline(lines, line); ++row) {
    const std::string where = absl::StrCat(dir, "/places.jsonl:", row + 1);
    json j = json::parse(line, nullptr, false);
    if (j.is_discarded() || !j.is_object())
      return absl::InvalidArgumentError(absl::StrCat(where, ": not a JSON object"));
    if (row >= npy->rows) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, ": more places than descriptors.npy has rows (", npy->rows, ")"));
    }
    try {
      v1::PlaceInput p;
      p.mutable_descriptor_values()->Add(
          npy->values.begin() + static_cast<std::ptrdiff_t>(row) * npy->cols,
          npy->values.begin() + static_cast<std::ptrdiff_t>(row + 1) * npy->cols);
      p.set_session(j.at("session").get<std::string>());
      p.set_timestamp(j.at("timestamp").get<double>());
      p.set_model_version(j.value("model_version", ""));
      // The export's key, or one derived from the source place, so that a rerun adds nothing.
      std::string key = j.value("idempotency_key", "");
      if (key.empty()) key = absl::StrCat("export:", source, ":", j.at("id").get<uint64_t>());
      p.set_idempotency_key(key);
      for (const auto& [k, v] : j.at("attributes").items())
        (*p.mutable_attributes())[k] = v.get<std::string>();
      if (!j.at("pose").is_null()) {
        const auto& pos = j.at("pose").at("position");
        const auto& q = j.at("pose").at("orientation");
        auto* pose = p.mutable_pose();
        pose->mutable_position()->set_x(pos.at(0));
        pose->mutable_position()->set_y(pos.at(1));
        pose->mutable_position()->set_z(pos.at(2));
        pose->mutable_orientation()->set_w(q.at(0));
        pose->mutable_orientation()->set_x(q.at(1));
        pose->mutable_orientation()->set_y(q.at(2));
        pose->mutable_orientation()->set_z(q.at(3));
      }
      // "geometry" is in every export; "source" only in those since model sources.
      HITPR_ASSIGN_OR_RETURN(*p.mutable_geometry(),
                             BlobAt(j.at("geometry"), *geometry, "geometry.bin", where));
      if (j.contains("source")) {
        HITPR_ASSIGN_OR_RETURN(*p.mutable_source(),
                               BlobAt(j.at("source"), sources, "sources.bin", where));
      }
      out.push_back(std::move(p));
    } catch (const json::exception& e) {
      return absl::InvalidArgumentError(absl::StrCat(where, ": ", e.what()));
    }
  }
  if (static_cast<int>(out.size()) != npy->rows) {
    return absl::InvalidArgumentError(absl::StrCat(
        dir, ": places.jsonl has ", out.size(), " places, descriptors.npy ", npy->rows, " rows"));
  }
  *manifest_out = std::move(manifest);
  return out;
}

int Import(MapClient& client, const MapIoArgs& a) {
  json manifest;
  auto places = ReadExport(a.dir, &manifest);
  if (!places.ok()) return Fail(places.status());
  // One index never mixes two models: say so before anything is sent.
  auto stats = client.GetStats();
  if (!stats.ok()) return Fail(stats.status());
  for (const auto& v : manifest.value("model_versions", std::vector<std::string>{})) {
    if (!v.empty() && v != stats->model_version()) {
      return Fail(absl::FailedPreconditionError(
          absl::StrCat(a.dir, " holds descriptors of model '", v, "'; the server runs model '",
                       stats->model_version(), "': import it into a server of that model")));
    }
  }
  auto created =
      client.CreateMap(a.map, SettingsFromJson(manifest.value("settings", json::object())));
  if (created.ok()) {
    std::fprintf(stderr, "created map '%s' with the export's settings\n", a.map.c_str());
  } else if (created.status().code() != absl::StatusCode::kAlreadyExists) {
    return Fail(created.status());
  }
  Progress bar("import " + a.map, places->size());
  std::size_t next = 0;
  uint64_t acked = 0;
  auto summary = client.Ingest(
      a.map,
      [&]() -> std::optional<v1::PlaceInput> {
        if (next >= places->size()) return std::nullopt;
        return std::move((*places)[next++]);
      },
      [&](const v1::IngestAck&) { bar.Update(++acked); });
  if (!summary.ok()) return Fail(summary.status());
  std::printf("import %s into '%s': %llu added, %llu already there (skipped), %llu failed\n",
              a.dir.c_str(), a.map.c_str(), static_cast<unsigned long long>(summary->added),
              static_cast<unsigned long long>(summary->duplicates),
              static_cast<unsigned long long>(summary->failed));
  for (const auto& r : summary->failures) std::printf("  failed: %s\n", r.c_str());
  return summary->failed == 0 ? 0 : 1;
}

}  // namespace

CLI::App* AddMapIoCommands(CLI::App& app, MapIoArgs& a) {
  auto* map = app.add_subcommand(
      "map",
      "Create a map, export it to a folder other tools read, import one, rebuild or re-embed it");
  map->require_subcommand(1);
  a.create = map->add_subcommand("create", "Create a map with a pipeline and index of your choice");
  a.create->add_option("--map", a.map, "map name")->required();
  a.create->add_option("--pipeline", a.pipeline,
                       "pnv|bev|bev-disc (default: the sensor profile's, else the one the server's "
                       "model was made for)");
  a.create->add_option("--sensor", a.sensor,
                       "sensor profile (hitpr map sensors lists them): sets the pipeline and "
                       "refuses scans too sparse to be places");
  a.create
      ->add_option("--verify-dof", a.verify_dof,
                   "4: verify in x, y, z and yaw (a level sensor); 6: level each scan by its "
                   "ground plane first, relative poses with roll and pitch (default: the "
                   "sensor profile's, else 4)")
      ->check(CLI::IsMember({4u, 6u}));
  a.create
      ->add_option("--place-views", a.place_views,
                   "also keep each place's views as a forward-looking sensor facing this many "
                   "headings would see it (90 degrees wide), so that narrow scans (a Livox "
                   "wedge) find this map of whole scans; each view costs a forward pass per "
                   "place added and a descriptor stored (docs/sensors.md, \"Place views\"; "
                   "default 0: none)")
      ->check(CLI::Range(0u, 8u));
  a.sensors = map->add_subcommand("sensors", "List the sensor profiles and what each sets");
  a.create->add_option("--index", a.index_type, "auto|flat|ivf|hnsw (default: the server's)");
  a.create->add_option("--pca-dim", a.pca_dim,
                       "IVF maps: their 8-bit codes after PCA to this many dimensions, 128 "
                       "candidates re-ranked exactly (docs/benchmarks.md, \"Scale\"; default 0: "
                       "off)");
  a.rebuild = map->add_subcommand(
      "rebuild",
      "Rebuild a map's index from the store (admin): the repair of an unavailable map, "
      "or a new IVF training");
  a.rebuild->add_option("--map", a.map, "map name")->required();
  a.rebuild->add_flag("--drop-invalid", a.drop_invalid,
                      "delete the places whose stored descriptors cannot be indexed first");
  a.rebuild->add_flag("--retrain", a.retrain,
                      "IVF maps: train the index anew from the stored descriptors (the map takes "
                      "writes meanwhile) instead of keeping its training");
  a.exp =
      map->add_subcommand("export", "Write a map's places, descriptors and geometry to a folder");
  a.exp->add_option("--map", a.map, "map name")->required();
  a.exp->add_option("--out", a.dir, "folder to write")->required();
  a.exp->add_flag("--no-geometry", a.no_geometry, "leave the geometry out");
  a.exp->add_flag("--no-source", a.no_source,
                  "leave the model sources out (the import cannot be re-embedded then)");
  a.imp = map->add_subcommand(
      "import", "Add an exported folder's places to a map (a rerun adds nothing twice)");
  a.imp->add_option("dir", a.dir, "an export folder")->required()->check(CLI::ExistingDirectory);
  a.imp->add_option("--map", a.map, "map name (created with the export's settings if missing)")
      ->required();
  return map;
}

namespace {
int Create(MapClient& client, const MapIoArgs& a) {
  v1::MapSettings settings;
  if (!a.sensor.empty()) {
    // Checked here too, so that a typo lists the names before anything is sent.
    auto profile = pointcloud::FindSensorProfile(a.sensor, "--sensor");
    if (!profile.ok()) return Fail(profile.status());
    settings.set_sensor(a.sensor);
  }
  if (!a.pipeline.empty()) {
    settings.set_pipeline(a.pipeline);
  } else if (a.sensor.empty()) {
    settings.set_pipeline(ModelBevPipeline(client));
  }
  if (!a.index_type.empty()) settings.set_index_type(a.index_type);
  settings.set_pca_dim(a.pca_dim);
  settings.set_verify_dof(a.verify_dof);
  settings.set_place_views(a.place_views);
  auto created = client.CreateMap(a.map, settings);
  if (!created.ok()) {
    std::fprintf(stderr, "hitpr: map create: %s\n",
                 std::string(created.status().message()).c_str());
    return 1;
  }
  const std::string views =
      created->settings().place_views() == 0
          ? std::string()
          : absl::StrCat(", ", created->settings().place_views(), " place views");
  std::printf(
      "created map '%s' (pipeline %s, index %s%s%s, verification %u-DoF%s)\n", a.map.c_str(),
      created->settings().pipeline().c_str(), created->settings().index_type().c_str(),
      created->settings().sensor().empty() ? "" : ", sensor ", created->settings().sensor().c_str(),
      created->settings().verify_dof(), views.c_str());
  return 0;
}

int Rebuild(MapClient& client, const MapIoArgs& a) {
  auto r = client.RebuildMap(a.map, a.drop_invalid, a.retrain);
  if (!r.ok()) {
    std::fprintf(stderr, "hitpr: map rebuild: %s\n", std::string(r.status().message()).c_str());
    return 1;
  }
  std::string trained = "searched exactly";
  if (r->index_trained_at() > 0) {
    trained = "trained " +
              absl::FormatTime("%Y-%m-%d %H:%M:%S UTC",
                               absl::FromUnixSeconds(static_cast<int64_t>(r->index_trained_at())),
                               absl::UTCTimeZone());
  }
  std::printf("rebuilt map '%s': %llu places, %llu invalid dropped, index %s (%s)\n", a.map.c_str(),
              static_cast<unsigned long long>(r->num_places()),
              static_cast<unsigned long long>(r->places_dropped()), r->index_type().c_str(),
              trained.c_str());
  return 0;
}

int Sensors() {
  std::printf("%-15s %-9s %10s %9s %9s  %s\n", "sensor", "pipeline", "min points", "min kept",
              "intensity", "description");
  for (const auto& p : pointcloud::SensorProfiles()) {
    std::printf(
        "%-15s %-9s %10d %9d %9.0f  %s%s%s\n", p.name.c_str(), p.pipeline.c_str(), p.min_points,
        p.min_kept, p.intensity_max, p.description.c_str(),
        p.level ? "" : " [not level: scans levelled, 6-DoF verification]",
        p.verify_k > 0 ? absl::StrCat(" [verifies ", p.verify_k, " candidates]").c_str() : "");
  }
  std::printf("every pipeline ignores intensity (descriptors and verification are geometric)\n");
  return 0;
}
}  // namespace

int RunMapIo(MapClient& client, const MapIoArgs& a) {
  if (*a.create) return Create(client, a);
  if (*a.sensors) return Sensors();
  if (*a.rebuild) return Rebuild(client, a);
  return *a.exp ? Export(client, a) : Import(client, a);
}

}  // namespace hitpr::client
