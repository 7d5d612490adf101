// Production security and metrics end to end: a real server with mutual TLS and bearer
// tokens, reached through MapClient; then a scrape of its Prometheus endpoint.

#include <arpa/inet.h>
#include <grpcpp/generic/generic_stub.h>
#include <grpcpp/impl/codegen/client_unary_call.h>
#include <gtest/gtest.h>
#include <httplib.h>
#include <netinet/in.h>
#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <regex>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/map_client.h"
#include "server/auth.h"
#include "server/grpc/server.h"
#include "server/metrics.h"
#include "tests/test_support.h"

namespace hitpr {
namespace {

constexpr char kAdmin[] = "adm1n-t0ken-0123456789abcdef";
constexpr char kWriter[] = "wr1ter-t0ken-0123456789abcdef";
constexpr char kReader[] = "re4der-t0ken-0123456789abcdef";

v1::PlaceInput SomePlace(uint32_t seed) {
  v1::PlaceInput p;
  auto* c = p.mutable_cloud();
  c->set_layout(v1::PointCloud::XYZ);
  c->set_num_points(256);
  std::string data(256 * 12, '\0');
  float* f = reinterpret_cast<float*>(data.data());
  for (int i = 0; i < 256 * 3; ++i)
    f[i] = static_cast<float>(((i * 7919 + seed * 104729) % 2000) / 1000.0 - 1.0);
  c->set_data(data);
  return p;
}

TEST(SecureServerTest, MutualTlsTokensScopesAndMetrics) {
  const std::string dir = hitpr::testing::TempDir("secure");
  if (std::system("openssl version > /dev/null 2>&1") != 0) GTEST_SKIP() << "no openssl binary";
  ASSERT_TRUE(hitpr::testing::MakeTestCertificates(dir))
      << "openssl failed; see " << dir << "/openssl.log";
  // Every log line of this test, to check that no token ever reaches the log.
  std::ostringstream log;
  auto sink = std::make_shared<spdlog::sinks::ostream_sink_mt>(log);
  auto previous = spdlog::default_logger();
  spdlog::set_default_logger(std::make_shared<spdlog::logger>("capture", sink));

  server::ServerConfig c;
  c.listen = "127.0.0.1:0";
  c.metrics_listen = "127.0.0.1:0";
  c.core.data_dir = dir + "/data";
  c.core.model.config = "tiny";
  c.core.model.device = "cpu";
  c.core.model.threads = 1;
  c.tls_cert = dir + "/server.crt";
  c.tls_key = dir + "/server.key";
  c.tls_client_ca = dir + "/ca.crt";
  c.tokens =
      absl::StrCat("ops admin ", kAdmin, "; mapper write ", kWriter, "; robot read ", kReader);
  // Counters are process-wide: this test checks what its own calls added to them.
  const std::string before = server::Metrics::Global().Render();
  auto srv = server::HitprServer::Start(c);
  ASSERT_TRUE(srv.ok()) << srv.status();
  ASSERT_TRUE((*srv)->WaitReady().ok());
  const std::string target = absl::StrCat("127.0.0.1:", (*srv)->port());

  auto connect = [&](const std::string& token, bool client_cert = true, bool tls = true) {
    client::MapClientOptions o;
    o.target = target;
    o.deadline_ms = 5000;
    o.max_attempts = 1;
    o.tls = tls;
    if (tls) {
      o.tls_ca = dir + "/ca.crt";
      if (client_cert) {
        o.tls_cert = dir + "/client.crt";
        o.tls_key = dir + "/client.key";
      }
    }
    o.token = token;
    auto cl = client::MapClient::Create(o);
    EXPECT_TRUE(cl.ok()) << cl.status();
    return std::move(*cl);
  };
  auto admin = connect(kAdmin), writer = connect(kWriter), reader = connect(kReader);
  // admin: maps; write: places; read: queries. Scopes are ordered read < write < admin.
  ASSERT_TRUE(admin->CreateMap("m").ok());
  EXPECT_EQ(writer->CreateMap("n").status().code(), absl::StatusCode::kPermissionDenied);
  ASSERT_TRUE(writer->AddPlace("m", SomePlace(1)).ok());
  auto denied = reader->AddPlace("m", SomePlace(2));
  EXPECT_EQ(denied.status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_NE(std::string(denied.status().message()).find("needs write"), std::string::npos)
      << denied.status();
  auto maps = reader->ListMaps();
  ASSERT_TRUE(maps.ok()) << maps.status();
  ASSERT_EQ(maps->maps_size(), 1);
  EXPECT_EQ(maps->maps(0).num_places(), 1u);
  EXPECT_TRUE(admin->AddPlace("m", SomePlace(3)).ok());  // admin may write
  // Missing or wrong tokens: UNAUTHENTICATED, whatever the call.
  EXPECT_EQ(connect("")->ListMaps().status().code(), absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(connect("not-a-token-0123456789")->ListMaps().status().code(),
            absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(connect(std::string(kReader) + "x")->ListMaps().status().code(),
            absl::StatusCode::kUnauthenticated);
  // Health stays open for probes (no token), over the same mutual TLS.
  EXPECT_TRUE(connect("")->Health().ok());
  // Without a client certificate or without TLS there is no connection at all.
  EXPECT_EQ(connect(kAdmin, /*client_cert=*/false)->ListMaps().status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(connect(kAdmin, false, /*tls=*/false)->ListMaps().status().code(),
            absl::StatusCode::kUnavailable);

  // The Prometheus endpoint.
  httplib::Client http("127.0.0.1", (*srv)->metrics_port());
  auto res = http.Get("/metrics");
  ASSERT_TRUE(res) << "metrics endpoint unreachable";
  ASSERT_EQ(res->status, 200);
  EXPECT_NE(res->get_header_value("Content-Type").find("text/plain"), std::string::npos);
  const std::string& text = res->body;
  // The value of one series (0 when absent).
  auto value = [](const std::string& exposition, const std::string& series) {
    const std::string key = "\n" + series + " ";
    const std::size_t at = ("\n" + exposition).find(key);
    return at == std::string::npos ? 0.0 : std::stod(("\n" + exposition).substr(at + key.size()));
  };
  for (const auto& [series, added] : std::vector<std::pair<std::string, double>>{
           {"hitpr_requests_total{method=\"CreateMap\",code=\"OK\"}", 1},
           {"hitpr_requests_total{method=\"CreateMap\",code=\"PERMISSION_DENIED\"}", 1},
           {"hitpr_requests_total{method=\"ListMaps\",code=\"UNAUTHENTICATED\"}", 3},
           {"hitpr_requests_total{method=\"AddPlace\",code=\"OK\"}", 2},
           {"hitpr_request_duration_seconds_count{method=\"AddPlace\"}", 3}}) {
    EXPECT_EQ(value(text, series) - value(before, series), added) << series << " in\n" << text;
  }
  // Gauges of this server's core.
  EXPECT_EQ(value(text, "hitpr_index_places{map=\"m\",index=\"auto\"}"), 2);
  EXPECT_EQ(value(text, "hitpr_up"), 1);
  EXPECT_NE(text.find("# TYPE hitpr_request_duration_seconds histogram\n"), std::string::npos);
  // Every sample line is well formed; buckets are cumulative and end in _count.
  const std::regex sample(
      R"(^[a-zA-Z_:][a-zA-Z0-9_:]*(\{([a-zA-Z_][a-zA-Z0-9_]*="[^"]*",?)*\})? [-+0-9.eInf]+$)");
  std::map<std::string, double> last_bucket;
  for (absl::string_view line : absl::StrSplit(text, '\n', absl::SkipEmpty())) {
    if (line[0] == '#') continue;
    EXPECT_TRUE(std::regex_match(std::string(line), sample)) << "malformed: " << line;
  }
  for (const char* hist : {"hitpr_batch_size", "hitpr_model_batch_duration_seconds",
                           "hitpr_store_commit_duration_seconds"}) {
    double prev = -1, inf = -1, count = -2;
    for (absl::string_view line : absl::StrSplit(text, '\n', absl::SkipEmpty())) {
      const std::string l(line);
      if (l.rfind(absl::StrCat(hist, "_bucket{"), 0) == 0) {
        const double v = std::stod(l.substr(l.rfind(' ') + 1));
        EXPECT_GE(v, prev) << l;
        prev = v;
        if (l.find("le=\"+Inf\"") != std::string::npos) inf = v;
      } else if (l.rfind(absl::StrCat(hist, "_count "), 0) == 0) {
        count = std::stod(l.substr(l.rfind(' ') + 1));
      }
    }
    EXPECT_EQ(inf, count) << hist;
    EXPECT_GE(count, 1) << hist;
  }
  (*srv)->Shutdown();
  spdlog::set_default_logger(previous);
  const std::string logged = log.str();
  EXPECT_NE(logged.find("PERMISSION_DENIED"), std::string::npos) << "failed requests are logged";
  for (const char* t : {kAdmin, kWriter, kReader})
    EXPECT_EQ(logged.find(t), std::string::npos) << "a token was logged";
}

TEST(TokenTableTest, ParseAuthorizeAndErrors) {
  auto t = server::TokenTable::Parse(
      "# fleet\nops admin aaaaaaaaaaaaaaaa1\nrobot read bbbbbbbbbbbbbbbb2  # r\n", "tokens.txt");
  ASSERT_TRUE(t.ok()) << t.status();
  EXPECT_EQ(t->size(), 2u);
  EXPECT_EQ(*t->Authorize("Bearer aaaaaaaaaaaaaaaa1", server::Scope::kAdmin), "ops");
  EXPECT_EQ(*t->Authorize("Bearer bbbbbbbbbbbbbbbb2", server::Scope::kRead), "robot");
  EXPECT_EQ(t->Authorize("Bearer bbbbbbbbbbbbbbbb2", server::Scope::kWrite).status().code(),
            absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(t->Authorize("", server::Scope::kRead).status().code(),
            absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(t->Authorize("Basic aaaaaaaaaaaaaaaa1", server::Scope::kRead).status().code(),
            absl::StatusCode::kUnauthenticated);
  EXPECT_EQ(t->Authorize("Bearer aaaaaaaaaaaaaaaa", server::Scope::kRead).status().code(),
            absl::StatusCode::kUnauthenticated);  // a prefix of a token is no token
  EXPECT_EQ(server::RequiredScope("QueryPlace"), server::Scope::kRead);
  EXPECT_EQ(server::RequiredScope("IngestPlaces"), server::Scope::kWrite);
  EXPECT_EQ(server::RequiredScope("DeleteMap"), server::Scope::kAdmin);
  // A snapshot is every place of every map: each snapshot RPC takes admin.
  for (const char* rpc : {"CreateSnapshot", "ListSnapshots", "DeleteSnapshot", "DownloadSnapshot",
                          "RestoreSnapshot"}) {
    EXPECT_EQ(server::RequiredScope(rpc), server::Scope::kAdmin) << rpc;
  }
  EXPECT_TRUE(server::ConstantTimeEquals("abc", "abc"));
  EXPECT_FALSE(server::ConstantTimeEquals("abc", "abd"));
  EXPECT_FALSE(server::ConstantTimeEquals("abc", "abcd"));
  EXPECT_FALSE(server::ConstantTimeEquals("", "a"));
  // Errors name the input and the entry, never the token.
  auto bad = server::TokenTable::Parse("# ops\n\nops superuser cccccccccccccccc3", "tokens.txt");
  EXPECT_NE(std::string(bad.status().message()).find("tokens.txt:3: scope 'superuser'"),
            std::string::npos)
      << bad.status();
  auto env = server::TokenTable::Parse("a read dddddddddddddddd4;b write", "HITPR_TOKENS");
  EXPECT_NE(std::string(env.status().message())
                .find("HITPR_TOKENS:1: entry 2: expected 'NAME SCOPE TOKEN', got 2 fields"),
            std::string::npos)
      << env.status();
  // One token listed twice (even with two scopes, even across sources) is refused, naming
  // both entries but not the token.
  auto twice = server::TokenTable::Parse(
      {{"a read dddddddddddddddd4", "tokens.txt"}, {"b admin dddddddddddddddd4", "HITPR_TOKENS"}});
  ASSERT_FALSE(twice.ok());
  EXPECT_NE(
      std::string(twice.status().message()).find("HITPR_TOKENS:1 ('b'): the same token as 'a'"),
      std::string::npos)
      << twice.status();
  EXPECT_EQ(std::string(twice.status().message()).find("dddddddddddddddd4"), std::string::npos);
  auto shortt = server::TokenTable::Parse("ops read short", "env HITPR_TOKENS");
  EXPECT_NE(std::string(shortt.status().message()).find("at least 16"), std::string::npos);
  EXPECT_EQ(std::string(shortt.status().message()).find("short"), std::string::npos);
  EXPECT_FALSE(
      server::TokenTable::Parse("a read dddddddddddddddd4\na read eeeeeeeeeeeeeeee5", "t").ok());
  EXPECT_FALSE(server::TokenTable::Parse("a read dddddddd dddddddd4", "t").ok());
}

// The value of one sample line ("name{labels} value") in a scrape, 0 when absent.
double Sample(const std::string& text, const std::string& series) {
  const auto at = text.find(series + " ");
  if (at == std::string::npos || (at > 0 && text[at - 1] != '\n')) return 0;
  return std::stod(text.substr(at + series.size() + 1));
}

std::string Scrape(int port) {
  httplib::Client http("127.0.0.1", port);
  http.set_read_timeout(10, 0);
  auto res = http.Get("/metrics");
  return res && res->status == 200 ? res->body : "";
}

// hitpr_requests_total counts what the client sees, also for calls that never reach a
// handler; ingest streams count each place; slow HTTP clients cannot block a scrape.
TEST(MetricsTest, EveryCallIsCountedAndSlowClientsCannotBlockAScrape) {
  const std::string dir = hitpr::testing::TempDir("metrics");
  std::ostringstream log;
  auto sink = std::make_shared<spdlog::sinks::ostream_sink_mt>(log);
  auto previous = spdlog::default_logger();
  spdlog::set_default_logger(std::make_shared<spdlog::logger>("capture", sink));
  server::ServerConfig c;
  c.listen = "127.0.0.1:0";
  c.metrics_listen = "127.0.0.1:0";
  c.max_message_bytes = 1 << 20;
  c.core.data_dir = dir + "/data";
  c.core.model.config = "tiny";
  c.core.model.device = "cpu";
  c.core.model.threads = 1;
  auto srv = server::HitprServer::Start(c);
  ASSERT_TRUE(srv.ok()) << srv.status();
  ASSERT_TRUE((*srv)->WaitReady().ok());
  const int mport = (*srv)->metrics_port();
  const std::string before = Scrape(mport);
  auto channel = grpc::CreateChannel(absl::StrCat("127.0.0.1:", (*srv)->port()),
                                     grpc::InsecureChannelCredentials());
  auto stub = v1::MapServer::NewStub(channel);
  auto ctx = [] {
    auto x = std::make_unique<grpc::ClientContext>();
    x->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
    return x;
  };
  {
    v1::CreateMapRequest req;
    req.set_name("m");
    v1::CreateMapResponse resp;
    ASSERT_TRUE(stub->CreateMap(ctx().get(), req, &resp).ok());
  }
  // Over the message limit: refused by gRPC before any handler runs.
  {
    v1::QueryPlaceRequest req;
    req.set_map("m");
    req.set_k(1);
    req.mutable_cloud()->set_data(std::string(2 << 20, 'x'));
    v1::QueryPlaceResponse resp;
    EXPECT_EQ(stub->QueryPlace(ctx().get(), req, &resp).error_code(),
              grpc::StatusCode::RESOURCE_EXHAUSTED);
  }
  // Bytes that are no protobuf, and a method that does not exist.
  auto raw_call = [&](const std::string& method, const std::string& bytes) {
    grpc::Slice slice(bytes);
    grpc::ByteBuffer req(&slice, 1), resp;
    auto x = ctx();
    return grpc::internal::BlockingUnaryCall<grpc::ByteBuffer, grpc::ByteBuffer>(
        channel.get(),
        grpc::internal::RpcMethod(method.c_str(), grpc::internal::RpcMethod::NORMAL_RPC), x.get(),
        req, &resp);
  };
  EXPECT_EQ(
      raw_call("/hitpr.v1.MapServer/QueryPlace", std::string("\xff\xff\xff\xff", 4)).error_code(),
      grpc::StatusCode::INTERNAL);
  EXPECT_EQ(raw_call("/hitpr.v1.MapServer/NoSuchMethod", "").error_code(),
            grpc::StatusCode::UNIMPLEMENTED);
  EXPECT_EQ(raw_call("/evil\n\"label/x", "").error_code(), grpc::StatusCode::UNIMPLEMENTED);
  // An ingest stream with one good and one bad place: the stream is OK, the places count
  // by their acks.
  {
    auto x = ctx();
    auto stream = stub->IngestPlaces(x.get());
    v1::IngestRequest good;
    good.set_map("m");
    good.set_sequence(1);
    *good.mutable_place() = SomePlace(1);
    v1::IngestRequest bad = good;
    bad.set_sequence(2);
    bad.mutable_place()->mutable_cloud()->set_num_points(3);
    ASSERT_TRUE(stream->Write(good));
    ASSERT_TRUE(stream->Write(bad));
    stream->WritesDone();
    v1::IngestResponse resp;
    while (stream->Read(&resp)) {
    }
    EXPECT_TRUE(stream->Finish().ok());
  }
  // An ingest to an unknown map: the client sees NOT_FOUND, and the log names the real peer.
  {
    auto x = ctx();
    auto stream = stub->IngestPlaces(x.get());
    v1::IngestRequest req;
    req.set_map("nope");
    *req.mutable_place() = SomePlace(2);
    stream->Write(req);
    stream->WritesDone();
    v1::IngestResponse resp;
    while (stream->Read(&resp)) {
    }
    EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::NOT_FOUND);
  }
  // A client string with a newline and a NUL cannot forge a log line.
  {
    v1::QueryByDescriptorRequest req;
    req.set_map(std::string("x\n[2026-01-01 00:00:00.000] [error] forged\0", 43));
    req.set_k(1);
    v1::QueryPlaceResponse resp;
    EXPECT_EQ(stub->QueryByDescriptor(ctx().get(), req, &resp).error_code(),
              grpc::StatusCode::INVALID_ARGUMENT);
  }
  const std::string after = Scrape(mport);
  auto delta = [&](const std::string& series) {
    return Sample(after, series) - Sample(before, series);
  };
  EXPECT_EQ(delta("hitpr_requests_total{method=\"QueryPlace\",code=\"RESOURCE_EXHAUSTED\"}"), 1)
      << after;
  EXPECT_EQ(delta("hitpr_requests_total{method=\"QueryPlace\",code=\"INTERNAL\"}"), 1) << after;
  EXPECT_EQ(delta("hitpr_requests_total{method=\"unknown\",code=\"UNIMPLEMENTED\"}"), 2) << after;
  EXPECT_EQ(delta("hitpr_requests_total{method=\"IngestPlaces\",code=\"OK\"}"), 1) << after;
  EXPECT_EQ(delta("hitpr_requests_total{method=\"IngestPlaces\",code=\"NOT_FOUND\"}"), 1) << after;
  EXPECT_EQ(delta("hitpr_requests_total{method=\"CreateMap\",code=\"OK\"}"), 1) << after;
  EXPECT_EQ(delta("hitpr_ingest_places_total{code=\"OK\"}"), 1) << after;
  EXPECT_EQ(delta("hitpr_ingest_places_total{code=\"INVALID_ARGUMENT\"}"), 1) << after;
  EXPECT_EQ(after.find("evil"), std::string::npos) << "a client's method name became a label";

  // Twelve connections that never finish their request headers.
  std::vector<int> slow;
  for (int i = 0; i < 12; ++i) {
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<uint16_t>(mport));
    inet_pton(AF_INET, "127.0.0.1", &addr.sin_addr);
    ASSERT_EQ(connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof(addr)), 0);
    const char partial[] = "GET /metrics HTTP/1.1\r\nHost: x\r\n";
    ASSERT_GT(write(fd, partial, sizeof(partial) - 1), 0);
    slow.push_back(fd);
  }
  const auto t0 = std::chrono::steady_clock::now();
  const std::string during = Scrape(mport);
  const double waited =
      std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  EXPECT_NE(during.find("hitpr_up 1"), std::string::npos);
  // Before the fix a scrape waited ~5 s behind them; it now gets a worker of its own.
  EXPECT_LT(waited, 1.5) << "the scrape waited behind slow clients";
  for (int fd : slow) close(fd);
  (*srv)->Shutdown();
  spdlog::set_default_logger(previous);
  const std::string logged = log.str();
  EXPECT_NE(logged.find("IngestPlaces from ipv4:127.0.0.1:"), std::string::npos) << logged;
  EXPECT_EQ(logged.find("from unknown"), std::string::npos) << logged;
  EXPECT_EQ(logged.find("\n[2026-01-01 00:00:00.000] [error] forged"), std::string::npos) << logged;
  EXPECT_NE(logged.find("'x\\x0a[2026-01-01 00:00:00.000] [error] forged\\x00'"), std::string::npos)
      << logged;
  EXPECT_EQ(logged.find('\0'), std::string::npos) << "a NUL byte reached the log";
}

}  // namespace
}  // namespace hitpr
