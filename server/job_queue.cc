#include "server/job_queue.h"

#include <algorithm>

#include "absl/strings/str_cat.h"
#include "common/strings.h"

namespace hitpr::server {

absl::StatusOr<JobRecord> JobQueue::Submit(
    const std::string& map, const std::function<absl::StatusOr<JobRecord>()>& create) {
  std::lock_guard<std::mutex> lock(mu_);
  if (maps_.count(map)) {
    for (const JobRecord& j : queue_) {
      if (j.map == map) {
        return absl::AlreadyExistsError(
            absl::StrCat("map ", Quoted(map), " is being re-embedded by job ", j.id));
      }
    }
    return absl::AlreadyExistsError(absl::StrCat("map ", Quoted(map), " is being re-embedded"));
  }
  absl::StatusOr<JobRecord> job = create();
  if (!job.ok()) return job.status();
  maps_.insert(map);
  queue_.push_back(*job);
  StartLocked();
  cv_.notify_all();
  return job;
}

void JobQueue::Resume(const std::vector<JobRecord>& running) {
  std::lock_guard<std::mutex> lock(mu_);
  for (const JobRecord& j : running) {
    maps_.insert(j.map);
    queue_.push_back(j);
  }
  if (!queue_.empty()) StartLocked();
}

void JobQueue::StartLocked() {
  if (!thread_.joinable() && !stopping_) thread_ = std::thread([this] { Loop(); });
}

void JobQueue::Stop() {
  {
    std::lock_guard<std::mutex> lock(mu_);
    stopping_ = true;
  }
  cv_.notify_all();
  if (thread_.joinable()) thread_.join();
}

bool JobQueue::Busy(const std::string& map) const {
  std::lock_guard<std::mutex> lock(mu_);
  return maps_.count(map) > 0;
}

bool JobQueue::stopping() const {
  std::lock_guard<std::mutex> lock(mu_);
  return stopping_;
}

void JobQueue::SetRate(uint64_t job, double places_per_s) {
  std::lock_guard<std::mutex> lock(mu_);
  rate_[job] = places_per_s;
}

JobInfo JobQueue::Live(JobRecord r) const {
  std::lock_guard<std::mutex> lock(mu_);
  const bool in_queue =
      std::any_of(queue_.begin(), queue_.end(), [&](const JobRecord& j) { return j.id == r.id; });
  if (in_queue && r.state == JobState::kDone) r.state = JobState::kRunning;
  auto it = rate_.find(r.id);
  const double rate = it == rate_.end() ? 0 : it->second;
  return JobInfo{std::move(r), rate};
}

void JobQueue::Loop() {
  for (;;) {
    JobRecord job;
    {
      std::unique_lock<std::mutex> lock(mu_);
      cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      job = queue_.front();
    }
    const absl::Status s = run_(job);
    if (stopping()) return;  // stays running in the store: the next start resumes it
    if (!s.ok()) fail_(job, s);
    std::lock_guard<std::mutex> lock(mu_);
    queue_.pop_front();
    maps_.erase(job.map);
    rate_.erase(job.id);
  }
}

}  // namespace hitpr::server
