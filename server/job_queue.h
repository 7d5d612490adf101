#pragma once

// The background jobs of one server (re-embedding, docs/lifecycle.md): a queue that one worker
// thread runs in turn, the maps that have a job queued or running, and each running job's
// pace. One lock domain. Thread-safe.

#include <condition_variable>
#include <deque>
#include <functional>
#include <map>
#include <mutex>
#include <set>
#include <string>
#include <thread>

#include "absl/status/statusor.h"
#include "server/store.h"

namespace hitpr::server {

// A job as GetJob reports it: the stored record, and its pace while it runs here.
struct JobInfo {
  JobRecord record;
  double places_per_s = 0;
};

class JobQueue {
 public:
  // `run` does one job and returns when it is done, has failed, or stopping() turned true (a
  // stopped job stays running in the store, and the next start resumes it). `fail` records a
  // failed job.
  using Run = std::function<absl::Status(const JobRecord&)>;
  using Fail = std::function<void(const JobRecord&, const absl::Status&)>;
  JobQueue(Run run, Fail fail) : run_(std::move(run)), fail_(std::move(fail)) {}
  ~JobQueue() { Stop(); }

  // Under the queue's lock: AlreadyExists naming the job when `map` has one queued or running,
  // else `create` (which records the job in the store) and the job queued.
  absl::StatusOr<JobRecord> Submit(const std::string& map,
                                   const std::function<absl::StatusOr<JobRecord>()>& create);
  // Jobs found running in the store at start-up, queued in their order.
  void Resume(const std::vector<JobRecord>& running);
  // The worker stops at its job's next check of stopping(); Stop waits for it.
  void Stop();

  bool Busy(const std::string& map) const;  // a job of `map` is queued or running
  bool stopping() const;
  void SetRate(uint64_t job, double places_per_s);
  // The record as GetJob reports it: a job still in the queue is running, even once the store
  // says done (the map serves its new index only once the worker has switched it).
  JobInfo Live(JobRecord record) const;

 private:
  void Loop();
  void StartLocked();  // mu_ held

  Run run_;
  Fail fail_;
  mutable std::mutex mu_;
  std::condition_variable cv_;
  std::deque<JobRecord> queue_;
  std::set<std::string> maps_;
  std::map<uint64_t, double> rate_;
  bool stopping_ = false;
  std::thread thread_;
};

}  // namespace hitpr::server
