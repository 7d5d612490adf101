#pragma once

// The maps a server serves: name -> its entry (record, model, index, state), under one shared
// mutex. Lock order: a map's write_mu first, then the registry (Update runs under the
// registry's exclusive lock, so its callback never takes a write_mu). Thread-safe.

#include <atomic>
#include <functional>
#include <map>
#include <memory>
#include <shared_mutex>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "server/batcher.h"
#include "server/index.h"
#include "server/types.h"

namespace hitpr::server {

// What a map entry can do now, and why not.
enum class MapState {
  kServing,      // queries and writes
  kUnavailable,  // loaded without an index: `unavailable` says why (FAILED_PRECONDITION)
  kRestoring,    // a restore is replacing it: requests are told to retry (UNAVAILABLE)
  kRetired,      // replaced or deleted: a writer that waited for it must not write (ABORTED)
};
const char* MapStateName(MapState state);

struct MapEntry {
  MapRecord record;
  // Unique to this entry (a replaced map gets another): the verification cache's key.
  const uint64_t generation = NextGeneration();
  Batcher* model = nullptr;         // its descriptors' model; null when unavailable
  std::shared_ptr<MapIndex> index;  // null when unavailable
  // Its places' views (server/place_views.h) on a map with place_views; else null.
  std::shared_ptr<MapIndex> views;
  std::string unavailable;  // non-empty: why this map cannot be served
  // Shared by writers (add, delete), exclusive for RebuildMap.
  std::shared_mutex write_mu;
  // Set (under write_mu) when the entry is replaced or deleted.
  std::atomic<bool> retired{false};
  // Set while a restore replaces this map.
  std::atomic<bool> restoring{false};
  // The index training (MapIndex::trained_at) last written to or read from the data
  // directory (MapCore::KeepTraining); -1: none.
  std::atomic<double> kept_training_at{-1};

  // restoring, then retired, then unavailable, else serving.
  MapState state() const;
  static uint64_t NextGeneration();
};

class MapRegistry {
 public:
  using Entry = std::shared_ptr<MapEntry>;

  Entry Get(const std::string& name) const;  // null when there is no such map
  std::vector<Entry> All() const;            // in name order
  // Runs `fn` on the map's slot under the exclusive lock: the slot is null when the map does
  // not exist; a null slot afterwards removes the map. fn's status is returned.
  absl::Status Update(const std::string& name, const std::function<absl::Status(Entry& slot)>& fn);
  // Puts every entry in place of its name's, atomically for readers; each entry it replaces
  // is marked retired.
  void PutAll(const std::vector<Entry>& entries);

 private:
  mutable std::shared_mutex mu_;
  std::map<std::string, Entry> maps_;
};

}  // namespace hitpr::server
