#pragma once

// Dynamic batching: every descriptor request of every RPC goes through one Batcher, which owns
// the model (its DescriptorExtractor) and runs it on its own worker thread. A batch is formed
// when `max_batch_size` requests wait or the oldest has waited `max_queue_delay_us`; one
// Extract call computes it and each request's callback is called on the worker thread.
// The queue is bounded in requests and bytes: Submit fails fast with ResourceExhausted when
// full. Requests whose deadline passed are dropped before compute (DeadlineExceeded).
// Thread-safe.

#include <chrono>
#include <condition_variable>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "common/point_cloud.h"
#include "model/descriptor_extractor.h"

namespace hitpr::server {

struct BatcherOptions {
  int max_batch_size = 16;
  int64_t max_queue_delay_us = 2000;
  int max_queue_requests = 256;
  int64_t max_queue_bytes = 256ll << 20;
};

struct BatcherStats {
  uint64_t queue_depth = 0;
  uint64_t queue_capacity = 0;
  uint64_t batches = 0;
  uint64_t computed = 0;
  uint64_t rejected_full = 0;
  uint64_t rejected_deadline = 0;
  double total_batch_ms = 0;
  std::vector<uint64_t> histogram;  // [i] = batches of size i + 1
};

class Batcher {
 public:
  using Clock = std::chrono::steady_clock;
  using Callback = std::function<void(absl::StatusOr<std::vector<float>>)>;

  static absl::StatusOr<std::unique_ptr<Batcher>> Create(
      const BatcherOptions& options, std::unique_ptr<model::DescriptorExtractor> extractor);
  ~Batcher();  // stops the worker after completing everything queued

  // `cloud` is model input (validated by the extractor). On success the callback is called
  // exactly once, later, from the worker; on error nothing is queued and it is never called.
  // ResourceExhausted carries the suggested retry delay in `retry_after_ms`.
  absl::Status Submit(PointCloud cloud, Clock::time_point deadline, Callback callback,
                      int64_t* retry_after_ms = nullptr);

  // Admission control: ResourceExhausted (counted as rejected_full) when `count` more clouds
  // would, at the recent batch time, not be computed before `deadline`, so that the excess is
  // rejected at once instead of expiring in the queue after using a slot. Submit applies it
  // with count 1; a caller about to submit several clouds for one request checks them at once.
  absl::Status Admit(int count, Clock::time_point deadline, int64_t* retry_after_ms = nullptr);

  // Blocking convenience: Submit and wait for the result.
  absl::StatusOr<std::vector<float>> Compute(PointCloud cloud, Clock::time_point deadline,
                                             int64_t* retry_after_ms = nullptr);

  BatcherStats Stats() const;
  const model::DescriptorExtractor& extractor() const { return *extractor_; }

 private:
  struct Request {
    PointCloud cloud;
    Clock::time_point deadline;
    Clock::time_point enqueued;
    Callback callback;
    int64_t bytes;
  };
  Batcher(const BatcherOptions& options, std::unique_ptr<model::DescriptorExtractor> extractor);
  void Run();

  const BatcherOptions options_;
  std::unique_ptr<model::DescriptorExtractor> extractor_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::deque<Request> queue_;
  int64_t queued_bytes_ = 0;
  bool stopping_ = false;
  BatcherStats stats_;
  double ema_batch_ms_ = 0;
  absl::Status AdmitLocked(int count, Clock::time_point deadline, int64_t* retry_after_ms);
  std::thread worker_;
};

}  // namespace hitpr::server
