#include "server/core.h"

#include <spdlog/spdlog.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <future>
#include <limits>
#include <optional>
#include <set>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/status.h"
#include "common/strings.h"
#include "pointcloud/geometry.h"
#include "pointcloud/levelling.h"
#include "pointcloud/packed.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/registration.h"
#include "pointcloud/sensors.h"
#include "server/metrics.h"
#include "server/place_views.h"
#include "server/store_factory.h"
#include "server/verification.h"

namespace hitpr::server {

namespace {
// Fewer metric points than this are no geometry to register against.
constexpr std::size_t kMinGeometryPoints = 32;

// Candidates verified when a query leaves verify_k at 0: the map's sensor profile's (narrow
// views rank their place lower), else VerifyRequest::kDefaultK.
int64_t DefaultVerifyK(const MapSettings& s) {
  if (!s.sensor.empty()) {
    auto profile = pointcloud::FindSensorProfile(s.sensor);
    if (profile.ok() && (*profile)->verify_k > 0) return (*profile)->verify_k;
  }
  return VerifyRequest::kDefaultK;
}
}  // namespace

namespace {

uint64_t Fnv(uint64_t h, const void* data, std::size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < n; ++i) h = (h ^ p[i]) * 0x100000001b3ULL;
  return h;
}
uint64_t FnvStr(uint64_t h, const std::string& s) {
  const uint64_t n = s.size();
  return Fnv(Fnv(h, &n, sizeof(n)), s.data(), s.size());
}

}  // namespace

absl::Status ValidateMapName(const std::string& name) {
  if (name.empty()) return absl::InvalidArgumentError("map: empty; a map name is required");
  if (name.size() > 128) {
    return absl::InvalidArgumentError(absl::StrCat("map: ", name.size(), " bytes (",
                                                   Quoted(name, 32),
                                                   "); at most 128 characters are allowed"));
  }
  for (std::size_t i = 0; i < name.size(); ++i) {
    const unsigned char c = static_cast<unsigned char>(name[i]);
    if (!(c < 0x80 && (std::isalnum(c) || c == '_' || c == '-' || c == '.'))) {
      // Quoted: a newline, NUL or a byte of a multi-byte character is shown as \xNN, so the
      // message can neither forge a log line nor be invalid UTF-8 on the wire.
      return absl::InvalidArgumentError(absl::StrCat(
          "map: ", Quoted(name), " has the byte ", Quoted(name.substr(i, 1)), " at offset ", i,
          "; expected only letters, digits, '_', '-' and '.' (ASCII)"));
    }
  }
  return absl::OkStatus();
}

absl::Status ValidateFilter(const QueryFilter& f) {
  for (const auto* d : {&f.min_timestamp, &f.max_timestamp}) {
    if (*d && !std::isfinite(**d)) {
      return absl::InvalidArgumentError(
          absl::StrCat("filter.", d == &f.min_timestamp ? "min_timestamp" : "max_timestamp", " = ",
                       **d, "; expected a finite number of seconds (or leave it unset)"));
    }
  }
  if (f.min_timestamp && f.max_timestamp && *f.min_timestamp > *f.max_timestamp) {
    return absl::InvalidArgumentError(absl::StrCat(
        "filter.min_timestamp = ", *f.min_timestamp, " is after filter.max_timestamp = ",
        *f.max_timestamp, "; expected min_timestamp <= max_timestamp"));
  }
  return absl::OkStatus();
}

uint64_t ContentHash(const PlaceInput& p) {
  uint64_t h = 0xcbf29ce484222325ULL;
  const uint8_t kind = p.cloud ? (p.cloud->raw ? 1 : 2) : 3;
  h = Fnv(h, &kind, 1);
  if (p.cloud) {
    h = Fnv(h, p.cloud->cloud.xyz().data(), p.cloud->cloud.xyz().size() * sizeof(float));
    h = Fnv(h, p.cloud->cloud.intensity().data(),
            p.cloud->cloud.intensity().size() * sizeof(float));
  } else {
    h = Fnv(h, p.descriptor.data(), p.descriptor.size() * sizeof(float));
  }
  h = FnvStr(h, p.session);
  h = Fnv(h, &p.timestamp, sizeof(double));
  if (p.pose) {
    h = Fnv(h, p.pose->position.data(), sizeof(double) * 3);
    h = Fnv(h, p.pose->orientation.data(), sizeof(double) * 4);
  }
  for (const auto& [k, v] : p.attributes) h = FnvStr(FnvStr(h, k), v);
  if (!p.geometry.empty()) h = FnvStr(h, p.geometry);  // (absent before imports: hashes unchanged)
  if (!p.source.empty()) h = FnvStr(h, p.source);
  return h;
}

absl::Status WithRetryAfter(absl::Status s, int64_t ms) {
  if (s.code() == absl::StatusCode::kResourceExhausted && ms > 0) {
    s.SetPayload(kRetryAfterPayload, absl::Cord(std::to_string(ms)));
  }
  return s;
}

int64_t RetryAfterMs(const absl::Status& s) {
  const auto p = s.GetPayload(kRetryAfterPayload);
  int64_t ms = 0;
  return p && absl::SimpleAtoi(std::string(*p), &ms) ? ms : 0;
}

using DescriptorFuture = std::future<absl::StatusOr<std::vector<float>>>;

// Queues `clouds` on the batcher as one request's, admitted together (Batcher::Admit); a cloud
// that is nullopt gets no future. Clouds already queued when a later one is refused complete
// on their own (their promises live in the callbacks).
absl::StatusOr<std::vector<std::optional<DescriptorFuture>>> SubmitTogether(
    Batcher& model, std::vector<std::optional<PointCloud>> clouds, MapCore::Deadline deadline) {
  int64_t retry = 0;
  int present = 0;
  for (const auto& c : clouds) present += c.has_value();
  if (absl::Status s = model.Admit(present, deadline, &retry); !s.ok())
    return WithRetryAfter(s, retry);
  std::vector<std::optional<DescriptorFuture>> out;
  for (auto& c : clouds) {
    if (!c) {
      out.emplace_back(std::nullopt);
      continue;
    }
    auto promise = std::make_shared<std::promise<absl::StatusOr<std::vector<float>>>>();
    out.emplace_back(promise->get_future());
    absl::Status s = model.Submit(
        std::move(*c), deadline,
        [promise](absl::StatusOr<std::vector<float>> d) { promise->set_value(std::move(d)); },
        &retry);
    if (!s.ok()) return WithRetryAfter(s, retry);
  }
  return out;
}

absl::StatusOr<std::unique_ptr<MapCore>> MapCore::Create(const CoreOptions& options) {
  std::unique_ptr<MapCore> core(new MapCore(options));
  {
    MapCore* raw = core.get();
    core->jobs_ = std::make_unique<JobQueue>(
        [raw](const JobRecord& job) { return raw->RunJob(job); },
        [raw](const JobRecord& job, const absl::Status& s) { raw->FailJob(job, s); });
  }
  std::error_code ec;
  std::filesystem::create_directories(options.data_dir, ec);
  if (ec) {
    return absl::FailedPreconditionError(
        absl::StrCat("data directory ", options.data_dir, ": ", ec.message()));
  }
  // Exact copies left by a process that did not stop cleanly (IndexStorage): caches of the
  // store, made again below.
  for (const auto& e : std::filesystem::directory_iterator(options.data_dir + "/index", ec)) {
    if (e.path().extension() == ".vectors") std::filesystem::remove(e.path(), ec);
  }
  ec.clear();
  std::filesystem::create_directories(options.data_dir + "/index", ec);
  ec.clear();
  StoreOptions store_options;
  store_options.path = options.data_dir + "/hitpr.db";
  if (!options.store.empty() && options.store != "sqlite") store_options.url = options.store;
  HITPR_ASSIGN_OR_RETURN(core->store_, OpenStore(store_options));
  core->place_cache_ =
      std::make_unique<PlaceCache>(static_cast<std::size_t>(options.verify_cache_mb) << 20);
  HITPR_ASSIGN_OR_RETURN(core->snapshots_, SnapshotDir::Create(options.data_dir + "/snapshots",
                                                               options.snapshot_retention,
                                                               options.snapshot_retention_bytes));
  std::vector<model::DescriptorExtractorOptions> models = {options.model};
  models.insert(models.end(), options.extra_models.begin(), options.extra_models.end());
  for (std::size_t i = 0; i < models.size(); ++i) {
    HITPR_ASSIGN_OR_RETURN(auto extractor, model::DescriptorExtractor::Create(models[i]));
    const std::string version = extractor->model_version();
    if (core->FindModel(version)) {
      spdlog::warn("model {} is listed twice; loaded once", version);
      continue;
    }
    spdlog::info("model {}{}: {} on {} ({} threads requested)", version, i == 0 ? " (default)" : "",
                 extractor->config().ShortId(), extractor->device(), models[i].threads);
    HITPR_ASSIGN_OR_RETURN(auto batcher, Batcher::Create(options.batcher, std::move(extractor)));
    core->models_.push_back(std::move(batcher));
  }
  // A replica follows the feed from a sequence read before the maps are loaded: changes
  // committed meanwhile are met again and change nothing.
  if (core->store_->shared()) {
    MapCore* raw = core.get();
    HITPR_ASSIGN_OR_RETURN(core->follower_,
                           ChangeFollower::Create(*core->store_, [raw](const auto& changes) {
                             raw->ApplyChanges(changes);
                           }));
  }
  // Rebuild every map's index from the store.
  HITPR_ASSIGN_OR_RETURN(auto maps, core->store_->ListMaps());
  for (const MapRecord& m : maps) {
    // One map's content never stops the server: a map whose index cannot be built is loaded
    // as unavailable (FAILED_PRECONDITION with the reason) and the others serve.
    auto entry = core->LoadMap(m, /*drop_invalid=*/false);
    if (!entry.ok()) {
      auto bad = std::make_shared<MapEntry>();
      bad->record = m;
      bad->unavailable = std::string(entry.status().message());
      spdlog::error(
          "map {} is unavailable: {}; the other maps serve (delete it, re-embed it with "
          "ReembedMap, "
          "or rebuild it with RebuildMap drop_invalid)",
          Quoted(m.name), bad->unavailable);
      core->registry_.PutAll({std::move(bad)});
      continue;
    }
    core->registry_.PutAll({std::move(*entry)});
  }
  // Jobs that were running when the server last stopped go on.
  if (JobStore* job_store = core->store_->jobs()) {
    auto jobs = job_store->ListJobs();
    if (!jobs.ok() && jobs.status().code() != absl::StatusCode::kDataLoss) return jobs.status();
    if (!jobs.ok()) {
      // A damaged jobs table stops no map from serving: the jobs are not resumed, and say so.
      spdlog::error("jobs are not resumed: {}", std::string(jobs.status().message()));
      jobs = std::vector<JobRecord>();
    }
    std::vector<JobRecord> running;
    for (JobRecord& j : *jobs)
      if (j.state == JobState::kRunning) running.push_back(std::move(j));
    core->StartJobs(running);
  }
  if (core->follower_) core->follower_->Start();
  return core;
}

Batcher* MapCore::FindModel(const std::string& version) const {
  for (const auto& m : models_)
    if (m->extractor().model_version() == version) return m.get();
  return nullptr;
}

std::string MapCore::LoadedModels() const {
  std::vector<std::string> names;
  for (std::size_t i = 0; i < models_.size(); ++i) {
    names.push_back(absl::StrCat(Quoted(models_[i]->extractor().model_version()),
                                 i == 0 ? " (the default)" : ""));
  }
  return absl::StrJoin(names, ", ");
}

absl::StatusOr<std::shared_ptr<MapEntry>> MapCore::LoadMap(const MapRecord& m, bool drop_invalid,
                                                           uint64_t* dropped, bool beside_serving,
                                                           const MapIndex::Prepared* prepared) {
  const auto t0 = std::chrono::steady_clock::now();
  // One scan of the store, added to the index in blocks (so that no full copy of the map's
  // descriptors is ever held beside the index); the ANN structure is built once at the end.
  // A map is served with the model of its descriptors (docs/lifecycle.md): the default model
  // for an empty map, else the one its places name, if this server loads it. Descriptors of
  // two models are never mixed in one index.
  std::set<std::string> versions;
  std::vector<uint64_t> invalid;
  Batcher* model = nullptr;
  std::unique_ptr<MapIndex> index, views;
  std::optional<IndexRows> rows;
  absl::Status failed;
  uint64_t wrong_dim = 0, indexed = 0;
  // How many places are coming (for the index to put its exact copy straight in its file);
  // 0 where the store cannot say.
  const std::size_t expected = store_->CountPlaces(m.name).value_or(0);
  auto start_index = [&](Batcher* with) {
    model = with;
    auto made = MapIndex::Create(model->extractor().dim(), m.settings, IndexStorageFor(m.name));
    if (!made.ok()) {
      failed = made.status();
      return;
    }
    index = std::move(*made);
    rows.emplace(model->extractor().dim(), m.settings.place_views);
    if (m.settings.place_views > 0) {
      auto v = MapIndex::Create(model->extractor().dim(), m.settings);
      if (!v.ok()) {
        failed = v.status();
        return;
      }
      views = std::move(*v);
      views->BeginBulkAdd();
    }
    // A training made ahead replaces the kept one (an empty one: the index trains anew).
    if (!prepared) {
      LoadKeptTraining(*index, m.name, model->extractor().model_version());
    } else if (!prepared->training.empty()) {
      if (auto s = index->UseTraining(prepared->training); !s.ok()) {
        spdlog::warn("map {}: the index training made ahead: {}; the index trains", Quoted(m.name),
                     std::string(s.message()));
      } else if (!prepared->lists.empty()) {
        if (auto l = index->UseListAssignments(prepared->lists); !l.ok()) {
          spdlog::warn("map {}: the lists made ahead: {}; they are searched", Quoted(m.name),
                       std::string(l.message()));
        }
      }
    }
    index->BeginBulkAdd(expected, beside_serving);
  };
  auto flush = [&]() {
    if (failed.ok() && index && rows && rows->size() > 0) {
      indexed += rows->size();
      if (auto s = rows->AddTo(*index, views.get()); !s.ok()) {
        failed =
            absl::FailedPreconditionError(absl::StrCat("its index cannot be built: ", s.message()));
      }
    }
  };
  constexpr std::size_t kBlock = 16384;
  absl::Status scan = store_->ForEachPlace(m.name, [&](const PlaceRecord& p) {
    versions.insert(p.model_version);
    if (!failed.ok() || versions.size() > 1) return;
    if (!model) {
      Batcher* found = FindModel(p.model_version);
      if (!found) {
        failed = absl::FailedPreconditionError(absl::StrCat(
            "its descriptors come from model ", Quoted(p.model_version),
            " but this server runs model", models_.size() > 1 ? "s " : " ", LoadedModels(),
            "; serve it with a server that loads that model (configuration `models`), or re-embed "
            "it with one of these (ReembedMap)"));
        return;
      }
      start_index(found);
      if (!failed.ok()) return;
    }
    bool finite = true;
    for (float v : p.descriptor) finite = finite && std::isfinite(v);
    if (!finite) {
      invalid.push_back(p.id);
      return;
    }
    // Places whose descriptor has another size than the model's (with the map's views, or
    // without) are left out of the index.
    if (!rows->Add(p.id, p.descriptor, {p.session, p.timestamp})) {
      ++wrong_dim;
      return;
    }
    if (rows->size() >= kBlock) flush();
  });
  HITPR_RETURN_IF_ERROR(scan);
  if (versions.size() > 1) {
    return absl::FailedPreconditionError(absl::StrCat(
        "its places carry descriptors of ", versions.size(), " models (",
        absl::StrJoin(versions, ", "),
        "); a map never mixes two models: re-embed it (ReembedMap) or delete the others"));
  }
  HITPR_RETURN_IF_ERROR(failed);
  if (!invalid.empty()) {
    if (!drop_invalid) {
      return absl::FailedPreconditionError(
          absl::StrCat(invalid.size(), " stored places have non-finite descriptors (first: place ",
                       invalid[0], ") and cannot be indexed"));
    }
    HITPR_ASSIGN_OR_RETURN(auto deleted, store_->DeletePlaces(m.name, invalid, ""));
    spdlog::warn("map {}: deleted {} places with non-finite descriptors", Quoted(m.name),
                 deleted.size());
    if (dropped) *dropped = deleted.size();
  }
  if (!model) start_index(models_[0].get());  // an empty map
  HITPR_RETURN_IF_ERROR(failed);
  flush();
  HITPR_RETURN_IF_ERROR(failed);
  index->EndBulkAdd();
  if (views) views->EndBulkAdd();
  auto entry = std::make_shared<MapEntry>();
  entry->record = m;
  entry->model = model;
  entry->index = std::move(index);
  entry->views = std::move(views);
  const std::string version = model->extractor().model_version();
  KeepTraining(*entry, version);
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  spdlog::info("map {}: rebuilt {} index of {} places from the store in {:.3f} s{}{}",
               Quoted(m.name), IndexTypeName(m.settings.index_type), indexed, s,
               entry->index->exact_in_file() ? " (exact copy in its file)" : "",
               entry->index->staged() ? " (lists staged in a file until the switch)" : "");
  if (wrong_dim) {
    spdlog::error(
        "map {}: {} places have descriptors of another dimension than {} and are "
        "not searchable with this model",
        Quoted(m.name), wrong_dim, model->extractor().dim());
  }
  return entry;
}

std::string MapCore::TrainingPath(const std::string& map) const {
  return absl::StrCat(options_.data_dir, "/index/",
                      absl::Hex(FnvStr(0xcbf29ce484222325ULL, map), absl::kZeroPad16), ".training");
}

namespace {
void AppendField(std::string& out, const std::string& s) {
  const uint32_t n = static_cast<uint32_t>(s.size());
  out.append(reinterpret_cast<const char*>(&n), 4);
  out.append(s);
}
bool ReadField(const std::string& in, std::size_t& at, std::string* s) {
  uint32_t n;
  if (at + 4 > in.size()) return false;
  std::memcpy(&n, in.data() + at, 4);
  if (at + 4 + n > in.size()) return false;
  s->assign(in.data() + at + 4, n);
  at += 4 + n;
  return true;
}
}  // namespace

IndexStorage MapCore::IndexStorageFor(const std::string& map) const {
  IndexStorage storage;
  if (options_.index_exact_in_memory_max == 0) return storage;
  // Its own name: two indexes of one map live at once while a re-embedding or a rebuild
  // swaps them; each removes its own file.
  static std::atomic<uint64_t> serial{0};
  storage.exact_file = absl::StrCat(options_.data_dir, "/index/",
                                    absl::Hex(FnvStr(0xcbf29ce484222325ULL, map), absl::kZeroPad16),
                                    ".", getpid(), ".", serial.fetch_add(1), ".vectors");
  storage.exact_in_memory_max = static_cast<std::size_t>(options_.index_exact_in_memory_max);
  return storage;
}

std::optional<std::string> MapCore::ReadKept(const std::string& path, const std::string& kind,
                                             const std::string& map,
                                             const std::string& model_version) const {
  // The payload of kept bytes when they are this map's under this model.
  const auto payload = [&](const std::string& bytes,
                           const std::string& where) -> std::optional<std::string> {
    std::string name, version;
    std::size_t at = 0;
    if (!ReadField(bytes, at, &name) || !ReadField(bytes, at, &version)) {
      spdlog::warn("map {}: {}: unreadable index {}; not used", Quoted(map), where, kind);
      return std::nullopt;
    }
    if (name != map || version != model_version) return std::nullopt;  // another map or model
    return bytes.substr(at);
  };
  if (std::filesystem::exists(path)) {
    if (auto bytes = ReadFileToString(path); bytes.ok()) {
      if (auto p = payload(*bytes, path)) return p;
    }
  }
  // A server without its own copy (a replica joining, a new data_dir) takes the shared one.
  if (!store_->shared()) return std::nullopt;
  auto kept = store_->GetIndexData(map, kind);
  if (!kept.ok()) {
    spdlog::warn("map {}: reading the index {} from the store: {}", Quoted(map), kind,
                 std::string(kept.status().message()));
    return std::nullopt;
  }
  if (!kept->has_value()) return std::nullopt;
  auto p = payload(**kept, absl::StrCat("the store's ", kind));
  if (p) spdlog::info("map {}: index {} from the store", Quoted(map), kind);
  return p;
}

void MapCore::LoadKeptTraining(MapIndex& index, const std::string& map,
                               const std::string& model_version) const {
  const auto training = ReadKept(TrainingPath(map), "training", map, model_version);
  if (!training) return;
  if (auto s = index.UseTraining(*training); !s.ok()) {
    spdlog::warn("map {}: kept index training: {}; the index trains again", Quoted(map),
                 std::string(s.message()));
    return;
  }
  // The places' lists under that training, as the last clean stop (or, from a shared store,
  // the last training) left them.
  const auto lists = ReadKept(ListsPath(map), "lists", map, model_version);
  if (!lists) return;
  if (auto s = index.UseListAssignments(*lists); !s.ok()) {
    spdlog::info("map {}: kept lists: {}; the places' lists are searched again", Quoted(map),
                 std::string(s.message()));
  }
}

std::string MapCore::ListsPath(const std::string& map) const {
  std::string path = TrainingPath(map);
  return path.substr(0, path.size() - std::string(".training").size()) + ".lists";
}

void MapCore::KeepListAssignments(MapEntry& entry) const {
  if (!entry.index || !entry.model) return;
  const std::string lists = entry.index->ListAssignmentBytes();
  if (lists.empty()) return;
  WriteKept(ListsPath(entry.record.name), "lists", entry, entry.model->extractor().model_version(),
            lists);
}

void MapCore::KeepTraining(MapEntry& entry, const std::string& model_version) const {
  const double at = entry.index->trained_at();
  if (at <= 0 || entry.kept_training_at.exchange(at) == at) return;  // none, or kept already
  const std::string index = entry.index->TrainingBytes();
  if (index.empty()) return;
  WriteKept(TrainingPath(entry.record.name), "training", entry, model_version, index);
  // A shared store also gets the lists under this training at once: a replica that joins
  // before any clean stop then need not search the centroids for the places trained on.
  if (store_->shared()) {
    const std::string lists = entry.index->ListAssignmentBytes();
    if (!lists.empty()) PutKept("lists", entry, model_version, lists);
  }
}

namespace {
std::string KeptBytes(const std::string& map, const std::string& model_version,
                      const std::string& payload) {
  std::string out;
  AppendField(out, map);
  AppendField(out, model_version);
  out += payload;
  return out;
}
}  // namespace

void MapCore::PutKept(const std::string& kind, const MapEntry& entry,
                      const std::string& model_version, const std::string& payload) const {
  const auto t0 = std::chrono::steady_clock::now();
  if (auto s = store_->PutIndexData(entry.record.name, kind,
                                    KeptBytes(entry.record.name, model_version, payload));
      !s.ok()) {
    spdlog::warn("map {}: keeping the index {} in the store: {}", Quoted(entry.record.name), kind,
                 std::string(s.message()));
    return;
  }
  spdlog::info("map {}: index {} kept in the store ({} bytes, {:.2f} s)", Quoted(entry.record.name),
               kind, payload.size(),
               std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
}

void MapCore::WriteKept(const std::string& path, const std::string& kind, const MapEntry& entry,
                        const std::string& model_version, const std::string& payload) const {
  if (store_->shared()) PutKept(kind, entry, model_version, payload);
  const std::string out = KeptBytes(entry.record.name, model_version, payload);
  std::error_code ec;
  std::filesystem::create_directories(options_.data_dir + "/index", ec);
  // Its own temporary name: two writers of two trainings never share one (the rename is atomic;
  // either training is a valid one to start from).
  static std::atomic<uint64_t> serial{0};
  const std::string tmp = absl::StrCat(path, ".", serial.fetch_add(1), ".tmp");
  if (auto s = WriteStringToFile(tmp, out); !s.ok()) {
    spdlog::warn("map {}: keeping {}: {}", Quoted(entry.record.name), path,
                 std::string(s.message()));
    return;
  }
  std::filesystem::rename(tmp, path, ec);
  if (ec) spdlog::warn("map {}: {}: {}", Quoted(entry.record.name), path, ec.message());
}

std::optional<MapIndex::Prepared> MapCore::PrepareIndex(const MapRecord& m, int dim, std::size_t n,
                                                        const MapIndex::RowScan& scan,
                                                        const std::string& why) const {
  const auto t0 = std::chrono::steady_clock::now();
  auto prepared = MapIndex::Prepare(dim, m.settings, n, scan);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!prepared.ok()) {
    spdlog::warn(
        "map {}: the new index's training for {} could not be made ahead ({}); its "
        "switch trains it",
        Quoted(m.name), why, std::string(prepared.status().message()));
    return std::nullopt;
  }
  if (!prepared->training.empty()) {
    spdlog::info("map {}: the new index's training for {} made ahead from {} places in {:.1f} s",
                 Quoted(m.name), why, n, secs);
  }
  return std::move(*prepared);
}

absl::StatusOr<uint64_t> MapCore::RebuildMap(const std::string& name, bool drop_invalid,
                                             bool retrain) {
  HITPR_ASSIGN_OR_RETURN(std::shared_ptr<MapEntry> old, FindMapEvenUnavailable(name));
  uint64_t dropped = 0;
  std::shared_ptr<MapEntry> entry;
  // With `retrain`: the new training from the stored descriptors, while the map still takes
  // writes (the rows a page at a time, so that the store is not held).
  std::optional<MapIndex::Prepared> prepared;
  const IndexType type = old->record.settings.index_type;
  if (retrain && old->model && (type == IndexType::kIvf || type == IndexType::kAuto)) {
    const int dim = old->model->extractor().dim();
    auto scan = [&](const MapIndex::RowVisitor& visit) -> absl::Status {
      uint64_t after = 0;
      for (;;) {
        HITPR_ASSIGN_OR_RETURN(auto rows, store_->ListPlaces(name, after, 1024, false, false));
        if (rows.empty()) return absl::OkStatus();
        for (const PlaceRecord& p : rows) {
          // The place's own descriptor (its views, if any, follow it).
          if (StoredViews(p.descriptor.size(), dim, old->record.settings.place_views) >= 0)
            visit(p.id, p.descriptor.data());
        }
        after = rows.back().id;
      }
    };
    HITPR_ASSIGN_OR_RETURN(uint64_t n, store_->CountPlaces(name));
    prepared = PrepareIndex(old->record, dim, n, scan, "a rebuild");
    // Without it, the switch trains anew too: the kept training is not used.
    if (!prepared) prepared.emplace();
  }
  {
    // Writers to this map are excluded while its index is rebuilt from the store.
    std::unique_lock write(old->write_mu);
    HITPR_ASSIGN_OR_RETURN(entry,
                           LoadMap(old->record, drop_invalid, &dropped,
                                   /*beside_serving=*/true, prepared ? &*prepared : nullptr));
    HITPR_RETURN_IF_ERROR(registry_.Update(name, [&](MapRegistry::Entry& slot) {
      if (slot != old) {
        return absl::AbortedError(
            absl::StrCat("map ", Quoted(name), " was deleted or rebuilt meanwhile"));
      }
      slot = entry;
      old->retired = true;
      return absl::OkStatus();
    }));
  }
  SwitchTo(old, entry);
  spdlog::info("map {}: rebuilt by request ({} invalid places dropped)", Quoted(name), dropped);
  return dropped;
}

void MapCore::SwitchTo(std::shared_ptr<MapEntry>& old, const std::shared_ptr<MapEntry>& fresh) {
  old.reset();
  if (!fresh->index || !fresh->index->staged()) return;
  const auto t0 = std::chrono::steady_clock::now();
  fresh->index->Materialize();
  if (const std::string e = fresh->index->TakeTrainingError(); !e.empty()) {
    spdlog::warn("map {}: {}", Quoted(fresh->record.name), e);
  }
  spdlog::info("map {}: switched to its new index, lists read back in {:.3f} s",
               Quoted(fresh->record.name),
               std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
  if (fresh->model) KeepTraining(*fresh, fresh->model->extractor().model_version());
}

double MapCore::UnixNow() {
  return std::chrono::duration<double>(std::chrono::system_clock::now().time_since_epoch()).count();
}

MapCore::~MapCore() {
  // A running job stops at its next page and stays "running" in the store: it resumes there.
  if (jobs_) jobs_->Stop();
  // Before any member goes: the follower's thread applies changes to the maps.
  follower_.reset();
  // Each IVF map's list of every place, so that the next start need not search the centroids
  // for them (a start-up of a million places: most of its time).
  for (const MapRegistry::Entry& e : registry_.All()) {
    if (e && e->unavailable.empty()) KeepListAssignments(*e);
  }
}

int MapCore::descriptor_dim() const { return models_[0]->extractor().dim(); }
int MapCore::model_points() const { return models_[0]->extractor().config().num_points; }
std::string MapCore::model_version() const { return models_[0]->extractor().model_version(); }

absl::StatusOr<std::string> MapCore::MapModelVersion(const std::string& map) const {
  HITPR_ASSIGN_OR_RETURN(auto entry, FindMapEvenUnavailable(map));
  return entry->model ? entry->model->extractor().model_version() : std::string();
}

absl::StatusOr<std::shared_ptr<MapEntry>> MapCore::FindMapEvenUnavailable(
    const std::string& name) const {
  HITPR_RETURN_IF_ERROR(ValidateMapName(name));
  MapRegistry::Entry entry = registry_.Get(name);
  if (!entry) return absl::NotFoundError(absl::StrCat("map ", Quoted(name), " does not exist"));
  return entry;
}

absl::StatusOr<std::shared_ptr<MapEntry>> MapCore::FindMap(const std::string& name) const {
  HITPR_ASSIGN_OR_RETURN(std::shared_ptr<MapEntry> entry, FindMapEvenUnavailable(name));
  switch (entry->state()) {
    case MapState::kServing:
      return entry;
    case MapState::kRestoring:
      return absl::UnavailableError(
          absl::StrCat("map ", Quoted(name), " is being restored from a snapshot; retry"));
    case MapState::kUnavailable:
      return absl::FailedPreconditionError(
          absl::StrCat("map ", Quoted(name), " is unavailable: ", entry->unavailable,
                       "; delete it, re-embed it (ReembedMap) or rebuild it (RebuildMap)"));
    case MapState::kRetired:
      break;
  }
  return absl::AbortedError(absl::StrCat("map ", Quoted(name), " was just replaced; retry"));
}

absl::StatusOr<MapInfo> MapCore::CreateMap(const std::string& name, const MapSettings& settings) {
  HITPR_RETURN_IF_ERROR(ValidateMapName(name));
  const MapSettings& s = settings;
  if (s.place_views < 0 || s.place_views > MapSettings::kMaxPlaceViews ||
      static_cast<int64_t>(descriptor_dim()) * (1 + s.place_views) > kMaxStoredValues) {
    return absl::InvalidArgumentError(absl::StrCat(
        "settings.place_views = ", s.place_views, "; expected 0 to ", MapSettings::kMaxPlaceViews,
        ", and at most ", kMaxStoredValues, " values per place with model ",
        Quoted(model_version()), "'s ", descriptor_dim(), "-d descriptor"));
  }
  HITPR_ASSIGN_OR_RETURN(auto index, MapIndex::Create(descriptor_dim(), s, IndexStorageFor(name)));
  auto entry = std::make_shared<MapEntry>();
  entry->record = {name, s, UnixNow()};
  entry->model = models_[0].get();
  entry->index = std::move(index);
  if (s.place_views > 0) {
    HITPR_ASSIGN_OR_RETURN(entry->views, MapIndex::Create(descriptor_dim(), s));
  }
  HITPR_RETURN_IF_ERROR(registry_.Update(name, [&](MapRegistry::Entry& slot) -> absl::Status {
    if (slot)
      return absl::AlreadyExistsError(absl::StrCat("map ", Quoted(name), " already exists"));
    HITPR_ASSIGN_OR_RETURN(entry->record.incarnation, store_->CreateMap(entry->record));
    slot = entry;
    return absl::OkStatus();
  }));
  return MapInfo{entry->record,
                 0,
                 "",
                 model_version(),
                 descriptor_dim(),
                 model_points(),
                 entry->record.incarnation};
}

std::vector<MapInfo> MapCore::ListMaps() const {
  std::vector<MapInfo> out;
  for (const MapRegistry::Entry& e : registry_.All()) {
    MapInfo info;
    info.record = e->record;
    info.num_places = e->index ? e->index->size() : 0;
    info.unavailable = e->unavailable;
    if (e->model) {
      info.model_version = e->model->extractor().model_version();
      info.descriptor_dim = e->model->extractor().dim();
      info.model_points = e->model->extractor().config().num_points;
    }
    out.push_back(std::move(info));
  }
  return out;
}

absl::StatusOr<uint64_t> MapCore::DeleteMap(const std::string& name, uint64_t* sequence) {
  HITPR_ASSIGN_OR_RETURN(std::shared_ptr<MapEntry> entry, FindMapEvenUnavailable(name));
  // Lock order (as in RebuildMap): the map's writer lock, then the map table.
  std::unique_lock write(entry->write_mu);
  uint64_t n = 0;
  HITPR_RETURN_IF_ERROR(registry_.Update(name, [&](MapRegistry::Entry& slot) -> absl::Status {
    if (slot != entry) {
      return absl::AbortedError(
          absl::StrCat("map ", Quoted(name), " was deleted or rebuilt meanwhile"));
    }
    HITPR_ASSIGN_OR_RETURN(n, store_->DeleteMap(name, sequence));
    entry->retired = true;
    slot = nullptr;
    return absl::OkStatus();
  }));
  std::error_code ec;
  std::filesystem::remove(TrainingPath(name), ec);
  std::filesystem::remove(ListsPath(name), ec);
  return n;
}

absl::Status MapCore::CheckCurrent(const MapEntry& entry) const {
  if (entry.retired) {
    return absl::AbortedError(
        absl::StrCat("map ", Quoted(entry.record.name),
                     " was deleted or rebuilt while this request waited; retry"));
  }
  return absl::OkStatus();
}

absl::StatusOr<PointCloud> MapCore::ModelInput(const MapEntry& entry, CloudInput in,
                                               PointCloud* geometry, std::string* source,
                                               pointcloud::Quaternion* levelling) const {
  if (levelling) *levelling = pointcloud::kIdentityRotation;
  const MapRecord& map = entry.record;
  const model::HiTPRConfig& config = entry.model->extractor().config();
  const int num_points = config.num_points;
  if (static_cast<int64_t>(in.cloud.size()) > options_.limits.max_points) {
    return absl::InvalidArgumentError(absl::StrCat("cloud has ", in.cloud.size(),
                                                   " points; at most ", options_.limits.max_points,
                                                   " are accepted"));
  }
  HITPR_RETURN_IF_ERROR(in.cloud.Validate("cloud"));
  static const char* kAxis[] = {"x", "y", "z"};
  const auto xyz = in.cloud.xyz();
  if (!in.raw) {
    if (static_cast<int>(in.cloud.size()) != num_points) {
      return absl::InvalidArgumentError(absl::StrCat(
          "cloud has ", in.cloud.size(), " points but raw = false: model input must have exactly ",
          num_points, " points (send raw = true to have the server preprocess it)"));
    }
    // Model input is normalised to [-1, 1] (a hair of float slack).
    for (std::size_t k = 0; k < xyz.size(); ++k) {
      if (!(std::fabs(xyz[k]) <= 1.0f + 1e-5f)) {
        return absl::InvalidArgumentError(absl::StrCat(
            "cloud: point ", k / 3, " has ", kAxis[k % 3], " = ", xyz[k],
            " but raw = false: model input coordinates must lie in [-1, 1] (send raw = true for "
            "metric clouds)"));
      }
    }
    if (in.metric_scale != 0 &&
        !(std::isfinite(in.metric_scale) && in.metric_scale > 0 && in.metric_scale <= 1000)) {
      return absl::InvalidArgumentError(
          absl::StrCat("cloud.metric_scale = ", in.metric_scale,
                       "; expected metres per model unit in (0, 1000], or 0 for none"));
    }
    pointcloud::Normalization d;
    d.scale = in.metric_scale;
    for (int a = 0; a < 3; ++a) {
      if (!(std::fabs(in.metric_origin[a]) <= options_.limits.max_abs_coordinate_m)) {
        return absl::InvalidArgumentError(absl::StrCat("cloud.metric_origin.", kAxis[a], " = ",
                                                       in.metric_origin[a], "; expected within +-",
                                                       options_.limits.max_abs_coordinate_m, " m"));
      }
      d.origin[a] = in.metric_origin[a];
    }
    if (geometry) {
      geometry->Clear();
      if (in.metric_scale != 0)
        *geometry = pointcloud::MakeGeometry(pointcloud::Denormalize(in.cloud, d));
    }
    if (source) *source = pointcloud::PackModelSource(in.cloud, /*normalized=*/true);
    return std::move(in.cloud);
  }
  const double limit = options_.limits.max_abs_coordinate_m;
  for (std::size_t k = 0; k < xyz.size(); ++k) {
    if (!(std::fabs(xyz[k]) <= limit)) {
      return absl::InvalidArgumentError(absl::StrCat("cloud: point ", k / 3, " has ", kAxis[k % 3],
                                                     " = ", xyz[k],
                                                     " m; raw coordinates must lie "
                                                     "within +-",
                                                     limit, " m of the sensor"));
    }
  }
  HITPR_ASSIGN_OR_RETURN(auto pipeline,
                         pointcloud::NamedPipeline(PipelineName(map.settings.pipeline)));
  pipeline.num_points = static_cast<std::size_t>(num_points);
  const std::size_t need = static_cast<std::size_t>(config.k) + 1;
  pipeline.min_input_points = need;
  pipeline.min_points_after = need;
  // A sensor profile refuses a scan too sparse to be a place, saying why (a client cannot
  // otherwise tell a faulty scan from a place that never matches).
  const pointcloud::SensorProfile* profile = nullptr;
  if (!map.settings.sensor.empty()) {
    HITPR_ASSIGN_OR_RETURN(profile, pointcloud::FindSensorProfile(map.settings.sensor));
    if (in.cloud.size() < static_cast<std::size_t>(profile->min_points)) {
      return absl::InvalidArgumentError(absl::StrCat(
          "cloud: ", in.cloud.size(), " points; a map of sensor profile '", profile->name,
          "' needs at least ", profile->min_points,
          " per scan (a sparser scan is a fault, not a place: a dropped packet, a blocked view)"));
    }
  }
  if (map.settings.verify_dof == 6) {
    // A tilted sensor: level the scan by its ground plane first, so that the descriptor and
    // the geometry see a level scene. No plane found (a scan of a wall): kept as it is.
    auto level = pointcloud::EstimateLevelling(in.cloud);
    if (level.ok()) {
      in.cloud = pointcloud::Rotated(in.cloud, level->rotation);
      if (levelling) *levelling = level->rotation;
    }
  }
  PointCloud metric, resampled;
  auto out = pointcloud::Preprocess(in.cloud, pipeline, geometry || profile ? &metric : nullptr,
                                    nullptr, source ? &resampled : nullptr);
  if (out.ok() && profile != nullptr &&
      metric.size() < static_cast<std::size_t>(profile->min_kept)) {
    return absl::InvalidArgumentError(
        absl::StrCat("cloud: ", metric.size(), " of its ", in.cloud.size(),
                     " points are left after pipeline ", PipelineName(map.settings.pipeline),
                     "'s crop; a map of sensor profile '", profile->name, "' needs at least ",
                     profile->min_kept, " (too little within range to be matched or verified)"));
  }
  if (out.ok() && geometry) *geometry = pointcloud::MakeGeometry(metric);
  if (out.ok() && source) *source = pointcloud::PackModelSource(resampled, false);
  if (!out.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(out.status().message(), " (K+1 for K=", need - 1,
                                                   ", map pipeline ",
                                                   PipelineName(map.settings.pipeline), ")"));
  }
  return out;
}

absl::StatusOr<std::vector<float>> MapCore::DescribeInput(Batcher& model, PointCloud input,
                                                          Deadline deadline) {
  int64_t retry = 0;
  auto r = model.Compute(std::move(input), deadline, &retry);
  if (!r.ok()) return WithRetryAfter(r.status(), retry);
  return r;
}

absl::Status MapCore::ValidateDescriptor(const Batcher& model, std::vector<float>& d) const {
  const int dim = model.extractor().dim();
  if (static_cast<int>(d.size()) != dim) {
    return absl::InvalidArgumentError(absl::StrCat("descriptor has ", d.size(), " values; model ",
                                                   Quoted(model.extractor().model_version()),
                                                   " of this map produces ", dim));
  }
  double n = 0;
  for (float v : d) {
    if (!std::isfinite(v)) return absl::InvalidArgumentError("descriptor has a non-finite value");
    n += static_cast<double>(v) * v;
  }
  if (n < 1e-12) return absl::InvalidArgumentError("descriptor has zero norm");
  // A descriptor that is unit already (to float precision: an import, an exported map) stays
  // bit for bit what it was.
  if (std::abs(n - 1.0) <= 1e-6) return absl::OkStatus();
  const float inv = static_cast<float>(1.0 / std::sqrt(n));
  for (float& v : d) v *= inv;
  return absl::OkStatus();
}

absl::Status MapCore::ValidatePlace(const MapEntry& map, const PlaceInput& p) const {
  const Limits& l = options_.limits;
  if (static_cast<int>(p.session.size()) > l.max_name_bytes) {
    return absl::InvalidArgumentError(
        absl::StrCat("session: ", p.session.size(), " bytes; at most ", l.max_name_bytes));
  }
  if (static_cast<int>(p.idempotency_key.size()) > l.max_name_bytes) {
    return absl::InvalidArgumentError(absl::StrCat("idempotency_key: ", p.idempotency_key.size(),
                                                   " bytes; at most ", l.max_name_bytes));
  }
  if (!std::isfinite(p.timestamp)) {
    return absl::InvalidArgumentError("timestamp: not a finite number of seconds");
  }
  if (static_cast<int>(p.attributes.size()) > l.max_attributes) {
    return absl::InvalidArgumentError(
        absl::StrCat("attributes: ", p.attributes.size(), " entries; at most ", l.max_attributes));
  }
  for (const auto& [k, v] : p.attributes) {
    if (static_cast<int>(k.size() + v.size()) > l.max_attribute_bytes) {
      return absl::InvalidArgumentError(absl::StrCat("attributes['", k.substr(0, 64),
                                                     "']: ", k.size() + v.size(),
                                                     " bytes; at most ", l.max_attribute_bytes));
    }
  }
  if (p.pose) {
    for (double v : p.pose->position)
      if (!std::isfinite(v)) return absl::InvalidArgumentError("pose.position: not finite");
    double n = 0;
    for (double v : p.pose->orientation) {
      if (!std::isfinite(v)) return absl::InvalidArgumentError("pose.orientation: not finite");
      n += v * v;
    }
    if (n < 1e-12) {
      return absl::InvalidArgumentError(
          "pose.orientation: quaternion has zero norm; expected a unit quaternion (w, x, y, z)");
    }
  }
  if (!p.cloud && p.descriptor.empty()) {
    return absl::InvalidArgumentError("place: neither a cloud nor a descriptor was given");
  }
  if (!p.geometry.empty() || !p.model_version.empty() || !p.source.empty()) {
    if (p.cloud) {
      return absl::InvalidArgumentError(
          "place: geometry and model_version go with a descriptor, not with a cloud (the server "
          "computes both; and the source)");
    }
    if (!p.source.empty()) {
      auto src = pointcloud::UnpackModelSource(p.source, "place.source");
      if (!src.ok()) return absl::InvalidArgumentError(src.status().message());
      // What re-embedding will need of it: enough points for the model's neighbourhoods, and
      // model input (when flagged so) inside [-1, 1].
      const std::size_t need = static_cast<std::size_t>(map.model->extractor().config().k) + 1;
      if (src->cloud.size() < need) {
        return absl::InvalidArgumentError(absl::StrCat("place.source: ", src->cloud.size(),
                                                       " points; at least ", need,
                                                       " are expected (K+1)"));
      }
      if (src->normalized) {
        for (float v : src->cloud.xyz()) {
          if (!(std::fabs(v) <= 1.0f + 1e-5f)) {
            return absl::InvalidArgumentError(
                "place.source: flagged as model input but has a coordinate outside [-1, 1]");
          }
        }
      }
    }
    const std::string version = map.model->extractor().model_version();
    if (!p.model_version.empty() && p.model_version != version) {
      return absl::FailedPreconditionError(
          absl::StrCat("place.model_version ", Quoted(p.model_version), ": map ",
                       Quoted(map.record.name), " holds descriptors of model ", Quoted(version),
                       "; a map never mixes descriptors of two models"));
    }
    if (!p.geometry.empty()) {
      if (auto g = pointcloud::UnpackGeometry(p.geometry, "place.geometry"); !g.ok()) {
        return absl::InvalidArgumentError(g.status().message());
      }
    }
  }
  return absl::OkStatus();
}

PlaceRecord MapCore::RecordOf(const MapEntry& entry, PlaceInput& p) const {
  std::sort(p.attributes.begin(), p.attributes.end());
  PlaceRecord r;
  r.map = entry.record.name;
  r.session = p.session;
  r.timestamp = p.timestamp;
  r.pose = p.pose;
  if (r.pose) {
    double n = 0;
    for (double v : r.pose->orientation) n += v * v;
    for (double& v : r.pose->orientation) v /= std::sqrt(n);
  }
  r.attributes = p.attributes;
  r.model_version = entry.model->extractor().model_version();
  r.idempotency_key = p.idempotency_key;
  r.content_hash = ContentHash(p);
  return r;
}

absl::Status MapCore::StartDescriptor(const MapEntry& entry, PlaceInput& p, bool reembedding,
                                      Deadline deadline, PendingPlace& out) {
  const MapSettings& settings = entry.record.settings;
  Batcher& model = *entry.model;
  if (!p.cloud) {
    if (reembedding && p.source.empty()) {
      // It would have no model source to re-embed from, and the job's switch would fail.
      return absl::FailedPreconditionError(
          absl::StrCat("map ", Quoted(entry.record.name),
                       " is being re-embedded; a place given by descriptor waits until the job "
                       "is done (GetJob), a place given by cloud is accepted"));
    }
    out.record.descriptor = std::move(p.descriptor);
    if (settings.store_geometry && !p.geometry.empty()) {
      // Kept compact (HPG3) whatever layout the import brought; validated already.
      HITPR_ASSIGN_OR_RETURN(out.record.geometry,
                             pointcloud::PackedGeometry(p.geometry, "place.geometry"));
    }
    HITPR_RETURN_IF_ERROR(ValidateDescriptor(model, out.record.descriptor));
    // An imported place of a map with views gets them from its source (an export carries
    // the descriptor alone).
    if (settings.place_views > 0 && !p.source.empty())
      HITPR_RETURN_IF_ERROR(StartViews(entry, p.source, deadline, out));
    if (settings.store_source) out.record.source = std::move(p.source);
    return absl::OkStatus();
  }
  PointCloud geometry;
  pointcloud::Quaternion levelling;
  const bool views = settings.place_views > 0;
  std::string source;
  HITPR_ASSIGN_OR_RETURN(
      PointCloud input,
      ModelInput(entry, std::move(*p.cloud), settings.store_geometry ? &geometry : nullptr,
                 settings.store_source || views ? &source : nullptr, &levelling));
  if (geometry.size() >= kMinGeometryPoints)
    out.record.geometry = pointcloud::PackGeometry(geometry, levelling);
  if (views) HITPR_RETURN_IF_ERROR(StartViews(entry, source, deadline, out));
  if (settings.store_source) out.record.source = std::move(source);
  auto promise = std::make_shared<std::promise<absl::StatusOr<std::vector<float>>>>();
  out.descriptor = promise->get_future();
  int64_t retry = 0;
  absl::Status s = model.Submit(
      std::move(input), deadline,
      [promise](absl::StatusOr<std::vector<float>> d) { promise->set_value(std::move(d)); },
      &retry);
  if (!s.ok()) {
    out.descriptor = {};
    return WithRetryAfter(s, retry);
  }
  return absl::OkStatus();
}

absl::Status MapCore::StartViews(const MapEntry& entry, const std::string& source,
                                 Deadline deadline, PendingPlace& out) {
  Batcher& model = *entry.model;
  const model::HiTPRConfig& config = model.extractor().config();
  HITPR_ASSIGN_OR_RETURN(auto src, pointcloud::UnpackModelSource(source, "place.source"));
  HITPR_ASSIGN_OR_RETURN(auto pipeline,
                         pointcloud::NamedPipeline(PipelineName(entry.record.settings.pipeline)));
  pipeline.num_points = static_cast<std::size_t>(config.num_points);
  HITPR_ASSIGN_OR_RETURN(
      out.views, SubmitTogether(model,
                                PlaceViewInputs(src, pipeline, entry.record.settings.place_views,
                                                static_cast<std::size_t>(config.k) + 1),
                                deadline));
  return absl::OkStatus();
}

absl::StatusOr<std::vector<AddResult>> MapCore::AddPlaces(const std::string& map,
                                                          std::vector<PlaceInput> places,
                                                          Deadline deadline, uint64_t* sequence) {
  if (sequence) *sequence = 0;
  HITPR_ASSIGN_OR_RETURN(auto entry, FindMap(map));
  std::vector<AddResult> results(places.size());
  std::vector<PendingPlace> pending(places.size());
  const bool reembedding = ReembedRunning(map);
  // A map with place views computes 1 + place_views clouds per place: a group then keeps at
  // most half the batcher's queue in flight, waiting for what it started before it starts
  // more, so that one ingest group never fills the queue by itself.
  const std::size_t per_place = 1 + static_cast<std::size_t>(entry->record.settings.place_views);
  const std::size_t budget =
      per_place > 1 ? std::max<std::size_t>(per_place, entry->model->Stats().queue_capacity / 2)
                    : std::numeric_limits<std::size_t>::max();
  std::size_t in_flight = 0, waited = 0;
  // 1. Validate each place and start its descriptor (the batcher computes them together).
  for (std::size_t i = 0; i < places.size(); ++i) {
    PlaceInput& p = places[i];
    if (in_flight + per_place > budget) {
      for (; waited < i; ++waited) {
        if (pending[waited].descriptor.valid()) pending[waited].descriptor.wait();
        for (auto& v : pending[waited].views)
          if (v) v->wait();
      }
      in_flight = 0;
    }
    if (auto s = ValidatePlace(*entry, p); !s.ok()) {
      results[i].status = s;
      continue;
    }
    pending[i].record = RecordOf(*entry, p);
    // A key seen before needs no descriptor: what it is (a duplicate, or a key reused with
    // other content) is the store's rule, KeyAlreadyUsed.
    if (!p.idempotency_key.empty()) {
      HITPR_ASSIGN_OR_RETURN(auto found, store_->FindKey(map, p.idempotency_key));
      if (found.has_value()) {
        const InsertResult known = KeyAlreadyUsed(pending[i].record, *found);
        results[i] = {known.status, known.id, known.duplicate};
        continue;
      }
    }
    if (auto s = StartDescriptor(*entry, p, reembedding, deadline, pending[i]); !s.ok()) {
      results[i].status = s;
      continue;
    }
    pending[i].started = true;
    in_flight += per_place;
  }
  // 2. Collect the descriptors.
  std::vector<PlaceRecord> to_store;
  std::vector<std::size_t> where;
  for (std::size_t i = 0; i < places.size(); ++i) {
    if (!pending[i].started) continue;
    if (pending[i].descriptor.valid()) {
      auto d = pending[i].descriptor.get();
      if (!d.ok()) {
        results[i].status = d.status();
        continue;
      }
      pending[i].record.descriptor = std::move(*d);
    }
    if (const int n = entry->record.settings.place_views; n > 0) {
      // Every place of a map with views stores them (zeros for none: a place given by
      // descriptor without a source), so that its rows have one length.
      std::vector<std::optional<std::vector<float>>> views;
      if (pending[i].views.empty()) views.resize(static_cast<std::size_t>(n));
      absl::Status failed;
      for (auto& v : pending[i].views) {
        if (!v) {
          views.emplace_back(std::nullopt);
          continue;
        }
        auto d = v->get();
        if (!d.ok() && failed.ok()) failed = d.status();
        views.emplace_back(d.ok() ? std::optional<std::vector<float>>(std::move(*d))
                                  : std::nullopt);
      }
      if (!failed.ok()) {
        results[i].status = failed;
        continue;
      }
      pending[i].record.descriptor =
          StoredDescriptor(std::move(pending[i].record.descriptor), views);
    }
    to_store.push_back(std::move(pending[i].record));
    where.push_back(i);
  }
  if (to_store.empty()) return results;
  // 3. One transaction, then the index.
  HITPR_RETURN_IF_ERROR(CommitAndIndex(*entry, to_store, where, results, sequence));
  return results;
}

absl::Status MapCore::CommitAndIndex(MapEntry& entry, std::vector<PlaceRecord>& to_store,
                                     const std::vector<std::size_t>& where,
                                     std::vector<AddResult>& results, uint64_t* sequence) {
  const std::string& map = entry.record.name;
  std::shared_lock write(entry.write_mu);  // a RebuildMap of this map waits for the group
  if (absl::Status s = CheckCurrent(entry); !s.ok()) {
    for (std::size_t i : where) results[i].status = s;
    return absl::OkStatus();
  }
  HITPR_ASSIGN_OR_RETURN(auto stored, store_->InsertPlaces(to_store, sequence));
  IndexRows rows(entry.index->dim(), entry.record.settings.place_views);
  for (std::size_t j = 0; j < stored.size(); ++j) {
    results[where[j]] = {stored[j].status, stored[j].id, stored[j].duplicate};
    if (stored[j].status.ok() && !stored[j].duplicate) {
      rows.Add(stored[j].id, to_store[j].descriptor, {to_store[j].session, to_store[j].timestamp});
    }
  }
  const std::size_t n = rows.size();
  if (auto s = rows.AddTo(*entry.index, entry.views.get()); !s.ok()) {
    // The places are durable and acknowledged as such; the index is rebuilt from the store
    // (RebuildMap, or the next start). The index's own text stays in the log.
    spdlog::error("map {}: {} stored places could not be indexed: {}", Quoted(map), n,
                  std::string(s.message()));
  }
  KeepTraining(entry, entry.model->extractor().model_version());
  if (std::string e = entry.index->TakeTrainingError(); !e.empty()) {
    // Index (re)training is the index's problem: it keeps answering exactly meanwhile.
    spdlog::error(
        "map {}: ANN training failed ({}); the map is searched exactly until a later "
        "training succeeds",
        Quoted(map), e);
  }
  return absl::OkStatus();
}

absl::Status MapCore::ValidateK(int64_t k) const {
  if (k < 1 || k > options_.limits.max_k) {
    return absl::InvalidArgumentError(
        absl::StrCat("k = ", k, "; expected 1..", options_.limits.max_k));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::vector<std::vector<float>>> MapCore::DescribeTurned(Batcher& model,
                                                                        PointCloud input,
                                                                        int copies,
                                                                        Deadline deadline) {
  std::vector<std::optional<PointCloud>> clouds;
  for (int c = 0; c < copies; ++c) {
    PointCloud turned = c + 1 < copies ? input : std::move(input);
    if (c > 0) pointcloud::RotateAboutZ(turned, 2 * M_PI * c / copies);
    clouds.emplace_back(std::move(turned));
  }
  HITPR_ASSIGN_OR_RETURN(auto futures, SubmitTogether(model, std::move(clouds), deadline));
  std::vector<std::vector<float>> out;
  for (auto& f : futures) {
    auto r = f->get();
    if (!r.ok()) return r.status();
    out.push_back(std::move(*r));
  }
  return out;
}

absl::StatusOr<std::vector<std::pair<uint64_t, float>>> MapCore::SearchAll(
    const MapEntry& map, const std::vector<const float*>& queries, int k, const QueryFilter& filter,
    bool with_views) {
  const bool views = with_views && map.views;
  if (queries.size() == 1 && !views) return map.index->Search(queries[0], k, filter);
  // Each place with its best score over the query's copies, its own descriptor's and its views'.
  std::vector<std::pair<uint64_t, float>> all;
  for (const float* q : queries) {
    HITPR_ASSIGN_OR_RETURN(auto hits, map.index->Search(q, k, filter));
    all.insert(all.end(), hits.begin(), hits.end());
    if (views) {
      HITPR_ASSIGN_OR_RETURN(
          auto seen, SearchViews(*map.views, q, k, map.record.settings.place_views, filter));
      all.insert(all.end(), seen.begin(), seen.end());
    }
  }
  return MergeBest(std::move(all), k);
}

absl::StatusOr<std::vector<Match>> MapCore::SearchAndFetch(const MapEntry& map, const float* q,
                                                           int k, const QueryFilter& filter,
                                                           bool with_views) {
  return SearchAndFetch(map, std::vector<const float*>{q}, k, filter, with_views);
}

absl::StatusOr<std::vector<Match>> MapCore::SearchAndFetch(const MapEntry& map,
                                                           const std::vector<const float*>& queries,
                                                           int k, const QueryFilter& filter,
                                                           bool with_views) {
  HITPR_ASSIGN_OR_RETURN(auto hits, SearchAll(map, queries, k, filter, with_views));
  std::vector<uint64_t> ids;
  for (const auto& h : hits) ids.push_back(h.first);
  auto places = store_->GetPlaces(map.record.name, ids);
  if (!places.ok()) {
    // A place deleted between the search and the fetch: retry once against the new state.
    if (places.status().code() != absl::StatusCode::kNotFound) return places.status();
    HITPR_ASSIGN_OR_RETURN(hits, SearchAll(map, queries, k, filter, with_views));
    ids.clear();
    for (const auto& h : hits) ids.push_back(h.first);
    HITPR_ASSIGN_OR_RETURN(places, store_->GetPlaces(map.record.name, ids));
  }
  std::vector<Match> out;
  for (std::size_t i = 0; i < hits.size(); ++i) {
    Match m;
    m.place = std::move((*places)[i]);
    m.score = hits[i].second;
    m.distance = std::max(0.f, 2.f - 2.f * hits[i].second);
    out.push_back(std::move(m));
  }
  return out;
}

absl::StatusOr<std::vector<Match>> MapCore::Query(const std::string& map, CloudInput cloud,
                                                  int64_t k, const QueryFilter& filter,
                                                  Deadline deadline, VerifyRequest verify) {
  HITPR_ASSIGN_OR_RETURN(auto entry, FindMap(map));
  HITPR_RETURN_IF_ERROR(ValidateK(k));
  HITPR_RETURN_IF_ERROR(ValidateFilter(filter));
  if (verify.enabled && verify.k == 0) verify.k = DefaultVerifyK(entry->record.settings);
  if (verify.enabled && (verify.k < 1 || verify.k > VerifyRequest::kMaxVerifyK)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "verify_k = ", verify.k, "; expected 1..", VerifyRequest::kMaxVerifyK,
        " (0 = the map's default: ", VerifyRequest::kDefaultK, ", or its sensor profile's)"));
  }
  PointCloud geometry;
  pointcloud::Quaternion levelling;
  HITPR_ASSIGN_OR_RETURN(
      PointCloud input,
      ModelInput(*entry, std::move(cloud), verify.enabled || entry->views ? &geometry : nullptr,
                 nullptr, &levelling));
  // A map's place views answer a narrow query (a forward-looking sensor's); a wider one looks
  // at places whole. Without a metric cloud to tell, the views are searched too.
  const bool with_views =
      entry->views && (geometry.empty() ||
                       pointcloud::ViewShare(geometry) < MapSettings::kNarrowViewOfWholePlaceShare);
  // Verification may promote any of its candidates, so it searches at least that many.
  const int fetch = verify.enabled ? std::max(static_cast<int>(k), static_cast<int>(verify.k))
                                   : static_cast<int>(k);
  std::vector<Match> matches;
  Batcher& model = *entry->model;
  const int copies = model.extractor().config().query_rotations;
  if (copies > 1) {
    HITPR_ASSIGN_OR_RETURN(auto turned, DescribeTurned(model, std::move(input), copies, deadline));
    std::vector<const float*> queries;
    for (const auto& d : turned) queries.push_back(d.data());
    HITPR_ASSIGN_OR_RETURN(matches, SearchAndFetch(*entry, queries, fetch, filter, with_views));
  } else {
    HITPR_ASSIGN_OR_RETURN(auto d, DescribeInput(model, std::move(input), deadline));
    HITPR_ASSIGN_OR_RETURN(matches, SearchAndFetch(*entry, d.data(), fetch, filter, with_views));
  }
  if (verify.enabled)
    HITPR_RETURN_IF_ERROR(Verify(*entry, geometry, levelling, verify, deadline, matches));
  if (matches.size() > static_cast<std::size_t>(k)) matches.resize(static_cast<std::size_t>(k));
  return matches;
}

absl::Status MapCore::Verify(const MapEntry& map, const PointCloud& query_geometry,
                             const pointcloud::Quaternion& query_levelling,
                             const VerifyRequest& verify, Deadline deadline,
                             std::vector<Match>& matches) {
  const std::size_t n = std::min(matches.size(), static_cast<std::size_t>(verify.k));
  for (std::size_t i = n; i < matches.size(); ++i)
    matches[i].verification = Verification::kNotChecked;
  // Candidates prepared by an earlier query come from the cache; the others from the store.
  std::vector<std::optional<PlaceCache::Prepared>> places(n);
  std::vector<uint64_t> missing;
  std::vector<std::size_t> missing_at;
  for (std::size_t i = 0; i < n; ++i) {
    places[i] = place_cache_->Get(map.generation, matches[i].place.id);
    if (!places[i]) {
      missing.push_back(matches[i].place.id);
      missing_at.push_back(i);
    }
  }
  std::vector<std::string> stored(n);
  if (!missing.empty()) {
    HITPR_ASSIGN_OR_RETURN(std::vector<std::string> got,
                           store_->GetGeometries(map.record.name, missing));
    for (std::size_t j = 0; j < missing.size(); ++j) stored[missing_at[j]] = std::move(got[j]);
  }
  const MapSettings& s = map.record.settings;
  absl::StatusOr<pointcloud::PreparedQuery> prepared = absl::FailedPreconditionError(
      absl::StrCat("the query keeps ", query_geometry.size(), " geometry points; at least ",
                   kMinGeometryPoints, " are needed"));
  if (query_geometry.size() >= kMinGeometryPoints)
    prepared = pointcloud::PreparedQuery::Prepare(query_geometry);
  std::vector<std::optional<pointcloud::RegistrationResult>> registered(n);
  for (std::size_t i = 0; i < n; ++i) {
    Match& m = matches[i];
    if (!prepared.ok()) {
      m.verification = Verification::kNotVerifiable;
      m.verification_reason = std::string(prepared.status().message());
      continue;
    }
    if (!places[i] && stored[i].empty()) {
      m.verification = Verification::kNotVerifiable;
      m.verification_reason = "the place has no stored geometry";
      continue;
    }
    if (std::chrono::steady_clock::now() >= deadline) {
      m.verification = Verification::kNotChecked;
      continue;
    }
    if (!places[i]) {
      pointcloud::Quaternion place_levelling;
      auto place = pointcloud::UnpackGeometry(
          stored[i], absl::StrCat("place ", m.place.id, " geometry"), &place_levelling);
      if (!place.ok()) {
        // Damaged bytes in the store are the store's problem, not the query's: logged, and the
        // candidate cannot be verified.
        spdlog::error("map {}: {}", Quoted(map.record.name), std::string(place.status().message()));
        m.verification = Verification::kNotVerifiable;
        m.verification_reason = "the place's stored geometry is damaged";
        continue;
      }
      auto ready = pointcloud::PreparedPlace::Prepare(std::move(*place));
      if (!ready.ok()) {
        m.verification = Verification::kNotVerifiable;
        m.verification_reason = std::string(ready.status().message());
        continue;
      }
      places[i] = PlaceCache::Prepared{std::move(*ready), place_levelling};
      place_cache_->Put(map.generation, m.place.id, *places[i]);
    }
    auto r = prepared->RegisterTo(places[i]->place);
    if (!r.ok()) {
      m.verification = Verification::kNotVerifiable;
      m.verification_reason = std::string(r.status().message());
      continue;
    }
    m.fitness = r->fitness;
    m.rmse = r->rmse;
    m.ambiguity = r->ambiguity;
    m.overlap = r->overlap;
    // Registered in the levelled frames (x, y, z, yaw); back in the sensors' own frames the
    // pose carries the roll and pitch of both levellings (identities on a 4-DoF map).
    const pointcloud::RigidTransform pose =
        pointcloud::ComposeLevelled(r->yaw, r->translation, places[i]->levelling, query_levelling);
    m.relative_pose.position = pose.translation;
    m.relative_pose.orientation = pose.rotation;
    registered[i] = *r;
  }
  // The decision on each candidate and across them (server/verification.h).
  std::vector<const pointcloud::RegistrationResult*> results(n, nullptr);
  for (std::size_t i = 0; i < n; ++i)
    if (registered[i]) results[i] = &*registered[i];
  const std::vector<std::string> reasons = DecideCandidates(results, s);
  for (std::size_t i = 0; i < n; ++i) {
    if (!registered[i]) continue;
    matches[i].verification_reason = reasons[i];
    matches[i].verification =
        reasons[i].empty() ? Verification::kVerified : Verification::kRejected;
  }
  // Verified matches first, the best fitness (the most of the query on the place) first among
  // them: of two verified places along a street, the nearer overlaps more. The others keep the
  // descriptor's order.
  const auto verified_end = std::stable_partition(
      matches.begin(), matches.end(),
      [](const Match& m) { return m.verification == Verification::kVerified; });
  std::stable_sort(matches.begin(), verified_end,
                   [](const Match& a, const Match& b) { return a.fitness > b.fitness; });
  return absl::OkStatus();
}

absl::StatusOr<std::vector<Match>> MapCore::QueryByDescriptor(const std::string& map,
                                                              std::vector<float> descriptor,
                                                              int64_t k,
                                                              const QueryFilter& filter) {
  HITPR_ASSIGN_OR_RETURN(auto entry, FindMap(map));
  HITPR_RETURN_IF_ERROR(ValidateK(k));
  HITPR_RETURN_IF_ERROR(ValidateFilter(filter));
  HITPR_RETURN_IF_ERROR(ValidateDescriptor(*entry->model, descriptor));
  return SearchAndFetch(*entry, descriptor.data(), static_cast<int>(k), filter);
}

absl::StatusOr<std::vector<float>> MapCore::ComputeDescriptor(const std::string& map,
                                                              CloudInput cloud, Deadline deadline) {
  HITPR_ASSIGN_OR_RETURN(auto entry, FindMap(map));
  HITPR_ASSIGN_OR_RETURN(PointCloud input, ModelInput(*entry, std::move(cloud)));
  return DescribeInput(*entry->model, std::move(input), deadline);
}

absl::StatusOr<PlaceRecord> MapCore::GetPlace(const std::string& map, uint64_t id,
                                              bool with_descriptor, bool with_geometry) {
  HITPR_ASSIGN_OR_RETURN(auto entry, FindMap(map));
  HITPR_ASSIGN_OR_RETURN(PlaceRecord p, store_->GetPlace(map, id, with_descriptor, with_geometry));
  DropViews(p.descriptor, entry->index->dim(), entry->record.settings.place_views);
  return p;
}

absl::StatusOr<uint64_t> MapCore::DeletePlaces(const std::string& map,
                                               const std::vector<uint64_t>& ids,
                                               const std::string& session, uint64_t* sequence) {
  HITPR_ASSIGN_OR_RETURN(auto entry, FindMap(map));
  if (ids.empty() && session.empty()) {
    return absl::InvalidArgumentError("delete: give ids or a session");
  }
  if (!ids.empty() && !session.empty()) {
    // The API says one or the other: a delete never silently widens to both sets.
    return absl::InvalidArgumentError(absl::StrCat("delete: both ", ids.size(), " ids and session ",
                                                   Quoted(session),
                                                   " were given; expected one or the other"));
  }
  std::shared_lock write(entry->write_mu);
  HITPR_RETURN_IF_ERROR(CheckCurrent(*entry));
  HITPR_ASSIGN_OR_RETURN(auto deleted, store_->DeletePlaces(map, ids, session, sequence));
  entry->index->Remove(deleted);
  if (entry->views) entry->views->Remove(ViewIdsOf(deleted, entry->record.settings.place_views));
  return deleted.size();
}

absl::StatusOr<std::vector<PlaceRecord>> MapCore::ExportPlaces(const std::string& map,
                                                               uint64_t after_id, int limit,
                                                               bool with_geometry,
                                                               bool with_source) {
  HITPR_ASSIGN_OR_RETURN(auto entry, FindMapEvenUnavailable(map));
  HITPR_ASSIGN_OR_RETURN(auto places,
                         store_->ListPlaces(map, after_id, limit, with_geometry, with_source));
  // An export carries each place's descriptor alone; an import makes the views anew from the
  // source (StartDescriptor).
  const int dim = entry->model ? entry->model->extractor().dim() : descriptor_dim();
  for (PlaceRecord& p : places) DropViews(p.descriptor, dim, entry->record.settings.place_views);
  return places;
}

namespace {
// What a server whose store lacks a capability answers, with what to do instead.
absl::Status NoSnapshots(const Store& store) {
  return absl::UnimplementedError(absl::StrCat(
      "snapshots are not supported on the ", StoreKindName(store.kind()),
      " store: back the database up with its own tools (pg_dump, pg_basebackup, or the "
      "operator's backups), or copy a map with `hitpr map export` / `hitpr map import`"));
}
absl::Status NoJobs(const Store& store) {
  return absl::UnimplementedError(absl::StrCat(
      "re-embedding is not supported on the ", StoreKindName(store.kind()),
      " store (it runs on the sqlite store): export the map, re-ingest it with the new model, "
      "or use a sqlite server for the move"));
}
}  // namespace

absl::Status MapCore::CheckSnapshotsSupported() const {
  return store_->snapshots() != nullptr ? absl::OkStatus() : NoSnapshots(*store_);
}

absl::StatusOr<JobStore*> MapCore::Jobs() const {
  if (JobStore* jobs = store_->jobs()) return jobs;
  return NoJobs(*store_);
}

absl::StatusOr<SnapshotInfo> MapCore::CreateSnapshot(const std::string& map) {
  SnapshotStore* snapshot_store = store_->snapshots();
  if (snapshot_store == nullptr) return NoSnapshots(*store_);
  if (!map.empty()) HITPR_RETURN_IF_ERROR(FindMapEvenUnavailable(map).status());
  const auto t0 = std::chrono::steady_clock::now();
  Metrics::Global().BeginLifecycle("snapshot");
  const std::string db = snapshots_->TempPath("db");
  auto contents = snapshot_store->WriteSnapshot(db, map);
  absl::StatusOr<SnapshotInfo> info = contents.ok()
                                          ? snapshots_->Seal(db, *contents)
                                          : absl::StatusOr<SnapshotInfo>(contents.status());
  std::error_code ec;
  std::filesystem::remove(db, ec);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  Metrics::Global().ObserveLifecycle("snapshot", info.ok(), secs);
  if (!info.ok()) {
    spdlog::error("snapshot of {} failed after {:.1f} s: {}",
                  map.empty() ? "all maps" : Quoted(map), secs,
                  std::string(info.status().message()));
    return info.status();
  }
  spdlog::info("snapshot {}: {} maps, {} places, {} bytes in {:.2f} s", info->id, info->maps.size(),
               info->places, info->bytes, secs);
  return info;
}

absl::StatusOr<RestoreResult> MapCore::RestoreSnapshot(const std::string& file,
                                                       std::vector<std::string> maps,
                                                       bool replace) {
  SnapshotStore* snapshot_store = store_->snapshots();
  if (snapshot_store == nullptr) return NoSnapshots(*store_);
  const auto t0 = std::chrono::steady_clock::now();
  Metrics::Global().BeginLifecycle("restore");
  const std::string db = snapshots_->TempPath("restore");
  struct Cleanup {
    std::string path;
    ~Cleanup() {
      std::error_code ec;
      std::filesystem::remove(path, ec);
    }
  } cleanup{db};
  auto done = [&](absl::Status s) {
    Metrics::Global().ObserveLifecycle(
        "restore", s.ok(),
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    return s;
  };
  // 1. Nothing is touched until the file and its database are known good.
  if (auto sealed = UnsealSnapshot(file, db); !sealed.ok()) return done(sealed.status());
  // Any descriptor dimension: a map of a model this server does not load restores, and is
  // unavailable until it is re-embedded (or served by a server that loads its model).
  auto contents = InspectSnapshot(db, 0);
  if (!contents.ok()) return done(contents.status());
  std::map<std::string, const SnapshotContents::Map*> in_snapshot;
  for (const auto& m : contents->maps) in_snapshot[m.record.name] = &m;
  if (maps.empty()) {
    for (const auto& [name, m] : in_snapshot) maps.push_back(name);
  }
  std::sort(maps.begin(), maps.end());
  maps.erase(std::unique(maps.begin(), maps.end()), maps.end());
  RestoreResult result;
  for (const std::string& name : maps) {
    if (auto s = ValidateMapName(name); !s.ok()) return done(s);
    auto it = in_snapshot.find(name);
    if (it == in_snapshot.end()) {
      return done(
          absl::NotFoundError(absl::StrCat("map ", Quoted(name), " is not in the snapshot")));
    }
    result.places += it->second->places;
  }
  // 2. The maps it replaces: their writers wait (lock order: writer locks by name, then the
  // map table), their readers are told to retry.
  std::vector<std::shared_ptr<MapEntry>> old;
  for (const std::string& name : maps) {
    MapRegistry::Entry existing = registry_.Get(name);
    if (!existing) continue;
    if (!replace) {
      return done(absl::AlreadyExistsError(absl::StrCat(
          "map ", Quoted(name),
          " exists; restore with replace to overwrite it, or restore the others by name")));
    }
    old.push_back(std::move(existing));
  }
  std::vector<std::unique_lock<std::shared_mutex>> writers;
  for (auto& e : old) writers.emplace_back(e->write_mu);
  for (auto& e : old) {
    if (e->retired)
      return done(absl::AbortedError(
          absl::StrCat("map ", Quoted(e->record.name), " changed meanwhile; retry")));
  }
  for (auto& e : old) e->restoring = true;
  // 3. One transaction.
  if (auto s = snapshot_store->RestoreSnapshot(db, maps, replace); !s.ok()) {
    for (auto& e : old) e->restoring = false;
    if (s.code() == absl::StatusCode::kInvalidArgument) {
      s = absl::AbortedError(absl::StrCat("restore: ", s.message(),
                                          " (a map of the same name was created meanwhile?)"));
    }
    return done(s);
  }
  // 4. Indexes from the store, then the switch.
  std::map<std::string, std::shared_ptr<MapEntry>> fresh;
  auto records = store_->ListMaps();
  if (!records.ok()) {
    // The rows are in; without the records no index can be built: the maps wait for a
    // RebuildMap (or the next start) instead of serving their old index over new rows.
    const std::string why(records.status().message());
    records = std::vector<MapRecord>();
    for (const std::string& name : maps) {
      auto bad = std::make_shared<MapEntry>();
      bad->record.name = name;
      bad->unavailable = absl::StrCat("restored, but its index could not be loaded: ", why);
      fresh[name] = std::move(bad);
    }
  }
  for (const MapRecord& r : *records) {
    if (!std::binary_search(maps.begin(), maps.end(), r.name)) continue;
    // A map that replaces a serving one builds beside it (staged lists, read back after the
    // switch), so that the two indexes' codes are not held at once.
    const bool replacing = std::any_of(old.begin(), old.end(),
                                       [&](const auto& e) { return e->record.name == r.name; });
    auto entry = LoadMap(r, /*drop_invalid=*/false, nullptr, /*beside_serving=*/replacing);
    if (!entry.ok()) {
      auto bad = std::make_shared<MapEntry>();
      bad->record = r;
      bad->unavailable = std::string(entry.status().message());
      spdlog::error("restored map {} is unavailable: {}", Quoted(r.name), bad->unavailable);
      entry = bad;
    }
    fresh[r.name] = std::move(*entry);
  }
  {
    std::vector<MapRegistry::Entry> switched;
    for (auto& [name, entry] : fresh) switched.push_back(entry);
    registry_.PutAll(switched);  // retires the entries it replaces: every one of `old`
  }
  writers.clear();
  old.clear();
  for (auto& [name, entry] : fresh) {
    std::shared_ptr<MapEntry> none;
    SwitchTo(none, entry);
  }
  result.maps = maps;
  spdlog::info("restored {} maps ({} places) from a snapshot in {:.2f} s{}", maps.size(),
               result.places,
               std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(),
               old.empty() ? "" : absl::StrCat(", replacing ", old.size()));
  done(absl::OkStatus()).IgnoreError();
  return result;
}

CoreStats MapCore::Stats(bool fresh_usage) const {
  CoreStats s;
  for (const MapRegistry::Entry& e : registry_.All()) {
    s.maps.push_back(
        {e->record.name, e->index ? e->index->size() : 0, e->record.settings.index_type,
         e->unavailable, e->index ? e->index->search_kind() : "exact", 0,
         (e->index ? e->index->memory_bytes() : 0) + (e->views ? e->views->memory_bytes() : 0),
         e->index ? e->index->trained_at() : 0});
  }
  {
    // Disk use takes a scan of the store: for scrapes, at most one every 10 s.
    std::lock_guard<std::mutex> lock(usage_mu_);
    const auto now = std::chrono::steady_clock::now();
    if (fresh_usage || !usage_ || now - usage_at_ > std::chrono::seconds(10)) {
      if (auto usage = store_->Usage(); usage.ok()) {
        usage_ = std::move(*usage);
        usage_at_ = now;
      }
    }
    if (usage_) {
      s.store_file_bytes = usage_->file_bytes;
      s.store_free_bytes = usage_->free_bytes;
      for (MapStats& m : s.maps) {
        auto it = usage_->map_bytes.find(m.name);
        if (it != usage_->map_bytes.end()) m.stored_bytes = it->second;
      }
    }
  }
  // Every loaded model's batcher together (each has its own queue).
  s.batcher = models_[0]->Stats();
  for (std::size_t i = 1; i < models_.size(); ++i) {
    const BatcherStats b = models_[i]->Stats();
    s.batcher.queue_depth += b.queue_depth;
    s.batcher.queue_capacity += b.queue_capacity;
    s.batcher.batches += b.batches;
    s.batcher.computed += b.computed;
    s.batcher.rejected_full += b.rejected_full;
    s.batcher.rejected_deadline += b.rejected_deadline;
    s.batcher.total_batch_ms += b.total_batch_ms;
    if (s.batcher.histogram.size() < b.histogram.size())
      s.batcher.histogram.resize(b.histogram.size());
    for (std::size_t k = 0; k < b.histogram.size(); ++k) s.batcher.histogram[k] += b.histogram[k];
  }
  s.verify_cache = place_cache_->stats();
  s.replica = store_->shared();
  s.store = store_->kind();
  s.applied_sequence = follower_ ? follower_->applied_sequence() : 0;
  s.store_sequence = follower_ ? follower_->store_sequence() : 0;
  s.model_version = model_version();
  for (const auto& m : models_) {
    const model::DescriptorExtractor& e = m->extractor();
    s.model_versions.push_back(e.model_version());
    s.models.push_back({e.model_version(), e.config().ShortId(), e.config().ToJson(), e.dim()});
  }
  s.device = models_[0]->extractor().device();
  if (JobStore* job_store = store_->jobs()) {
    if (auto jobs = job_store->ListJobs(); jobs.ok()) {
      for (JobRecord& j : *jobs)
        if (j.state == JobState::kRunning) s.jobs.push_back(std::move(j));
    }
  }
  s.bev_pipeline = models_[0]->extractor().config().bev_pipeline();
  s.uptime_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count();
  return s;
}

absl::Status MapCore::CheckConsistency() {
  for (const MapRegistry::Entry& e : registry_.All()) {
    if (!e->unavailable.empty()) continue;
    const std::string& name = e->record.name;
    std::vector<uint64_t> stored;
    HITPR_RETURN_IF_ERROR(
        store_->ForEachPlace(name, [&](const PlaceRecord& p) { stored.push_back(p.id); }));
    const std::vector<uint64_t> indexed = e->index->Ids();
    if (stored != indexed) {
      return absl::InternalError(absl::StrCat("map ", Quoted(name), ": store has ", stored.size(),
                                              " places, index ", indexed.size(),
                                              " (or other ids)"));
    }
    // Every indexed view is of a stored place (a view too empty to describe has none).
    if (e->views) {
      for (uint64_t v : e->views->Ids()) {
        if (!std::binary_search(stored.begin(), stored.end(), PlaceOfView(v))) {
          return absl::InternalError(absl::StrCat("map ", Quoted(name), ": a view of place ",
                                                  PlaceOfView(v), ", which the store lacks"));
        }
      }
    }
  }
  return absl::OkStatus();
}

}  // namespace hitpr::server
