#pragma once

// Place views (docs/sensors.md, "Place views"). A map made with MapSettings::place_views = N
// keeps, beside each place's descriptor, the descriptors of N views of the place: its model
// source turned so that heading 360 v / N looks forward and cut to a kPlaceViewFovDeg-wide
// wedge (pointcloud::PlaceViewClouds), as a forward-looking sensor (a Livox wedge) facing that
// way would see it. They are stored after the descriptor in the place's row (N + 1
// descriptors of the model's size, so that a map's rows have one length; zeros for a view too
// empty to describe, and for every view of a place added by descriptor without a model
// source) and searched in a second index beside the map's, of the map's index type, whose ids
// are ViewId(place, v). A narrow query (MapCore::Query: one that looks into less than
// MapSettings::kNarrowViewOfWholePlaceShare of the azimuth) scores a place by the better of
// its descriptor and its best view. The API shows the descriptor alone.

#include <cstdint>
#include <optional>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/point_cloud.h"
#include "pointcloud/packed.h"
#include "pointcloud/preprocess.h"
#include "server/index.h"
#include "server/types.h"

namespace hitpr::server {

// Chosen on kitti-bev 02 against 120 (docs/sensors.md, "Place views").
inline constexpr double kPlaceViewFovDeg = 90;

inline uint64_t ViewId(uint64_t place, int view) {
  return place * MapSettings::kMaxPlaceViews + static_cast<uint64_t>(view);
}
inline uint64_t PlaceOfView(uint64_t view_id) { return view_id / MapSettings::kMaxPlaceViews; }
// The largest place id whose view ids fit in 64 bits.
inline constexpr uint64_t kMaxViewedPlaceId = UINT64_MAX / MapSettings::kMaxPlaceViews - 1;

// The most floats a place's stored descriptor may hold, its views included (what a snapshot
// accepts).
inline constexpr int64_t kMaxStoredValues = 16384;

// How many views a stored descriptor of `size` floats carries on a map of `views` place views
// and a model of `dim` values: 0 for a descriptor alone, `views` for one followed by its
// views, -1 for any other size.
int StoredViews(std::size_t size, int dim, int views);

// The model inputs of a place's views from its model source (pointcloud::PlaceViewInputs,
// kPlaceViewFovDeg wide). `pipeline.num_points` is the model's. nullopt: a view with fewer
// than `min_points` points.
std::vector<std::optional<PointCloud>> PlaceViewInputs(
    const pointcloud::ModelSource& source, const pointcloud::PreprocessOptions& pipeline, int views,
    std::size_t min_points);

// A stored descriptor cut to the place's own (what the API shows); unchanged when it has no
// views or another size.
void DropViews(std::vector<float>& stored, int dim, int views);

// The descriptor stored for a place: its own, then its views' (zeros for a missing one).
std::vector<float> StoredDescriptor(std::vector<float> descriptor,
                                    const std::vector<std::optional<std::vector<float>>>& views);

// Rows for a map's index and its view index, gathered from stored places.
class IndexRows {
 public:
  IndexRows(int dim, int views) : dim_(dim), views_(views) {}
  // Adds a place from its stored descriptor; false (nothing added) when that has neither size
  // StoredViews accepts. Views of all zeros are left out.
  bool Add(uint64_t id, const std::vector<float>& stored, const IndexedMeta& meta);
  std::size_t size() const { return ids_.size(); }
  // Adds the rows to `index` and, when not null, the views to `views`; then clears them.
  // The first error (the rest is still added).
  absl::Status AddTo(MapIndex& index, MapIndex* views);

 private:
  int dim_, views_;
  std::vector<uint64_t> ids_, view_ids_;
  std::vector<float> vecs_, view_vecs_;
  std::vector<IndexedMeta> meta_, view_meta_;
};

// The view ids of `places` on a map of `views` place views.
std::vector<uint64_t> ViewIdsOf(const std::vector<uint64_t>& places, int views);

// The `k` best places by their best view: searches k * views view rows, so that k places come
// back whenever k places have views that pass the filter. (place, score), best first.
absl::StatusOr<std::vector<std::pair<uint64_t, float>>> SearchViews(const MapIndex& views,
                                                                    const float* query, int k,
                                                                    int views_per_place,
                                                                    const QueryFilter& filter);

// Each place of either list once, with its better score; best first (ties by id), at most k.
std::vector<std::pair<uint64_t, float>> MergeBest(std::vector<std::pair<uint64_t, float>> hits,
                                                  int k);

}  // namespace hitpr::server
