#include "client/cli_job.h"

#include <chrono>
#include <cstdio>
#include <thread>

#include "absl/strings/str_format.h"
#include "client/cli_common.h"

namespace hitpr::client {

namespace {

void PrintJob(const v1::Job& j) {
  std::printf(
      "job %llu  %s  map %s  model %s%s  %s  %llu/%llu%s%s\n",
      static_cast<unsigned long long>(j.id()), j.kind().c_str(), j.map().c_str(),
      j.model_version().c_str(),
      j.place_views() >= 0 ? absl::StrFormat("  place views %d", j.place_views()).c_str() : "",
      j.state().c_str(), static_cast<unsigned long long>(j.done()),
      static_cast<unsigned long long>(j.total()),
      j.state() == "running" && j.places_per_s() > 0
          ? absl::StrFormat("  %.1f places/s", j.places_per_s()).c_str()
          : "",
      j.error().empty() ? "" : ("  error: " + j.error()).c_str());
}

// Polls the job until it is done (0) or failed (1), with a progress bar on stderr.
int Watch(MapClient& client, uint64_t id, double poll_s) {
  std::unique_ptr<Progress> bar;
  for (;;) {
    auto job = client.GetJob(id);
    if (!job.ok()) return Fail(job.status());
    // Ingest meanwhile adds to the work: the bar's total follows it.
    const uint64_t total = std::max(job->total(), job->done());
    if (!bar) {
      bar = std::make_unique<Progress>(
          absl::StrFormat("job %llu: re-embedding %s", static_cast<unsigned long long>(id),
                          job->map()),
          total);
    }
    if (job->state() != "running") {
      if (job->state() == "done") bar->Update(total);
      PrintJob(*job);
      return job->state() == "done" ? 0 : 1;
    }
    bar->Update(std::min(job->done(), total ? total - 1 : 0));
    std::this_thread::sleep_for(std::chrono::duration<double>(poll_s));
  }
}

}  // namespace

CLI::App* AddJobCommands(CLI::App& app, CLI::App& map, JobArgs& a) {
  a.reembed = map.add_subcommand(
      "reembed",
      "Recompute every descriptor of a map with another loaded model, or with its place views "
      "turned on, changed or off, in the background (the map serves from its old descriptors "
      "until the switch)");
  a.reembed->add_option("--map", a.map, "map name")->required();
  auto* model = a.reembed->add_option(
      "--model", a.model,
      "model version (hitpr stats lists the loaded ones); with --place-views, the map's own "
      "model when left out");
  auto* views = a.reembed->add_option(
      "--place-views", a.place_views,
      "the map's place views after the job (0 to 8; 0 turns them off): each place's views are "
      "made anew from its model source (docs/sensors.md, \"Place views\")");
  views->check(CLI::Range(0, 8));
  // --model, or --place-views alone (the map's own model).
  a.reembed->callback([model, views] {
    if (model->count() == 0 && views->count() == 0)
      throw CLI::RequiredError("--model (or --place-views, which keeps the map's model)");
  });
  a.reembed->add_flag("--watch", a.follow, "follow the job with a progress bar until it ends");
  a.reembed->add_option("--poll", a.poll_s, "with --watch: seconds between polls")
      ->capture_default_str()
      ->check(CLI::Range(0.05, 3600.0));
  auto* job = app.add_subcommand("job", "Background jobs on the server (re-embedding)");
  job->require_subcommand(1);
  a.watch = job->add_subcommand("watch", "Follow a job with a progress bar until it ends");
  a.watch->add_option("id", a.id, "job id")->required();
  a.watch->add_option("--poll", a.poll_s, "seconds between polls")
      ->capture_default_str()
      ->check(CLI::Range(0.05, 3600.0));
  a.list = job->add_subcommand("list", "Every job the server has recorded, oldest first");
  return job;
}

int RunJob(MapClient& client, const JobArgs& a) {
  if (a.reembed && *a.reembed) {
    auto job = client.ReembedMap(a.map, a.model,
                                 a.place_views >= 0
                                     ? std::optional<uint32_t>(static_cast<uint32_t>(a.place_views))
                                     : std::nullopt);
    if (!job.ok()) return Fail(job.status());
    PrintJob(*job);
    return a.follow ? Watch(client, job->id(), a.poll_s) : 0;
  }
  if (a.watch && *a.watch) return Watch(client, a.id, a.poll_s);
  if (a.list && *a.list) {
    auto jobs = client.ListJobs();
    if (!jobs.ok()) return Fail(jobs.status());
    for (const v1::Job& j : *jobs) PrintJob(j);
    return 0;
  }
  return -1;
}

}  // namespace hitpr::client
