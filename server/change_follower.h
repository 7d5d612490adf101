#pragma once

// A replica's follower of a shared store's change feed (docs/replicas.md): one thread reads the
// changes committed after the last applied sequence and hands them, in sequence order, to the
// `apply` callback (the core applies them to its indexes); read-your-writes (WaitForSequence)
// and readiness (caught up, and the store answers). One lock domain: the sequences and the
// readiness listener. Thread-safe.

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "server/store.h"

namespace hitpr::server {

class ChangeFollower {
 public:
  using Apply = std::function<void(const std::vector<Change>&)>;
  using Deadline = std::chrono::steady_clock::time_point;

  // Reads the store's newest sequence now: the changes after it are the follower's (what was
  // committed before, the caller loads from the store itself; a change met twice must change
  // nothing). Not ready until Start()'s thread has caught up. `store` must outlive it.
  // The follower registers at once (Store::ReportApplied, as `name`, unique to the process)
  // with that sequence, so that the feed after it is kept while the caller loads, and reports
  // what it applied every `report_every`; replicas silent for `expiry` are forgotten and the
  // changes every remaining one applied are deleted. A follower that finds the feed pruned
  // past it stays NOT_SERVING and says so: it must restart.
  static absl::StatusOr<std::unique_ptr<ChangeFollower>> Create(
      Store& store, Apply apply, std::chrono::seconds expiry = std::chrono::hours(1),
      std::chrono::milliseconds report_every = std::chrono::seconds(10));
  ~ChangeFollower();  // stops and joins the thread

  void Start();

  // OK once change `sequence` is applied (at once for 0), Unavailable when the deadline (or
  // 30 s) comes first, OutOfRange for a sequence the store has not given out.
  absl::Status WaitForSequence(uint64_t sequence, Deadline deadline);
  bool ready() const { return ready_; }
  // Hears every change of ready() (and its value now, at once).
  void SetReadinessListener(std::function<void(bool)> listener);
  uint64_t applied_sequence() const { return applied_seq_; }
  uint64_t store_sequence() const { return store_seq_; }  // the newest at the last look

 private:
  ChangeFollower(Store& store, Apply apply, uint64_t start, std::string name,
                 std::chrono::seconds expiry, std::chrono::milliseconds report_every)
      : store_(store),
        apply_(std::move(apply)),
        applied_seq_(start),
        store_seq_(start),
        name_(std::move(name)),
        expiry_(expiry),
        report_every_(report_every) {}
  void Report();  // ReportApplied, logging what it pruned or why it failed
  void Loop();
  void SetReady(bool ready);

  Store& store_;
  Apply apply_;
  std::thread thread_;
  std::atomic<bool> stop_{false};
  std::atomic<bool> ready_{false};
  std::atomic<uint64_t> applied_seq_;
  std::atomic<uint64_t> store_seq_;
  const std::string name_;
  const std::chrono::seconds expiry_;
  const std::chrono::milliseconds report_every_;
  std::chrono::steady_clock::time_point reported_at_{};
  bool pruned_past_ = false;  // the feed no longer holds what this follower needs
  std::mutex mu_;             // applied_seq_ changes are announced on cv_; the listener
  std::condition_variable cv_;
  std::function<void(bool)> listener_;
};

}  // namespace hitpr::server
