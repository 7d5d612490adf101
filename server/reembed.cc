// Re-embedding a map with another model (docs/lifecycle.md): MapCore's job worker.
//
// A job reads the map's places in id order, a page at a time, turns each place's model source
// into the new model's input exactly as ingest would have (pointcloud::NormalizeForModel),
// computes the descriptors on that model's batcher and stages them with the job's progress in
// one transaction. The map serves from its old descriptors meanwhile; places ingested during
// the job get higher ids and are reached in turn. The last pages are read with the map's
// writers held off, then one store transaction replaces every descriptor, and the new index
// replaces the old one. After kill -9 a job goes on from its last staged place.

#include <spdlog/spdlog.h>

#include <algorithm>
#include <future>
#include <optional>
#include <thread>

#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "common/strings.h"
#include "pointcloud/geometry.h"
#include "pointcloud/packed.h"
#include "pointcloud/preprocess.h"
#include "server/core.h"
#include "server/metrics.h"
#include "server/place_views.h"

namespace hitpr::server {

namespace {

constexpr int kPage = 128;  // places per staged transaction

}  // namespace

bool MapCore::ReembedRunning(const std::string& map) const { return jobs_->Busy(map); }

absl::StatusOr<JobInfo> MapCore::ReembedMap(const std::string& map, std::string model_version,
                                            std::optional<int64_t> place_views) {
  HITPR_ASSIGN_OR_RETURN(std::shared_ptr<MapEntry> entry, FindMapEvenUnavailable(map));
  HITPR_ASSIGN_OR_RETURN(JobStore * job_store, Jobs());
  if (place_views && (*place_views < 0 || *place_views > MapSettings::kMaxPlaceViews)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "place_views: ", *place_views, "; expected 0 to ", MapSettings::kMaxPlaceViews));
  }
  if (model_version.empty() && place_views && entry->model)
    model_version = entry->model->extractor().model_version();
  if (model_version.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(
        "model_version: empty; expected one of the models this server loads: ", LoadedModels()));
  }
  if (!FindModel(model_version)) {
    return absl::FailedPreconditionError(absl::StrCat(
        "model ", Quoted(model_version), " is not loaded by this server, which runs ",
        LoadedModels(), "; add its checkpoint to the configuration `models` and restart"));
  }
  if (const int views = static_cast<int>(place_views.value_or(entry->record.settings.place_views));
      static_cast<int64_t>(FindModel(model_version)->extractor().dim()) * (1 + views) >
      kMaxStoredValues) {
    return absl::FailedPreconditionError(absl::StrCat(
        "model ", Quoted(model_version), "'s ", FindModel(model_version)->extractor().dim(),
        "-d descriptors with map ", Quoted(map), "'s ", views, " place views exceed ",
        kMaxStoredValues, " values per place"));
  }
  if (entry->restoring) {
    return absl::UnavailableError(
        absl::StrCat("map ", Quoted(map), " is being restored from a snapshot; retry"));
  }
  HITPR_ASSIGN_OR_RETURN(uint64_t total, store_->CountPlaces(map));
  if (total == 0) {
    // An empty map is bound to no model's descriptors: its first places take the default's.
    return absl::FailedPreconditionError(
        absl::StrCat("map ", Quoted(map), " has no places to re-embed"));
  }
  HITPR_ASSIGN_OR_RETURN(uint64_t missing, store_->CountWithoutSource(map));
  if (missing) {
    return absl::FailedPreconditionError(absl::StrCat(
        missing, " of the ", total, " places of map ", Quoted(map),
        " have no model source to re-embed from (added by descriptor without one, stored before "
        "schema 3, or with settings.store_source off); re-ingest them from their clouds"));
  }
  JobRecord job;
  job.kind = JobKind::kReembed;
  job.map = map;
  job.model_version = model_version;
  job.place_views = static_cast<int>(place_views.value_or(-1));
  job.state = JobState::kRunning;
  job.total = total;
  job.created_at = UnixNow();
  HITPR_ASSIGN_OR_RETURN(job, jobs_->Submit(map, [&] { return job_store->CreateJob(job); }));
  spdlog::info("job {}: re-embedding map {} ({} places) with model {}{}", job.id, Quoted(map),
               total, Quoted(model_version),
               place_views ? absl::StrCat(", place views ", entry->record.settings.place_views,
                                          " -> ", *place_views)
                           : std::string());
  return JobInfo{job, 0};
}

absl::StatusOr<JobInfo> MapCore::GetJob(uint64_t id) {
  JobStore* job_store = store_->jobs();
  if (job_store == nullptr) {
    return absl::NotFoundError(absl::StrCat("job ", id, " does not exist (the ",
                                            StoreKindName(store_->kind()), " store runs no jobs)"));
  }
  HITPR_ASSIGN_OR_RETURN(JobRecord r, job_store->GetJob(id));
  return jobs_->Live(std::move(r));
}

absl::StatusOr<std::vector<JobInfo>> MapCore::ListJobs() {
  JobStore* job_store = store_->jobs();
  if (job_store == nullptr) return std::vector<JobInfo>{};  // no jobs on this store
  HITPR_ASSIGN_OR_RETURN(std::vector<JobRecord> all, job_store->ListJobs());
  std::vector<JobInfo> out;
  for (JobRecord& r : all) out.push_back(jobs_->Live(std::move(r)));
  return out;
}

void MapCore::StartJobs(const std::vector<JobRecord>& running) {
  for (const JobRecord& j : running) {
    spdlog::info("job {}: resuming the re-embedding of map {} ({} of {} places done)", j.id,
                 Quoted(j.map), j.done, j.total);
  }
  jobs_->Resume(running);
}

absl::Status MapCore::RunJob(const JobRecord& job) {
  const auto t0 = std::chrono::steady_clock::now();
  Metrics::Global().BeginLifecycle("reembed");
  absl::Status s = RunReembed(job);
  const double secs = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  Metrics::Global().ObserveLifecycle("reembed", s.ok(), secs);
  if (!s.ok() && !jobs_->stopping()) {
    spdlog::error("job {}: re-embedding map {} failed after {:.1f} s: {}", job.id, Quoted(job.map),
                  secs, std::string(s.message()));
  }
  return s;
}

void MapCore::FailJob(const JobRecord& job, const absl::Status& s) {
  if (auto f = store_->jobs()->FailJob(job.id, std::string(s.message()), UnixNow()); !f.ok()) {
    spdlog::error("job {}: recording the failure: {}", job.id, std::string(f.message()));
  }
}

absl::StatusOr<std::vector<std::pair<uint64_t, std::vector<float>>>> MapCore::ReembedPage(
    const JobRecord& job, const MapRecord& map, Batcher& model,
    const std::vector<PlaceRecord>& rows) {
  const model::HiTPRConfig& config = model.extractor().config();
  HITPR_ASSIGN_OR_RETURN(auto pipeline,
                         pointcloud::NamedPipeline(PipelineName(map.settings.pipeline)));
  pipeline.num_points = static_cast<std::size_t>(config.num_points);
  using Result = absl::StatusOr<std::vector<float>>;
  // Per place: its descriptor's future, then its views' (a map with place views), invalid for
  // a view too empty to describe.
  std::vector<std::vector<std::future<Result>>> futures;
  const int views = map.settings.place_views;
  auto submit = [&](PointCloud input) -> absl::StatusOr<std::future<Result>> {
    for (;;) {
      auto promise = std::make_shared<std::promise<Result>>();
      auto future = promise->get_future();
      int64_t retry = 0;
      absl::Status s = model.Submit(
          input, std::chrono::steady_clock::now() + std::chrono::minutes(10),
          [promise](Result r) { promise->set_value(std::move(r)); }, &retry);
      if (s.ok()) return future;
      if (s.code() != absl::StatusCode::kResourceExhausted) return s;
      // The queue is full (live requests come first): wait as a client would, then retry.
      std::this_thread::sleep_for(std::chrono::milliseconds(std::clamp<int64_t>(retry, 5, 1000)));
      if (jobs_->stopping()) return absl::CancelledError("server stopping");
    }
  };
  for (const PlaceRecord& row : rows) {
    if (row.source.empty()) {
      return absl::FailedPreconditionError(
          absl::StrCat("place ", row.id, " has no model source (added by descriptor meanwhile?)"));
    }
    HITPR_ASSIGN_OR_RETURN(
        pointcloud::ModelSource src,
        pointcloud::UnpackModelSource(row.source, absl::StrCat("place ", row.id, " model source")));
    // Its views anew, from the same source (server/place_views.h), before the source moves.
    std::vector<std::optional<PointCloud>> view_inputs;
    if (views > 0)
      view_inputs = PlaceViewInputs(src, pipeline, views, static_cast<std::size_t>(config.k) + 1);
    // The same steps as ingest: a source of another size is resampled the way the pipeline
    // resamples (for a model of another num_points), then normalised unless it is model input.
    PointCloud input = src.cloud.size() == pipeline.num_points
                           ? std::move(src.cloud)
                           : pointcloud::ResampleToN(src.cloud, pipeline.num_points);
    if (!src.normalized) input = pointcloud::NormalizeForModel(input, pipeline);
    futures.emplace_back();
    HITPR_ASSIGN_OR_RETURN(auto whole, submit(std::move(input)));
    futures.back().push_back(std::move(whole));
    for (auto& view : view_inputs) {
      if (!view) {
        futures.back().emplace_back();
        continue;
      }
      HITPR_ASSIGN_OR_RETURN(auto f, submit(std::move(*view)));
      futures.back().push_back(std::move(f));
    }
  }
  std::vector<std::pair<uint64_t, std::vector<float>>> out;
  for (std::size_t i = 0; i < futures.size(); ++i) {
    std::vector<float> descriptor;
    std::vector<std::optional<std::vector<float>>> seen;
    for (std::size_t v = 0; v < futures[i].size(); ++v) {
      if (!futures[i][v].valid()) {
        seen.emplace_back(std::nullopt);
        continue;
      }
      Result r = futures[i][v].get();
      if (!r.ok()) {
        return absl::Status(r.status().code(), absl::StrCat("job ", job.id, ": place ", rows[i].id,
                                                            ": ", r.status().message()));
      }
      if (v == 0) {
        descriptor = std::move(*r);
      } else {
        seen.emplace_back(std::move(*r));
      }
    }
    out.emplace_back(rows[i].id, views > 0 ? StoredDescriptor(std::move(descriptor), seen)
                                           : std::move(descriptor));
  }
  return out;
}

absl::Status MapCore::RunReembed(const JobRecord& job) {
  Batcher* model = FindModel(job.model_version);
  if (!model) {
    return absl::FailedPreconditionError(
        absl::StrCat("model ", Quoted(job.model_version), " is not loaded (this server runs ",
                     LoadedModels(), "); load it with `models` and start the job again"));
  }
  auto found = FindMapEvenUnavailable(job.map);
  if (!found.ok()) return absl::NotFoundError(absl::StrCat("map ", Quoted(job.map), " is gone"));
  std::shared_ptr<MapEntry> entry = *found;
  // The map as it will be after the switch: its place views may change with the job.
  MapRecord target = entry->record;
  if (job.place_views >= 0) target.settings.place_views = job.place_views;
  HITPR_ASSIGN_OR_RETURN(uint64_t cursor, store_->jobs()->LastStagedId(job.id));
  uint64_t done = job.done;
  const auto started = std::chrono::steady_clock::now();
  uint64_t done_here = 0;
  auto stage = [&](const std::vector<PlaceRecord>& rows) -> absl::Status {
    HITPR_ASSIGN_OR_RETURN(auto page, ReembedPage(job, target, *model, rows));
    done += page.size();
    HITPR_RETURN_IF_ERROR(store_->jobs()->StageDescriptors(job, page, done));
    cursor = rows.back().id;
    done_here += page.size();
    Metrics::Global().ObserveReembedded(page.size());
    const double secs =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    jobs_->SetRate(job.id, secs > 0 ? done_here / secs : 0);
    return absl::OkStatus();
  };
  // 1. Every place there is, while the map serves and takes new places.
  for (;;) {
    if (jobs_->stopping()) return absl::OkStatus();
    HITPR_ASSIGN_OR_RETURN(auto rows, store_->ListPlaces(job.map, cursor, kPage, false, true));
    if (rows.empty()) break;
    HITPR_RETURN_IF_ERROR(stage(rows));
    if (options_.reembed_max_rate > 0) {
      // Paced: sleep until this many places are due (in steps, so that a stop is prompt).
      const auto due = started + std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                                     std::chrono::duration<double>(static_cast<double>(done_here) /
                                                                   options_.reembed_max_rate));
      while (std::chrono::steady_clock::now() < due) {
        if (jobs_->stopping()) return absl::OkStatus();
        std::this_thread::sleep_until(
            std::min(due, std::chrono::steady_clock::now() + std::chrono::milliseconds(50)));
      }
    }
  }
  // 2. The new index's training and lists from the staged descriptors, while the map still
  // serves and takes new places: its switch then trains nothing with the writers held off
  // (at a million places, the k-means and a centroid search for every place took 409 s
  // there). Places staged after this are searched at the switch.
  std::optional<MapIndex::Prepared> prepared;
  const IndexType type = target.settings.index_type;
  if (type == IndexType::kIvf || type == IndexType::kAuto) {
    const int dim = model->extractor().dim();
    auto scan = [&](const MapIndex::RowVisitor& visit) -> absl::Status {
      uint64_t after = 0;
      for (;;) {
        if (jobs_->stopping()) return absl::CancelledError("server stopping");
        HITPR_ASSIGN_OR_RETURN(auto rows, store_->jobs()->ListStaged(job, after, 1024));
        if (rows.empty()) return absl::OkStatus();
        for (const auto& [id, descriptor] : rows) {
          if (StoredViews(descriptor.size(), dim, target.settings.place_views) < 0) {
            return absl::FailedPreconditionError(absl::StrCat(
                "place ", id, "'s staged descriptor has ", descriptor.size(), " values, not ", dim,
                target.settings.place_views > 0
                    ? absl::StrCat(" or ", dim * (1 + target.settings.place_views),
                                   " (with its views)")
                    : std::string()));
          }
          visit(id, descriptor.data());
        }
        after = rows.back().first;
      }
    };
    HITPR_ASSIGN_OR_RETURN(uint64_t staged, store_->jobs()->CountStaged(job));
    prepared = PrepareIndex(target, dim, staged, scan,
                            absl::StrCat("job ", job.id, "'s model ", Quoted(job.model_version)));
    if (jobs_->stopping()) return absl::OkStatus();
  }
  // 3. The rest with the map's writers held off, then the switch: one store transaction,
  // then the new index (queries use the old one until the swap).
  std::unique_lock write(entry->write_mu);
  if (entry->retired) {
    return absl::AbortedError(
        absl::StrCat("map ", Quoted(job.map), " was deleted, rebuilt or restored during the job"));
  }
  for (;;) {
    HITPR_ASSIGN_OR_RETURN(auto rows, store_->ListPlaces(job.map, cursor, kPage, false, true));
    if (rows.empty()) break;
    HITPR_RETURN_IF_ERROR(stage(rows));
  }
  HITPR_ASSIGN_OR_RETURN(uint64_t n, store_->jobs()->CompleteReembed(job, UnixNow()));
  auto fresh = LoadMap(target, /*drop_invalid=*/false, nullptr, /*beside_serving=*/true,
                       prepared ? &*prepared : nullptr);
  if (!fresh.ok()) {
    // The store holds the new descriptors: the map waits for a RebuildMap or the next start.
    auto bad = std::make_shared<MapEntry>();
    bad->record = target;
    bad->unavailable =
        absl::StrCat("re-embedded, but its index could not be built: ", fresh.status().message());
    fresh = bad;
  }
  bool installed = false;
  registry_
      .Update(job.map,
              [&](MapRegistry::Entry& slot) {
                if (slot == entry) {
                  slot = *fresh;
                  installed = true;
                }
                entry->retired = true;
                return absl::OkStatus();
              })
      .IgnoreError();
  // The old index goes, then the new one's lists come back from their staging file.
  write.unlock();
  if (installed) SwitchTo(entry, *fresh);
  const double secs =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
  spdlog::info("job {}: map {} re-embedded with model {}: {} places, {:.1f} s here ({:.1f}/s)",
               job.id, Quoted(job.map), Quoted(job.model_version), n, secs,
               secs > 0 ? done_here / secs : 0.0);
  return absl::OkStatus();
}

}  // namespace hitpr::server
