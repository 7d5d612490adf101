#include "server/place_cache.h"

namespace hitpr::server {

std::optional<PlaceCache::Prepared> PlaceCache::Get(uint64_t generation, uint64_t id) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = where_.find({generation, id});
  if (it == where_.end()) {
    ++misses_;
    return std::nullopt;
  }
  ++hits_;
  lru_.splice(lru_.begin(), lru_, it->second);
  return it->second->place;
}

void PlaceCache::Put(uint64_t generation, uint64_t id, Prepared place) {
  const std::size_t bytes = place.place.bytes();
  if (bytes > capacity_) return;
  std::lock_guard<std::mutex> lock(mu_);
  const Key key{generation, id};
  if (auto it = where_.find(key); it != where_.end()) {
    bytes_ -= it->second->bytes;
    lru_.erase(it->second);
    where_.erase(it);
  }
  lru_.push_front({key, std::move(place), bytes});
  where_[key] = lru_.begin();
  bytes_ += bytes;
  while (bytes_ > capacity_ && !lru_.empty()) {
    bytes_ -= lru_.back().bytes;
    where_.erase(lru_.back().key);
    lru_.pop_back();
  }
}

PlaceCache::Stats PlaceCache::stats() const {
  std::lock_guard<std::mutex> lock(mu_);
  return {hits_, misses_, static_cast<uint64_t>(lru_.size()), static_cast<uint64_t>(bytes_)};
}

}  // namespace hitpr::server
