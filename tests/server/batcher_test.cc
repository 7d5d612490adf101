#include "server/batcher.h"

#include <gtest/gtest.h>

#include <atomic>
#include <future>
#include <thread>

#include "tests/server/test_util.h"

namespace hitpr::server {
namespace {

using Clock = Batcher::Clock;

std::unique_ptr<Batcher> MakeBatcher(BatcherOptions o) {
  auto e = model::DescriptorExtractor::Create(testing::TinyModel());
  EXPECT_TRUE(e.ok());
  auto b = Batcher::Create(o, std::move(*e));
  EXPECT_TRUE(b.ok());
  return std::move(*b);
}

TEST(BatcherTest, ConcurrentRequestsAreBatchedAndEqualSingleResults) {
  BatcherOptions o;
  o.max_batch_size = 8;
  o.max_queue_delay_us = 50'000;
  auto b = MakeBatcher(o);
  auto single = b->Compute(testing::ModelInput(3), Clock::now() + std::chrono::seconds(30));
  ASSERT_TRUE(single.ok());
  std::vector<std::future<absl::StatusOr<std::vector<float>>>> futures;
  for (int i = 0; i < 16; ++i) {
    futures.push_back(std::async(std::launch::async, [&b, i] {
      return b->Compute(testing::ModelInput(i), Clock::now() + std::chrono::seconds(30));
    }));
  }
  for (int i = 0; i < 16; ++i) {
    auto r = futures[i].get();
    ASSERT_TRUE(r.ok()) << r.status();
    if (i == 3) {
      for (std::size_t j = 0; j < r->size(); ++j) EXPECT_NEAR((*r)[j], (*single)[j], 1e-5);
    }
  }
  BatcherStats s = b->Stats();
  EXPECT_EQ(s.computed, 17u);
  uint64_t big = 0;
  for (std::size_t i = 1; i < s.histogram.size(); ++i) big += s.histogram[i];
  EXPECT_GT(big, 0u) << "no batch held more than one request";
  EXPECT_LT(s.batches, 17u);
}

TEST(BatcherTest, FullQueueFailsFastAndExpiredRequestsAreDropped) {
  BatcherOptions o;
  o.max_batch_size = 1;
  o.max_queue_requests = 2;
  o.max_queue_delay_us = 0;
  auto b = MakeBatcher(o);
  std::atomic<int> ok{0}, exhausted{0}, expired{0};
  std::vector<std::thread> threads;
  for (int i = 0; i < 40; ++i) {
    threads.emplace_back([&, i] {
      int64_t retry = -1;
      auto r = b->Compute(testing::ModelInput(i), Clock::now() + std::chrono::seconds(30), &retry);
      if (r.ok()) ++ok;
      if (r.status().code() == absl::StatusCode::kResourceExhausted) {
        ++exhausted;
        EXPECT_GT(retry, 0);
      }
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_GT(exhausted.load(), 0);
  EXPECT_GT(ok.load(), 0);
  EXPECT_EQ(ok.load() + exhausted.load(), 40);
  // A deadline already in the past is answered DEADLINE_EXCEEDED without compute.
  const uint64_t before = b->Stats().computed;
  auto late = b->Compute(testing::ModelInput(1), Clock::now() - std::chrono::milliseconds(1));
  EXPECT_EQ(late.status().code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_EQ(b->Stats().computed, before);
  EXPECT_EQ(b->Stats().rejected_deadline, 1u);
  (void)expired;
}

// Admission control: once a batch time is measured, clouds that could not be computed before
// their deadline are rejected at once (ResourceExhausted, with a retry hint), not queued.
TEST(BatcherTest, PredictedDeadlineMissIsRejectedAtOnce) {
  BatcherOptions o;
  o.max_batch_size = 4;
  auto b = MakeBatcher(o);
  const auto far = Batcher::Clock::now() + std::chrono::seconds(60);
  ASSERT_TRUE(b->Compute(testing::ModelInput(1), far).ok());  // measures a batch time
  EXPECT_TRUE(b->Admit(8, far).ok());
  // A million clouds cannot be computed in 200 ms at any measured batch time (a deadline only
  // microseconds away would already have passed on a slow build, and an expired request is
  // admitted, to be answered DEADLINE_EXCEEDED).
  int64_t retry = 0;
  auto s = b->Admit(1'000'000, Batcher::Clock::now() + std::chrono::milliseconds(200), &retry);
  EXPECT_EQ(s.code(), absl::StatusCode::kResourceExhausted) << s;
  EXPECT_GE(retry, 1);
  EXPECT_EQ(b->Stats().rejected_full, 1u);
  EXPECT_EQ(b->Stats().queue_depth, 0u);
}

}  // namespace
}  // namespace hitpr::server
