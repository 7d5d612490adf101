#include "server/metrics.h"

#include <cmath>

#include "absl/strings/str_cat.h"
#include "server/core.h"

namespace hitpr::server {

namespace {

std::vector<double> LatencyBounds() {
  return {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30};
}

std::string Num(double v) {
  if (std::isinf(v)) return v > 0 ? "+Inf" : "-Inf";
  return absl::StrCat(v);
}

void Header(std::string* out, const char* name, const char* type, const char* help) {
  absl::StrAppend(out, "# HELP ", name, " ", help, "\n# TYPE ", name, " ", type, "\n");
}

}  // namespace

void Histogram::Observe(double v) {
  std::size_t i = 0;
  while (i < bounds_.size() && v > bounds_[i]) ++i;
  ++counts_[i];
  sum_ += v;
  ++count_;
}

void Histogram::Render(const std::string& name, const std::string& labels, std::string* out) const {
  uint64_t cum = 0;
  for (std::size_t i = 0; i <= bounds_.size(); ++i) {
    cum += counts_[i];
    const std::string le = i < bounds_.size() ? Num(bounds_[i]) : "+Inf";
    absl::StrAppend(out, name, "_bucket{", labels, "le=\"", le, "\"} ", cum, "\n");
  }
  const std::string l =
      labels.empty() ? "" : absl::StrCat("{", labels.substr(0, labels.size() - 1), "}");
  absl::StrAppend(out, name, "_sum", l, " ", Num(sum_), "\n", name, "_count", l, " ", count_, "\n");
}

Metrics& Metrics::Global() {
  static Metrics* m = new Metrics();  // never destroyed: threads may record during exit
  return *m;
}

Metrics::Metrics()
    : batch_size_({1, 2, 4, 8, 16, 32, 64, 128}),
      batch_seconds_(LatencyBounds()),
      commit_seconds_({0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1}) {}

std::string Metrics::EscapeLabel(const std::string& v) {
  std::string out;
  for (char c : v) {
    if (c == '\\')
      out += "\\\\";
    else if (c == '"')
      out += "\\\"";
    else if (c == '\n')
      out += "\\n";
    else
      out += c;
  }
  return out;
}

void Metrics::ObserveRequest(const std::string& method, const std::string& code, double seconds) {
  std::lock_guard<std::mutex> lock(mu_);
  ++requests_[{method, code}];
  durations_.try_emplace(method, LatencyBounds()).first->second.Observe(seconds);
}

void Metrics::ObserveIngestPlace(const std::string& code) {
  std::lock_guard<std::mutex> lock(mu_);
  ++ingest_places_[code];
}

void Metrics::ObserveBatch(int size, double seconds) {
  std::lock_guard<std::mutex> lock(mu_);
  batch_size_.Observe(size);
  batch_seconds_.Observe(seconds);
}

void Metrics::ObserveCommit(double seconds) {
  std::lock_guard<std::mutex> lock(mu_);
  commit_seconds_.Observe(seconds);
}

void Metrics::BeginLifecycle(const std::string& op) {
  std::lock_guard<std::mutex> lock(mu_);
  ++lifecycle_running_[op];
}

void Metrics::ObserveLifecycle(const std::string& op, bool ok, double seconds) {
  std::lock_guard<std::mutex> lock(mu_);
  --lifecycle_running_[op];
  ++lifecycle_[{op, ok ? "ok" : "error"}];
  lifecycle_seconds_
      .try_emplace(op, std::vector<double>{0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600})
      .first->second.Observe(seconds);
}

void Metrics::ObserveReembedded(uint64_t places) {
  std::lock_guard<std::mutex> lock(mu_);
  reembedded_ += places;
}

std::string Metrics::Render(const CoreStats* core) const {
  std::string out;
  {
    std::lock_guard<std::mutex> lock(mu_);
    Header(&out, "hitpr_requests_total", "counter", "gRPC requests by method and status code.");
    for (const auto& [key, n] : requests_) {
      absl::StrAppend(&out, "hitpr_requests_total{method=\"", EscapeLabel(key.first), "\",code=\"",
                      EscapeLabel(key.second), "\"} ", n, "\n");
    }
    Header(&out, "hitpr_ingest_places_total", "counter",
           "Places of ingest streams by the code of their ack.");
    for (const auto& [code, n] : ingest_places_) {
      absl::StrAppend(&out, "hitpr_ingest_places_total{code=\"", EscapeLabel(code), "\"} ", n,
                      "\n");
    }
    Header(&out, "hitpr_request_duration_seconds", "histogram", "gRPC request latency by method.");
    for (const auto& [method, h] : durations_) {
      h.Render("hitpr_request_duration_seconds",
               absl::StrCat("method=\"", EscapeLabel(method), "\","), &out);
    }
    Header(&out, "hitpr_batch_size", "histogram", "Clouds per model forward pass.");
    batch_size_.Render("hitpr_batch_size", "", &out);
    Header(&out, "hitpr_model_batch_duration_seconds", "histogram",
           "Model compute time per batch.");
    batch_seconds_.Render("hitpr_model_batch_duration_seconds", "", &out);
    Header(&out, "hitpr_store_commit_duration_seconds", "histogram",
           "Durable store COMMIT latency (fsync included).");
    commit_seconds_.Render("hitpr_store_commit_duration_seconds", "", &out);
    Header(&out, "hitpr_lifecycle_duration_seconds", "histogram",
           "Snapshot and restore duration by operation.");
    for (const auto& [op, h] : lifecycle_seconds_) {
      h.Render("hitpr_lifecycle_duration_seconds", absl::StrCat("op=\"", EscapeLabel(op), "\","),
               &out);
    }
    Header(&out, "hitpr_lifecycle_total", "counter",
           "Snapshots and restores by operation and result.");
    for (const auto& [key, n] : lifecycle_) {
      absl::StrAppend(&out, "hitpr_lifecycle_total{op=\"", EscapeLabel(key.first), "\",result=\"",
                      EscapeLabel(key.second), "\"} ", n, "\n");
    }
    Header(&out, "hitpr_lifecycle_in_progress", "gauge",
           "Snapshots, restores and re-embedding jobs running now.");
    Header(&out, "hitpr_reembed_places_total", "counter", "Descriptors re-embedded by jobs.");
    absl::StrAppend(&out, "hitpr_reembed_places_total ", reembedded_, "\n");
    for (const char* op : {"snapshot", "restore", "reembed"}) {
      auto it = lifecycle_running_.find(op);
      absl::StrAppend(&out, "hitpr_lifecycle_in_progress{op=\"", op, "\"} ",
                      it == lifecycle_running_.end() ? 0 : it->second, "\n");
    }
  }
  if (core) {
    Header(&out, "hitpr_queue_depth", "gauge", "Requests waiting for the descriptor worker.");
    absl::StrAppend(&out, "hitpr_queue_depth ", core->batcher.queue_depth, "\n");
    Header(&out, "hitpr_queue_capacity", "gauge", "Bound of the descriptor queue (requests).");
    absl::StrAppend(&out, "hitpr_queue_capacity ", core->batcher.queue_capacity, "\n");
    Header(&out, "hitpr_rejected_total", "counter", "Descriptor requests rejected, by reason.");
    absl::StrAppend(&out, "hitpr_rejected_total{reason=\"queue_full\"} ",
                    core->batcher.rejected_full, "\n");
    absl::StrAppend(&out, "hitpr_rejected_total{reason=\"deadline\"} ",
                    core->batcher.rejected_deadline, "\n");
    Header(&out, "hitpr_descriptors_computed_total", "counter",
           "Descriptors computed by the model.");
    absl::StrAppend(&out, "hitpr_descriptors_computed_total ", core->batcher.computed, "\n");
    Header(&out, "hitpr_index_places", "gauge", "Places in each map's index.");
    for (const MapStats& m : core->maps) {
      absl::StrAppend(&out, "hitpr_index_places{map=\"", EscapeLabel(m.name), "\",index=\"",
                      EscapeLabel(m.index_type), "\"} ", m.places, "\n");
    }
    Header(&out, "hitpr_map_available", "gauge",
           "1 when a map serves, 0 when it loaded as unavailable.");
    for (const MapStats& m : core->maps) {
      absl::StrAppend(&out, "hitpr_map_available{map=\"", EscapeLabel(m.name), "\"} ",
                      m.unavailable.empty() ? 1 : 0, "\n");
    }
    Header(&out, "hitpr_map_stored_bytes", "gauge",
           "Bytes of each map's rows in the store (refreshed every 10 s).");
    for (const MapStats& m : core->maps) {
      absl::StrAppend(&out, "hitpr_map_stored_bytes{map=\"", EscapeLabel(m.name), "\"} ",
                      m.stored_bytes, "\n");
    }
    Header(&out, "hitpr_store_file_bytes", "gauge", "Size of the store's database file.");
    absl::StrAppend(&out, "hitpr_store_file_bytes ", core->store_file_bytes, "\n");
    Header(&out, "hitpr_store_free_bytes", "gauge", "Free pages in the store's database file.");
    absl::StrAppend(&out, "hitpr_store_free_bytes ", core->store_free_bytes, "\n");
    Header(&out, "hitpr_reembed_progress", "gauge",
           "Share of its places a running re-embedding job has done.");
    for (const auto& j : core->jobs) {
      absl::StrAppend(
          &out, "hitpr_reembed_progress{map=\"", EscapeLabel(j.map), "\",job=\"", j.id, "\"} ",
          Num(j.total ? std::min(1.0, static_cast<double>(j.done) / j.total) : 0.0), "\n");
    }
    Header(&out, "hitpr_model_info", "gauge", "The loaded models (always 1).");
    for (const std::string& v : core->model_versions) {
      absl::StrAppend(&out, "hitpr_model_info{version=\"", EscapeLabel(v), "\",device=\"",
                      EscapeLabel(core->device), "\",default=\"",
                      v == core->model_version ? "1" : "0", "\"} 1\n");
    }
    if (core->replica) {
      Header(&out, "hitpr_replica_lag_sequences", "gauge",
             "Change sequences the store has committed that this replica has not applied yet.");
      absl::StrAppend(&out, "hitpr_replica_lag_sequences ",
                      core->store_sequence > core->applied_sequence
                          ? core->store_sequence - core->applied_sequence
                          : 0,
                      "\n");
      Header(&out, "hitpr_replica_applied_sequence", "gauge",
             "The newest change sequence of the store applied by this replica.");
      absl::StrAppend(&out, "hitpr_replica_applied_sequence ", core->applied_sequence, "\n");
    }
    Header(&out, "hitpr_verify_cache_lookups_total", "counter",
           "Verification candidates looked up in the prepared-geometry cache, by result.");
    absl::StrAppend(&out, "hitpr_verify_cache_lookups_total{result=\"hit\"} ",
                    core->verify_cache.hits, "\n");
    absl::StrAppend(&out, "hitpr_verify_cache_lookups_total{result=\"miss\"} ",
                    core->verify_cache.misses, "\n");
    Header(&out, "hitpr_verify_cache_bytes", "gauge",
           "Memory of the prepared place geometry kept for verification.");
    absl::StrAppend(&out, "hitpr_verify_cache_bytes ", core->verify_cache.bytes, "\n");
    Header(&out, "hitpr_uptime_seconds", "gauge", "Seconds since the core was loaded.");
    absl::StrAppend(&out, "hitpr_uptime_seconds ", Num(core->uptime_s), "\n");
  }
  Header(&out, "hitpr_up", "gauge", "1 once the model and indexes are loaded, else 0.");
  absl::StrAppend(&out, "hitpr_up ", core ? 1 : 0, "\n");
  return out;
}

}  // namespace hitpr::server
