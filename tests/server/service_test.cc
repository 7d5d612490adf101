#include "server/grpc/service.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cstring>
#include <limits>
#include <thread>

#include "common/strings.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "hitpr/v1/hitpr.grpc.pb.h"
#include "pointcloud/geometry.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/synthetic.h"
#include "server/grpc/health.h"
#include "server/grpc/interceptor.h"
#include "server/grpc/server.h"
#include "tests/process_util.h"
#include "tests/server/test_util.h"
#include "tests/test_support.h"

namespace hitpr::server {
namespace {

using ::testing::HasSubstr;

v1::PointCloud Wire(const PointCloud& c, bool raw) {
  v1::PointCloud w;
  w.set_layout(v1::PointCloud::XYZ);
  w.set_num_points(static_cast<uint32_t>(c.size()));
  w.set_data(std::string(reinterpret_cast<const char*>(c.xyz().data()), c.xyz().size() * 4));
  w.set_raw(raw);
  return w;
}

// `c` in the Ouster driver's 48-byte PointCloud2 layout (x y z at 0/4/8, intensity float32 at
// 16, ring uint16 at 26, other bytes filler), organised 4 rows, with a NaN point after every
// `nan_every` points (0: none): the bytes written here, field by field.
v1::PointCloud Cloud2(const PointCloud& c, bool raw, int nan_every, int* nans = nullptr) {
  std::vector<std::array<float, 4>> pts;
  const float nan = std::nanf("");
  int n_nan = 0;
  for (std::size_t i = 0; i < c.size(); ++i) {
    pts.push_back({c.x(i), c.y(i), c.z(i), 0.5f * static_cast<float>(i % 7)});
    if (nan_every > 0 && (i + 1) % nan_every == 0) {
      pts.push_back({nan, nan, nan, 0.f});
      ++n_nan;
    }
  }
  while (pts.size() % 4 != 0) {
    pts.push_back({nan, nan, nan, 0.f});
    ++n_nan;
  }
  if (nans != nullptr) *nans = n_nan;
  v1::PointCloud w;
  w.set_layout(v1::PointCloud::POINTCLOUD2);
  w.set_raw(raw);
  w.set_height(4);
  w.set_width(static_cast<uint32_t>(pts.size() / 4));
  w.set_point_step(48);
  w.set_row_step(48 * w.width());
  const std::pair<const char*, std::array<uint32_t, 2>> fields[] = {
      {"x", {0, 7}}, {"y", {4, 7}}, {"z", {8, 7}}, {"intensity", {16, 7}}, {"ring", {26, 4}}};
  for (const auto& [name, od] : fields) {
    v1::PointField* f = w.add_fields();
    f->set_name(name);
    f->set_offset(od[0]);
    f->set_datatype(od[1]);
    f->set_count(1);
  }
  std::string data(pts.size() * 48, '\x11');
  for (std::size_t i = 0; i < pts.size(); ++i) {
    for (int k = 0; k < 3; ++k) std::memcpy(data.data() + 48 * i + 4 * k, &pts[i][k], 4);
    std::memcpy(data.data() + 48 * i + 16, &pts[i][3], 4);
  }
  w.set_data(data);
  return w;
}

ServerConfig TestConfig(const std::string& dir) {
  ServerConfig c;
  c.listen = "127.0.0.1:0";
  c.drain_timeout_s = 2;
  c.core.data_dir = dir;
  c.core.model = testing::TinyModel();
  c.core.batcher.max_queue_delay_us = 2000;
  return c;
}

struct Running {
  std::unique_ptr<HitprServer> server;
  std::unique_ptr<v1::MapServer::Stub> stub;
  std::shared_ptr<grpc::Channel> channel;
};

// The container configuration (TLS + tokens): when set, Start connects with this CA and
// client certificate, and every Ctx() carries this bearer token.
struct SecureClient {
  std::string ca, cert, key, token;
};
SecureClient g_secure;

Running Start(const ServerConfig& config) {
  Running r;
  auto s = HitprServer::Start(config);
  EXPECT_TRUE(s.ok()) << s.status();
  r.server = std::move(*s);
  EXPECT_TRUE(r.server->WaitReady().ok());
  std::shared_ptr<grpc::ChannelCredentials> creds = grpc::InsecureChannelCredentials();
  if (!config.tls_cert.empty()) {
    grpc::SslCredentialsOptions ssl;
    ssl.pem_root_certs = *ReadFileToString(g_secure.ca);
    ssl.pem_cert_chain = *ReadFileToString(g_secure.cert);
    ssl.pem_private_key = *ReadFileToString(g_secure.key);
    creds = grpc::SslCredentials(ssl);
  }
  r.channel = grpc::CreateChannel("127.0.0.1:" + std::to_string(r.server->port()), creds);
  r.stub = v1::MapServer::NewStub(r.channel);
  return r;
}

std::unique_ptr<grpc::ClientContext> Ctx(int ms = 30000) {
  auto ctx = std::make_unique<grpc::ClientContext>();
  ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::milliseconds(ms));
  if (!g_secure.token.empty()) ctx->AddMetadata("authorization", "Bearer " + g_secure.token);
  return ctx;
}

void CreateMap(Running& r, const std::string& name, const std::string& pipeline = "pnv") {
  v1::CreateMapRequest req;
  req.set_name(name);
  req.mutable_settings()->set_pipeline(pipeline);
  v1::CreateMapResponse resp;
  auto s = r.stub->CreateMap(Ctx().get(), req, &resp);
  ASSERT_TRUE(s.ok()) << s.error_message();
}

uint64_t Add(Running& r, const std::string& map, const PointCloud& c, const std::string& session,
             double ts, const std::string& key = "") {
  v1::AddPlaceRequest req;
  req.set_map(map);
  *req.mutable_place()->mutable_cloud() = Wire(c, false);
  req.mutable_place()->set_session(session);
  req.mutable_place()->set_timestamp(ts);
  req.mutable_place()->set_idempotency_key(key);
  (*req.mutable_place()->mutable_attributes())["frame"] = std::to_string(ts);
  auto* pose = req.mutable_place()->mutable_pose();
  pose->mutable_position()->set_x(ts);
  pose->mutable_orientation()->set_w(2);  // normalised by the server
  v1::AddPlaceResponse resp;
  auto s = r.stub->AddPlace(Ctx().get(), req, &resp);
  EXPECT_TRUE(s.ok()) << s.error_message();
  return resp.id();
}

v1::QueryPlaceResponse Query(Running& r, const std::string& map, const PointCloud& c, int k,
                             grpc::Status* status = nullptr, const v1::QueryFilter* f = nullptr) {
  v1::QueryPlaceRequest req;
  req.set_map(map);
  *req.mutable_cloud() = Wire(c, false);
  req.set_k(k);
  if (f) *req.mutable_filter() = *f;
  v1::QueryPlaceResponse resp;
  auto s = r.stub->QueryPlace(Ctx().get(), req, &resp);
  if (status)
    *status = s;
  else
    EXPECT_TRUE(s.ok()) << s.error_message();
  return resp;
}

// The health service starts NOT_SERVING (gRPC's default one answered SERVING from the moment
// the port listened, before the model and indexes were loaded) and a drain ends its watchers.
TEST(HealthServiceTest, StartsNotServingAndAShutdownIsFinal) {
  HealthService h;
  grpc::ServerContext ctx;
  grpc::health::v1::HealthCheckRequest req;
  grpc::health::v1::HealthCheckResponse resp;
  ASSERT_TRUE(h.Check(&ctx, &req, &resp).ok());
  EXPECT_EQ(resp.status(), grpc::health::v1::HealthCheckResponse::NOT_SERVING);
  h.SetServing(true);
  ASSERT_TRUE(h.Check(&ctx, &req, &resp).ok());
  EXPECT_EQ(resp.status(), grpc::health::v1::HealthCheckResponse::SERVING);
  req.set_service("hitpr.v1.MapServer");
  ASSERT_TRUE(h.Check(&ctx, &req, &resp).ok());
  EXPECT_EQ(resp.status(), grpc::health::v1::HealthCheckResponse::SERVING);
  req.set_service("other.Service");
  EXPECT_EQ(h.Check(&ctx, &req, &resp).error_code(), grpc::StatusCode::NOT_FOUND);
  req.clear_service();
  h.Shutdown();
  h.SetServing(true);  // too late: a server that drains never serves again
  ASSERT_TRUE(h.Check(&ctx, &req, &resp).ok());
  EXPECT_EQ(resp.status(), grpc::health::v1::HealthCheckResponse::NOT_SERVING);
}

TEST(ServiceTest, HealthWatchFollowsTheServerAndEndsWithTheDrain) {
  Running r = Start(TestConfig(hitpr::testing::TempDir("svc_watch")));
  auto health = grpc::health::v1::Health::NewStub(r.channel);
  grpc::ClientContext ctx;
  grpc::health::v1::HealthCheckRequest req;
  auto watch = health->Watch(&ctx, req);
  grpc::health::v1::HealthCheckResponse resp;
  ASSERT_TRUE(watch->Read(&resp));
  EXPECT_EQ(resp.status(), grpc::health::v1::HealthCheckResponse::SERVING);
  std::thread stop([&] { r.server->Shutdown(); });
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<int> seen;
  while (watch->Read(&resp)) seen.push_back(resp.status());
  EXPECT_TRUE(watch->Finish().ok());
  stop.join();
  EXPECT_EQ(seen, std::vector<int>{grpc::health::v1::HealthCheckResponse::NOT_SERVING});
  // The open watch did not hold the drain for its 2 s timeout.
  EXPECT_LT(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count(), 1.5);
}

// The race behind a once-flaky test: the drain starts while the watch is still writing its
// first SERVING. The watcher must still get NOT_SERVING before the stream ends.
TEST(ServiceTest, HealthWatchShutDownDuringAWriteStillSendsNotServing) {
  using grpc::health::v1::HealthCheckResponse;
  HealthService health;
  health.SetServing(true);
  std::vector<int> sent;
  const grpc::Status s = health.RunWatch(
      "",
      [&](const HealthCheckResponse& r) {
        sent.push_back(r.status());
        if (sent.size() == 1) health.Shutdown();  // while the first write is in flight
        return true;
      },
      [] { return false; });
  EXPECT_TRUE(s.ok());
  EXPECT_EQ(sent,
            (std::vector<int>{HealthCheckResponse::SERVING, HealthCheckResponse::NOT_SERVING}));
  // A watch of an unknown service gets SERVICE_UNKNOWN once and ends with the shutdown.
  sent.clear();
  EXPECT_TRUE(health
                  .RunWatch(
                      "other",
                      [&](const HealthCheckResponse& r) {
                        sent.push_back(r.status());
                        return true;
                      },
                      [] { return false; })
                  .ok());
  EXPECT_EQ(sent, std::vector<int>{HealthCheckResponse::SERVICE_UNKNOWN});
  // A client that went away ends the watch at once.
  HealthService fresh;
  int writes = 0;
  EXPECT_TRUE(
      fresh
          .RunWatch(
              "", [&](const HealthCheckResponse&) { return ++writes, false; }, [] { return false; })
          .ok());
  EXPECT_EQ(writes, 1);
}

// Sensor profiles: a map made for a sensor takes the profile's pipeline, shows the profile,
// and refuses scans too sparse to be places, saying why; an unknown profile lists the names.
TEST(ServiceTest, SensorProfilesSetThePipelineAndRefuseSparseScans) {
  Running r = Start(TestConfig(hitpr::testing::TempDir("sensor_profiles")));
  v1::CreateMapRequest c;
  c.set_name("robot");
  c.mutable_settings()->set_sensor("vlp16");
  v1::CreateMapResponse cr;
  ASSERT_TRUE(r.stub->CreateMap(Ctx().get(), c, &cr).ok());
  EXPECT_EQ(cr.map().settings().pipeline(), "bev-disc");
  EXPECT_EQ(cr.map().settings().sensor(), "vlp16");
  EXPECT_EQ(cr.map().settings().verify_dof(), 4u);  // a car's sensor: level
  v1::ListMapsResponse maps;
  ASSERT_TRUE(r.stub->ListMaps(Ctx().get(), v1::ListMapsRequest(), &maps).ok());
  EXPECT_EQ(maps.maps(0).settings().sensor(), "vlp16");
  // A pipeline named beside the profile wins; the profile's minima still apply.
  c.set_name("robot-pnv");
  c.mutable_settings()->set_pipeline("pnv");
  ASSERT_TRUE(r.stub->CreateMap(Ctx().get(), c, &cr).ok());
  EXPECT_EQ(cr.map().settings().pipeline(), "pnv");
  // A handheld or legged sensor's profile levels each scan: 6 degrees of freedom, unless the
  // request says 4.
  c.set_name("handheld");
  c.mutable_settings()->set_sensor("livox-mid360");
  ASSERT_TRUE(r.stub->CreateMap(Ctx().get(), c, &cr).ok());
  EXPECT_EQ(cr.map().settings().verify_dof(), 6u);
  c.set_name("handheld-flat");
  c.mutable_settings()->set_verify_dof(4);
  ASSERT_TRUE(r.stub->CreateMap(Ctx().get(), c, &cr).ok());
  EXPECT_EQ(cr.map().settings().verify_dof(), 4u);
  c.mutable_settings()->clear_verify_dof();
  c.set_name("typo");
  c.mutable_settings()->set_sensor("vlp17");
  auto bad = r.stub->CreateMap(Ctx().get(), c, &cr);
  EXPECT_EQ(bad.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(bad.error_message(), HasSubstr("settings.sensor: sensor 'vlp17' has no profile; "
                                             "expected one of hdl64, hdl32, vlp32, vlp16"));

  const auto scene = pointcloud::MakeStreetScene({});
  const PointCloud scan = pointcloud::ScanScene(scene, 20, 0, 0, {});
  ASSERT_GT(scan.size(), 10'000u);
  auto add = [&](const PointCloud& cloud) {
    v1::AddPlaceRequest a;
    a.set_map("robot");
    *a.mutable_place()->mutable_cloud() = Wire(cloud, true);
    v1::AddPlaceResponse resp;
    return r.stub->AddPlace(Ctx().get(), a, &resp);
  };
  EXPECT_TRUE(add(scan).ok());
  PointCloud sparse;
  for (std::size_t i = 0; i < 500; ++i) sparse.AddFrom(scan, i * (scan.size() / 500));
  auto s1 = add(sparse);
  EXPECT_EQ(s1.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s1.error_message(), HasSubstr("cloud: 500 points; a map of sensor profile 'vlp16' "
                                            "needs at least 2000 per scan"));
  // 3,000 points, but only 100 within the pipeline's 24.9 m disc, one per column.
  PointCloud far;
  for (int i = 0; i < 2900; ++i)
    far.Add(40.f * std::cos(i * 0.002f), 40.f * std::sin(i * 0.002f), 0);
  for (int i = 0; i < 100; ++i)
    far.Add(10.f * std::cos(i * 0.0628f), 10.f * std::sin(i * 0.0628f), 0);
  auto s2 = add(far);
  EXPECT_EQ(s2.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(s2.error_message(), HasSubstr("of its 3000 points are left after pipeline bev-disc's "
                                            "crop; a map of sensor profile 'vlp16' needs at least "
                                            "200"));
  // Queries are held to the same rule, and the server keeps serving.
  v1::QueryPlaceRequest q;
  q.set_map("robot");
  q.set_k(1);
  *q.mutable_cloud() = Wire(sparse, true);
  v1::QueryPlaceResponse qr;
  EXPECT_EQ(r.stub->QueryPlace(Ctx().get(), q, &qr).error_code(),
            grpc::StatusCode::INVALID_ARGUMENT);
  *q.mutable_cloud() = Wire(scan, true);
  ASSERT_TRUE(r.stub->QueryPlace(Ctx().get(), q, &qr).ok());
  EXPECT_NEAR(qr.matches(0).distance(), 0, 1e-4);
}

TEST(ServiceTest, EveryRpc) {
  Running r = Start(TestConfig(hitpr::testing::TempDir("svc_all")));
  // Health: SERVING once loaded.
  auto health = grpc::health::v1::Health::NewStub(r.channel);
  grpc::health::v1::HealthCheckRequest hreq;
  grpc::health::v1::HealthCheckResponse hresp;
  ASSERT_TRUE(health->Check(Ctx().get(), hreq, &hresp).ok());
  EXPECT_EQ(hresp.status(), grpc::health::v1::HealthCheckResponse::SERVING);

  CreateMap(r, "city");
  {
    v1::CreateMapRequest again;
    again.set_name("city");
    v1::CreateMapResponse resp;
    EXPECT_EQ(r.stub->CreateMap(Ctx().get(), again, &resp).error_code(),
              grpc::StatusCode::ALREADY_EXISTS);
  }
  std::vector<uint64_t> ids;
  for (int i = 0; i < 6; ++i)
    ids.push_back(Add(r, "city", testing::ModelInput(i), i < 3 ? "a" : "b", i));
  // A raw synthetic scan goes through the map's pnv pipeline.
  auto scene = pointcloud::MakeStreetScene({});
  PointCloud scan = pointcloud::ScanScene(scene, 30, 0, 0, {});
  {
    v1::AddPlaceRequest req;
    req.set_map("city");
    *req.mutable_place()->mutable_cloud() = Wire(scan, true);
    req.mutable_place()->set_session("raw");
    v1::AddPlaceResponse resp;
    auto s = r.stub->AddPlace(Ctx().get(), req, &resp);
    ASSERT_TRUE(s.ok()) << s.error_message();
  }
  {
    v1::ListMapsResponse resp;
    ASSERT_TRUE(r.stub->ListMaps(Ctx().get(), v1::ListMapsRequest(), &resp).ok());
    ASSERT_EQ(resp.maps_size(), 1);
    EXPECT_EQ(resp.maps(0).num_places(), 7u);
    EXPECT_EQ(resp.maps(0).descriptor_dim(), 64u);
  }
  // The stored cloud queried again: itself first, at distance ~0.
  auto q = Query(r, "city", testing::ModelInput(4), 3);
  ASSERT_EQ(q.matches_size(), 3);
  EXPECT_EQ(q.matches(0).place().id(), ids[4]);
  EXPECT_NEAR(q.matches(0).distance(), 0.f, 1e-4);
  EXPECT_NEAR(q.matches(0).score(), 1.f, 1e-4);
  EXPECT_EQ(q.matches(0).place().session(), "b");
  EXPECT_EQ(q.matches(0).place().attributes().at("frame"), std::to_string(4.0));
  EXPECT_NEAR(q.matches(0).place().pose().orientation().w(), 1.0, 1e-12);
  EXPECT_LE(q.matches(0).distance(), q.matches(1).distance());
  // Filters: excluding session b (a SLAM client excluding its own drive), a time window.
  v1::QueryFilter f;
  f.add_exclude_sessions("b");
  auto qf = Query(r, "city", testing::ModelInput(4), 10, nullptr, &f);
  for (const auto& m : qf.matches()) EXPECT_NE(m.place().session(), "b");
  EXPECT_EQ(qf.matches_size(), 4);  // a x3 + raw
  v1::QueryFilter window;
  window.set_min_timestamp(1);
  window.set_max_timestamp(2);
  window.add_include_sessions("a");
  EXPECT_EQ(Query(r, "city", testing::ModelInput(4), 10, nullptr, &window).matches_size(), 2);
  // GetPlace with descriptor; QueryByDescriptor and ComputeDescriptor agree with it.
  v1::GetPlaceRequest greq;
  greq.set_map("city");
  greq.set_id(ids[2]);
  greq.set_include_descriptor(true);
  v1::GetPlaceResponse gresp;
  ASSERT_TRUE(r.stub->GetPlace(Ctx().get(), greq, &gresp).ok());
  EXPECT_EQ(gresp.descriptor_values_size(), 64);
  EXPECT_EQ(gresp.place().session(), "a");
  v1::QueryByDescriptorRequest dreq;
  dreq.set_map("city");
  *dreq.mutable_descriptor_values() = gresp.descriptor_values();
  dreq.set_k(1);
  v1::QueryPlaceResponse dresp;
  ASSERT_TRUE(r.stub->QueryByDescriptor(Ctx().get(), dreq, &dresp).ok());
  EXPECT_EQ(dresp.matches(0).place().id(), ids[2]);
  v1::ComputeDescriptorRequest creq;
  creq.set_map("city");
  *creq.mutable_cloud() = Wire(testing::ModelInput(2), false);
  v1::ComputeDescriptorResponse cresp;
  ASSERT_TRUE(r.stub->ComputeDescriptor(Ctx().get(), creq, &cresp).ok());
  for (int j = 0; j < 64; ++j)
    EXPECT_NEAR(cresp.descriptor_values(j), gresp.descriptor_values(j), 1e-5);
  EXPECT_EQ(cresp.points_dropped(), 0u);
  // The same cloud as a driver's PointCloud2 with NaN returns: the NaNs are dropped and
  // counted, and the descriptor is the packed cloud's.
  int nans = 0;
  *creq.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 9, &nans);
  ASSERT_GT(nans, 20);
  v1::ComputeDescriptorResponse c2;
  ASSERT_TRUE(r.stub->ComputeDescriptor(Ctx().get(), creq, &c2).ok());
  EXPECT_EQ(c2.points_dropped(), static_cast<uint64_t>(nans));
  for (int j = 0; j < 64; ++j)
    EXPECT_NEAR(c2.descriptor_values(j), gresp.descriptor_values(j), 1e-5);
  v1::AddPlaceRequest a2;
  a2.set_map("city");
  *a2.mutable_place()->mutable_cloud() = Cloud2(testing::ModelInput(2), false, 9);
  v1::AddPlaceResponse a2r;
  ASSERT_TRUE(r.stub->AddPlace(Ctx().get(), a2, &a2r).ok());
  EXPECT_EQ(a2r.points_dropped(), static_cast<uint64_t>(nans));
  v1::QueryPlaceRequest q2;
  q2.set_map("city");
  q2.set_k(1);
  *q2.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 9);
  v1::QueryPlaceResponse q2r;
  ASSERT_TRUE(r.stub->QueryPlace(Ctx().get(), q2, &q2r).ok());
  EXPECT_EQ(q2r.points_dropped(), static_cast<uint64_t>(nans));
  EXPECT_NEAR(q2r.matches(0).distance(), 0, 1e-5);
  v1::DeletePlacesRequest undo;
  undo.set_map("city");
  undo.add_ids(a2r.id());
  v1::DeletePlacesResponse undone;
  ASSERT_TRUE(r.stub->DeletePlaces(Ctx().get(), undo, &undone).ok());
  // Deletes by id and by session really remove results.
  v1::DeletePlacesRequest del;
  del.set_map("city");
  del.add_ids(ids[4]);
  v1::DeletePlacesResponse delr;
  ASSERT_TRUE(r.stub->DeletePlaces(Ctx().get(), del, &delr).ok());
  EXPECT_EQ(delr.deleted(), 1u);
  auto after_delete = Query(r, "city", testing::ModelInput(4), 10);
  for (const auto& m : after_delete.matches()) EXPECT_NE(m.place().id(), ids[4]);
  v1::DeletePlacesRequest dels;
  dels.set_map("city");
  dels.set_session("a");
  ASSERT_TRUE(r.stub->DeletePlaces(Ctx().get(), dels, &delr).ok());
  EXPECT_EQ(delr.deleted(), 3u);
  greq.set_id(ids[0]);
  EXPECT_EQ(r.stub->GetPlace(Ctx().get(), greq, &gresp).error_code(), grpc::StatusCode::NOT_FOUND);
  v1::GetStatsResponse stats;
  ASSERT_TRUE(r.stub->GetStats(Ctx().get(), v1::GetStatsRequest(), &stats).ok());
  EXPECT_EQ(stats.maps(0).places(), 3u);
  EXPECT_GE(stats.descriptors_computed(), 10u);
  EXPECT_THAT(stats.model_version(), ::testing::StartsWith("tiny-"));
  EXPECT_TRUE(r.server->core()->CheckConsistency().ok());
  v1::DeleteMapRequest dm;
  dm.set_name("city");
  v1::DeleteMapResponse dmr;
  ASSERT_TRUE(r.stub->DeleteMap(Ctx().get(), dm, &dmr).ok());
  EXPECT_EQ(dmr.places_deleted(), 3u);
  EXPECT_EQ(r.stub->DeleteMap(Ctx().get(), dm, &dmr).error_code(), grpc::StatusCode::NOT_FOUND);
}

std::vector<v1::IngestAck> Ingest(Running& r, const std::string& map, int n, int offset,
                                  const std::string& key_prefix) {
  grpc::ClientContext ctx;
  auto stream = r.stub->IngestPlaces(&ctx);
  std::vector<v1::IngestAck> acks;
  std::thread reader([&] {
    v1::IngestResponse resp;
    while (stream->Read(&resp))
      for (const auto& a : resp.acks()) acks.push_back(a);
  });
  for (int i = 0; i < n; ++i) {
    v1::IngestRequest req;
    req.set_map(map);
    req.set_sequence(i);
    *req.mutable_place()->mutable_cloud() = Wire(testing::ModelInput(offset + i), false);
    req.mutable_place()->set_session("drive");
    req.mutable_place()->set_timestamp(i);
    req.mutable_place()->set_idempotency_key(key_prefix + std::to_string(i));
    EXPECT_TRUE(stream->Write(req));
  }
  stream->WritesDone();
  reader.join();
  EXPECT_TRUE(stream->Finish().ok());
  return acks;
}

// Verification over the wire: a raw scan's place and a model-input place that carries its
// metric scale (as the client converts kitti-bev frames) both keep geometry; a verified match
// carries its relative pose, GetPlace returns the geometry, and settings round-trip.
TEST(ServiceTest, VerifiedQueriesCarryTheRelativePose) {
  Running r = Start(TestConfig(hitpr::testing::TempDir("svc_verify")));
  CreateMap(r, "m");
  const auto scene = pointcloud::MakeStreetScene({});
  pointcloud::LidarOptions lidar;
  std::vector<uint64_t> ids;
  for (int i = 0; i < 4; ++i) {
    v1::AddPlaceRequest req;
    req.set_map("m");
    *req.mutable_place()->mutable_cloud() =
        Wire(pointcloud::ScanScene(scene, 20.f + 15 * i, 0, 0, lidar), true);
    v1::AddPlaceResponse resp;
    ASSERT_TRUE(r.stub->AddPlace(Ctx().get(), req, &resp).ok());
    ids.push_back(resp.id());
  }
  // Model input with its metric scale: the same scan, normalised about the sensor by 24.9 m.
  PointCloud metric = pointcloud::ScanScene(scene, 100, 0, 0, lidar);
  PointCloud kept;
  for (std::size_t i = 0; i < metric.size(); ++i)
    if (metric.z(i) > -1.4f && std::hypot(metric.x(i), metric.y(i)) < 24.f) kept.AddFrom(metric, i);
  PointCloud input = pointcloud::NormalizeAboutSensor(pointcloud::ResampleToN(kept, 256), 24.9f);
  {
    v1::AddPlaceRequest req;
    req.set_map("m");
    v1::PointCloud w = Wire(input, false);
    w.set_metric_scale(24.9);
    *req.mutable_place()->mutable_cloud() = w;
    v1::AddPlaceResponse resp;
    ASSERT_TRUE(r.stub->AddPlace(Ctx().get(), req, &resp).ok());
    ids.push_back(resp.id());
  }
  v1::QueryPlaceRequest req;
  req.set_map("m");
  req.set_k(5);
  req.set_verify(true);
  *req.mutable_cloud() =
      Wire(pointcloud::ScanScene(scene, 51.f, 1.f, 3.0f, lidar), true);  // place 2, turned
  v1::QueryPlaceResponse resp;
  ASSERT_TRUE(r.stub->QueryPlace(Ctx().get(), req, &resp).ok());
  ASSERT_EQ(resp.matches_size(), 5);
  const auto& best = resp.matches(0);
  EXPECT_EQ(best.place().id(), ids[2]);
  EXPECT_TRUE(best.verified());
  EXPECT_EQ(best.verification(), v1::Match::VERIFICATION_VERIFIED);
  ASSERT_TRUE(best.has_relative_pose());
  EXPECT_NEAR(best.relative_pose().position().x(), 1.0, 0.3);
  EXPECT_NEAR(best.relative_pose().position().y(), 1.0, 0.3);
  const auto& q = best.relative_pose().orientation();
  EXPECT_NEAR(2 * std::atan2(q.z(), q.w()), 3.0, 0.02);
  EXPECT_GE(best.fitness(), 0.5f);
  EXPECT_GE(best.overlap(), MapSettings::kDefaultVerifyMinOverlap);
  EXPECT_EQ(best.verification_reason(), "");
  for (const auto& m : resp.matches()) {
    if (m.verification() == v1::Match::VERIFICATION_REJECTED) {
      EXPECT_FALSE(m.verified());
      EXPECT_NE(m.verification_reason(), "");  // the bound it missed travels with it
    }
  }
  // Geometry of both kinds of place.
  for (uint64_t id : {ids[0], ids[4]}) {
    v1::GetPlaceRequest g;
    g.set_map("m");
    g.set_id(id);
    g.set_include_geometry(true);
    v1::GetPlaceResponse gr;
    ASSERT_TRUE(r.stub->GetPlace(Ctx().get(), g, &gr).ok());
    ASSERT_TRUE(gr.has_geometry()) << id;
    EXPECT_TRUE(gr.geometry().raw());
    EXPECT_GT(gr.geometry().num_points(), 100u);
    EXPECT_EQ(gr.geometry().data().size(), 12u * gr.geometry().num_points());
  }
  // The model-input place's geometry is in metres again (its scan reaches beyond 20 m).
  {
    v1::GetPlaceRequest g;
    g.set_map("m");
    g.set_id(ids[4]);
    g.set_include_geometry(true);
    v1::GetPlaceResponse gr;
    ASSERT_TRUE(r.stub->GetPlace(Ctx().get(), g, &gr).ok());
    float max_r = 0;
    const float* xyz = reinterpret_cast<const float*>(gr.geometry().data().data());
    for (uint32_t i = 0; i < gr.geometry().num_points(); ++i)
      max_r = std::max(max_r, std::hypot(xyz[3 * i], xyz[3 * i + 1]));
    EXPECT_GT(max_r, 20.f);
    EXPECT_LT(max_r, 24.9f);
  }
  // Settings: store_geometry and the thresholds round-trip through ListMaps; bad ones refused.
  v1::CreateMapRequest c;
  c.set_name("strict");
  c.mutable_settings()->set_store_geometry(false);
  c.mutable_settings()->set_verify_min_fitness(0.8);
  v1::CreateMapResponse cr;
  ASSERT_TRUE(r.stub->CreateMap(Ctx().get(), c, &cr).ok());
  EXPECT_FALSE(cr.map().settings().store_geometry());
  EXPECT_DOUBLE_EQ(cr.map().settings().verify_min_fitness(), 0.8);
  EXPECT_DOUBLE_EQ(cr.map().settings().verify_max_rmse(), MapSettings::kDefaultVerifyMaxRmse);
  EXPECT_DOUBLE_EQ(cr.map().settings().verify_max_ambiguity(),
                   MapSettings::kDefaultVerifyMaxAmbiguity);
  EXPECT_DOUBLE_EQ(cr.map().settings().verify_min_overlap(), MapSettings::kDefaultVerifyMinOverlap);
  c.set_name("overlap");
  c.mutable_settings()->set_verify_min_overlap(0.7);
  ASSERT_TRUE(r.stub->CreateMap(Ctx().get(), c, &cr).ok());
  EXPECT_DOUBLE_EQ(cr.map().settings().verify_min_overlap(), 0.7);
  c.mutable_settings()->set_verify_min_overlap(1.5);
  c.set_name("bad-overlap");
  auto bad_overlap = r.stub->CreateMap(Ctx().get(), c, &cr);
  EXPECT_EQ(bad_overlap.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(bad_overlap.error_message(), HasSubstr("settings.verify_min_overlap = 1.5"));
  c.mutable_settings()->set_verify_min_overlap(0);
  c.set_name("off");
  c.mutable_settings()->set_verify_max_ambiguity(10);
  ASSERT_TRUE(r.stub->CreateMap(Ctx().get(), c, &cr).ok());
  EXPECT_DOUBLE_EQ(cr.map().settings().verify_max_ambiguity(), 10);
  c.set_name("bad");
  c.mutable_settings()->set_verify_max_ambiguity(-1);
  auto bad_ambiguity = r.stub->CreateMap(Ctx().get(), c, &cr);
  EXPECT_EQ(bad_ambiguity.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(bad_ambiguity.error_message(), HasSubstr("settings.verify_max_ambiguity = -1"));
  c.mutable_settings()->set_verify_max_ambiguity(0);
  c.mutable_settings()->set_verify_min_fitness(1.5);
  auto bad = r.stub->CreateMap(Ctx().get(), c, &cr);
  EXPECT_EQ(bad.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_THAT(bad.error_message(), HasSubstr("settings.verify_min_fitness = 1.5"));
}

TEST(ServiceTest, IngestStreamIsIdempotent) {
  Running r = Start(TestConfig(hitpr::testing::TempDir("svc_ingest")));
  CreateMap(r, "m");
  auto first = Ingest(r, "m", 40, 0, "k");
  ASSERT_EQ(first.size(), 40u);
  for (const auto& a : first) {
    EXPECT_EQ(a.code(), 0) << a.error();
    EXPECT_FALSE(a.duplicate());
  }
  // Resumed ingest: same keys and content -> duplicates with the original ids.
  auto again = Ingest(r, "m", 40, 0, "k");
  ASSERT_EQ(again.size(), 40u);
  for (std::size_t i = 0; i < 40; ++i) {
    EXPECT_TRUE(again[i].duplicate());
    EXPECT_EQ(again[i].id(), first[i].id());
    EXPECT_EQ(again[i].sequence(), first[i].sequence());
  }
  // Same key, other content: INVALID_ARGUMENT for that place only.
  auto clash = Ingest(r, "m", 3, 100, "k");
  ASSERT_EQ(clash.size(), 3u);
  EXPECT_EQ(clash[0].code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  EXPECT_THAT(clash[0].error(), HasSubstr("other content"));
  v1::GetStatsResponse stats;
  ASSERT_TRUE(r.stub->GetStats(Ctx().get(), v1::GetStatsRequest(), &stats).ok());
  EXPECT_EQ(stats.maps(0).places(), 40u);
  EXPECT_TRUE(r.server->core()->CheckConsistency().ok());
}

TEST(ServiceTest, ConcurrentQueriesAreBatched) {
  ServerConfig c = TestConfig(hitpr::testing::TempDir("svc_batch"));
  c.core.batcher.max_batch_size = 8;
  c.core.batcher.max_queue_delay_us = 100'000;
  Running r = Start(c);
  CreateMap(r, "m");
  Add(r, "m", testing::ModelInput(1), "s", 0);
  std::vector<std::thread> threads;
  std::atomic<int> ok{0};
  for (int i = 0; i < 16; ++i) {
    threads.emplace_back([&, i] {
      grpc::Status s;
      Query(r, "m", testing::ModelInput(100 + i), 1, &s);
      ok += s.ok();
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_EQ(ok.load(), 16);
  v1::GetStatsResponse stats;
  ASSERT_TRUE(r.stub->GetStats(Ctx().get(), v1::GetStatsRequest(), &stats).ok());
  uint64_t multi = 0;
  for (int i = 1; i < stats.batch_size_histogram_size(); ++i)
    multi += stats.batch_size_histogram(i);
  EXPECT_GT(multi, 0u) << "no forward pass held more than one request";
  EXPECT_LT(stats.batches(), 17u);
}

TEST(ServiceTest, BackpressureRejectsFastAndKeepsServing) {
  ServerConfig c = TestConfig(hitpr::testing::TempDir("svc_flood"));
  c.core.batcher.max_batch_size = 1;
  c.core.batcher.max_queue_requests = 1;
  c.core.batcher.max_queue_delay_us = 0;
  Running r = Start(c);
  CreateMap(r, "m");
  std::atomic<int> ok{0}, exhausted{0}, with_hint{0};
  std::vector<std::thread> threads;
  for (int i = 0; i < 24; ++i) {
    threads.emplace_back([&, i] {
      v1::QueryPlaceRequest req;
      req.set_map("m");
      *req.mutable_cloud() = Wire(testing::ModelInput(i), false);
      req.set_k(1);
      v1::QueryPlaceResponse resp;
      grpc::ClientContext ctx;
      auto s = r.stub->QueryPlace(&ctx, req, &resp);
      if (s.ok()) ++ok;
      if (s.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED) {
        ++exhausted;
        if (ctx.GetServerTrailingMetadata().count("retry-after-ms")) ++with_hint;
      }
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_GT(exhausted.load(), 0);
  EXPECT_EQ(with_hint.load(), exhausted.load());
  EXPECT_EQ(ok.load() + exhausted.load(), 24);
  grpc::Status s;
  Query(r, "m", testing::ModelInput(1), 1, &s);
  EXPECT_TRUE(s.ok()) << s.error_message();
}

TEST(ServiceTest, RestartKeepsEveryPlaceAndAnswersTheSame) {
  const std::string dir = hitpr::testing::TempDir("svc_restart");
  std::vector<uint64_t> before_ids;
  std::vector<float> before_dist;
  {
    Running r = Start(TestConfig(dir));
    CreateMap(r, "m");
    v1::CreateMapRequest ivf;
    ivf.set_name("big");
    ivf.mutable_settings()->set_index_type("hnsw");
    v1::CreateMapResponse resp;
    ASSERT_TRUE(r.stub->CreateMap(Ctx().get(), ivf, &resp).ok());
    for (int i = 0; i < 20; ++i) Add(r, i % 2 ? "m" : "big", testing::ModelInput(i), "s", i);
    v1::DeletePlacesRequest del;
    del.set_map("m");
    del.add_ids(2);
    v1::DeletePlacesResponse dr;
    ASSERT_TRUE(r.stub->DeletePlaces(Ctx().get(), del, &dr).ok());
    auto before = Query(r, "m", testing::ModelInput(7), 5);
    for (const auto& m : before.matches()) {
      before_ids.push_back(m.place().id());
      before_dist.push_back(m.distance());
    }
    r.server->Shutdown();
  }
  Running r = Start(TestConfig(dir));
  EXPECT_TRUE(r.server->core()->CheckConsistency().ok());
  auto after = Query(r, "m", testing::ModelInput(7), 5);
  ASSERT_EQ(after.matches_size(), static_cast<int>(before_ids.size()));
  for (int i = 0; i < after.matches_size(); ++i) {
    EXPECT_EQ(after.matches(i).place().id(), before_ids[i]);
    EXPECT_NEAR(after.matches(i).distance(), before_dist[i], 1e-6);
  }
  v1::ListMapsResponse maps;
  ASSERT_TRUE(r.stub->ListMaps(Ctx().get(), v1::ListMapsRequest(), &maps).ok());
  ASSERT_EQ(maps.maps_size(), 2);
  EXPECT_EQ(maps.maps(0).settings().index_type(), "hnsw");
  EXPECT_EQ(maps.maps(0).num_places() + maps.maps(1).num_places(), 19u);
}

// The bad-input catalogue: each malformed request gets its code and a message naming the
// field, and the server keeps serving.
void RunBadInputCatalogue(ServerConfig config) {
  config.core.limits.max_points = 50'000;
  Running r = Start(config);
  CreateMap(r, "m");
  const uint64_t id = Add(r, "m", testing::ModelInput(1), "s", 0, "key1");
  struct Case {
    std::string name;
    std::function<grpc::Status()> call;
    grpc::StatusCode code;
    std::string message;
  };
  // Snapshot streams (docs/lifecycle.md).
  auto download = [&r](const std::string& snapshot, uint64_t offset) {
    auto ctx = Ctx();
    v1::DownloadSnapshotRequest req;
    req.set_id(snapshot);
    req.set_offset(offset);
    auto reader = r.stub->DownloadSnapshot(ctx.get(), req);
    v1::SnapshotChunk c;
    while (reader->Read(&c)) {
    }
    return reader->Finish();
  };
  auto options = [](uint64_t total) {
    v1::RestoreSnapshotRequest m;
    m.mutable_options()->set_total_bytes(total);
    return m;
  };
  auto chunk = [](const std::string& bytes) {
    v1::RestoreSnapshotRequest m;
    m.set_chunk(bytes);
    return m;
  };
  auto restore = [&r](const std::vector<v1::RestoreSnapshotRequest>& messages) {
    auto ctx = Ctx();
    v1::RestoreSnapshotResponse resp;
    auto writer = r.stub->RestoreSnapshot(ctx.get(), &resp);
    for (const auto& m : messages) writer->Write(m);
    writer->WritesDone();
    return writer->Finish();
  };
  // A real snapshot of "m", downloaded whole.
  std::string snapshot_id, snapshot_bytes;
  {
    v1::CreateSnapshotRequest req;
    req.set_map("m");
    v1::CreateSnapshotResponse resp;
    ASSERT_TRUE(r.stub->CreateSnapshot(Ctx().get(), req, &resp).ok());
    snapshot_id = resp.snapshot().id();
    EXPECT_EQ(resp.snapshot().places(), 1u);
    auto ctx = Ctx();
    v1::DownloadSnapshotRequest dreq;
    dreq.set_id(snapshot_id);
    auto reader = r.stub->DownloadSnapshot(ctx.get(), dreq);
    v1::SnapshotChunk c;
    while (reader->Read(&c)) {
      EXPECT_EQ(c.offset(), snapshot_bytes.size());
      snapshot_bytes += c.data();
    }
    ASSERT_TRUE(reader->Finish().ok());
    EXPECT_EQ(snapshot_bytes.size(), resp.snapshot().bytes());
  }
  auto query = [&](std::function<void(v1::QueryPlaceRequest&)> edit) {
    return [&r, edit] {
      v1::QueryPlaceRequest req;
      req.set_map("m");
      *req.mutable_cloud() = Wire(testing::ModelInput(2), false);
      req.set_k(3);
      edit(req);
      v1::QueryPlaceResponse resp;
      return r.stub->QueryPlace(Ctx().get(), req, &resp);
    };
  };
  auto add = [&](std::function<void(v1::AddPlaceRequest&)> edit) {
    return [&r, edit] {
      v1::AddPlaceRequest req;
      req.set_map("m");
      *req.mutable_place()->mutable_cloud() = Wire(testing::ModelInput(3), false);
      edit(req);
      v1::AddPlaceResponse resp;
      return r.stub->AddPlace(Ctx().get(), req, &resp);
    };
  };
  // A one-message ingest stream to `map`; the stream's final status.
  auto ingest_one = [&r](const std::string& map) {
    grpc::ClientContext ctx;
    if (!g_secure.token.empty()) ctx.AddMetadata("authorization", "Bearer " + g_secure.token);
    auto stream = r.stub->IngestPlaces(&ctx);
    v1::IngestRequest req;
    req.set_map(map);
    *req.mutable_place()->mutable_cloud() = Wire(testing::ModelInput(5), false);
    stream->Write(req);
    stream->WritesDone();
    v1::IngestResponse resp;
    while (stream->Read(&resp)) {
    }
    return stream->Finish();
  };
  const float nan = std::nanf("");
  std::vector<Case> cases = {
      {"byte length", query([](auto& q) { q.mutable_cloud()->mutable_data()->resize(30); }),
       grpc::StatusCode::INVALID_ARGUMENT, "not a multiple of 12"},
      {"count mismatch", query([](auto& q) { q.mutable_cloud()->set_num_points(7); }),
       grpc::StatusCode::INVALID_ARGUMENT, "num_points = 7"},
      {"no layout",
       query([](auto& q) { q.mutable_cloud()->set_layout(v1::PointCloud::LAYOUT_UNSPECIFIED); }),
       grpc::StatusCode::INVALID_ARGUMENT, "layout"},
      {"NaN", query([nan](auto& q) {
         std::memcpy(q.mutable_cloud()->mutable_data()->data() + 4, &nan, 4);
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "point 0 has y"},
      {"too few raw",
       query([](auto& q) { *q.mutable_cloud() = Wire(testing::ModelInput(1, 10), true); }),
       grpc::StatusCode::INVALID_ARGUMENT, "at least 9 are needed (K+1 for K=8"},
      {"wrong model input size",
       query([](auto& q) { *q.mutable_cloud() = Wire(testing::ModelInput(1, 100), false); }),
       grpc::StatusCode::INVALID_ARGUMENT, "exactly 256 points"},
      {"too many points",
       query([](auto& q) { *q.mutable_cloud() = Wire(testing::ModelInput(1, 50'001), true); }),
       grpc::StatusCode::INVALID_ARGUMENT, "50001 points; at most 50000"},
      {"over the message limit",
       query([](auto& q) { *q.mutable_cloud() = Wire(testing::ModelInput(1, 1'500'000), true); }),
       grpc::StatusCode::RESOURCE_EXHAUSTED,
       "bytes; at most 16777216 are accepted (max_message_bytes)"},
      {"k = 0", query([](auto& q) { q.set_k(0); }), grpc::StatusCode::INVALID_ARGUMENT, "k = 0"},
      // PointCloud2 layouts that lie.
      {"PointCloud2 field past point_step", query([](auto& q) {
         *q.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 0);
         q.mutable_cloud()->mutable_fields(4)->set_offset(47);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "cloud.fields[4] 'ring': bytes 47..49 end past point_step 48"},
      {"PointCloud2 overlapping fields", query([](auto& q) {
         *q.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 0);
         q.mutable_cloud()->mutable_fields(1)->set_offset(2);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "cloud.fields[1] 'y': offset 2 overlaps 'x' (bytes 0..4)"},
      {"PointCloud2 short data", query([](auto& q) {
         *q.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 0);
         q.mutable_cloud()->mutable_data()->resize(48 * 256 - 5);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "cloud.data: 12283 bytes; expected row_step x height = 3072 x 4 = 12288"},
      {"PointCloud2 unknown datatype", query([](auto& q) {
         *q.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 0);
         q.mutable_cloud()->mutable_fields(3)->set_datatype(11);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "cloud.fields[3] 'intensity'.datatype: 11; expected 1..8"},
      {"PointCloud2 x as int16", query([](auto& q) {
         *q.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 0);
         q.mutable_cloud()->mutable_fields(0)->set_datatype(3);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "cloud.fields[0] 'x': datatype 3 count 1; expected FLOAT32"},
      {"PointCloud2 num_points", query([](auto& q) {
         *q.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 0);
         q.mutable_cloud()->set_num_points(3);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "cloud.num_points = 3; expected 0 or height x width = 256"},
      {"PointCloud2 too many points", query([](auto& q) {
         *q.mutable_cloud() = Cloud2(testing::ModelInput(2), false, 0);
         q.mutable_cloud()->set_height(1u << 20);
         q.mutable_cloud()->set_width(1u << 20);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "points (height 1048576 x width 1048576); at most 50000"},
      {"verify_k too big", query([](auto& q) {
         q.set_verify(true);
         q.set_verify_k(51);
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "verify_k = 51; expected 1..50"},
      {"verify_k huge", query([](auto& q) {
         q.set_verify(true);
         q.set_verify_k(4'000'000'000u);
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "verify_k = 4000000000; expected 1..50"},
      {"NaN metric scale", query([nan](auto& q) { q.mutable_cloud()->set_metric_scale(nan); }),
       grpc::StatusCode::INVALID_ARGUMENT, "cloud.metric_scale = nan"},
      {"negative metric scale",
       add([](auto& a) { a.mutable_place()->mutable_cloud()->set_metric_scale(-2); }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "cloud.metric_scale = -2; expected metres per model unit"},
      {"far metric origin", add([](auto& a) {
         a.mutable_place()->mutable_cloud()->set_metric_scale(25);
         a.mutable_place()->mutable_cloud()->mutable_metric_origin()->set_y(1e300);
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "cloud.metric_origin.y = 1e+300"},
      {"k too big", query([](auto& q) { q.set_k(101); }), grpc::StatusCode::INVALID_ARGUMENT,
       "expected 1..100"},
      {"empty map", query([](auto& q) { q.set_map(""); }), grpc::StatusCode::INVALID_ARGUMENT,
       "map: empty"},
      {"bad map name", query([](auto& q) { q.set_map("a b"); }), grpc::StatusCode::INVALID_ARGUMENT,
       "has the byte ' ' at offset 1"},
      // A newline or NUL in a name is escaped in the message (and so in the log line).
      {"newline in map name", query([](auto& q) { q.set_map("m\n[error] forged line"); }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "'m\\x0a[error] forged line' has the byte '\\x0a' at offset 1"},
      {"NUL in map name", query([](auto& q) { q.set_map(std::string("a\0b", 3)); }),
       grpc::StatusCode::INVALID_ARGUMENT, "'a\\x00b'"},
      // Non-ASCII: every byte of the multi-byte character escaped (valid UTF-8 on the wire).
      {"non-ASCII map name", query([](auto& q) { q.set_map("caf\xc3\xa9"); }),
       grpc::StatusCode::INVALID_ARGUMENT, "'caf\\xc3\\xa9' has the byte '\\xc3' at offset 3"},
      // Model input (raw = false) must be normalised: finite, in [-1, 1], the model's count.
      {"model input out of range", query([](auto& q) {
         const float v = 900.f;
         std::memcpy(q.mutable_cloud()->mutable_data()->data() + 12 * 5, &v, 4);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "point 5 has x = 900 but raw = false: model input coordinates must lie in [-1, 1]"},
      {"model input 1e30 (add)", add([](auto& a) {
         const float v = 1e30f;
         std::memcpy(a.mutable_place()->mutable_cloud()->mutable_data()->data() + 8, &v, 4);
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "point 0 has z = 1e+30"},
      {"raw cloud 3e38", query([](auto& q) {
         PointCloud c = testing::ModelInput(4, 500);
         c.mutable_xyz()[3 * 7 + 1] = 3e38f;
         *q.mutable_cloud() = Wire(c, true);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "point 7 has y = 3e+38 m; raw coordinates must lie within +-100000 m"},
      {"filter min > max", query([](auto& q) {
         q.mutable_filter()->set_min_timestamp(10);
         q.mutable_filter()->set_max_timestamp(5);
       }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "filter.min_timestamp = 10 is after filter.max_timestamp = 5"},
      {"filter NaN bound", query([nan](auto& q) { q.mutable_filter()->set_max_timestamp(nan); }),
       grpc::StatusCode::INVALID_ARGUMENT, "filter.max_timestamp = nan; expected a finite number"},
      {"filter infinite bound (by descriptor)",
       [&] {
         v1::QueryByDescriptorRequest req;
         req.set_map("m");
         req.set_k(1);
         for (int i = 0; i < 64; ++i) req.add_descriptor_values(1.f);
         req.mutable_filter()->set_min_timestamp(-std::numeric_limits<double>::infinity());
         v1::QueryPlaceResponse resp;
         return r.stub->QueryByDescriptor(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "filter.min_timestamp = -inf"},
      {"delete ids and session",
       [&] {
         v1::DeletePlacesRequest req;
         req.set_map("m");
         req.add_ids(id);
         req.set_session("s");
         v1::DeletePlacesResponse resp;
         return r.stub->DeletePlaces(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "both 1 ids and session 's' were given; expected one or the other"},
      {"ingest to an unknown map", [&] { return ingest_one("nope"); }, grpc::StatusCode::NOT_FOUND,
       "map 'nope' does not exist"},
      {"ingest without a map", [&] { return ingest_one(""); }, grpc::StatusCode::INVALID_ARGUMENT,
       "the first message of an ingest stream must name the map"},
      {"unknown sensor profile",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_sensor("velodyne\n");
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "settings.sensor: sensor 'velodyne\\x0a' has no profile; expected one of hdl64"},
      {"verification in 5 degrees of freedom",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_verify_dof(5);
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "settings.verify_dof = 5; expected 4 (a level sensor), 6 (tilted"},
      {"more place views than a place's row holds",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_place_views(4000000000u);
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "settings.place_views = 4000000000; expected 0 (none) to 8"},
      {"ivf_nlist beyond any range",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_index_type("ivf");
         req.mutable_settings()->set_ivf_nlist(4000000000u);
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "settings.ivf_nlist = 4000000000; expected at most 65536"},
      {"ivf_nlist out of range, only that field named",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_index_type("ivf");
         req.mutable_settings()->set_ivf_nlist(70000);
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "settings.ivf_nlist = 70000; expected 0..65536 (0 = automatic)"},
      {"verify_max_ambiguity not a number",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_verify_max_ambiguity(std::nan(""));
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "settings.verify_max_ambiguity = nan; expected (0, 10]"},
      {"pca_dim too big",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_index_type("ivf");
         req.mutable_settings()->set_pca_dim(65);
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "settings.pca_dim = 65; expected 0..64 (0 = off)"},
      {"create a map with a newline",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x\ny");
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "'x\\x0ay'"},
      {"unknown map", query([](auto& q) { q.set_map("nope"); }), grpc::StatusCode::NOT_FOUND,
       "'nope' does not exist"},
      {"zero quaternion",
       add([](auto& a) { a.mutable_place()->mutable_pose()->mutable_position()->set_x(1); }),
       grpc::StatusCode::INVALID_ARGUMENT, "quaternion has zero norm"},
      {"key reused", add([](auto& a) { a.mutable_place()->set_idempotency_key("key1"); }),
       grpc::StatusCode::INVALID_ARGUMENT, "already used"},
      {"no cloud", add([](auto& a) { a.mutable_place()->clear_cloud(); }),
       grpc::StatusCode::INVALID_ARGUMENT, "neither a cloud nor a descriptor"},
      {"bad descriptor",
       [&] {
         v1::QueryByDescriptorRequest req;
         req.set_map("m");
         req.set_k(1);
         req.add_descriptor_values(1.f);
         v1::QueryPlaceResponse resp;
         return r.stub->QueryByDescriptor(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "descriptor has 1 values; model 'tiny-"},
      {"unknown id",
       [&] {
         v1::GetPlaceRequest req;
         req.set_map("m");
         req.set_id(id + 1000);
         v1::GetPlaceResponse resp;
         return r.stub->GetPlace(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::NOT_FOUND, "does not exist in map 'm'"},
      {"too many attributes", add([](auto& a) {
         for (int i = 0; i < 70; ++i)
           (*a.mutable_place()->mutable_attributes())[std::to_string(i)] = "v";
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "attributes: 70 entries"},
      {"model_version with a cloud",
       add([](auto& a) { a.mutable_place()->set_model_version("x"); }),
       grpc::StatusCode::INVALID_ARGUMENT,
       "geometry and model_version go with a descriptor, not with a cloud"},
      {"a descriptor of another model", add([](auto& a) {
         a.mutable_place()->clear_cloud();
         for (int i = 0; i < 64; ++i) a.mutable_place()->add_descriptor_values(1.f);
         a.mutable_place()->set_model_version("paper-0000000000000000");
       }),
       grpc::StatusCode::FAILED_PRECONDITION,
       "place.model_version 'paper-0000000000000000': map 'm' holds descriptors of model"},
      {"a descriptor with damaged geometry", add([](auto& a) {
         a.mutable_place()->clear_cloud();
         for (int i = 0; i < 64; ++i) a.mutable_place()->add_descriptor_values(1.f);
         a.mutable_place()->set_geometry("HPG1\x05\x00\x00\x00");
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "place.geometry"},
      {"a descriptor with a truncated model source", add([](auto& a) {
         a.mutable_place()->clear_cloud();
         for (int i = 0; i < 64; ++i) a.mutable_place()->add_descriptor_values(1.f);
         a.mutable_place()->set_source(std::string("HPM1\x40\x00\x00\x00\x00\x00\x00\x00", 12));
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "place.source: 12 bytes for 64 points; expected 780"},
      {"a model source flagged as model input outside [-1, 1]", add([](auto& a) {
         a.mutable_place()->clear_cloud();
         for (int i = 0; i < 64; ++i) a.mutable_place()->add_descriptor_values(1.f);
         hitpr::PointCloud c = testing::ModelInput(3);
         c.mutable_xyz()[5] = 7.f;
         a.mutable_place()->set_source(pointcloud::EncodeModelSource(c, true));
       }),
       grpc::StatusCode::INVALID_ARGUMENT, "place.source: flagged as model input"},
      {"export an unknown map",
       [&] {
         auto ctx = Ctx();
         v1::ExportPlacesRequest req;
         req.set_map("nope");
         auto reader = r.stub->ExportPlaces(ctx.get(), req);
         v1::ExportedPlace p;
         while (reader->Read(&p)) {
         }
         return reader->Finish();
       },
       grpc::StatusCode::NOT_FOUND, "map 'nope' does not exist"},
      {"snapshot of an unknown map",
       [&] {
         v1::CreateSnapshotRequest req;
         req.set_map("nope");
         v1::CreateSnapshotResponse resp;
         return r.stub->CreateSnapshot(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::NOT_FOUND, "map 'nope' does not exist"},
      {"download an unknown snapshot", [&] { return download("snap-20260101-000000-1-1", 0); },
       grpc::StatusCode::NOT_FOUND, "snapshot 'snap-20260101-000000-1-1' does not exist"},
      {"download a path as a snapshot", [&] { return download("../hitpr.db", 0); },
       grpc::StatusCode::INVALID_ARGUMENT, "expected snap- followed by letters, digits and '-'"},
      {"download beyond the end", [&] { return download(snapshot_id, 1ull << 40); },
       grpc::StatusCode::OUT_OF_RANGE, "is beyond snapshot"},
      {"delete an unknown snapshot",
       [&] {
         v1::DeleteSnapshotRequest req;
         req.set_id("snap-nope");
         v1::DeleteSnapshotResponse resp;
         return r.stub->DeleteSnapshot(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::NOT_FOUND, "snapshot 'snap-nope' does not exist"},
      {"re-embed with a model the server does not load",
       [&] {
         v1::ReembedMapRequest req;
         req.set_map("m");
         req.set_model_version("paper-0000000000000000");
         v1::ReembedMapResponse resp;
         return r.stub->ReembedMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::FAILED_PRECONDITION,
       "model 'paper-0000000000000000' is not loaded by this server, which runs 'tiny-"},
      {"re-embed without a model",
       [&] {
         v1::ReembedMapRequest req;
         req.set_map("m");
         v1::ReembedMapResponse resp;
         return r.stub->ReembedMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "model_version: empty"},
      {"re-embed into more place views than a place keeps",
       [&] {
         v1::ReembedMapRequest req;
         req.set_map("m");
         req.set_place_views(4000000000u);
         v1::ReembedMapResponse resp;
         return r.stub->ReembedMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "place_views: 4000000000; expected 0 to 8"},
      {"re-embed an unknown map",
       [&] {
         v1::ReembedMapRequest req;
         req.set_map("nope");
         req.set_model_version("x");
         v1::ReembedMapResponse resp;
         return r.stub->ReembedMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::NOT_FOUND, "map 'nope' does not exist"},
      {"an unknown job",
       [&] {
         v1::GetJobRequest req;
         req.set_id(12345);
         v1::GetJobResponse resp;
         return r.stub->GetJob(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::NOT_FOUND, "job 12345 does not exist"},
      {"restore without options first", [&] { return restore({chunk("HITPRSNP")}); },
       grpc::StatusCode::INVALID_ARGUMENT, "the first message must carry options"},
      {"restore of nothing", [&] { return restore({}); }, grpc::StatusCode::INVALID_ARGUMENT,
       "the upload ended before its options"},
      {"restore with total_bytes 0", [&] { return restore({options(0)}); },
       grpc::StatusCode::INVALID_ARGUMENT, "options.total_bytes is 0"},
      {"restore shorter than declared",
       [&] {
         return restore({options(100), chunk(std::string(10, 'x'))});
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "the upload ended after 10 of 100 bytes; nothing was changed"},
      {"restore longer than declared",
       [&] {
         return restore({options(4), chunk(std::string(10, 'x'))});
       },
       grpc::StatusCode::INVALID_ARGUMENT, "received more than options.total_bytes = 4"},
      {"restore options twice",
       [&] {
         return restore({options(4), options(4)});
       },
       grpc::StatusCode::INVALID_ARGUMENT, "options may only come in the first message"},
      {"restore of a file that is no snapshot",
       [&] {
         return restore({options(64), chunk(std::string(64, 'x'))});
       },
       grpc::StatusCode::INVALID_ARGUMENT, "is not a hitpr snapshot"},
      {"restore larger than the free disk", [&] { return restore({options(1ull << 60)}); },
       grpc::StatusCode::RESOURCE_EXHAUSTED,
       "an upload of 1152921504606846976 bytes needs three times that much free disk space on "
       "the server, which it does not have"},
      // Three times this wraps around in 64 bits: still refused, for what it is.
      {"restore whose size times three overflows",
       [&] { return restore({options(0x5555555555555556ull)}); },
       grpc::StatusCode::RESOURCE_EXHAUSTED,
       "an upload of 6148914691236517206 bytes needs three times that much free disk space on "
       "the server, which it does not have"},
      {"restore message over max_message_bytes",
       [&] {
         return restore({options(20 << 20), chunk(std::string(17 << 20, 'x'))});
       },
       grpc::StatusCode::RESOURCE_EXHAUSTED,
       "restore message of 17825797 bytes; at most 16777216 are accepted (max_message_bytes)"},
      {"restore a map the snapshot lacks",
       [&] {
         auto o = options(snapshot_bytes.size());
         o.mutable_options()->add_maps("nope");
         return restore({o, chunk(snapshot_bytes)});
       },
       grpc::StatusCode::NOT_FOUND, "map 'nope' is not in the snapshot"},
      {"restore over an existing map",
       [&] {
         return restore({options(snapshot_bytes.size()), chunk(snapshot_bytes)});
       },
       grpc::StatusCode::ALREADY_EXISTS, "map 'm' exists; restore with replace"},
      {"bad index type",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_index_type("lsh");
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "index_type 'lsh'"},
      {"pipeline unknown",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_pipeline("BEV");
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT,
       "settings.pipeline 'BEV'; expected pnv, bev or bev-disc"},
      {"verify_min_overlap out of range",
       [&] {
         v1::CreateMapRequest req;
         req.set_name("x");
         req.mutable_settings()->set_verify_min_overlap(-0.5);
         v1::CreateMapResponse resp;
         return r.stub->CreateMap(Ctx().get(), req, &resp);
       },
       grpc::StatusCode::INVALID_ARGUMENT, "settings.verify_min_overlap = -0.5"},
  };
  for (const Case& c : cases) {
    grpc::Status s = c.call();
    EXPECT_EQ(s.error_code(), c.code) << c.name << ": " << s.error_message();
    EXPECT_THAT(s.error_message(), HasSubstr(c.message)) << c.name;
    for (unsigned char ch : s.error_message()) {
      ASSERT_TRUE(ch >= 0x20 && ch < 0x7f) << c.name << ": a message byte outside printable ASCII";
    }
  }
  // min_sequence on a sqlite server (acks carry 0; every acknowledged write is visible at once):
  // any value, without a deadline, is answered at once.
  {
    v1::QueryPlaceRequest req;
    req.set_map("m");
    *req.mutable_cloud() = Wire(testing::ModelInput(2), false);
    req.set_k(1);
    req.set_min_sequence(UINT64_MAX);
    grpc::ClientContext ctx;
    if (!g_secure.token.empty()) ctx.AddMetadata("authorization", "Bearer " + g_secure.token);
    v1::QueryPlaceResponse resp;
    const auto t0 = std::chrono::steady_clock::now();
    EXPECT_TRUE(r.stub->QueryPlace(&ctx, req, &resp).ok());
    EXPECT_LT(std::chrono::steady_clock::now() - t0, std::chrono::seconds(10));
  }
  // Two ingest messages with one sequence number: the second is rejected in its ack.
  {
    grpc::ClientContext ctx;
    if (!g_secure.token.empty()) ctx.AddMetadata("authorization", "Bearer " + g_secure.token);
    auto stream = r.stub->IngestPlaces(&ctx);
    for (int i = 0; i < 2; ++i) {
      v1::IngestRequest req;
      req.set_map("m");
      req.set_sequence(7);
      *req.mutable_place()->mutable_cloud() = Wire(testing::ModelInput(40 + i), false);
      ASSERT_TRUE(stream->Write(req));
    }
    stream->WritesDone();
    std::vector<v1::IngestAck> acks;
    v1::IngestResponse resp;
    while (stream->Read(&resp)) acks.insert(acks.end(), resp.acks().begin(), resp.acks().end());
    ASSERT_TRUE(stream->Finish().ok());
    ASSERT_EQ(acks.size(), 2u);
    EXPECT_EQ(acks[0].code(), 0);
    EXPECT_EQ(acks[1].code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
    EXPECT_THAT(acks[1].error(),
                HasSubstr("sequence 7 was already used by message 0 of this stream"));
    EXPECT_EQ(acks[1].id(), 0u);
    // Undo the one place it added, so the checks below see the catalogue's map unchanged.
    v1::DeletePlacesRequest del;
    del.set_map("m");
    del.add_ids(acks[0].id());
    v1::DeletePlacesResponse dresp;
    ASSERT_TRUE(r.stub->DeletePlaces(Ctx().get(), del, &dresp).ok());
    EXPECT_EQ(dresp.deleted(), 1u);
  }
  // Still serving, nothing was added by the bad requests.
  auto q = Query(r, "m", testing::ModelInput(1), 5);
  ASSERT_EQ(q.matches_size(), 1);
  EXPECT_EQ(q.matches(0).place().id(), id);
}

// /metrics labels every RPC of the service by its name: the snapshot, export, re-embedding and
// job RPCs too; any other path is "unknown", so clients cannot grow the label set.
TEST(MetricsLabelTest, EveryRpcHasItsOwnLabel) {
  for (const char* rpc :
       {"ExportPlaces", "CreateSnapshot", "ListSnapshots", "DeleteSnapshot", "DownloadSnapshot",
        "RestoreSnapshot", "ReembedMap", "GetJob", "ListJobs", "QueryPlace", "IngestPlaces"}) {
    EXPECT_EQ(MethodLabel(absl::StrCat("/hitpr.v1.MapServer/", rpc).c_str()), rpc);
  }
  const auto* service =
      google::protobuf::DescriptorPool::generated_pool()->FindServiceByName("hitpr.v1.MapServer");
  ASSERT_NE(service, nullptr);
  EXPECT_EQ(service->method_count(), 21);
  for (int i = 0; i < service->method_count(); ++i) {
    const std::string name = service->method(i)->name();
    EXPECT_EQ(MethodLabel(absl::StrCat("/hitpr.v1.MapServer/", name).c_str()), name);
  }
  EXPECT_EQ(MethodLabel("/grpc.health.v1.Health/Check"), "Check");
  EXPECT_EQ(MethodLabel("/hitpr.v1.MapServer/Nope"), "unknown");
  EXPECT_EQ(MethodLabel("/evil\n\"label/x"), "unknown");
  EXPECT_EQ(MethodLabel(nullptr), "unknown");
}

TEST(ServiceTest, BadInputCatalogue) {
  RunBadInputCatalogue(TestConfig(hitpr::testing::TempDir("svc_bad")));
}

// The same catalogue against the container configuration: mutual TLS and bearer tokens on
// (an admin token, since the catalogue creates maps); every case keeps its code and message.
TEST(ServiceTest, BadInputCatalogueWithTlsAndTokens) {
  const std::string dir = hitpr::testing::TempDir("svc_bad_tls");
  if (std::system("openssl version > /dev/null 2>&1") != 0) GTEST_SKIP() << "no openssl binary";
  ASSERT_TRUE(hitpr::testing::MakeTestCertificates(dir));
  ServerConfig config = TestConfig(dir + "/data");
  config.tls_cert = dir + "/server.crt";
  config.tls_key = dir + "/server.key";
  config.tls_client_ca = dir + "/ca.crt";
  config.tokens = "ops admin catalogue-admin-token-0123456789";
  g_secure = {dir + "/ca.crt", dir + "/client.crt", dir + "/client.key",
              "catalogue-admin-token-0123456789"};
  RunBadInputCatalogue(config);
  g_secure = {};
}

using hitpr::testing::FreePort;
using hitpr::testing::WaitServing;

pid_t SpawnServer(const std::string& dir, int port, std::vector<std::string> extra = {}) {
  std::vector<std::string> args = {"hitpr-server",
                                   "--listen",
                                   "127.0.0.1:" + std::to_string(port),
                                   "--data-dir",
                                   dir,
                                   "--model",
                                   "random",
                                   "--model-config",
                                   "tiny",
                                   "--threads",
                                   "1",
                                   "--metrics-listen",
                                   ""};
  args.insert(args.end(), extra.begin(), extra.end());
  return hitpr::testing::Spawn(HITPR_SERVER_BINARY, args, dir + "/server.log");
}

// kill -9 in the middle of an ingest stream: every acknowledged place is there afterwards.
TEST(ServiceTest, SigkillDuringIngestLosesNoAcknowledgedPlace) {
  const std::string dir = hitpr::testing::TempDir("svc_kill");
  const int port = FreePort();
  const std::string target = "127.0.0.1:" + std::to_string(port);
  pid_t pid = SpawnServer(dir, port);
  ASSERT_TRUE(WaitServing(target, 60));
  auto channel = grpc::CreateChannel(target, grpc::InsecureChannelCredentials());
  auto stub = v1::MapServer::NewStub(channel);
  {
    v1::CreateMapRequest req;
    req.set_name("m");
    v1::CreateMapResponse resp;
    ASSERT_TRUE(stub->CreateMap(Ctx().get(), req, &resp).ok());
  }
  std::vector<uint64_t> acked;
  {
    grpc::ClientContext ctx;
    auto stream = stub->IngestPlaces(&ctx);
    std::atomic<bool> killed{false};
    std::thread reader([&] {
      v1::IngestResponse resp;
      while (stream->Read(&resp)) {
        for (const auto& a : resp.acks())
          if (a.code() == 0) acked.push_back(a.id());
        if (acked.size() >= 60 && !killed.exchange(true)) kill(pid, SIGKILL);
      }
    });
    for (int i = 0; i < 2000 && !killed.load(); ++i) {
      v1::IngestRequest req;
      req.set_map("m");
      req.set_sequence(i);
      *req.mutable_place()->mutable_cloud() = Wire(testing::ModelInput(i), false);
      req.mutable_place()->set_idempotency_key("k" + std::to_string(i));
      if (!stream->Write(req)) break;
    }
    stream->WritesDone();
    reader.join();
    stream->Finish();
  }
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFSIGNALED(status));
  ASSERT_GE(acked.size(), 60u);
  pid = SpawnServer(dir, port);
  ASSERT_TRUE(WaitServing(target, 60));
  channel = grpc::CreateChannel(target, grpc::InsecureChannelCredentials());
  stub = v1::MapServer::NewStub(channel);
  for (uint64_t id : acked) {
    v1::GetPlaceRequest req;
    req.set_map("m");
    req.set_id(id);
    v1::GetPlaceResponse resp;
    EXPECT_TRUE(stub->GetPlace(Ctx().get(), req, &resp).ok())
        << "acknowledged place " << id << " lost";
  }
  v1::GetStatsResponse stats;
  ASSERT_TRUE(stub->GetStats(Ctx().get(), v1::GetStatsRequest(), &stats).ok());
  EXPECT_GE(stats.maps(0).places(), acked.size());
  kill(pid, SIGTERM);
  waitpid(pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "SIGTERM should drain and exit 0";
}

// kill -9 in the middle of a re-embedding job: the restarted server resumes it, and the map
// ends with every place re-embedded once, each descriptor the new model's.
TEST(ServiceTest, SigkillDuringReembedResumesTheJobAndLosesNothing) {
  const std::string dir = hitpr::testing::TempDir("svc_kill_reembed");
  const int port = FreePort();
  const std::string target = "127.0.0.1:" + std::to_string(port);
  const std::vector<std::string> extra = {"--models", "random:2", "--reembed-max-rate", "150"};
  pid_t pid = SpawnServer(dir, port, extra);
  ASSERT_TRUE(WaitServing(target, 60));
  auto stub =
      v1::MapServer::NewStub(grpc::CreateChannel(target, grpc::InsecureChannelCredentials()));
  v1::GetStatsResponse stats;
  ASSERT_TRUE(stub->GetStats(Ctx().get(), v1::GetStatsRequest(), &stats).ok());
  ASSERT_EQ(stats.model_versions_size(), 2);
  const std::string old_model = stats.model_versions(0), new_model = stats.model_versions(1);
  {
    v1::CreateMapRequest req;
    req.set_name("m");
    v1::CreateMapResponse resp;
    ASSERT_TRUE(stub->CreateMap(Ctx().get(), req, &resp).ok());
  }
  constexpr int kPlaces = 400;
  for (int i = 0; i < kPlaces; ++i) {
    v1::AddPlaceRequest req;
    req.set_map("m");
    *req.mutable_place()->mutable_cloud() = Wire(testing::ModelInput(i), false);
    v1::AddPlaceResponse resp;
    ASSERT_TRUE(stub->AddPlace(Ctx().get(), req, &resp).ok());
  }
  uint64_t job_id = 0;
  {
    v1::ReembedMapRequest req;
    req.set_map("m");
    req.set_model_version(new_model);
    v1::ReembedMapResponse resp;
    ASSERT_TRUE(stub->ReembedMap(Ctx().get(), req, &resp).ok());
    job_id = resp.job().id();
    EXPECT_EQ(resp.job().total(), static_cast<uint64_t>(kPlaces));
  }
  v1::GetJobRequest get;
  get.set_id(job_id);
  v1::GetJobResponse job;
  for (int i = 0; i < 600; ++i) {
    ASSERT_TRUE(stub->GetJob(Ctx().get(), get, &job).ok());
    if (job.job().done() >= 128) break;
    usleep(10'000);
  }
  kill(pid, SIGKILL);
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFSIGNALED(status));
  ASSERT_EQ(job.job().state(), "running");
  ASSERT_LT(job.job().done(), static_cast<uint64_t>(kPlaces)) << "the job ended before the kill";

  pid = SpawnServer(dir, port, {"--models", "random:2"});
  ASSERT_TRUE(WaitServing(target, 60));
  stub = v1::MapServer::NewStub(grpc::CreateChannel(target, grpc::InsecureChannelCredentials()));
  for (int i = 0; i < 3000; ++i) {
    ASSERT_TRUE(stub->GetJob(Ctx().get(), get, &job).ok());
    if (job.job().state() != "running") break;
    usleep(10'000);
  }
  ASSERT_EQ(job.job().state(), "done") << job.job().error();
  EXPECT_EQ(job.job().done(), static_cast<uint64_t>(kPlaces));
  v1::ListMapsResponse maps;
  ASSERT_TRUE(stub->ListMaps(Ctx().get(), v1::ListMapsRequest(), &maps).ok());
  ASSERT_EQ(maps.maps_size(), 1);
  EXPECT_EQ(maps.maps(0).num_places(), static_cast<uint64_t>(kPlaces));
  EXPECT_EQ(maps.maps(0).model_version(), new_model);
  // Each place's descriptor is what the new model makes of its cloud.
  for (int i = 0; i < kPlaces; i += 37) {
    v1::GetPlaceRequest greq;
    greq.set_map("m");
    greq.set_id(static_cast<uint64_t>(i + 1));
    greq.set_include_descriptor(true);
    v1::GetPlaceResponse place;
    ASSERT_TRUE(stub->GetPlace(Ctx().get(), greq, &place).ok());
    EXPECT_EQ(place.place().model_version(), new_model);
    v1::ComputeDescriptorRequest creq;
    creq.set_map("m");
    *creq.mutable_cloud() = Wire(testing::ModelInput(i), false);
    v1::ComputeDescriptorResponse computed;
    ASSERT_TRUE(stub->ComputeDescriptor(Ctx().get(), creq, &computed).ok());
    EXPECT_EQ(computed.model_version(), new_model);
    ASSERT_EQ(computed.descriptor_values_size(), place.descriptor_values_size());
    for (int k = 0; k < computed.descriptor_values_size(); ++k)
      ASSERT_NEAR(computed.descriptor_values(k), place.descriptor_values(k), 1e-5) << i;
  }
  EXPECT_NE(old_model, new_model);
  kill(pid, SIGTERM);
  waitpid(pid, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << "SIGTERM should drain and exit 0";
}

// ---- Start-up: refuse clearly (exit 2, one line on stderr), never crash ------------------

struct Exit {
  int status = -1;  // exit status, or 128 + signal
  std::string err;  // stderr
};

// Runs hitpr-server with `args` (plus a tiny random model, one thread, no metrics) until it
// exits or `seconds` pass (then it is killed and status is -1).
Exit RunServer(const std::string& dir, std::vector<std::string> args, int seconds = 60) {
  const std::string err_path = dir + "/stderr.txt";
  std::vector<std::string> all = {"hitpr-server"};
  for (auto [flag, value] : {std::pair<std::string, std::string>{"--model", "random"},
                             {"--model-config", "tiny"},
                             {"--threads", "1"},
                             {"--metrics-listen", ""}}) {
    if (std::find(args.begin(), args.end(), flag) == args.end()) {
      all.push_back(flag);
      all.push_back(value);
    }
  }
  all.insert(all.end(), args.begin(), args.end());
  pid_t pid = fork();
  if (pid == 0) {
    freopen("/dev/null", "w", stdout);
    freopen(err_path.c_str(), "w", stderr);
    std::vector<char*> argv;
    for (auto& a : all) argv.push_back(a.data());
    argv.push_back(nullptr);
    execv(HITPR_SERVER_BINARY, argv.data());
    _exit(127);
  }
  Exit e;
  int status = 0;
  for (int i = 0; i < seconds * 20; ++i) {
    if (waitpid(pid, &status, WNOHANG) == pid) {
      e.status = WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
      break;
    }
    usleep(50'000);
  }
  if (e.status == -1) {
    kill(pid, SIGKILL);
    waitpid(pid, &status, 0);
  }
  e.err = ReadFileToString(err_path).value_or("");
  return e;
}

TEST(StartupTest, BadConfigurationsExitWithStatus2AndOneLine) {
  const std::string dir = hitpr::testing::TempDir("startup_bad");
  auto write = [&](const std::string& name, const std::string& text) {
    const std::string path = dir + "/" + name;
    EXPECT_TRUE(WriteStringToFile(path, text).ok());
    return path;
  };
  const std::string unknown_scope =
      write("scope.txt", "# fleet\nops superuser aaaaaaaaaaaaaaaa1\n");
  const std::string missing_field = write("field.txt", "ops admin\n");
  const std::string short_token = write("short.txt", "ops admin abc\n");
  const std::string empty = write("empty.txt", "# nothing here\n\n");
  const std::string twice =
      write("twice.txt", "a read aaaaaaaaaaaaaaaa1\nb admin aaaaaaaaaaaaaaaa1\n");
  struct Case {
    std::vector<std::string> args;
    std::string message;
  };
  const std::string data = "--data-dir=" + dir + "/data";
  std::vector<Case> cases = {
      {{"--tokens-file", unknown_scope},
       unknown_scope + ":2: scope 'superuser'; expected read, write or admin"},
      {{"--tokens-file", missing_field},
       missing_field + ":1: expected 'NAME SCOPE TOKEN', got 2 fields"},
      {{"--tokens-file", dir + "/missing.txt"},
       "tokens_file " + dir + "/missing.txt: " + dir + "/missing.txt: no such file"},
      {{"--tokens-file", short_token},
       short_token + ":1 ('ops'): token has 3 characters; at least 16 expected"},
      {{"--tokens-file", empty}, empty + ": no token in it"},
      {{"--tokens-file", twice}, twice + ":2 ('b'): the same token as 'a'"},
      {{"--tokens", "ops admin"},
       "tokens (HITPR_TOKENS):1: expected 'NAME SCOPE TOKEN', got 2 fields"},
      {{"--tls-cert", dir + "/none.crt", "--tls-key", dir + "/none.key"},
       "tls_cert " + dir + "/none.crt: "},
      {{"--tls-cert", unknown_scope, "--tls-key", unknown_scope}, "no PEM certificate in it"},
      {{"--tls-cert", unknown_scope},
       "tls_cert and tls_key: both are needed for TLS (got no tls_key)"},
      {{"--model", dir + "/no-such.pt"}, "model " + dir + "/no-such.pt: no such file"},
      {{"--metrics-listen", "nonsense"}, "metrics_listen 'nonsense': expected HOST:PORT"},
  };
  for (auto& c : cases) {
    c.args.push_back(data);
    c.args.push_back("--listen=127.0.0.1:0");
    Exit e = RunServer(dir, c.args);
    std::string joined;
    for (const auto& a : c.args) joined += a + " ";
    EXPECT_EQ(e.status, 2) << joined << "\n" << e.err;
    EXPECT_THAT(e.err, HasSubstr(c.message)) << joined;
    EXPECT_EQ(std::count(e.err.begin(), e.err.end(), '\n'), 1) << joined << ": not one line:\n"
                                                               << e.err;
  }
}

TEST(StartupTest, ASecondServerOnThePortOrTheDataDirectoryIsRefused) {
  const std::string dir = hitpr::testing::TempDir("startup_second");
  const int port = FreePort();
  const std::string target = "127.0.0.1:" + std::to_string(port);
  pid_t first = SpawnServer(dir + "/a", port);
  ASSERT_TRUE(WaitServing(target, 60));
  // Same port (port reuse is off, so the bind fails), another data directory.
  Exit port_taken = RunServer(dir, {"--listen", target, "--data-dir", dir + "/b"});
  EXPECT_EQ(port_taken.status, 2) << port_taken.err;
  EXPECT_THAT(port_taken.err, HasSubstr("listen " + target + ": cannot bind"));
  // Same data directory, another port: the lock names the holder.
  Exit dir_taken = RunServer(dir, {"--listen", "127.0.0.1:0", "--data-dir", dir + "/a"});
  EXPECT_EQ(dir_taken.status, 2) << dir_taken.err;
  EXPECT_THAT(dir_taken.err,
              HasSubstr("data_dir " + dir + "/a is in use by another hitpr-server (pid " +
                        std::to_string(first) + ","));
  // The first one still serves, alone.
  EXPECT_TRUE(WaitServing(target, 5));
  // kill -9 leaves no stale lock: a restart on the same directory serves.
  kill(first, SIGKILL);
  int status = 0;
  waitpid(first, &status, 0);
  pid_t again = SpawnServer(dir + "/a", port);
  EXPECT_TRUE(WaitServing(target, 60)) << "the restart after kill -9 was blocked";
  kill(again, SIGTERM);
  waitpid(again, &status, 0);
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0);
}

}  // namespace
}  // namespace hitpr::server
