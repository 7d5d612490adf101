#pragma once

// Process-wide Prometheus metrics (torch-free, gRPC-free, below the core): the counters and
// histograms recorded where things happen (service, batcher, store), rendered in the
// Prometheus text exposition format (version 0.0.4). The gauges read from the core at scrape
// time are rendered above it, by server/core_metrics.h, with the same family writer.
//
//   hitpr_requests_total{method,code}             counter (final code of every RPC)
//   hitpr_ingest_places_total{code}               counter (each place of an ingest stream)
//   hitpr_request_duration_seconds{method}        histogram
//   hitpr_batch_size                              histogram (clouds per forward pass)
//   hitpr_model_batch_duration_seconds            histogram (model time per batch)
//   hitpr_store_commit_duration_seconds           histogram (SQLite COMMIT incl. fsync)
//   hitpr_lifecycle_duration_seconds{op}          histogram (snapshot, restore, reembed)
//   hitpr_lifecycle_total{op,result}              counter (ok, error)
//   hitpr_lifecycle_in_progress{op}               gauge
//   hitpr_reembed_places_total                    counter (descriptors re-embedded)

#include <map>
#include <mutex>
#include <string>
#include <vector>

namespace hitpr::server {

// One sample of a family: its labels (name, value) in order, and its value.
struct Sample {
  std::vector<std::pair<std::string, std::string>> labels;
  double value = 0;
};

// Writes one family: "# HELP", "# TYPE", then a line per sample (label values escaped).
void RenderFamily(const std::string& name, const char* type, const char* help,
                  const std::vector<Sample>& samples, std::string* out);

class Histogram {
 public:
  explicit Histogram(std::vector<double> bounds)
      : bounds_(std::move(bounds)), counts_(bounds_.size() + 1, 0) {}
  void Observe(double v);
  // Lines "<name>_bucket{<labels>le=...} n", _sum, _count. `labels`: "" or `a="b",`.
  void Render(const std::string& name, const std::string& labels, std::string* out) const;

 private:
  std::vector<double> bounds_;
  std::vector<uint64_t> counts_;  // per bucket (not cumulative); last = +Inf
  double sum_ = 0;
  uint64_t count_ = 0;
};

class Metrics {
 public:
  static Metrics& Global();

  void ObserveRequest(const std::string& method, const std::string& code, double seconds);
  void ObserveIngestPlace(const std::string& code);
  void ObserveBatch(int size, double seconds);
  void ObserveCommit(double seconds);
  // Snapshot / restore: Begin when one starts, Observe when it ends.
  void BeginLifecycle(const std::string& op);
  void ObserveLifecycle(const std::string& op, bool ok, double seconds);
  void ObserveReembedded(uint64_t places);

  // Every counter and histogram of the registry.
  std::string Render() const;

  // Escapes a label value (backslash, quote, newline) for the text format.
  static std::string EscapeLabel(const std::string& v);

 private:
  Metrics();
  mutable std::mutex mu_;
  std::map<std::pair<std::string, std::string>, uint64_t> requests_;  // (method, code)
  std::map<std::string, Histogram> durations_;                        // method
  std::map<std::string, uint64_t> ingest_places_;                     // code
  Histogram batch_size_, batch_seconds_, commit_seconds_;
  std::map<std::string, Histogram> lifecycle_seconds_;                 // op
  std::map<std::pair<std::string, std::string>, uint64_t> lifecycle_;  // (op, result)
  std::map<std::string, int64_t> lifecycle_running_;                   // op
  uint64_t reembedded_ = 0;
};

}  // namespace hitpr::server
