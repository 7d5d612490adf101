#include "server/grpc/ingest.h"

#include <spdlog/spdlog.h>

#include <chrono>
#include <condition_variable>
#include <deque>
#include <mutex>
#include <thread>
#include <unordered_map>

#include "absl/strings/str_cat.h"
#include "common/strings.h"
#include "server/grpc/decode.h"
#include "server/metrics.h"

namespace hitpr::server {

namespace {

constexpr std::size_t kGroup = 64;

MapCore::Deadline StreamDeadline(const grpc::ServerContext* ctx) {
  const auto remaining = ctx->deadline() - std::chrono::system_clock::now();
  const auto cap = std::chrono::hours(24);  // no deadline: gRPC reports the far future
  return std::chrono::steady_clock::now() +
         (remaining > cap
              ? cap
              : std::chrono::duration_cast<std::chrono::steady_clock::duration>(remaining));
}

void SetError(v1::IngestAck& ack, const absl::Status& s) {
  ack.set_code(static_cast<int>(s.code()));
  ack.set_error(Escaped(s.message()));
}

// Messages read by a thread of their own, so that the next ones arrive while a group is
// computed and committed; at most 4 groups ahead of the commits (flow control).
class StreamReader {
 public:
  using Stream = grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>;
  StreamReader(grpc::ServerContext* ctx, Stream* stream) : ctx_(ctx), stream_(stream) {
    thread_ = std::thread([this] { Run(); });
  }
  ~StreamReader() {
    {
      std::lock_guard<std::mutex> lock(mu_);
      stop_ = true;
      cv_.notify_all();
    }
    // A Read blocked on a client that sends nothing returns once the call is cancelled.
    if (!finished()) ctx_->TryCancel();
    thread_.join();
  }
  // Up to kGroup messages; empty once the client has half-closed and everything was taken.
  std::vector<v1::IngestRequest> NextGroup() {
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait(lock, [&] { return done_ || !queue_.empty(); });
    std::vector<v1::IngestRequest> group;
    while (!queue_.empty() && group.size() < kGroup) {
      group.push_back(std::move(queue_.front()));
      queue_.pop_front();
    }
    cv_.notify_all();
    return group;
  }
  bool finished() {
    std::lock_guard<std::mutex> lock(mu_);
    return done_;
  }

 private:
  void Run() {
    v1::IngestRequest req;
    for (;;) {
      {
        std::unique_lock<std::mutex> lock(mu_);
        cv_.wait(lock, [&] { return queue_.size() < 4 * kGroup || stop_ || ctx_->IsCancelled(); });
        if (stop_) break;
      }
      if (!stream_->Read(&req)) break;
      std::lock_guard<std::mutex> lock(mu_);
      queue_.push_back(std::move(req));
      cv_.notify_all();
    }
    std::lock_guard<std::mutex> lock(mu_);
    done_ = true;
    cv_.notify_all();
  }

  grpc::ServerContext* ctx_;
  Stream* stream_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::deque<v1::IngestRequest> queue_;
  bool done_ = false, stop_ = false;
  std::thread thread_;
};

}  // namespace

absl::Status RunIngest(MapCore& core, grpc::ServerContext* ctx,
                       grpc::ServerReaderWriter<v1::IngestResponse, v1::IngestRequest>* stream,
                       int64_t max_message_bytes) {
  auto too_big = [&](const v1::IngestRequest& m) {
    return CheckMessageSize(m, max_message_bytes, "ingest message");
  };
  // The first message decides the map, before any thread starts: an unknown map ends the
  // stream with its own code (not CANCELLED).
  v1::IngestRequest first;
  if (!stream->Read(&first)) return absl::OkStatus();  // an empty stream
  if (absl::Status s = too_big(first); !s.ok()) return s;
  const std::string map = first.map();
  if (map.empty()) {
    return absl::InvalidArgumentError(
        "map: empty; the first message of an ingest stream must name the map");
  }
  if (absl::Status s = core.CheckMap(map); !s.ok()) return s;

  std::unordered_map<uint64_t, uint64_t> seen;  // sequence -> index of its first message
  uint64_t message_index = 0;
  StreamReader reader(ctx, stream);
  std::vector<v1::IngestRequest> group;
  group.push_back(std::move(first));
  for (;;) {
    if (group.empty()) {
      group = reader.NextGroup();
      if (group.empty()) break;  // the client half-closed and everything is acked
    }
    if (ctx->IsCancelled()) return absl::CancelledError("the client cancelled the ingest stream");
    v1::IngestResponse resp;
    std::vector<PlaceInput> inputs;
    std::vector<std::size_t> where;
    absl::Status oversized;
    for (std::size_t i = 0; i < group.size(); ++i) {
      if (oversized = too_big(group[i]); !oversized.ok()) {
        group.resize(i);  // acks for the messages before it, then the stream ends
        break;
      }
    }
    std::vector<v1::IngestAck> acks(group.size());
    for (std::size_t i = 0; i < group.size(); ++i, ++message_index) {
      v1::IngestAck& ack = acks[i];
      ack.set_sequence(group[i].sequence());
      if (auto [it, fresh] = seen.emplace(group[i].sequence(), message_index); !fresh) {
        SetError(ack,
                 absl::InvalidArgumentError(absl::StrCat(
                     "sequence ", group[i].sequence(), " was already used by message ", it->second,
                     " of this stream; sequence numbers must be unique within a stream")));
        continue;
      }
      if (!group[i].map().empty() && group[i].map() != map) {
        SetError(ack, absl::InvalidArgumentError(absl::StrCat("map: ", Quoted(group[i].map()),
                                                              " differs from this stream's map ",
                                                              Quoted(map))));
        continue;
      }
      auto p = PlaceFromProto(group[i].place(), core.limits());
      if (!p.ok()) {
        SetError(ack, p.status());
        continue;
      }
      if (p->cloud) ack.set_points_dropped(p->cloud->points_dropped);
      inputs.push_back(std::move(*p));
      where.push_back(i);
    }
    if (!inputs.empty()) {
      uint64_t seq = 0;
      auto r = core.AddPlaces(map, std::move(inputs), StreamDeadline(ctx), &seq);
      if (!r.ok()) {
        // The map was deleted meanwhile, or the store failed: these places were not added.
        for (std::size_t j : where) SetError(acks[j], r.status());
      } else {
        for (std::size_t j = 0; j < r->size(); ++j) {
          v1::IngestAck& a = acks[where[j]];
          const AddResult& ar = (*r)[j];
          if (!ar.status.ok()) SetError(a, ar.status);
          a.set_id(ar.id);
          a.set_duplicate(ar.duplicate);
          if (ar.status.ok()) a.set_change_sequence(seq);
        }
      }
    }
    for (auto& a : acks) {
      Metrics::Global().ObserveIngestPlace(
          absl::StatusCodeToString(static_cast<absl::StatusCode>(a.code())));
      *resp.add_acks() = std::move(a);
    }
    if (resp.acks_size() > 0 && !stream->Write(resp)) {
      return absl::CancelledError("the client went away before its acks were written");
    }
    if (!oversized.ok()) return oversized;
    group.clear();
  }
  return absl::OkStatus();
}

}  // namespace hitpr::server
