#include "server/metrics.h"

#include <cmath>
#include <cstdlib>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace hitpr::server {

namespace {

std::vector<double> LatencyBounds() {
  return {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30};
}

// Integers as integers (counters, bytes, sequences), other values in the shortest form that
// reads back to the same double.
std::string Num(double v) {
  if (std::isinf(v)) return v > 0 ? "+Inf" : "-Inf";
  if (std::isnan(v)) return "NaN";
  if (v == std::nearbyint(v) && std::fabs(v) < 9007199254740992.0) {
    return absl::StrCat(static_cast<int64_t>(v));
  }
  std::string out = absl::StrFormat("%.15g", v);
  if (std::strtod(out.c_str(), nullptr) != v) out = absl::StrFormat("%.17g", v);
  return out;
}

void Header(std::string* out, const std::string& name, const char* type, const char* help) {
  absl::StrAppend(out, "# HELP ", name, " ", help, "\n# TYPE ", name, " ", type, "\n");
}

}  // namespace

void RenderFamily(const std::string& name, const char* type, const char* help,
                  const std::vector<Sample>& samples, std::string* out) {
  Header(out, name, type, help);
  for (const Sample& s : samples) {
    absl::StrAppend(out, name);
    if (!s.labels.empty()) {
      absl::StrAppend(out, "{");
      for (std::size_t i = 0; i < s.labels.size(); ++i) {
        absl::StrAppend(out, i ? "," : "", s.labels[i].first, "=\"",
                        Metrics::EscapeLabel(s.labels[i].second), "\"");
      }
      absl::StrAppend(out, "}");
    }
    absl::StrAppend(out, " ", Num(s.value), "\n");
  }
}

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

std::string Metrics::Render() const {
  std::lock_guard<std::mutex> lock(mu_);
  std::string out;
  std::vector<Sample> rows;
  for (const auto& [key, n] : requests_)
    rows.push_back({{{"method", key.first}, {"code", key.second}}, static_cast<double>(n)});
  RenderFamily("hitpr_requests_total", "counter", "gRPC requests by method and status code.", rows,
               &out);
  rows.clear();
  for (const auto& [code, n] : ingest_places_)
    rows.push_back({{{"code", code}}, static_cast<double>(n)});
  RenderFamily("hitpr_ingest_places_total", "counter",
               "Places of ingest streams by the code of their ack.", rows, &out);
  Header(&out, "hitpr_request_duration_seconds", "histogram", "gRPC request latency by method.");
  for (const auto& [method, h] : durations_) {
    h.Render("hitpr_request_duration_seconds",
             absl::StrCat("method=\"", EscapeLabel(method), "\","), &out);
  }
  Header(&out, "hitpr_batch_size", "histogram", "Clouds per model forward pass.");
  batch_size_.Render("hitpr_batch_size", "", &out);
  Header(&out, "hitpr_model_batch_duration_seconds", "histogram", "Model compute time per batch.");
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
  rows.clear();
  for (const auto& [key, n] : lifecycle_)
    rows.push_back({{{"op", key.first}, {"result", key.second}}, static_cast<double>(n)});
  RenderFamily("hitpr_lifecycle_total", "counter",
               "Snapshots and restores by operation and result.", rows, &out);
  rows.clear();
  for (const char* op : {"snapshot", "restore", "reembed"}) {
    auto it = lifecycle_running_.find(op);
    rows.push_back(
        {{{"op", op}}, static_cast<double>(it == lifecycle_running_.end() ? 0 : it->second)});
  }
  RenderFamily("hitpr_lifecycle_in_progress", "gauge",
               "Snapshots, restores and re-embedding jobs running now.", rows, &out);
  RenderFamily("hitpr_reembed_places_total", "counter", "Descriptors re-embedded by jobs.",
               {{{}, static_cast<double>(reembedded_)}}, &out);
  return out;
}

}  // namespace hitpr::server
