#include "server/core_metrics.h"

#include <algorithm>
#include <functional>
#include <vector>

#include "absl/strings/str_cat.h"
#include "server/metrics.h"

namespace hitpr::server {

namespace {

struct Family {
  const char* name;
  const char* type;
  const char* help;
  std::function<std::vector<Sample>(const CoreStats&)> samples;
  bool replica_only = false;  // left out on a server that is no replica
};

// One value without labels.
std::vector<Sample> One(double v) { return {Sample{{}, v}}; }

const std::vector<Family>& Families() {
  static const std::vector<Family> families = {
      {"hitpr_queue_depth", "gauge", "Requests waiting for the descriptor worker.",
       [](const CoreStats& c) { return One(c.batcher.queue_depth); }},
      {"hitpr_queue_capacity", "gauge", "Bound of the descriptor queue (requests).",
       [](const CoreStats& c) { return One(c.batcher.queue_capacity); }},
      {"hitpr_rejected_total", "counter", "Descriptor requests rejected, by reason.",
       [](const CoreStats& c) {
         return std::vector<Sample>{
             {{{"reason", "queue_full"}}, static_cast<double>(c.batcher.rejected_full)},
             {{{"reason", "deadline"}}, static_cast<double>(c.batcher.rejected_deadline)}};
       }},
      {"hitpr_descriptors_computed_total", "counter", "Descriptors computed by the model.",
       [](const CoreStats& c) { return One(c.batcher.computed); }},
      {"hitpr_index_places", "gauge", "Places in each map's index.",
       [](const CoreStats& c) {
         std::vector<Sample> out;
         for (const MapStats& m : c.maps)
           out.push_back({{{"map", m.name}, {"index", IndexTypeName(m.index_type)}},
                          static_cast<double>(m.places)});
         return out;
       }},
      {"hitpr_map_available", "gauge", "1 when a map serves, 0 when it loaded as unavailable.",
       [](const CoreStats& c) {
         std::vector<Sample> out;
         for (const MapStats& m : c.maps)
           out.push_back({{{"map", m.name}}, m.unavailable.empty() ? 1.0 : 0.0});
         return out;
       }},
      {"hitpr_index_bytes", "gauge",
       "Resident bytes of each map's index (exact copy, filter metadata, ANN structure, place "
       "views).",
       [](const CoreStats& c) {
         std::vector<Sample> out;
         for (const MapStats& m : c.maps)
           out.push_back({{{"map", m.name}, {"index", IndexTypeName(m.index_type)}},
                          static_cast<double>(m.index_bytes)});
         return out;
       }},
      {"hitpr_index_trained_timestamp_seconds", "gauge",
       "Unix time of each map's last ANN (re)training (0: searched exactly).",
       [](const CoreStats& c) {
         std::vector<Sample> out;
         for (const MapStats& m : c.maps) out.push_back({{{"map", m.name}}, m.index_trained_at});
         return out;
       }},
      {"hitpr_map_stored_bytes", "gauge",
       "Bytes of each map's rows in the store (refreshed every 10 s).",
       [](const CoreStats& c) {
         std::vector<Sample> out;
         for (const MapStats& m : c.maps)
           out.push_back({{{"map", m.name}}, static_cast<double>(m.stored_bytes)});
         return out;
       }},
      {"hitpr_store_file_bytes", "gauge", "Size of the store's database file.",
       [](const CoreStats& c) { return One(c.store_file_bytes); }},
      {"hitpr_store_free_bytes", "gauge", "Free pages in the store's database file.",
       [](const CoreStats& c) { return One(c.store_free_bytes); }},
      {"hitpr_reembed_progress", "gauge",
       "Share of its places a running re-embedding job has done.",
       [](const CoreStats& c) {
         std::vector<Sample> out;
         for (const JobRecord& j : c.jobs) {
           out.push_back({{{"map", j.map}, {"job", absl::StrCat(j.id)}},
                          j.total ? std::min(1.0, static_cast<double>(j.done) / j.total) : 0.0});
         }
         return out;
       }},
      {"hitpr_model_info", "gauge", "The loaded models (always 1).",
       [](const CoreStats& c) {
         std::vector<Sample> out;
         for (const std::string& v : c.model_versions) {
           out.push_back({{{"version", v},
                           {"device", c.device},
                           {"default", v == c.model_version ? "1" : "0"}},
                          1.0});
         }
         return out;
       }},
      {"hitpr_replica_lag_sequences", "gauge",
       "Change sequences the store has committed that this replica has not applied yet.",
       [](const CoreStats& c) {
         return One(c.store_sequence > c.applied_sequence ? c.store_sequence - c.applied_sequence
                                                          : 0);
       },
       /*replica_only=*/true},
      {"hitpr_replica_applied_sequence", "gauge",
       "The newest change sequence of the store applied by this replica.",
       [](const CoreStats& c) { return One(c.applied_sequence); },
       /*replica_only=*/true},
      {"hitpr_verify_cache_lookups_total", "counter",
       "Verification candidates looked up in the prepared-geometry cache, by result.",
       [](const CoreStats& c) {
         return std::vector<Sample>{
             {{{"result", "hit"}}, static_cast<double>(c.verify_cache.hits)},
             {{{"result", "miss"}}, static_cast<double>(c.verify_cache.misses)}};
       }},
      {"hitpr_verify_cache_bytes", "gauge",
       "Memory of the prepared place geometry kept for verification.",
       [](const CoreStats& c) { return One(c.verify_cache.bytes); }},
      {"hitpr_uptime_seconds", "gauge", "Seconds since the core was loaded.",
       [](const CoreStats& c) { return One(c.uptime_s); }},
  };
  return families;
}

}  // namespace

std::string RenderCoreMetrics(const CoreStats* core) {
  std::string out;
  if (core) {
    for (const Family& f : Families()) {
      if (f.replica_only && !core->replica) continue;
      RenderFamily(f.name, f.type, f.help, f.samples(*core), &out);
    }
  }
  RenderFamily("hitpr_up", "gauge", "1 once the model and indexes are loaded, else 0.",
               One(core ? 1 : 0), &out);
  return out;
}

std::string RenderMetrics(const CoreStats* core) {
  return Metrics::Global().Render() + RenderCoreMetrics(core);
}

}  // namespace hitpr::server
