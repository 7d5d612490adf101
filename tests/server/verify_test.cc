// Loop-closure verification in the query, at the core: stored geometry, the
// relative pose of the right candidate, and what is reported for places without geometry.

#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <sqlite3.h>

#include <cmath>
#include <map>

#include "absl/strings/str_format.h"
#include "pointcloud/geometry.h"
#include "pointcloud/levelling.h"
#include "pointcloud/packed.h"
#include "pointcloud/registration.h"
#include "pointcloud/synthetic.h"
#include "server/core.h"
#include "server/place_cache.h"
#include "server/store.h"
#include "server/verification.h"
#include "tests/server/test_util.h"
#include "tests/test_support.h"

namespace hitpr::server {
namespace {

constexpr double kPi = 3.14159265358979323846;

struct Planar {
  double x, y, yaw;
};

class VerifyTest : public ::testing::Test {
 protected:
  VerifyTest() : scene_(pointcloud::MakeStreetScene({})) {}

  PointCloud Scan(const Planar& p, uint64_t seed) const {
    pointcloud::LidarOptions lidar;
    lidar.seed = seed;
    return pointcloud::ScanScene(scene_, static_cast<float>(p.x), static_cast<float>(p.y),
                                 static_cast<float>(p.yaw), lidar);
  }

  static MapCore::Deadline Later() { return testing::Later(); }
  std::unique_ptr<MapCore> Open(const std::string& dir) { return testing::OpenTinyCore(dir); }

  // Places every 12 m along the loop's first side, heading along the road.
  std::vector<uint64_t> AddDrive(MapCore& core, const std::string& map) {
    std::vector<PlaceInput> group;
    for (int i = 0; i < 8; ++i) {
      PlaceInput p;
      places_.push_back({20.0 + 12 * i, 0, 0});
      p.cloud = CloudInput{Scan(places_.back(), 100 + i), true};
      p.timestamp = i;
      group.push_back(std::move(p));
    }
    return testing::AddAll(core, map, std::move(group));
  }

  pointcloud::SyntheticScene scene_;
  std::vector<Planar> places_;
};

// The query sensor's pose in the place's frame, both planar.
Planar Relative(const Planar& place, const Planar& query) {
  const double dx = query.x - place.x, dy = query.y - place.y;
  const double c = std::cos(place.yaw), s = std::sin(place.yaw);
  return {c * dx + s * dy, -s * dx + c * dy, std::remainder(query.yaw - place.yaw, 2 * kPi)};
}

double Yaw(const PoseData& p) {
  const auto& q = p.orientation;
  return std::atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] * q[2] + q[3] * q[3]));
}

TEST_F(VerifyTest, TheRightPlaceIsVerifiedFirstWithItsRelativePoseAtAnyHeading) {
  const std::string dir = hitpr::testing::TempDir("verify_core");
  auto core = Open(dir);
  ASSERT_TRUE(core->CreateMap("m", {}).ok());
  const std::vector<uint64_t> ids = AddDrive(*core, "m");
  // Driven the other way, 1.2 m beside place 4.
  const Planar query{places_[4].x + 1.0, 1.2, kPi - 0.15};
  VerifyRequest verify;
  verify.enabled = true;
  verify.k = 8;
  auto m = core->Query("m", CloudInput{Scan(query, 7), true}, 3, {}, Later(), verify);
  ASSERT_TRUE(m.ok()) << m.status();
  ASSERT_EQ(m->size(), 3u);  // k, after verification looked at all 8
  EXPECT_EQ((*m)[0].place.id, ids[4]);
  EXPECT_EQ((*m)[0].verification, Verification::kVerified);
  // Every verified match, first or not, carries a relative pose that agrees with the truth.
  for (const Match& match : *m) {
    if (match.verification != Verification::kVerified) continue;
    const std::size_t i = std::find(ids.begin(), ids.end(), match.place.id) - ids.begin();
    const Planar truth = Relative(places_[i], query);
    EXPECT_NEAR(match.relative_pose.position[0], truth.x, 0.3) << "place " << i;
    EXPECT_NEAR(match.relative_pose.position[1], truth.y, 0.3) << "place " << i;
    EXPECT_LT(std::abs(std::remainder(Yaw(match.relative_pose) - truth.yaw, 2 * kPi)),
              1.0 * kPi / 180);
    EXPECT_GE(match.fitness, MapSettings::kDefaultVerifyMinFitness);
    EXPECT_LE(match.rmse, MapSettings::kDefaultVerifyMaxRmse);
    EXPECT_GE(match.overlap, MapSettings::kDefaultVerifyMinOverlap);
    EXPECT_EQ(match.verification_reason, "");
  }
  // Without verify nothing is registered, and the order is the descriptor's.
  auto plain = core->Query("m", CloudInput{Scan(query, 7), true}, 8, {}, Later());
  ASSERT_TRUE(plain.ok());
  for (std::size_t i = 0; i < plain->size(); ++i) {
    EXPECT_EQ((*plain)[i].verification, Verification::kNotRequested);
    EXPECT_EQ((*plain)[i].fitness, 0);
    if (i) {
      EXPECT_GE((*plain)[i - 1].score, (*plain)[i].score);
    }
  }
  // A place far from the query is registered and rejected, never verified.
  verify.k = 50;
  auto far = core->Query("m", CloudInput{Scan({120, 100, 0.3}, 9), true}, 8, {}, Later(), verify);
  ASSERT_TRUE(far.ok());
  for (const Match& match : *far) {
    EXPECT_EQ(match.verification, Verification::kRejected);
    EXPECT_NE(match.verification_reason, "");  // which bound it missed, with the values
  }
  // A query too sparse to verify says so, on every candidate it cannot check.
  PointCloud sparse;
  const PointCloud full = Scan(query, 7);
  for (std::size_t i = 0; i < full.size() && sparse.size() < 40; i += full.size() / 40)
    sparse.AddFrom(full, i);
  auto thin = core->Query("m", CloudInput{sparse, true}, 2, {}, Later(), verify);
  if (thin.ok()) {  // the pipeline may refuse so few points outright: that is an answer too
    for (const Match& match : *thin) {
      EXPECT_EQ(match.verification, Verification::kNotVerifiable);
      EXPECT_THAT(match.verification_reason, ::testing::HasSubstr("geometry points; at least"));
    }
  } else {
    EXPECT_EQ(thin.status().code(), absl::StatusCode::kInvalidArgument);
  }
  // The geometry is durable: after a restart the same query verifies the same place.
  core.reset();
  core = Open(dir);
  verify.k = 8;
  auto again = core->Query("m", CloudInput{Scan(query, 7), true}, 1, {}, Later(), verify);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ((*again)[0].place.id, ids[4]);
  EXPECT_EQ((*again)[0].verification, Verification::kVerified);
  auto place = core->GetPlace("m", ids[4], false, true);
  ASSERT_TRUE(place.ok());
  EXPECT_EQ(place->geometry.substr(0, 4), "HPG3");  // kept packed
  auto g = pointcloud::UnpackGeometry(place->geometry, "place");
  ASSERT_TRUE(g.ok()) << g.status();
  EXPECT_GT(g->size(), 500u);
  EXPECT_LT(place->geometry.size(), 12 + 6 * g->size());  // smaller than the plain layout
}

// A handheld or legged sensor: every scan tilted (roll and pitch up to 18 degrees). On a map
// made for 6 degrees of freedom each scan is levelled by its ground plane, the right place is
// verified, and the relative pose carries the roll and pitch between the two sensors; a
// 4-degree map can never report them.
TEST_F(VerifyTest, TiltedScansAreVerifiedInSixDegreesOnALevelledMap) {
  using pointcloud::Conjugate;
  using pointcloud::FromRollPitchYaw;
  using pointcloud::Multiply;
  using pointcloud::Quaternion;
  const double deg = kPi / 180;
  auto tilt_of = [&](int i) {
    return FromRollPitchYaw((i % 3 - 1) * 15 * deg, (i % 4 - 1.5) * 10 * deg, 0);
  };
  auto tilted = [&](const Planar& at, const Quaternion& tilt, uint64_t seed) {
    return pointcloud::Rotated(Scan(at, seed), Conjugate(tilt));
  };
  auto place_at = [](int i) { return Planar{20.0 + 12 * i, 0, 0}; };
  const std::string dir = hitpr::testing::TempDir("verify_6dof");
  auto core = Open(dir);
  MapSettings six, four;
  six.verify_dof = 6;
  ASSERT_TRUE(core->CreateMap("six", six).ok());
  ASSERT_TRUE(core->CreateMap("four", four).ok());
  std::map<std::string, std::vector<uint64_t>> ids;
  for (const std::string map : {"six", "four"}) {
    std::vector<PlaceInput> group;
    for (int i = 0; i < 8; ++i) {
      PlaceInput p;
      p.cloud = CloudInput{tilted(place_at(i), tilt_of(i), 100 + i), true};
      group.push_back(std::move(p));
    }
    auto added = core->AddPlaces(map, std::move(group), Later());
    ASSERT_TRUE(added.ok()) << added.status();
    for (const auto& r : *added) {
      ASSERT_TRUE(r.status.ok()) << r.status;
      ids[map].push_back(r.id);
    }
  }
  auto angle = [](const Quaternion& a, const Quaternion& b) {
    const double d = std::fabs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]);
    return 2 * std::acos(std::min(1.0, d));
  };
  // How far a rotation tips the vertical: no turn about z alone comes closer to it than this.
  auto tilt = [](const Quaternion& q) {
    return std::acos(std::min(1.0, pointcloud::RotateVector(q, {0, 0, 1})[2]));
  };
  // 1 m beside place 4, driven the same way and the other way, the sensor rolled 12 and
  // pitched -18 degrees.
  const Quaternion query_tilt = FromRollPitchYaw(12 * deg, -18 * deg, 0);
  const std::vector<Planar> queries = {{20.0 + 12 * 4 + 1.0, 1.0, 0.1},
                                       {20.0 + 12 * 4 + 1.0, 1.0, 2.9}};
  // The truth: W_place^-1 W_query, with W = (Rz(yaw) tilt, (x, y, sensor height)).
  struct Truth {
    Quaternion rotation;
    std::array<double, 3> translation;
  };
  auto truth_of = [&](int i, const Planar& q) {
    const Quaternion place_world = Multiply(pointcloud::YawRotation(place_at(i).yaw), tilt_of(i));
    const Quaternion query_world = Multiply(pointcloud::YawRotation(q.yaw), query_tilt);
    return Truth{Multiply(Conjugate(place_world), query_world),
                 pointcloud::RotateVector(Conjugate(place_world),
                                          {q.x - place_at(i).x, q.y - place_at(i).y, 0.0})};
  };
  VerifyRequest verify;
  verify.enabled = true;
  verify.k = 8;
  auto check = [&](MapCore& c) {
    for (const Planar& q : queries) {
      auto m = c.Query("six", CloudInput{tilted(q, query_tilt, 7), true}, 8, {}, Later(), verify);
      ASSERT_TRUE(m.ok()) << m.status();
      EXPECT_EQ((*m)[0].place.id, ids["six"][4]) << "heading " << q.yaw;
      EXPECT_EQ((*m)[0].verification, Verification::kVerified) << (*m)[0].verification_reason;
      // Every verified match carries its place's true relative pose in 6 degrees of freedom.
      for (const Match& x : *m) {
        if (x.verification != Verification::kVerified) continue;
        const int i =
            std::find(ids["six"].begin(), ids["six"].end(), x.place.id) - ids["six"].begin();
        const Truth t = truth_of(i, q);
        ASSERT_GT(tilt(t.rotation), 5 * deg);  // roll and pitch between them must be reported
        EXPECT_LT(angle(x.relative_pose.orientation, t.rotation), 1.0 * deg) << "place " << i;
        for (int k = 0; k < 3; ++k)
          EXPECT_NEAR(x.relative_pose.position[k], t.translation[k], 0.2) << "place " << i;
      }
    }
  };
  check(*core);
  auto place = core->GetPlace("six", ids["six"][4], false, true);
  ASSERT_TRUE(place.ok());
  pointcloud::Quaternion stored_levelling;
  ASSERT_TRUE(pointcloud::UnpackGeometry(place->geometry, "six", &stored_levelling).ok());
  EXPECT_NE(stored_levelling, pointcloud::kIdentityRotation);  // kept with its levelling rotation
  // The 4-degree map registers the tilted scans as they are: whatever it verifies, its pose
  // has no roll or pitch, so it is never the truth.
  for (const Planar& q : queries) {
    auto flat =
        core->Query("four", CloudInput{tilted(q, query_tilt, 7), true}, 8, {}, Later(), verify);
    ASSERT_TRUE(flat.ok()) << flat.status();
    for (const Match& x : *flat) {
      if (x.verification != Verification::kVerified) continue;
      const int i =
          std::find(ids["four"].begin(), ids["four"].end(), x.place.id) - ids["four"].begin();
      EXPECT_LT(tilt(x.relative_pose.orientation), 1e-6);
      EXPECT_GT(angle(x.relative_pose.orientation, truth_of(i, q).rotation), 5 * deg);
    }
  }
  // The setting and the rotations are durable.
  core.reset();
  core = Open(dir);
  for (const MapInfo& e : core->ListMaps())
    EXPECT_EQ(e.record.settings.verify_dof, e.record.name == "six" ? 6 : 4) << e.record.name;
  check(*core);
}

TEST_F(VerifyTest, PlacesWithoutGeometryAreNotVerifiableNeverRejected) {
  const std::string dir = hitpr::testing::TempDir("verify_nogeo");
  auto core = Open(dir);
  MapSettings off;
  off.store_geometry = false;
  ASSERT_TRUE(core->CreateMap("off", off).ok());
  AddDrive(*core, "off");
  VerifyRequest verify;
  verify.enabled = true;
  verify.k = 2;
  const Planar query{places_[2].x, 0.5, 0.1};
  auto m = core->Query("off", CloudInput{Scan(query, 7), true}, 4, {}, Later(), verify);
  ASSERT_TRUE(m.ok()) << m.status();
  ASSERT_EQ(m->size(), 4u);
  EXPECT_EQ((*m)[0].verification, Verification::kNotVerifiable);
  EXPECT_EQ((*m)[1].verification, Verification::kNotVerifiable);
  EXPECT_EQ((*m)[0].verification_reason, "the place has no stored geometry");
  EXPECT_EQ((*m)[2].verification, Verification::kNotChecked);  // beyond verify_k
  // Model input without a metric scale has no geometry either (a PointNetVLAD submap).
  ASSERT_TRUE(core->CreateMap("on", {}).ok());
  std::vector<PlaceInput> group(1);
  group[0].cloud = CloudInput{testing::ModelInput(3), false};
  ASSERT_TRUE(core->AddPlaces("on", std::move(group), Later()).ok());
  auto q = core->Query("on", CloudInput{Scan(query, 7), true}, 1, {}, Later(), verify);
  ASSERT_TRUE(q.ok());
  EXPECT_EQ((*q)[0].verification, Verification::kNotVerifiable);
  // verify_k is bounded.
  verify.k = 51;
  EXPECT_EQ(
      core->Query("on", CloudInput{Scan(query, 7), true}, 1, {}, Later(), verify).status().code(),
      absl::StatusCode::kInvalidArgument);
}

// verify_k 0 takes the map's default: 10, or its sensor profile's (a narrow-view Livox: 50).
TEST_F(VerifyTest, ADefaultVerifyKComesFromTheSensorProfile) {
  auto core = Open(hitpr::testing::TempDir("verify_default_k"));
  MapSettings plain, wedge;
  plain.store_geometry = wedge.store_geometry = false;  // every checked one: not verifiable
  wedge.sensor = "livox-hap";
  ASSERT_TRUE(core->CreateMap("plain", plain).ok());
  ASSERT_TRUE(core->CreateMap("wedge", wedge).ok());
  for (const std::string map : {"plain", "wedge"}) {
    std::vector<PlaceInput> group;
    for (int i = 0; i < 14; ++i) {
      PlaceInput p;
      p.cloud = CloudInput{Scan({10.0 + 10 * i, 0, 0}, 200 + i), true};
      group.push_back(std::move(p));
    }
    ASSERT_TRUE(core->AddPlaces(map, std::move(group), Later()).ok());
  }
  VerifyRequest verify;
  verify.enabled = true;
  verify.k = 0;
  for (const auto& [map, checked] : {std::pair{"plain", 10}, {"wedge", 14}}) {
    auto m = core->Query(map, CloudInput{Scan({40, 0.5, 0.1}, 7), true}, 14, {}, Later(), verify);
    ASSERT_TRUE(m.ok()) << m.status();
    ASSERT_EQ(m->size(), 14u);
    const auto not_checked = std::count_if(m->begin(), m->end(), [](const Match& x) {
      return x.verification == Verification::kNotChecked;
    });
    EXPECT_EQ(not_checked, 14 - checked) << map;
  }
}

TEST_F(VerifyTest, AStoreFromBeforeGeometryIsMigratedAndItsPlacesAreNotVerifiable) {
  const std::string dir = hitpr::testing::TempDir("verify_migrate");
  {
    auto core = Open(dir);
    ASSERT_TRUE(core->CreateMap("m", {}).ok());
    AddDrive(*core, "m");
  }
  {  // Make it a store from before geometry: schema 1 without the geometry column, settings
     // without the new keys.
    sqlite3* db = nullptr;
    ASSERT_EQ(sqlite3_open((dir + "/hitpr.db").c_str(), &db), SQLITE_OK);
    char* err = nullptr;
    ASSERT_EQ(
        sqlite3_exec(
            db,
            "DROP TABLE sources; DROP TABLE staged; DROP TABLE jobs;"
            "CREATE TABLE old(id INTEGER PRIMARY KEY AUTOINCREMENT, map TEXT NOT NULL, "
            "session TEXT NOT NULL, timestamp REAL NOT NULL, has_pose INTEGER NOT NULL, px REAL, "
            "py REAL, pz REAL, qw REAL, qx REAL, qy REAL, qz REAL, attributes BLOB NOT NULL, "
            "model_version TEXT NOT NULL, idem_key TEXT, content_hash INTEGER NOT NULL, "
            "descriptor BLOB NOT NULL);"
            "INSERT INTO old SELECT id, map, session, timestamp, has_pose, px, py, pz, qw, qx, qy, "
            "qz, attributes, model_version, idem_key, content_hash, descriptor FROM places;"
            "DROP TABLE places; ALTER TABLE old RENAME TO places; DROP TABLE meta;"
            "UPDATE maps SET settings = "
            "'pipeline=pnv;index_type=auto;hnsw_m=32;ivf_nlist=0;ivf_nprobe=16;pca_dim=0'",
            nullptr, nullptr, &err),
        SQLITE_OK)
        << (err ? err : "");
    sqlite3_close(db);
  }
  auto core = Open(dir);
  auto maps = core->ListMaps();
  ASSERT_EQ(maps.size(), 1u);
  EXPECT_EQ(maps[0].num_places, 8u);
  EXPECT_TRUE(maps[0].record.settings.store_geometry);  // the default for old maps
  VerifyRequest verify;
  verify.enabled = true;
  const Planar query{places_[3].x, 0.5, 0.1};
  auto m = core->Query("m", CloudInput{Scan(query, 7), true}, 3, {}, Later(), verify);
  ASSERT_TRUE(m.ok()) << m.status();
  for (const Match& match : *m) EXPECT_EQ(match.verification, Verification::kNotVerifiable);
  // New places in the migrated map get geometry.
  std::vector<PlaceInput> group(1);
  group[0].cloud = CloudInput{Scan(query, 8), true};
  auto added = core->AddPlaces("m", std::move(group), Later());
  ASSERT_TRUE(added.ok()) << added.status();
  auto again = core->Query("m", CloudInput{Scan(query, 7), true}, 1, {}, Later(), verify);
  ASSERT_TRUE(again.ok());
  EXPECT_EQ((*again)[0].place.id, (*added)[0].id);
  EXPECT_EQ((*again)[0].verification, Verification::kVerified);
}

}  // namespace
}  // namespace hitpr::server

namespace hitpr::server {
namespace {

// Candidates prepared by one verified query are reused by the next (the same answers, from the
// cache), and never across a replaced map: after RebuildMap every candidate is prepared anew.
TEST_F(VerifyTest, PreparedCandidatesAreReusedAndNeverOutliveTheirMap) {
  const std::string dir = hitpr::testing::TempDir("verify_cache");
  auto core = Open(dir);
  ASSERT_TRUE(core->CreateMap("m", {}).ok());
  AddDrive(*core, "m");
  const Planar query{places_[2].x - 0.8, -0.9, 0.2};
  VerifyRequest verify;
  verify.enabled = true;
  verify.k = 8;
  auto first = core->Query("m", CloudInput{Scan(query, 7), true}, 8, {}, Later(), verify);
  ASSERT_TRUE(first.ok()) << first.status();
  const PlaceCache::Stats a = core->Stats().verify_cache;
  EXPECT_EQ(a.hits, 0u);
  EXPECT_EQ(a.misses, 8u);
  EXPECT_EQ(a.entries, 8u);
  EXPECT_GT(a.bytes, 8u * 10'000);
  auto second = core->Query("m", CloudInput{Scan(query, 7), true}, 8, {}, Later(), verify);
  ASSERT_TRUE(second.ok());
  const PlaceCache::Stats b = core->Stats().verify_cache;
  EXPECT_EQ(b.hits, 8u);
  EXPECT_EQ(b.misses, 8u);
  ASSERT_EQ(second->size(), first->size());
  for (std::size_t i = 0; i < first->size(); ++i) {
    EXPECT_EQ((*second)[i].place.id, (*first)[i].place.id);
    EXPECT_EQ((*second)[i].verification, (*first)[i].verification);
    EXPECT_EQ((*second)[i].fitness, (*first)[i].fitness);
    EXPECT_EQ((*second)[i].relative_pose.position, (*first)[i].relative_pose.position);
  }
  ASSERT_TRUE(core->RebuildMap("m", false).ok());
  ASSERT_TRUE(core->Query("m", CloudInput{Scan(query, 7), true}, 8, {}, Later(), verify).ok());
  const PlaceCache::Stats c = core->Stats().verify_cache;
  EXPECT_EQ(c.hits, 8u);
  EXPECT_EQ(c.misses, 16u);
}

// The decision's rule, bound by bound, with the values in the reason.
TEST(VerificationTest, TheDecisionNamesEveryBoundItMisses) {
  MapSettings s;  // the defaults
  pointcloud::RegistrationResult r;
  r.fitness = 0.9;
  r.rmse = 0.2;
  r.ambiguity = 0.6;
  r.overlap = 0.8;
  r.overlap_points = 400;  // a partial view: 400 of 600 sampled < 80 %
  r.place_points = 3000;   // sampled: 600; 20 % of them: 120
  EXPECT_EQ(RejectionReason(r, s), "");
  r.overlap = 0.64;  // below ambiguity + 0.05, on a partial view
  EXPECT_EQ(RejectionReason(r, s),
            "a partial view (400 of 600 place points where it looked): overlap 0.64 < ambiguity "
            "0.60 + 0.05 (another position fits the query about as well as this pose explains "
            "the place)");
  r.overlap_points = 500;  // 83 %: a full view, where overlap need only reach ambiguity - 0.1
  EXPECT_EQ(RejectionReason(r, s), "");
  r.ambiguity = 0.76;
  EXPECT_EQ(RejectionReason(r, s),
            "overlap 0.64 < ambiguity 0.76 - 0.10 (another position fits the query better than "
            "this pose explains the place)");
  s.verify_max_ambiguity = MapSettings::kAmbiguityOff;  // those comparisons go with the check
  EXPECT_EQ(RejectionReason(r, s), "");
  r.overlap_points = 400;
  EXPECT_EQ(RejectionReason(r, s), "");
  s = MapSettings{};
  r.ambiguity = 0.6;
  r.overlap = 0.8;
  r.overlap_points = 140;  // explains 112 of 600 sampled: a narrow view
  EXPECT_EQ(RejectionReason(r, s),
            "the query corroborates 112 of the place's 600 sampled points; at least 120 are "
            "needed (too narrow or too sparse a view to close a loop)");
  r.place_points = 200;  // a small place: 20 % of its 200 points is 40
  EXPECT_EQ(RejectionReason(r, s), "");
  r.fitness = 0.5;
  r.overlap = 0.3;
  EXPECT_EQ(RejectionReason(r, s),
            "fitness 0.50 < 0.80; overlap 0.30 < 0.50 (of 140 place points where the query "
            "looked)");
  r.overlap = 0.25;  // 35 of the small place's 200: below its 40 as well
  EXPECT_EQ(RejectionReason(r, s),
            "fitness 0.50 < 0.80; overlap 0.25 < 0.50 (of 140 place points where the query "
            "looked); the query corroborates 35 of the place's 200 sampled points; at least 40 "
            "are needed (too narrow or too sparse a view to close a loop)");
}

// A fit of 580 of a place's 600 sampled points (a full view by the points) that passes every
// bound but the narrow-view ones (fitness 0.88, ambiguity 0.75).
pointcloud::RegistrationResult NarrowViewFit(int place_points) {
  pointcloud::RegistrationResult r;
  r.fitness = 0.88;
  r.rmse = 0.2;
  r.ambiguity = 0.75;
  r.overlap = 0.95;
  r.overlap_points = 580;
  r.place_points = place_points;
  return r;
}

// A narrow view (the query's own field of view) of a narrow place must fit better and be less
// ambiguous: a map made with a narrow sensor holds narrow places, which such a query looks at
// whole.
TEST(VerificationTest, ANarrowViewMustFitWellAndBeUnambiguous) {
  MapSettings s;
  pointcloud::RegistrationResult r = NarrowViewFit(900);  // the whole narrow place
  ASSERT_EQ(r.view_share, 1);                             // unmeasured: a whole view
  ASSERT_EQ(r.place_view_share, 1);
  EXPECT_EQ(RejectionReason(r, s), "");
  r.place_view_share = 0.79;  // a narrow place: whatever the query's share below 0.8
  EXPECT_EQ(RejectionReason(r, s), "");
  r.view_share = 0.8;  // 80 % of the azimuth is not narrow; a 270-degree view (0.75) is
  EXPECT_EQ(RejectionReason(r, s), "");
  r.view_share = 0.79;
  EXPECT_NE(RejectionReason(r, s), "");
  r.view_share = 14.0 / 72;  // a 70-degree view
  const std::string narrow_place =
      "a narrow view of a narrow place (it looked into 19% of the azimuth and at 580 of the "
      "place's 600 sampled points): ambiguity 0.75 > 0.65 (a narrow view of a street fits many "
      "streets)";
  EXPECT_EQ(
      RejectionReason(r, s),
      "a narrow view (it looked into 19% of the azimuth): fitness 0.88 < 0.90; " + narrow_place);
  r.fitness = 0.90;
  EXPECT_EQ(RejectionReason(r, s), narrow_place);
  r.ambiguity = 0.65;
  EXPECT_EQ(RejectionReason(r, s), "");
  // A narrow view of a whole place (a partial view) keeps the partial-view rules' ambiguity;
  // the fitness bound still holds.
  r.ambiguity = 0.75;
  r.overlap_points = 150;  // of 600 sampled; explains 142, above 20 % of them
  EXPECT_EQ(RejectionReason(r, s), "");
  r.fitness = 0.89;
  EXPECT_EQ(RejectionReason(r, s),
            "a narrow view (it looked into 19% of the azimuth): fitness 0.89 < 0.90");
  // With the ambiguity check off only the fitness bound is left; a bound the map's own
  // threshold already misses is named once, by it.
  r.overlap_points = 580;
  r.fitness = 0.90;
  r.ambiguity = 0.95;
  s.verify_max_ambiguity = MapSettings::kAmbiguityOff;
  EXPECT_EQ(RejectionReason(r, s), "");
  r.fitness = 0.85;
  EXPECT_EQ(RejectionReason(r, s),
            "a narrow view (it looked into 19% of the azimuth): fitness 0.85 < 0.90");
  s = MapSettings{};
  r.fitness = 0.7;
  EXPECT_EQ(RejectionReason(r, s), "fitness 0.70 < 0.80; ambiguity 0.95 > 0.92");
}

// Of a whole place, a narrow view is a partial view: the narrow-view bounds judge it only
// below kNarrowViewOfWholePlaceShare (a 270-degree view of a whole scan does not need them;
// a 70-degree one does).
TEST(VerificationTest, AWideViewOfAWholePlaceIsJudgedAsAPartialView) {
  MapSettings s;
  pointcloud::RegistrationResult r = NarrowViewFit(4000);
  r.place_view_share = 0.8;  // a whole place: its share at least kNarrowViewShare
  r.view_share = 0.79;
  EXPECT_EQ(RejectionReason(r, s), "");
  r.view_share = 0.6;
  EXPECT_EQ(RejectionReason(r, s), "");
  r.view_share = 0.59;
  r.overlap_points = 400;  // such a view looks at part of a whole place
  EXPECT_EQ(RejectionReason(r, s),
            "a narrow view (it looked into 59% of the azimuth): fitness 0.88 < 0.90");
  r.fitness = 0.90;
  EXPECT_EQ(RejectionReason(r, s), "");
  r.fitness = 0.88;
  r.overlap_points = 580;
  r.view_share = 0.79;
  r.place_view_share = 0.79;  // the same view of a narrow place
  EXPECT_EQ(RejectionReason(r, s),
            "a narrow view (it looked into 79% of the azimuth): fitness 0.88 < 0.90; a narrow "
            "view of a narrow place (it looked into 79% of the azimuth and at 580 of the "
            "place's 600 sampled points): ambiguity 0.75 > 0.65 (a narrow view of a street fits "
            "many streets)");
}

// A narrow view of a whole place sees only its sector of it: it must corroborate 12 % of the
// place's sampled points, not 20 %; a wider view, or any view of a narrow place, keeps 20 %.
TEST(VerificationTest, ANarrowViewOfAWholePlaceNeedsLessOfThePlaceCorroborated) {
  MapSettings s;
  pointcloud::RegistrationResult r;
  r.fitness = 0.92;  // above the narrow-view fitness bound
  r.rmse = 0.2;
  r.ambiguity = 0.5;
  r.overlap = 0.8;
  r.overlap_points = 90;  // explains 72 of 600 sampled: 12 % of them
  r.place_points = 3000;
  r.view_share = 14.0 / 72;  // a 70-degree view
  r.place_view_share = 1;    // of a whole place
  EXPECT_EQ(RejectionReason(r, s), "");
  const auto too_little = [](int explained, int sampled, int needed) {
    return absl::StrFormat(
        "a narrow view of a whole place (it looked into 19%% of the azimuth): the query "
        "corroborates %d of the place's %d sampled points; at least %d are needed (12%%: too "
        "little of the place to close a loop)",
        explained, sampled, needed);
  };
  r.overlap_points = 89;  // explains 71
  EXPECT_EQ(RejectionReason(r, s), too_little(71, 600, 72));
  r.overlap_points = 90;
  const std::string twenty_percent =
      "the query corroborates 72 of the place's 600 sampled points; at least 120 are needed "
      "(too narrow or too sparse a view to close a loop)";
  r.view_share = 0.6;  // not narrow of a whole place: the partial-view rules judge it
  EXPECT_EQ(RejectionReason(r, s), twenty_percent);
  r.view_share = 14.0 / 72;
  r.place_view_share = 0.79;  // a narrow place: a map made with the same narrow sensor
  EXPECT_EQ(RejectionReason(r, s), twenty_percent);
  r.place_view_share = 1;
  r.place_points = 300;   // a small place: 12 % of its 300 points is 36
  r.overlap_points = 45;  // explains 36
  EXPECT_EQ(RejectionReason(r, s), "");
  r.overlap_points = 44;  // explains 35
  EXPECT_EQ(RejectionReason(r, s), too_little(35, 300, 36));
}

// Across one query's candidates: a lesser fit is not verified where a better fit is ambiguous.
TEST(VerificationTest, ALesserFitIsNotVerifiedWhereABetterFitIsAmbiguous) {
  MapSettings s;
  auto result = [](double fitness, double ambiguity, double rmse) {
    pointcloud::RegistrationResult r;
    r.fitness = fitness;
    r.rmse = rmse;
    r.ambiguity = ambiguity;
    r.overlap = 0.95;
    r.overlap_points = 560;  // full views
    r.place_points = 4000;
    return r;
  };
  const auto lesser = result(0.86, 0.80, 0.2);  // verified on its own
  auto better = result(0.95, 0.95, 0.2);        // fits better, too ambiguous
  const auto close = result(0.92, 0.60, 0.2);   // within 0.05 of the ambiguous fit
  ASSERT_EQ(RejectionReason(lesser, s), "");
  ASSERT_EQ(RejectionReason(close, s), "");
  auto reasons = DecideCandidates({&lesser, nullptr, &better, &close}, s);
  ASSERT_EQ(reasons.size(), 4u);
  EXPECT_EQ(reasons[0],
            "the candidate ranked 3 fits the query better (fitness 0.95 against 0.86) but is "
            "ambiguous (0.95 > 0.92): the query lies where many positions fit");
  EXPECT_EQ(reasons[1], "");  // not registered: nothing decided
  EXPECT_EQ(reasons[2], RejectionReason(better, s));
  EXPECT_EQ(reasons[3], "");  // no better fit by more than 0.05
  // An ambiguous fit whose rmse is out of bounds is no fit; with the check off, nothing is
  // ambiguous.
  better.rmse = 0.4;
  EXPECT_EQ(DecideCandidates({&lesser, &better}, s)[0], "");
  better.rmse = 0.2;
  s.verify_max_ambiguity = MapSettings::kAmbiguityOff;
  EXPECT_EQ(DecideCandidates({&lesser, &better}, s)[0], "");
  EXPECT_TRUE(DecideCandidates({}, s).empty());
}

// A partial view that passes on its own is not verified when the candidates that fit it about
// as well explain their places no better, on average, than other positions fit the query.
TEST(VerificationTest, APartialViewThatFitsSeveralPlacesAboutAsWellIsNotVerified) {
  MapSettings s;
  auto wedge = [](double fitness, double ambiguity, double overlap) {
    pointcloud::RegistrationResult r;
    r.fitness = fitness;
    r.rmse = 0.25;
    r.ambiguity = ambiguity;
    r.overlap = overlap;
    r.overlap_points = 180;  // of 600 sampled: a 70-degree view
    r.place_points = 4000;
    return r;
  };
  const auto passes = wedge(0.92, 0.72, 0.84);  // overlap - ambiguity 0.12
  ASSERT_EQ(RejectionReason(passes, s), "");
  const auto peer1 = wedge(0.93, 0.84, 0.78), peer2 = wedge(0.90, 0.86, 0.74);  // -0.06, -0.12
  const auto weak = wedge(0.86, 0.40, 0.95);  // fits worse by more than 0.05: not a peer
  auto reasons = DecideCandidates({&peer1, &passes, &peer2, &weak}, s);
  EXPECT_EQ(reasons[1],
            "a partial view: the 3 candidates that fit it about as well (fitness within 0.05) "
            "have overlap - ambiguity -0.02 on average, < 0.05 (the view fits several places "
            "about as well)");
  EXPECT_EQ(reasons[3], "");  // its peers: all four, 0.55, -0.06, 0.12, -0.12, average 0.12
  // Alone, or beside peers that explain their places, it is verified.
  EXPECT_EQ(DecideCandidates({&passes, &weak}, s)[0], "");
  const auto good_peer = wedge(0.91, 0.60, 0.85);
  EXPECT_EQ(DecideCandidates({&passes, &good_peer, &peer1}, s)[0], "");
  // A full view is judged on its own.
  auto full = passes;
  full.overlap_points = 560;
  auto full_peer = peer1;
  full_peer.overlap_points = 560;
  EXPECT_EQ(DecideCandidates({&full, &full_peer}, s)[0], "");
  s.verify_max_ambiguity = MapSettings::kAmbiguityOff;
  EXPECT_EQ(DecideCandidates({&peer1, &passes, &peer2}, s)[1], "");
}

TEST(PlaceCacheTest, EvictsTheLeastRecentlyUsedBeyondItsBytes) {
  PointCloud cloud;
  for (int i = 0; i < 400; ++i) cloud.Add(0.1f * i, 0.05f * (i % 17), 0.01f * (i % 5));
  auto place = pointcloud::PreparedPlace::Prepare(cloud);
  ASSERT_TRUE(place.ok()) << place.status();
  const std::size_t one = place->bytes();
  PlaceCache cache(3 * one);
  for (uint64_t id = 1; id <= 3; ++id) cache.Put(7, id, {*place});
  ASSERT_TRUE(cache.Get(7, 1).has_value());  // 1 is now the most recent
  cache.Put(7, 4, {*place});                 // over capacity: 2, the least recent, goes
  EXPECT_FALSE(cache.Get(7, 2).has_value());
  EXPECT_TRUE(cache.Get(7, 1).has_value());
  EXPECT_TRUE(cache.Get(7, 3).has_value());
  EXPECT_TRUE(cache.Get(7, 4).has_value());
  EXPECT_FALSE(cache.Get(8, 1).has_value());  // another map generation
  const pointcloud::Quaternion tilted = pointcloud::FromRollPitchYaw(0.1, -0.2, 0);
  cache.Put(7, 5, {*place, tilted});  // a levelled place keeps its rotation
  ASSERT_TRUE(cache.Get(7, 5).has_value());
  EXPECT_EQ(cache.Get(7, 5)->levelling, tilted);
  EXPECT_EQ(cache.stats().entries, 3u);
  EXPECT_LE(cache.stats().bytes, 3 * one);
  PlaceCache off(0);
  off.Put(1, 1, {*place});
  EXPECT_FALSE(off.Get(1, 1).has_value());
}

}  // namespace
}  // namespace hitpr::server
