#include "server/batcher.h"

#include <spdlog/spdlog.h>

#include <cmath>
#include <future>

#include "absl/strings/str_cat.h"
#include "server/metrics.h"

namespace hitpr::server {

absl::StatusOr<std::unique_ptr<Batcher>> Batcher::Create(
    const BatcherOptions& options, std::unique_ptr<model::DescriptorExtractor> extractor) {
  if (options.max_batch_size < 1 || options.max_batch_size > 1024) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_batch_size = ", options.max_batch_size, "; expected 1..1024"));
  }
  if (options.max_queue_delay_us < 0 || options.max_queue_requests < 1 ||
      options.max_queue_bytes < 1) {
    return absl::InvalidArgumentError(
        "batcher: max_queue_delay_us >= 0, max_queue_requests >= 1 and max_queue_bytes >= 1");
  }
  if (!extractor) return absl::InvalidArgumentError("batcher: no extractor");
  return std::unique_ptr<Batcher>(new Batcher(options, std::move(extractor)));
}

Batcher::Batcher(const BatcherOptions& options,
                 std::unique_ptr<model::DescriptorExtractor> extractor)
    : options_(options), extractor_(std::move(extractor)) {
  stats_.queue_capacity = static_cast<uint64_t>(options.max_queue_requests);
  stats_.histogram.assign(static_cast<std::size_t>(options.max_batch_size), 0);
  worker_ = std::thread([this] { Run(); });
}

Batcher::~Batcher() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stopping_ = true;
  }
  cv_.notify_all();
  worker_.join();
}

absl::Status Batcher::Admit(int count, Clock::time_point deadline, int64_t* retry_after_ms) {
  std::lock_guard<std::mutex> lock(mu_);
  return AdmitLocked(count, deadline, retry_after_ms);
}

absl::Status Batcher::AdmitLocked(int count, Clock::time_point deadline, int64_t* retry_after_ms) {
  if (ema_batch_ms_ <= 0) return absl::OkStatus();  // nothing measured yet
  // The queue ahead plus these clouds, in batches, plus the batch being computed.
  const int per = std::max(1, options_.max_batch_size);
  const double batches = std::ceil(static_cast<double>(queue_.size() + count) / per) + 1;
  const double wait_ms = batches * ema_batch_ms_;
  const double left_ms = std::chrono::duration<double, std::milli>(deadline - Clock::now()).count();
  // An already expired request is admitted and answered DEADLINE_EXCEEDED without compute.
  if (wait_ms <= left_ms || left_ms <= 0) return absl::OkStatus();
  ++stats_.rejected_full;
  const int64_t retry = std::max<int64_t>(1, static_cast<int64_t>(wait_ms - left_ms));
  if (retry_after_ms) *retry_after_ms = retry;
  return absl::ResourceExhaustedError(absl::StrCat(
      "overloaded: ", count, " cloud(s) behind ", queue_.size(), " queued would take about ",
      static_cast<int64_t>(wait_ms), " ms, but the deadline is ",
      static_cast<int64_t>(std::max(0.0, left_ms)), " ms away; retry after ", retry, " ms"));
}

absl::Status Batcher::Submit(PointCloud cloud, Clock::time_point deadline, Callback callback,
                             int64_t* retry_after_ms) {
  const int64_t bytes = static_cast<int64_t>(cloud.xyz().size() * sizeof(float)) + 256;
  std::unique_lock<std::mutex> lock(mu_);
  if (stopping_) return absl::UnavailableError("the descriptor worker is shutting down");
  if (auto s = AdmitLocked(1, deadline, retry_after_ms); !s.ok()) return s;
  if (static_cast<int>(queue_.size()) >= options_.max_queue_requests ||
      queued_bytes_ + bytes > options_.max_queue_bytes) {
    ++stats_.rejected_full;
    // Suggest waiting about as long as the queue takes to drain at the recent batch rate.
    const double batches_ahead =
        static_cast<double>(queue_.size()) / std::max(1, options_.max_batch_size) + 1;
    const int64_t retry =
        std::max<int64_t>(1, static_cast<int64_t>(batches_ahead * std::max(1.0, ema_batch_ms_)));
    if (retry_after_ms) *retry_after_ms = retry;
    return absl::ResourceExhaustedError(
        absl::StrCat("descriptor queue is full (", queue_.size(), " requests, ", queued_bytes_,
                     " bytes queued; limits ", options_.max_queue_requests, " requests, ",
                     options_.max_queue_bytes, " bytes); retry after ", retry, " ms"));
  }
  queue_.push_back({std::move(cloud), deadline, Clock::now(), std::move(callback), bytes});
  queued_bytes_ += bytes;
  lock.unlock();
  cv_.notify_all();
  return absl::OkStatus();
}

absl::StatusOr<std::vector<float>> Batcher::Compute(PointCloud cloud, Clock::time_point deadline,
                                                    int64_t* retry_after_ms) {
  auto promise = std::make_shared<std::promise<absl::StatusOr<std::vector<float>>>>();
  auto future = promise->get_future();
  absl::Status s = Submit(
      std::move(cloud), deadline,
      [promise](absl::StatusOr<std::vector<float>> r) { promise->set_value(std::move(r)); },
      retry_after_ms);
  if (!s.ok()) return s;
  return future.get();
}

BatcherStats Batcher::Stats() const {
  std::lock_guard<std::mutex> lock(mu_);
  BatcherStats s = stats_;
  s.queue_depth = queue_.size();
  return s;
}

void Batcher::Run() {
  const auto delay = std::chrono::microseconds(options_.max_queue_delay_us);
  for (;;) {
    std::vector<Request> batch;
    {
      std::unique_lock<std::mutex> lock(mu_);
      cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (queue_.empty() && stopping_) return;
      // Wait for a full batch or until the oldest request has waited max_queue_delay_us.
      const auto oldest = queue_.front().enqueued;
      cv_.wait_until(lock, oldest + delay, [&] {
        return stopping_ || static_cast<int>(queue_.size()) >= options_.max_batch_size;
      });
      while (!queue_.empty() && static_cast<int>(batch.size()) < options_.max_batch_size) {
        queued_bytes_ -= queue_.front().bytes;
        batch.push_back(std::move(queue_.front()));
        queue_.pop_front();
      }
    }
    // Drop what has expired before spending compute on it.
    const auto now = Clock::now();
    std::vector<Request> live;
    for (auto& r : batch) {
      if (r.deadline <= now) {
        {
          std::lock_guard<std::mutex> lock(mu_);
          ++stats_.rejected_deadline;
        }
        r.callback(absl::DeadlineExceededError(
            "the request's deadline passed while it waited for the descriptor worker"));
      } else {
        live.push_back(std::move(r));
      }
    }
    if (live.empty()) continue;
    std::vector<PointCloud> clouds;
    clouds.reserve(live.size());
    for (auto& r : live) clouds.push_back(std::move(r.cloud));
    std::vector<std::size_t> input_points;
    for (const auto& c : clouds) input_points.push_back(c.size());
    const auto t0 = Clock::now();
    absl::StatusOr<model::Descriptors> result = extractor_->Extract(clouds);
    const double ms = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
    {
      std::lock_guard<std::mutex> lock(mu_);
      ++stats_.batches;
      stats_.computed += live.size();
      stats_.total_batch_ms += ms;
      ++stats_.histogram[live.size() - 1];
      ema_batch_ms_ = ema_batch_ms_ == 0 ? ms : 0.8 * ema_batch_ms_ + 0.2 * ms;
    }
    Metrics::Global().ObserveBatch(static_cast<int>(live.size()), ms / 1000);
    for (std::size_t i = 0; i < live.size(); ++i) {
      if (!result.ok()) {
        live[i].callback(result.status());
      } else {
        const float* row = result->row(static_cast<int>(i));
        // Whatever produced it, a non-finite descriptor is never stored, indexed or returned:
        // this request fails with INTERNAL and the input's shape is logged.
        bool finite = true;
        for (int j = 0; j < result->dim && finite; ++j) finite = std::isfinite(row[j]);
        if (!finite) {
          spdlog::error(
              "the model produced a non-finite descriptor for a cloud of {} points "
              "(batch of {}); the request fails with INTERNAL",
              input_points[i], live.size());
          live[i].callback(absl::InternalError(
              "the model produced a non-finite descriptor for this cloud; nothing was stored"));
          continue;
        }
        live[i].callback(std::vector<float>(row, row + result->dim));
      }
    }
  }
}

}  // namespace hitpr::server
