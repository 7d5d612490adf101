#include "server/change_follower.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <random>

#include "absl/strings/str_cat.h"
#include "common/status.h"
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

absl::StatusOr<std::unique_ptr<ChangeFollower>> ChangeFollower::Create(
    Store& store, Apply apply, std::chrono::seconds expiry,
    std::chrono::milliseconds report_every) {
  // Registered before reading the newest sequence, so the feed after it is kept from here on.
  char host[256] = {};
  if (gethostname(host, sizeof(host) - 1) != 0) std::snprintf(host, sizeof(host), "unknown");
  std::random_device rd;
  const std::string name =
      absl::StrCat(host, "/", getpid(), "/", absl::Hex(rd() ^ (uint64_t{rd()} << 32)));
  HITPR_ASSIGN_OR_RETURN(uint64_t before, store.LastSequence());
  HITPR_RETURN_IF_ERROR(store.ReportApplied(name, before, expiry).status());
  HITPR_ASSIGN_OR_RETURN(uint64_t seq, store.LastSequence());
  // Between the two reads others may have pruned up to `seq`; this follower reports `seq` at
  // once and was registered at `before` <= seq meanwhile, which kept (before, seq] and on.
  auto f = std::unique_ptr<ChangeFollower>(
      new ChangeFollower(store, std::move(apply), seq, name, expiry, report_every));
  f->Report();
  return f;
}

void ChangeFollower::Report() {
  auto pruned = store_.ReportApplied(name_, applied_seq_, expiry_);
  reported_at_ = std::chrono::steady_clock::now();
  if (!pruned.ok()) {
    spdlog::warn("replica {}: reporting change {} applied: {}", name_, applied_seq_.load(),
                 std::string(pruned.status().message()));
  } else if (*pruned > 0) {
    spdlog::info("replica {}: the change feed is pruned below change {} ({} rows)", name_,
                 applied_seq_.load(), *pruned);
  }
}

ChangeFollower::~ChangeFollower() {
  stop_ = true;
  if (thread_.joinable()) thread_.join();
}

void ChangeFollower::Start() {
  if (!thread_.joinable()) thread_ = std::thread([this] { Loop(); });
}

absl::Status ChangeFollower::WaitForSequence(uint64_t sequence, Deadline deadline) {
  if (sequence == 0 || applied_seq_ >= sequence) return absl::OkStatus();
  if (sequence > store_seq_) {
    // Beyond what the follower last saw: a write may have just committed elsewhere, or the
    // number was made up. Ask the store once; a sequence no write has taken is the client's
    // error, not something to wait for.
    if (auto last = store_.LastSequence(); last.ok() && sequence > *last) {
      return absl::OutOfRangeError(
          absl::StrCat("min_sequence = ", sequence, ": the store's newest change is ", *last,
                       "; pass the change_sequence of a write's acknowledgement"));
    }
  }
  deadline = std::min(deadline, std::chrono::steady_clock::now() + kMaxSequenceWait);
  std::unique_lock<std::mutex> lock(mu_);
  if (cv_.wait_until(lock, deadline, [&] { return applied_seq_ >= sequence; })) {
    return absl::OkStatus();
  }
  return absl::UnavailableError(absl::StrCat(
      "min_sequence = ", sequence, ": this replica has applied the store's changes up to ",
      applied_seq_.load(), " only (the store is at ", store_seq_.load(),
      "); retry, or ask another replica"));
}

void ChangeFollower::SetReadinessListener(std::function<void(bool)> listener) {
  std::lock_guard<std::mutex> lock(mu_);
  listener_ = std::move(listener);
  if (listener_) listener_(ready_);
}

void ChangeFollower::SetReady(bool ready) {
  std::lock_guard<std::mutex> lock(mu_);
  if (ready_ == ready) return;
  ready_ = ready;
  if (ready) {
    spdlog::info("replica: caught up with the store at change {}: SERVING", applied_seq_.load());
  } else {
    spdlog::warn(
        "replica: the store does not answer: NOT_SERVING until it does and the feed is "
        "caught up");
  }
  if (listener_) listener_(ready);
}

void ChangeFollower::Loop() {
  std::string last_error;
  while (!stop_) {
    if (std::chrono::steady_clock::now() - reported_at_ >= report_every_) Report();
    auto fail = [&](const absl::Status& s) {
      if (std::string(s.message()) != last_error) {
        last_error = std::string(s.message());
        spdlog::error("replica: following the store's changes: {}", last_error);
      }
      SetReady(false);
      std::this_thread::sleep_for(kRetryDelay);
    };
    auto last = store_.LastSequence();
    if (!last.ok()) {
      fail(last.status());
      continue;
    }
    store_seq_ = *last;
    const uint64_t applied = applied_seq_;
    if (applied >= *last) {
      last_error.clear();
      SetReady(true);
      if (auto w = store_.WaitForChange(kWakeEvery); !w.ok()) fail(w);
      continue;
    }
    const int n = static_cast<int>(std::min<uint64_t>(kMaxTransactionsPerRead, *last - applied));
    auto changes = store_.ChangesAfter(applied, n);
    if (!changes.ok() && changes.status().code() == absl::StatusCode::kFailedPrecondition) {
      // Pruned past this replica: what it missed is gone from the feed. It serves no more
      // (it cannot catch up) and says why, until it is restarted.
      spdlog::error("replica {}: {}", name_, std::string(changes.status().message()));
      pruned_past_ = true;
      SetReady(false);
      while (!stop_) std::this_thread::sleep_for(kRetryDelay);
      return;
    }
    if (!changes.ok()) {
      fail(changes.status());
      continue;
    }
    apply_(*changes);
    {
      std::lock_guard<std::mutex> lock(mu_);
      applied_seq_ = applied + static_cast<uint64_t>(n);
    }
    cv_.notify_all();
  }
}

}  // namespace hitpr::server
