// Replicas over a shared store (docs/replicas.md): MapCore's follower of the change feed,
// read-your-writes and readiness.

#include <algorithm>
#include <chrono>
#include <map>

#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "common/strings.h"
#include "server/core.h"
#include "spdlog/spdlog.h"

namespace hitpr::server {

namespace {
constexpr int kMaxTransactionsPerRead = 256;
constexpr auto kRetryDelay = std::chrono::milliseconds(500);
constexpr auto kWakeEvery = std::chrono::milliseconds(1000);  // a lost NOTIFY costs this much
// A read waits at most this long for its min_sequence, whatever its deadline (a request
// without one would otherwise hold its handler thread for the deadline cap, 24 h).
constexpr auto kMaxSequenceWait = std::chrono::seconds(30);
}  // namespace

absl::Status MapCore::WaitForSequence(uint64_t sequence, Deadline deadline) {
  if (sequence == 0 || !store_->shared() || applied_seq_ >= sequence) return absl::OkStatus();
  if (sequence > store_seq_) {
    // Beyond what the follower last saw: a write may have just committed elsewhere, or the
    // number was made up. Ask the store once; a sequence no write has taken is the client's
    // error, not something to wait for.
    if (auto last = store_->LastSequence(); last.ok() && sequence > *last) {
      return absl::OutOfRangeError(
          absl::StrCat("min_sequence = ", sequence, ": the store's newest change is ", *last,
                       "; pass the change_sequence of a write's acknowledgement"));
    }
  }
  deadline = std::min(deadline, std::chrono::steady_clock::now() + kMaxSequenceWait);
  std::unique_lock<std::mutex> lock(seq_mu_);
  if (seq_cv_.wait_until(lock, deadline, [&] { return applied_seq_ >= sequence; })) {
    return absl::OkStatus();
  }
  return absl::UnavailableError(absl::StrCat(
      "min_sequence = ", sequence, ": this replica has applied the store's changes up to ",
      applied_seq_.load(), " only (the store is at ", store_seq_.load(),
      "); retry, or ask another replica"));
}

void MapCore::SetReadinessListener(std::function<void(bool)> listener) {
  std::lock_guard<std::mutex> lock(seq_mu_);
  ready_listener_ = std::move(listener);
  if (ready_listener_) ready_listener_(ready_);
}

void MapCore::SetReady(bool ready) {
  std::lock_guard<std::mutex> lock(seq_mu_);
  if (ready_ == ready) return;
  ready_ = ready;
  if (ready) {
    spdlog::info("replica: caught up with the store at change {}: SERVING", applied_seq_.load());
  } else {
    spdlog::warn(
        "replica: the store does not answer: NOT_SERVING until it does and the feed is "
        "caught up");
  }
  if (ready_listener_) ready_listener_(ready);
}

void MapCore::FollowLoop() {
  std::string last_error;
  while (!stop_follow_) {
    auto fail = [&](const absl::Status& s) {
      if (std::string(s.message()) != last_error) {
        last_error = std::string(s.message());
        spdlog::error("replica: following the store's changes: {}", last_error);
      }
      SetReady(false);
      std::this_thread::sleep_for(kRetryDelay);
    };
    auto last = store_->LastSequence();
    if (!last.ok()) {
      fail(last.status());
      continue;
    }
    store_seq_ = *last;
    const uint64_t applied = applied_seq_;
    if (applied >= *last) {
      last_error.clear();
      SetReady(true);
      if (auto w = store_->WaitForChange(kWakeEvery); !w.ok()) fail(w);
      continue;
    }
    const int n = static_cast<int>(std::min<uint64_t>(kMaxTransactionsPerRead, *last - applied));
    auto changes = store_->ChangesAfter(applied, n);
    if (!changes.ok()) {
      fail(changes.status());
      continue;
    }
    ApplyChanges(*changes);
    {
      std::lock_guard<std::mutex> lock(seq_mu_);
      applied_seq_ = applied + static_cast<uint64_t>(n);
    }
    seq_cv_.notify_all();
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
    std::shared_ptr<MapEntry> entry;
    {
      std::shared_lock lock(maps_mu_);
      auto it = maps_.find(c.map);
      if (it != maps_.end() && it->second->record.incarnation == c.incarnation &&
          it->second->index) {
        entry = it->second;
      }
    }
    if (entry) {
      std::shared_lock write(entry->write_mu);
      if (!entry->retired) {
        if (c.kind == Change::Kind::kPlaceDeleted) {
          std::vector<uint64_t> ids;
          for (std::size_t k = i; k < j; ++k) ids.push_back(changes[k].place_id);
          entry->index->Remove(ids);
        } else {
          const std::size_t dim = static_cast<std::size_t>(entry->index->dim());
          std::vector<uint64_t> ids;
          std::vector<float> vecs;
          std::vector<IndexedMeta> meta;
          for (std::size_t k = i; k < j; ++k) {
            const auto& p = changes[k].place;
            if (!p) continue;  // deleted since
            if (p->descriptor.size() != dim) {
              spdlog::error(
                  "replica: map {}: place {} has a {}-d descriptor, the index {}-d; "
                  "not indexed",
                  Quoted(c.map), p->id, p->descriptor.size(), dim);
              continue;
            }
            ids.push_back(p->id);
            vecs.insert(vecs.end(), p->descriptor.begin(), p->descriptor.end());
            meta.push_back({p->session, p->timestamp});
          }
          if (auto s = entry->index->Add(ids, vecs.data(), meta); !s.ok()) {
            spdlog::error("replica: map {}: {} places could not be indexed: {}", Quoted(c.map),
                          ids.size(), std::string(s.message()));
          }
        }
      }
    }
    i = j;
  }
}

void MapCore::ApplyMapCreated(const Change& c) {
  if (!c.map_record) return;  // deleted since: its deletion follows in the feed
  {
    std::shared_lock lock(maps_mu_);
    auto it = maps_.find(c.map);
    if (it != maps_.end() && it->second->record.incarnation >= c.incarnation) return;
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
  std::unique_lock lock(maps_mu_);
  auto it = maps_.find(c.map);
  if (it != maps_.end()) {
    if (it->second->record.incarnation >= c.incarnation) return;
    it->second->retired = true;  // an older map of that name, deleted meanwhile
  }
  maps_[c.map] = std::move(entry);
  spdlog::info("replica: map {} created (change {})", Quoted(c.map), c.sequence);
}

void MapCore::ApplyMapDeleted(const Change& c) {
  std::shared_ptr<MapEntry> entry;
  {
    std::shared_lock lock(maps_mu_);
    auto it = maps_.find(c.map);
    if (it == maps_.end() || it->second->record.incarnation > c.incarnation) return;
    entry = it->second;
  }
  std::unique_lock write(entry->write_mu);
  std::unique_lock lock(maps_mu_);
  auto it = maps_.find(c.map);
  if (it == maps_.end() || it->second != entry) return;
  entry->retired = true;
  maps_.erase(it);
  spdlog::info("replica: map {} deleted (change {})", Quoted(c.map), c.sequence);
}

}  // namespace hitpr::server
