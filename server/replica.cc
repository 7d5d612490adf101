// Replicas over a shared store (docs/replicas.md): how MapCore applies the change feed that its
// ChangeFollower (server/change_follower.h) reads to its maps and indexes.

#include <algorithm>
#include <chrono>
#include <map>

#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "common/strings.h"
#include "server/core.h"
#include "server/place_views.h"
#include "spdlog/spdlog.h"

namespace hitpr::server {

absl::Status MapCore::WaitForSequence(uint64_t sequence, Deadline deadline) {
  return follower_ ? follower_->WaitForSequence(sequence, deadline) : absl::OkStatus();
}

void MapCore::SetReadinessListener(std::function<void(bool)> listener) {
  if (follower_) {
    follower_->SetReadinessListener(std::move(listener));
  } else if (listener) {
    listener(true);
  }
}

void MapCore::ApplyChanges(const std::vector<Change>& changes) {
  // Runs of place changes of one map go to its index together; map changes in order.
  std::size_t i = 0;
  while (i < changes.size()) {
    const Change& c = changes[i];
    if (c.kind == Change::Kind::kMapCreated) {
      ApplyMapCreated(c);
      ++i;
      continue;
    }
    if (c.kind == Change::Kind::kMapDeleted) {
      ApplyMapDeleted(c);
      ++i;
      continue;
    }
    std::size_t j = i;
    while (j < changes.size() && changes[j].kind == c.kind && changes[j].map == c.map &&
           changes[j].incarnation == c.incarnation) {
      ++j;
    }
    std::shared_ptr<MapEntry> entry = registry_.Get(c.map);
    if (entry && (entry->record.incarnation != c.incarnation || !entry->index)) entry = nullptr;
    if (entry) {
      std::shared_lock write(entry->write_mu);
      if (!entry->retired) {
        if (c.kind == Change::Kind::kPlaceDeleted) {
          std::vector<uint64_t> ids;
          for (std::size_t k = i; k < j; ++k) ids.push_back(changes[k].place_id);
          entry->index->Remove(ids);
          if (entry->views)
            entry->views->Remove(ViewIdsOf(ids, entry->record.settings.place_views));
        } else {
          const int dim = entry->index->dim();
          IndexRows rows(dim, entry->record.settings.place_views);
          for (std::size_t k = i; k < j; ++k) {
            const auto& p = changes[k].place;
            if (!p) continue;  // deleted since
            if (!rows.Add(p->id, p->descriptor, {p->session, p->timestamp})) {
              spdlog::error(
                  "replica: map {}: place {} has a descriptor of {} values, the index {}-d; "
                  "not indexed",
                  Quoted(c.map), p->id, p->descriptor.size(), dim);
            }
          }
          const std::size_t n = rows.size();
          if (auto s = rows.AddTo(*entry->index, entry->views.get()); !s.ok()) {
            spdlog::error("replica: map {}: {} places could not be indexed: {}", Quoted(c.map), n,
                          std::string(s.message()));
          }
          if (entry->model) KeepTraining(*entry, entry->model->extractor().model_version());
        }
      }
    }
    i = j;
  }
}

void MapCore::ApplyMapCreated(const Change& c) {
  if (!c.map_record) return;  // deleted since: its deletion follows in the feed
  if (auto known = registry_.Get(c.map); known && known->record.incarnation >= c.incarnation) {
    return;
  }
  // Its places so far come with it; their own changes follow and change nothing.
  std::shared_ptr<MapEntry> entry;
  if (auto loaded = LoadMap(*c.map_record, /*drop_invalid=*/false); loaded.ok()) {
    entry = std::move(*loaded);
  } else {
    entry = std::make_shared<MapEntry>();
    entry->record = *c.map_record;
    entry->unavailable = std::string(loaded.status().message());
    spdlog::error("replica: map {} is unavailable: {}", Quoted(c.map), entry->unavailable);
  }
  bool created = false;
  registry_
      .Update(c.map,
              [&](MapRegistry::Entry& slot) {
                if (slot) {
                  if (slot->record.incarnation >= c.incarnation) return absl::OkStatus();
                  slot->retired = true;  // an older map of that name, deleted meanwhile
                }
                slot = std::move(entry);
                created = true;
                return absl::OkStatus();
              })
      .IgnoreError();
  if (created) spdlog::info("replica: map {} created (change {})", Quoted(c.map), c.sequence);
}

void MapCore::ApplyMapDeleted(const Change& c) {
  std::shared_ptr<MapEntry> entry = registry_.Get(c.map);
  if (!entry || entry->record.incarnation > c.incarnation) return;
  std::unique_lock write(entry->write_mu);
  bool deleted = false;
  registry_
      .Update(c.map,
              [&](MapRegistry::Entry& slot) {
                if (slot != entry) return absl::OkStatus();
                entry->retired = true;
                slot = nullptr;
                deleted = true;
                return absl::OkStatus();
              })
      .IgnoreError();
  if (deleted) spdlog::info("replica: map {} deleted (change {})", Quoted(c.map), c.sequence);
}

}  // namespace hitpr::server
