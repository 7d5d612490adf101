#pragma once

// Plain types shared by the server's core, store and index (no proto, no FAISS, no SQLite).

#include <array>
#include <cstdint>
#include <iosfwd>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/point_cloud.h"

namespace hitpr::server {

// How a map preprocesses raw clouds into model input (pointcloud::NamedPipeline). Names appear
// only at the edges (the wire, the configuration, the store's settings text).
enum class Pipeline { kPnv, kBev, kBevDisc };
inline constexpr Pipeline kPipelines[] = {Pipeline::kPnv, Pipeline::kBev, Pipeline::kBevDisc};
const char* PipelineName(Pipeline p);  // "pnv", "bev", "bev-disc"
// INVALID_ARGUMENT "<field> '<name>'; expected pnv, bev or bev-disc" for any other name.
absl::StatusOr<Pipeline> ParsePipeline(absl::string_view name, absl::string_view field);

// The map's search structure (server/index.h).
enum class IndexType { kAuto, kFlat, kHnsw, kIvf };
inline constexpr IndexType kIndexTypes[] = {IndexType::kAuto, IndexType::kFlat, IndexType::kHnsw,
                                            IndexType::kIvf};
const char* IndexTypeName(IndexType t);  // "auto", "flat", "hnsw", "ivf"
// INVALID_ARGUMENT "<field> '<name>'; expected auto, flat, hnsw or ivf" for any other name.
absl::StatusOr<IndexType> ParseIndexType(absl::string_view name, absl::string_view field);

std::ostream& operator<<(std::ostream& os, Pipeline p);   // its name
std::ostream& operator<<(std::ostream& os, IndexType t);  // its name

struct MapSettings {
  Pipeline pipeline = Pipeline::kPnv;
  // kAuto: flat, then IVF from 8,192 places.
  IndexType index_type = IndexType::kAuto;
  int hnsw_m = 32;
  int ivf_nlist = 0;  // 0: about 4 * sqrt(places), re-trained as the map grows
  int ivf_nprobe = 16;
  int pca_dim = 0;  // IVF only: PCA to this many dimensions first (0 = off)
  // Keep each place's metric geometry (pointcloud/geometry.h) for loop-closure verification.
  bool store_geometry = true;
  // Keep each place's model source (pointcloud/packed.h, HPM2: 2.9 KB of a KITTI scan through
  // bev-disc) so that the map can be re-embedded with another model (ReembedMap).
  bool store_source = true;
  // A verified match: fitness at least this, rmse (metres) at most this.
  double verify_min_fitness = kDefaultVerifyMinFitness;
  double verify_max_rmse = kDefaultVerifyMaxRmse;
  // ... and ambiguity (pointcloud::RegistrationResult::ambiguity) at most this.
  double verify_max_ambiguity = kDefaultVerifyMaxAmbiguity;
  // ... and overlap (pointcloud::RegistrationResult::overlap: the share of the place's points
  // where the query looked that the query explains) at least this.
  double verify_min_overlap = kDefaultVerifyMinOverlap;
  // A sensor profile's name (pointcloud/sensors.h); empty: none.
  std::string sensor;
  // 4: verification in x, y, z, yaw on the scans as sent; 6: each raw scan levelled by its
  // ground plane first (pointcloud/levelling.h), relative poses with roll and pitch.
  int verify_dof = 4;
  // Each place also keeps this many views of itself, as a forward-looking sensor facing each of
  // `place_views` evenly spaced headings would see it (server/place_views.h), searched beside
  // the places so that a narrow query (a Livox wedge) finds a map of whole scans. 0: none.
  int place_views = 0;
  // At most this many (a place's row then holds at most 16,384 floats of a 1,624-d model).
  static constexpr int kMaxPlaceViews = 8;

  // Above every claim more than 20 m away on kitti-bev 00, 02 and 06 under the full translation
  // search (the highest 0.785, on 02), with a margin (docs/verification.md, "Thresholds"). Maps
  // keep the bound they were made with (their settings hold it).
  static constexpr double kDefaultVerifyMinFitness = 0.80;
  static constexpr double kDefaultVerifyMaxRmse = 0.3;
  // Calibrated on kitti-bev 00 as well (docs/verification.md, "Thresholds").
  static constexpr double kDefaultVerifyMaxAmbiguity = 0.92;
  static constexpr double kAmbiguityOff = 10;  // verify_max_ambiguity at this: no ambiguity check
  // The share of the place's sampled points (pointcloud::RegistrationResult::kOverlapSample)
  // that the query must explain (server/verification.h; docs/verification.md, "The decision").
  // 0.15 was the least that left no verified claim more than 20 m away on 00 frames 0-2999 as
  // 40-degree views; counting every verified candidate (as the server answers), 02's 40- and
  // 70-degree views kept 20 such queries, and 0.2 is part of the rule that leaves none.
  static constexpr double kMinCorroboratedPlaceShare = 0.20;
  // ... and for a narrow view of a whole place (the query looked into less than
  // kNarrowViewOfWholePlaceShare of the azimuth, the place into at least kNarrowViewShare),
  // this share instead: such a view can see only its sector of the place (a 70-degree wedge
  // about a fifth of it), and the narrow-view bounds below judge it too, which they did not
  // when the 0.2 was chosen. On 00 frames 0-2999 and 02 as 40-, 70-, 120- and 180-degree
  // views of whole frames (every verified candidate counted), 0.10 left one verified place
  // more than 20 m away (00 at 40 degrees: 65 of 600 points, 203 m away), 0.11 none; 0.12
  // leaves a margin (docs/verification.md, "Narrow views").
  static constexpr double kMinCorroboratedNarrowViewShare = 0.12;
  // Chosen on kitti-bev 00 frames 0-2999 (docs/verification.md, "The decision"): every correct
  // claim of a full scan had an overlap of at least 0.88. A raw scan against a map of kitti-bev
  // frames explains less (0.80-0.87 for the HDL-64 itself, 0.68-0.82 at 16 beams), so 0.5.
  static constexpr double kDefaultVerifyMinOverlap = 0.5;
  // ... and overlap at least ambiguity plus this (chosen there as well: 0.03 was the least that
  // left no verified claim more than 20 m away on 40-, 70- and 120-degree views).
  static constexpr double kOverlapOverAmbiguity = 0.05;
  // On every view, overlap at least ambiguity minus this (unless the ambiguity check is off):
  // 02's 270-degree views, which look at more than kPartialViewShare of the place, kept 4
  // verified places more than 20 m away at overlap 0.76-0.79 and ambiguity 0.90-0.92. 0 and
  // 0.05 removed them too, at more cost; full scans' right claims sit at overlap 0.88-1.
  static constexpr double kOverlapUnderAmbiguity = 0.10;
  // ... for a partial view: one that looked at less than this share of the place's sampled
  // points (full KITTI scans look at 87-98 %, 120-degree views at about 40 %, 270-degree ones
  // at about 70-86 %). Chosen on 00 frames 0-2999: 0.75 was the least that left no claim more
  // than 20 m away on 120- to 270-degree views; 0.8 leaves a margin. Applied to every view, the
  // comparison cost 02's full scans 17 of their 198 right verifications; as a partial-view
  // rule, none.
  static constexpr double kPartialViewShare = 0.8;
  // A partial view's overlap over ambiguity is also taken on average over the candidates whose
  // fitness is at least its own minus this, itself included: a view that fits several places
  // about as well is no evidence for one of them (docs/verification.md, "Thresholds").
  static constexpr double kPartialViewPeerFitness = 0.05;
  // Across a query's candidates: a candidate is not verified when another one fits the query
  // better by more than this and is too ambiguous (ambiguity above verify_max_ambiguity, rmse
  // within its bound): the query lies on a stretch that many positions fit, and a lesser fit
  // elsewhere on it is no evidence (on 02, a place 23 m along such a road was verified).
  static constexpr double kAmbiguousBetterFitMargin = 0.05;
  // A narrow view: the query looked into less than this share of the azimuth around its
  // sensor (pointcloud::RegistrationResult::view_share; a 70-degree view about 0.19, a
  // 120-degree one 0.33, a 180-degree one 0.40-0.50, a 270-degree one 0.68-0.75, real whole
  // scans at least 0.82 on 02, 0.875 on 00 frames 0-2,999 and 0.764 on 06).
  // A map made with such a sensor holds views like the query's, which it looks at whole, so the
  // partial-view rules do not see it: on 02, views of a map of the same views verified places
  // more than 20 m away in 448 queries at 70 degrees, 265 at 120, 190 at 180 and 76 at 270
  // (straight roads between trees fit each other); whole scans, none. A narrow view must fit
  // at least kNarrowViewMinFitness, and one that looked at its place whole (not a partial
  // view) must, unless the ambiguity check is off, have an ambiguity of at most
  // kNarrowViewMaxAmbiguity. The two bounds were chosen on 00 frames 0-2,999 and 02 as 70- and
  // 120-degree views of maps of either view and of whole frames: the loosest pair that left no
  // verified place more than 20 m away, with fitness 0.02 above the highest such fit of a
  // partial view (0.878); they leave none of 02's 180- and 270-degree ones either. 0.8 is the
  // least share that takes in 270-degree views. A narrow view of a whole place (its own share,
  // RegistrationResult::place_view_share, at least kNarrowViewShare) looks at part of it, which
  // the partial-view rules judge, so these bounds apply to it only when it is narrower than
  // kNarrowViewOfWholePlaceShare: 0.6 lies between the widest 180-degree view measured (0.50)
  // and the narrowest 270-degree one (0.68). 270-degree views of whole frames had no verified
  // place more than 20 m away on 00, 02 or 06 without these bounds, which cost them a third of
  // their closed queries; 120- and 180-degree views had none either, but the one false closure
  // against whole frames measured (0.878 on 00) and the reported Livox ones (fitness up to
  // 0.94) were 70-degree views, and no real sensor between 70 and 270 degrees was measured, so
  // they keep the bounds (docs/verification.md, "Narrow views").
  static constexpr double kNarrowViewShare = 0.8;
  static constexpr double kNarrowViewOfWholePlaceShare = 0.6;
  static constexpr double kNarrowViewMinFitness = 0.90;
  static constexpr double kNarrowViewMaxAmbiguity = 0.65;
};

struct MapRecord {
  std::string name;
  MapSettings settings;
  double created_at = 0;  // unix seconds
  // Postgres store: the change sequence that created it, which tells a re-created map from
  // the one of the same name deleted before it (0 on SQLite).
  uint64_t incarnation = 0;
};

struct PoseData {
  std::array<double, 3> position{0, 0, 0};
  std::array<double, 4> orientation{1, 0, 0, 0};  // w x y z, unit
};

using Attributes = std::vector<std::pair<std::string, std::string>>;  // sorted by key

struct PlaceRecord {
  uint64_t id = 0;
  std::string map;
  std::string session;
  double timestamp = 0;
  std::optional<PoseData> pose;
  Attributes attributes;
  std::string model_version;
  std::string idempotency_key;  // empty: none
  uint64_t content_hash = 0;    // of the input, for idempotency checks
  std::vector<float> descriptor;
  std::string geometry;  // HPG3 bytes (pointcloud/packed.h; HPG1 / HPG2 stored before); empty: none
  std::string source;  // HPM2 bytes (pointcloud/packed.h; HPM1 before): when inserting, or exported
};

struct QueryFilter {
  std::vector<std::string> include_sessions;
  std::vector<std::string> exclude_sessions;
  std::optional<double> min_timestamp;
  std::optional<double> max_timestamp;
};

// What geometric verification said about one match.
enum class Verification {
  kNotRequested,   // the query did not ask for verification
  kVerified,       // registered, fitness, rmse and ambiguity within the thresholds
  kRejected,       // registered, outside the thresholds
  kNotVerifiable,  // the place or the query has no stored geometry
  kNotChecked,     // beyond verify_k, or the request's deadline came first
};

struct Match {
  PlaceRecord place;   // without descriptor
  float distance = 0;  // squared L2 of unit descriptors
  float score = 0;     // cosine similarity
  Verification verification = Verification::kNotRequested;
  // kVerified / kRejected: the query sensor's pose in the place's sensor frame
  // (pose(place) * relative_pose = pose(query)), fitness and rmse of that alignment.
  PoseData relative_pose;
  double fitness = 0;
  double rmse = 0;
  double ambiguity = 0;
  double overlap = 0;
  std::string verification_reason;  // kRejected / kNotVerifiable: why
};

// QueryPlace's verification request.
struct VerifyRequest {
  bool enabled = false;
  // Candidates verified (1..kMaxVerifyK; checked by MapCore::Query); 0: the map's default.
  int64_t k = 10;
  static constexpr int kDefaultK = 10;
  static constexpr int kMaxVerifyK = 50;
};

// Request limits and request inputs (what the gRPC layer decodes into).
struct Limits {
  int64_t max_points = 2'000'000;  // per cloud (a 130 k-point HDL-64 scan fits easily)
  int max_k = 100;
  int max_attributes = 64;
  int max_attribute_bytes = 4096;  // per key + value
  int max_name_bytes = 256;        // session, idempotency key
  // Raw (metric) clouds: every coordinate within +- this many metres of the sensor. A LiDAR
  // sees a few hundred metres; 1e30 would overflow the preprocessing's squares to inf/NaN.
  double max_abs_coordinate_m = 100'000;
};

struct CloudInput {
  PointCloud cloud;
  bool raw = true;  // raw metric scan (preprocessed with the map's pipeline) or model input
  // Model input only: metres = value * metric_scale + metric_origin (the client's
  // normalisation), so that its geometry can be kept. 0: unknown (no geometry).
  double metric_scale = 0;
  std::array<double, 3> metric_origin{0, 0, 0};
  uint64_t points_dropped = 0;  // non-finite points of a PointCloud2 the decoder dropped
};

struct PlaceInput {
  std::optional<CloudInput> cloud;
  std::vector<float> descriptor;  // used when `cloud` is absent
  std::string session;
  double timestamp = 0;
  std::optional<PoseData> pose;
  Attributes attributes;
  std::string idempotency_key;
  std::string geometry;       // with a descriptor: HPG1/2/3 bytes to keep (an import); empty: none
  std::string source;         // with a descriptor: HPM1/2 bytes to keep (an import); empty: none
  std::string model_version;  // with a descriptor: the model that computed it (empty: unsaid)
};

}  // namespace hitpr::server
