#pragma once

// Prepared place geometry for verification (pointcloud::PreparedPlace: the points, k-d tree
// and grids a candidate's registration needs), kept across queries: a robot that comes back
// to a street asks about the same candidates again, and each costs a store read, a decode and
// a k-d tree build otherwise. Least recently used entries go first once the bytes exceed the
// capacity. Keys are (map generation, place id): a map's generation changes whenever its entry
// is replaced (restore, rebuild, deletion), so entries of an old map are never used again and
// age out. Thread-safe.

#include <cstdint>
#include <list>
#include <memory>
#include <mutex>
#include <optional>
#include <unordered_map>
#include <utility>

#include "pointcloud/levelling.h"
#include "pointcloud/registration.h"

namespace hitpr::server {

class PlaceCache {
 public:
  explicit PlaceCache(std::size_t capacity_bytes) : capacity_(capacity_bytes) {}

  // A place ready to register against, with the rotation that levelled its scan (the
  // identity on a 4-DoF map; pointcloud/levelling.h).
  struct Prepared {
    pointcloud::PreparedPlace place;
    pointcloud::Quaternion levelling = pointcloud::kIdentityRotation;
  };
  std::optional<Prepared> Get(uint64_t generation, uint64_t id);
  void Put(uint64_t generation, uint64_t id, Prepared place);

  struct Stats {
    uint64_t hits = 0, misses = 0, entries = 0, bytes = 0;
  };
  Stats stats() const;

 private:
  using Key = std::pair<uint64_t, uint64_t>;
  struct KeyHash {
    std::size_t operator()(const Key& k) const {
      return std::hash<uint64_t>()(k.first * 0x9E3779B97F4A7C15ULL ^ k.second);
    }
  };
  struct Entry {
    Key key;
    Prepared place;
    std::size_t bytes;
  };
  const std::size_t capacity_;
  mutable std::mutex mu_;
  std::list<Entry> lru_;  // most recent first
  std::unordered_map<Key, std::list<Entry>::iterator, KeyHash> where_;
  std::size_t bytes_ = 0;
  uint64_t hits_ = 0, misses_ = 0;
};

}  // namespace hitpr::server
