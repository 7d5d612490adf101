#pragma once

// What the hitpr CLI's subcommands share: the exit code of a failure, progress bars, and a
// few helpers over MapClient (client/cli_common.cc).

#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <iostream>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_format.h"
#include "client/map_client.h"

namespace hitpr::client {

using Clock = std::chrono::steady_clock;

// Prints the error; exit status 2 for a bad request, 1 otherwise.
inline int Fail(const absl::Status& s) {
  std::cerr << "hitpr: " << s.message() << "\n";
  return s.code() == absl::StatusCode::kInvalidArgument ? 2 : 1;
}

// Progress on stderr: a bar with rate and ETA on a terminal, plain lines every 10 % otherwise.
class Progress {
 public:
  // `bytes`: counts are bytes, shown in MiB.
  Progress(std::string what, uint64_t total, bool bytes = false)
      : what_(std::move(what)),
        total_(total),
        bytes_(bytes),
        tty_(isatty(fileno(stderr))),
        start_(Clock::now()) {}
  void Update(uint64_t done) {
    if (finished_) return;  // the end is reported once
    finished_ = done >= total_;
    const double el = std::chrono::duration<double>(Clock::now() - start_).count();
    const double rate = el > 0 ? done / el : 0;
    const double eta = rate > 0 ? (total_ - std::min(done, total_)) / rate : 0;
    const double frac = total_ ? static_cast<double>(done) / total_ : 1;
    const std::string counts =
        bytes_
            ? absl::StrFormat("%.1f/%.1f MiB %.1f MiB/s", done / kMiB, total_ / kMiB, rate / kMiB)
            : absl::StrFormat("%llu/%llu %.1f/s", static_cast<unsigned long long>(done),
                              static_cast<unsigned long long>(total_), rate);
    if (tty_) {
      const int width = 30, filled = static_cast<int>(frac * width);
      std::fprintf(stderr, "\r%s [%s%s] %3.0f%% %s ETA %.0fs   ", what_.c_str(),
                   std::string(filled, '#').c_str(), std::string(width - filled, ' ').c_str(),
                   100 * frac, counts.c_str(), eta);
      if (done >= total_) std::fprintf(stderr, "\n");
    } else if (done >= total_ || frac >= next_) {
      std::fprintf(stderr, "%s: %s (%.0f%%), ETA %.0f s\n", what_.c_str(), counts.c_str(),
                   100 * frac, eta);
      while (next_ <= frac) next_ += 0.1;
    }
  }

 private:
  std::string what_;
  static constexpr double kMiB = 1024.0 * 1024.0;
  uint64_t total_;
  bool bytes_;
  bool tty_;
  Clock::time_point start_;
  double next_ = 0.1;
  bool finished_ = false;
};

// The pipeline the server's model takes BEV-style input in ("bev" from a server that does
// not say).
std::string ModelBevPipeline(MapClient& client);

// Creates `map` with `pipeline` (empty: the sensor profile's) and sensor profile `sensor`
// (empty: none), saying so on stderr, or returns the existing one's info.
absl::StatusOr<v1::MapInfo> EnsureMap(MapClient& client, const std::string& map,
                                      const std::string& pipeline, const std::string& sensor = "");

// A match's verification as the CLI prints it: verified, rejected, no-geometry, not-checked.
const char* Verdict(const v1::Match& m);

// The heading of a unit quaternion (w, x, y, z): radians, and degrees of an Orientation.
double YawOfQuaternion(double w, double x, double y, double z);
double YawDegrees(const v1::Orientation& q);

}  // namespace hitpr::client
