#include "server/map_registry.h"

namespace hitpr::server {

const char* MapStateName(MapState state) {
  switch (state) {
    case MapState::kServing:
      return "serving";
    case MapState::kUnavailable:
      return "unavailable";
    case MapState::kRestoring:
      return "restoring";
    case MapState::kRetired:
      return "retired";
  }
  return "unknown";
}

MapState MapEntry::state() const {
  // A restore marks the entries it replaces restoring, then retired, just before the switch:
  // readers that still hold one are told to retry, as UNAVAILABLE.
  if (restoring) return MapState::kRestoring;
  if (retired) return MapState::kRetired;
  if (!unavailable.empty()) return MapState::kUnavailable;
  return MapState::kServing;
}

uint64_t MapEntry::NextGeneration() {
  static std::atomic<uint64_t> next{1};
  return next++;
}

MapRegistry::Entry MapRegistry::Get(const std::string& name) const {
  std::shared_lock lock(mu_);
  auto it = maps_.find(name);
  return it == maps_.end() ? nullptr : it->second;
}

std::vector<MapRegistry::Entry> MapRegistry::All() const {
  std::shared_lock lock(mu_);
  std::vector<Entry> out;
  out.reserve(maps_.size());
  for (const auto& [name, e] : maps_) out.push_back(e);
  return out;
}

absl::Status MapRegistry::Update(const std::string& name,
                                 const std::function<absl::Status(Entry& slot)>& fn) {
  std::unique_lock lock(mu_);
  auto it = maps_.find(name);
  Entry slot = it == maps_.end() ? nullptr : it->second;
  absl::Status s = fn(slot);
  if (slot) {
    maps_[name] = std::move(slot);
  } else if (it != maps_.end()) {
    maps_.erase(it);
  }
  return s;
}

void MapRegistry::PutAll(const std::vector<Entry>& entries) {
  std::unique_lock lock(mu_);
  for (const Entry& e : entries) {
    Entry& slot = maps_[e->record.name];
    if (slot && slot != e) slot->retired = true;
    slot = e;
  }
}

}  // namespace hitpr::server
