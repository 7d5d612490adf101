// Replicas over one PostgreSQL, as real processes: kill -9 of the replica an ingest streams to,
// and the client resuming on the other; health, metrics and refusals of a replica whose store
// lacks a capability. Skips only without PostgreSQL.

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <httplib.h>
#include <signal.h>
#include <sys/wait.h>

#include <atomic>
#include <cmath>
#include <set>

#include "client/map_client.h"
#include "hitpr/v1/hitpr.grpc.pb.h"
#include "server/grpc/server.h"
#include "tests/process_util.h"
#include "tests/server/postgres_fixture.h"
#include "tests/test_support.h"

namespace hitpr::client {
namespace {

pid_t SpawnReplica(const std::string& dir, int port, const std::string& store) {
  return hitpr::testing::Spawn(HITPR_SERVER_BINARY,
                               {"hitpr-server", "--listen", "127.0.0.1:" + std::to_string(port),
                                "--data-dir", dir, "--store", store, "--model", "random",
                                "--model-config", "tiny", "--threads", "1", "--metrics-listen", ""},
                               dir + ".log");
}

v1::PlaceInput Place(int i) {
  v1::PlaceInput p;
  for (int j = 0; j < 64; ++j) p.add_descriptor_values(std::sin(0.37f * i + 1.3f * j));
  p.set_idempotency_key("frame-" + std::to_string(i));
  p.set_session("drive");
  return p;
}

// The places of the one map on the replica at `target` (a fresh client: no read-your-writes).
uint64_t PlacesOn(const std::string& target) {
  MapClientOptions o;
  o.target = target;
  auto c = MapClient::Create(o);
  EXPECT_TRUE(c.ok()) << c.status();
  if (!c.ok()) return 0;
  auto maps = (*c)->ListMaps();
  EXPECT_TRUE(maps.ok()) << maps.status();
  if (!maps.ok() || maps->maps_size() != 1) return 0;
  return maps->maps(0).num_places();
}

TEST(ReplicaFailoverTest, SigkillOfOneReplicaMidIngestResumesOnTheOtherEveryFrameOnce) {
  server::testing::TestPostgres pg("failover");
  if (server::testing::TestPostgres::BinDir().empty()) GTEST_SKIP() << pg.error();
  ASSERT_TRUE(pg.ok()) << pg.error();
  const std::string dir = hitpr::testing::TempDir("failover");
  const int port_a = hitpr::testing::FreePort(), port_b = hitpr::testing::FreePort();
  const std::string a = "127.0.0.1:" + std::to_string(port_a);
  const std::string b = "127.0.0.1:" + std::to_string(port_b);
  pid_t pid_a = SpawnReplica(dir + "/a", port_a, pg.url());
  pid_t pid_b = SpawnReplica(dir + "/b", port_b, pg.url());
  ASSERT_TRUE(hitpr::testing::WaitServing(a, 60));
  ASSERT_TRUE(hitpr::testing::WaitServing(b, 60));

  MapClientOptions o;
  o.target = a + "," + b;  // A first; B when A is gone
  o.max_attempts = 8;
  auto client = MapClient::Create(o);
  ASSERT_TRUE(client.ok()) << client.status();
  ASSERT_EQ((*client)->endpoints().size(), 2u);
  ASSERT_TRUE((*client)->CreateMap("m").ok());

  constexpr int kFrames = 400;
  int next = 0;
  std::atomic<int> acks{0};
  std::set<uint64_t> ids;
  std::atomic<bool> killed{false};
  auto summary = (*client)->Ingest(
      "m",
      [&]() -> std::optional<v1::PlaceInput> {
        if (next >= kFrames) return std::nullopt;
        return Place(next++);
      },
      [&](const v1::IngestAck& ack) {
        EXPECT_EQ(ack.code(), 0) << ack.error();
        ids.insert(ack.id());
        if (++acks == 60 && !killed.exchange(true)) kill(pid_a, SIGKILL);
      },
      /*window=*/16);
  ASSERT_TRUE(summary.ok()) << summary.status();
  ASSERT_TRUE(killed.load());
  int status = 0;
  waitpid(pid_a, &status, 0);
  EXPECT_TRUE(WIFSIGNALED(status));
  EXPECT_EQ((*client)->current_endpoint(), b) << "the client did not fail over";
  // Every frame acknowledged once: first ingest or duplicate of a commit whose ack died with A.
  EXPECT_EQ(summary->added + summary->duplicates, static_cast<uint64_t>(kFrames));
  EXPECT_EQ(summary->failed, 0u);
  EXPECT_EQ(ids.size(), static_cast<std::size_t>(kFrames)) << "a frame got two ids";
  EXPECT_GT((*client)->last_sequence(), 0u);

  // B has every frame once; A, restarted late, catches up to the same.
  auto maps = (*client)->ListMaps();  // read-your-writes: waits for the client's last ack
  ASSERT_TRUE(maps.ok()) << maps.status();
  ASSERT_EQ(maps->maps_size(), 1);
  EXPECT_EQ(maps->maps(0).num_places(), static_cast<uint64_t>(kFrames));
  pid_a = SpawnReplica(dir + "/a", port_a, pg.url());
  ASSERT_TRUE(hitpr::testing::WaitServing(a, 60));
  EXPECT_EQ(PlacesOn(a), static_cast<uint64_t>(kFrames));
  // And a second run of the same ingest adds nothing anywhere.
  next = 0;
  auto again = (*client)->Ingest(
      "m",
      [&]() -> std::optional<v1::PlaceInput> {
        if (next >= kFrames) return std::nullopt;
        return Place(next++);
      },
      nullptr);
  ASSERT_TRUE(again.ok()) << again.status();
  EXPECT_EQ(again->duplicates, static_cast<uint64_t>(kFrames));
  for (pid_t p : {pid_a, pid_b}) {
    kill(p, SIGTERM);
    waitpid(p, &status, 0);
    EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "SIGTERM should drain, exit 0";
  }
}

// The server's health follows its store: SERVING after the first catch-up, NOT_SERVING while
// PostgreSQL is down, SERVING again once it is back; GetStats and /metrics show the feed.
TEST(ReplicaFailoverTest, HealthIsNotServingWhileTheStoreIsDownAndMetricsShowTheLag) {
  server::testing::TestPostgres pg("health");
  if (server::testing::TestPostgres::BinDir().empty()) GTEST_SKIP() << pg.error();
  ASSERT_TRUE(pg.ok()) << pg.error();
  server::ServerConfig c;
  c.listen = "127.0.0.1:0";
  c.metrics_listen = "127.0.0.1:0";
  c.core.data_dir = hitpr::testing::TempDir("health_pg");
  c.core.store = pg.url();
  c.core.model.config = "tiny";
  c.core.model.device = "cpu";
  c.core.model.threads = 1;
  auto srv = server::HitprServer::Start(c);
  ASSERT_TRUE(srv.ok()) << srv.status();
  ASSERT_TRUE((*srv)->WaitReady().ok());
  MapClientOptions o;
  o.target = "127.0.0.1:" + std::to_string((*srv)->port());
  o.max_attempts = 1;
  auto client = MapClient::Create(o);
  ASSERT_TRUE(client.ok());
  auto eventually = [&](bool serving, int seconds) {
    for (int i = 0; i < seconds * 20; ++i) {
      if ((*client)->Health().ok() == serving) return true;
      usleep(50'000);
    }
    return false;
  };
  ASSERT_TRUE(eventually(true, 10));
  ASSERT_TRUE((*client)->CreateMap("m").ok());
  ASSERT_TRUE((*client)->AddPlace("m", Place(1)).ok());
  ASSERT_TRUE((*client)->ListMaps().ok());  // with min_sequence: the feed has the add
  auto stats = (*client)->GetStats();
  ASSERT_TRUE(stats.ok());
  EXPECT_EQ(stats->store(), "postgres");
  EXPECT_EQ(stats->applied_sequence(), (*client)->last_sequence());
  httplib::Client http("127.0.0.1", (*srv)->metrics_port());
  auto metrics = http.Get("/metrics");
  ASSERT_TRUE(metrics);
  EXPECT_NE(metrics->body.find("hitpr_replica_lag_sequences 0"), std::string::npos);
  EXPECT_NE(metrics->body.find("hitpr_replica_applied_sequence 2"), std::string::npos);

  // A restore is refused before its upload is read: this store takes no snapshots. (Were the
  // upload read, this one, options without the 1,000 bytes they announce, would fail as short.)
  {
    auto stub =
        v1::MapServer::NewStub(grpc::CreateChannel(o.target, grpc::InsecureChannelCredentials()));
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    v1::RestoreSnapshotResponse resp;
    auto writer = stub->RestoreSnapshot(&ctx, &resp);
    v1::RestoreSnapshotRequest first;
    first.mutable_options()->set_total_bytes(1000);
    writer->Write(first);
    writer->WritesDone();
    const grpc::Status st = writer->Finish();
    EXPECT_EQ(st.error_code(), grpc::StatusCode::UNIMPLEMENTED) << st.error_message();
    EXPECT_NE(st.error_message().find("snapshots are not supported on the postgres store"),
              std::string::npos)
        << st.error_message();
  }

  ASSERT_TRUE(pg.Stop());
  EXPECT_TRUE(eventually(false, 10)) << "still SERVING with the store down";
  auto refused = (*client)->AddPlace("m", Place(2));
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kUnavailable) << refused.status();
  ASSERT_TRUE(pg.Start());
  EXPECT_TRUE(eventually(true, 20)) << "not SERVING again after the store came back";
  EXPECT_TRUE((*client)->AddPlace("m", Place(2)).ok());
  (*srv)->Shutdown();
}

}  // namespace
}  // namespace hitpr::client
