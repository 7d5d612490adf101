#pragma once

// The core's gauges on /metrics, read from CoreStats at scrape time. Above the core and the
// counter registry (server/metrics.h), which knows nothing of the core:
//
//   hitpr_queue_depth, hitpr_queue_capacity       gauges (descriptor queue, requests)
//   hitpr_rejected_total{reason}                  counter (queue_full, deadline)
//   hitpr_descriptors_computed_total              counter
//   hitpr_index_places{map,index}                 gauge
//   hitpr_map_available{map}                      gauge (0: loaded as unavailable)
//   hitpr_map_stored_bytes{map}                   gauge (its rows in the store)
//   hitpr_store_file_bytes, hitpr_store_free_bytes gauges (the database file, its free pages)
//   hitpr_reembed_progress{map,job}               gauge (share done of a running job)
//   hitpr_model_info{version,device,default}      gauge (1)
//   hitpr_replica_lag_sequences                   gauge (postgres store: feed not applied yet)
//   hitpr_replica_applied_sequence                gauge (postgres store)
//   hitpr_verify_cache_lookups_total{result}      counter (hit, miss: prepared geometry)
//   hitpr_verify_cache_bytes                      gauge
//   hitpr_uptime_seconds                          gauge
//   hitpr_up                                      gauge (1 once the core is loaded)

#include <string>

#include "server/core.h"

namespace hitpr::server {

// The families above for `core` (null while the server starts: only hitpr_up, 0).
std::string RenderCoreMetrics(const CoreStats* core);

// The whole scrape: the registry's counters and histograms, then the core's gauges.
std::string RenderMetrics(const CoreStats* core);

}  // namespace hitpr::server
