#include <gmock/gmock.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/test/client_context_test_peer.h>
#include <gtest/gtest.h>

#include <chrono>

#include "client/map_client.h"
#include "hitpr/v1/hitpr_mock.grpc.pb.h"
#include "server/grpc/server.h"
#include "tests/test_support.h"

namespace hitpr::client {
namespace {

using ::testing::_;
using ::testing::HasSubstr;
using ::testing::Invoke;
using ::testing::Return;

MapClientOptions Fast() {
  MapClientOptions o;
  o.initial_backoff_ms = 1;
  o.max_backoff_ms = 5;
  o.max_attempts = 4;
  o.deadline_ms = 10'000;
  return o;
}

// An unreadable TLS file is a configuration error, the code the server gives it too
// (StartupTest: exit status 2), naming the option and the path.
TEST(MapClientTest, AnUnreadableTlsFileIsInvalidArgumentNamingIt) {
  MapClientOptions o;
  o.tls_ca = "/nonexistent/ca.pem";
  auto c = MapClient::Create(o);
  ASSERT_FALSE(c.ok());
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(c.status().message()), HasSubstr("tls_ca /nonexistent/ca.pem"));
}

TEST(MapClientMockTest, RetriesUnavailableThenSucceeds) {
  auto stub = std::make_unique<v1::MockMapServerStub>();
  EXPECT_CALL(*stub, GetStats(_, _, _))
      .WillOnce(Return(grpc::Status(grpc::StatusCode::UNAVAILABLE, "starting")))
      .WillOnce(Return(grpc::Status(grpc::StatusCode::UNAVAILABLE, "starting")))
      .WillOnce(
          Invoke([](grpc::ClientContext*, const v1::GetStatsRequest&, v1::GetStatsResponse* r) {
            r->set_batches(7);
            return grpc::Status::OK;
          }));
  auto client = MapClient::CreateWithStub(Fast(), std::move(stub));
  auto s = client->GetStats();
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->batches(), 7u);
}

TEST(MapClientMockTest, GivesUpAfterMaxAttemptsWithTheServerMessage) {
  auto stub = std::make_unique<v1::MockMapServerStub>();
  EXPECT_CALL(*stub, ListMaps(_, _, _))
      .Times(4)
      .WillRepeatedly(Return(grpc::Status(grpc::StatusCode::UNAVAILABLE, "draining")));
  auto client = MapClient::CreateWithStub(Fast(), std::move(stub));
  auto s = client->ListMaps();
  EXPECT_EQ(s.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_THAT(std::string(s.status().message()), HasSubstr("ListMaps: draining"));
}

TEST(MapClientMockTest, DoesNotRetryClientErrors) {
  auto stub = std::make_unique<v1::MockMapServerStub>();
  EXPECT_CALL(*stub, QueryPlace(_, _, _))
      .Times(1)
      .WillOnce(Return(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "k = 0; expected 1..100")));
  auto client = MapClient::CreateWithStub(Fast(), std::move(stub));
  auto s = client->QueryPlace(v1::QueryPlaceRequest());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(s.status().message()), HasSubstr("k = 0"));
}

TEST(MapClientMockTest, AddPlaceRetriesUnavailableOnlyWithAnIdempotencyKey) {
  auto stub = std::make_unique<v1::MockMapServerStub>();
  EXPECT_CALL(*stub, AddPlace(_, _, _))
      .WillOnce(Return(grpc::Status(grpc::StatusCode::UNAVAILABLE, "x")))  // no key: not retried
      .WillOnce(Return(grpc::Status(grpc::StatusCode::UNAVAILABLE, "x")))  // key: retried...
      .WillOnce(Return(grpc::Status::OK));                                 // ...and succeeds
  auto client = MapClient::CreateWithStub(Fast(), std::move(stub));
  v1::PlaceInput p;
  EXPECT_EQ(client->AddPlace("m", p).status().code(), absl::StatusCode::kUnavailable);
  p.set_idempotency_key("k1");
  EXPECT_TRUE(client->AddPlace("m", p).ok());
}

// The context keeps string_refs into the peer's copy of the metadata (found by
// AddressSanitizer: a temporary peer left them dangling), so each peer outlives its call.
using Peers = std::vector<std::unique_ptr<grpc::testing::ClientContextTestPeer>>;
void AddServerMetadata(Peers& peers, grpc::ClientContext* ctx, const std::string& key,
                       const std::string& value) {
  peers.push_back(std::make_unique<grpc::testing::ClientContextTestPeer>(ctx));
  peers.back()->AddServerInitialMetadata(key, value);
}

TEST(MapClientMockTest, HonoursTheRetryAfterHint) {
  auto stub = std::make_unique<v1::MockMapServerStub>();
  Peers peers;
  EXPECT_CALL(*stub, QueryPlace(_, _, _))
      .WillOnce(Invoke(
          [&](grpc::ClientContext* ctx, const v1::QueryPlaceRequest&, v1::QueryPlaceResponse*) {
            AddServerMetadata(peers, ctx, "retry-after-ms", "120");
            return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "queue full");
          }))
      .WillOnce(Invoke(
          [&](grpc::ClientContext* ctx, const v1::QueryPlaceRequest&, v1::QueryPlaceResponse*) {
            AddServerMetadata(peers, ctx, "x", "y");
            return grpc::Status::OK;
          }));
  // A channel (never used: the mock answers) makes the client read initial metadata too.
  auto client = MapClient::CreateWithStub(
      Fast(), std::move(stub),
      grpc::CreateChannel("127.0.0.1:1", grpc::InsecureChannelCredentials()));
  const auto t0 = std::chrono::steady_clock::now();
  EXPECT_TRUE(client->QueryPlace(v1::QueryPlaceRequest()).ok());
  // Backoff alone would wait at most 5 ms; the server asked for 120.
  EXPECT_GE(std::chrono::steady_clock::now() - t0, std::chrono::milliseconds(120));
}

TEST(MapClientMockTest, RetriesStopAtTheDeadline) {
  auto stub = std::make_unique<v1::MockMapServerStub>();
  Peers peers;
  EXPECT_CALL(*stub, QueryPlace(_, _, _))
      .Times(1)
      .WillOnce(Invoke(
          [&](grpc::ClientContext* ctx, const v1::QueryPlaceRequest&, v1::QueryPlaceResponse*) {
            AddServerMetadata(peers, ctx, "retry-after-ms", "60000");
            return grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED, "queue full");
          }));
  MapClientOptions o = Fast();
  o.deadline_ms = 200;
  auto client = MapClient::CreateWithStub(
      o, std::move(stub), grpc::CreateChannel("127.0.0.1:1", grpc::InsecureChannelCredentials()));
  EXPECT_EQ(client->QueryPlace(v1::QueryPlaceRequest()).status().code(),
            absl::StatusCode::kResourceExhausted);
}

// Against a real in-process server: the streaming helper with a small flow-control window.
TEST(MapClientServerTest, IngestWithFlowControlAndDuplicatesOnRerun) {
  server::ServerConfig c;
  c.listen = "127.0.0.1:0";
  c.core.data_dir = hitpr::testing::TempDir("client_ingest");
  c.core.model.config = "tiny";
  c.core.model.device = "cpu";
  c.core.model.threads = 1;
  auto srv = server::HitprServer::Start(c);
  ASSERT_TRUE(srv.ok());
  ASSERT_TRUE((*srv)->WaitReady().ok());
  MapClientOptions o;
  o.target = "127.0.0.1:" + std::to_string((*srv)->port());
  auto client = MapClient::Create(o);
  ASSERT_TRUE(client.ok());
  ASSERT_TRUE((*client)->Health().ok());
  ASSERT_TRUE((*client)->CreateMap("m").ok());
  auto run = [&](int n) {
    int i = 0;
    std::vector<uint64_t> acks;
    auto summary = (*client)->Ingest(
        "m",
        [&]() -> std::optional<v1::PlaceInput> {
          if (i >= n) return std::nullopt;
          v1::PlaceInput p;
          for (int j = 0; j < 64; ++j)
            p.add_descriptor_values(static_cast<float>((i * 31 + j * 7) % 13) - 6.f);
          p.set_idempotency_key("k" + std::to_string(i++));
          return p;
        },
        [&](const v1::IngestAck& a) { acks.push_back(a.sequence()); }, /*window=*/4);
    EXPECT_TRUE(summary.ok()) << summary.status();
    for (std::size_t j = 0; j < acks.size(); ++j) EXPECT_EQ(acks[j], j);  // in order
    return *summary;
  };
  IngestSummary first = run(30);
  EXPECT_EQ(first.sent, 30u);
  EXPECT_EQ(first.added, 30u);
  IngestSummary again = run(30);
  EXPECT_EQ(again.duplicates, 30u);
  EXPECT_EQ(again.added, 0u);
  auto maps = (*client)->ListMaps();
  EXPECT_EQ(maps->maps(0).num_places(), 30u);
  EXPECT_EQ(maps->maps(0).model_points(), 256u);
}

}  // namespace
}  // namespace hitpr::client
