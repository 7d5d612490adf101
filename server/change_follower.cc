#include "server/change_follower.h"

#include <algorithm>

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

absl::StatusOr<std::unique_ptr<ChangeFollower>> ChangeFollower::Create(Store& store, Apply apply) {
  HITPR_ASSIGN_OR_RETURN(uint64_t seq, store.LastSequence());
  return std::unique_ptr<ChangeFollower>(new ChangeFollower(store, std::move(apply), seq));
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
