#include "server/place_views.h"

#include <algorithm>
#include <unordered_map>

#include "absl/strings/str_cat.h"

namespace hitpr::server {

int StoredViews(std::size_t size, int dim, int views) {
  const std::size_t d = static_cast<std::size_t>(dim);
  if (size == d) return 0;
  if (views > 0 && size == d * static_cast<std::size_t>(1 + views)) return views;
  return -1;
}

std::vector<std::optional<PointCloud>> PlaceViewInputs(
    const pointcloud::ModelSource& source, const pointcloud::PreprocessOptions& pipeline, int views,
    std::size_t min_points) {
  return pointcloud::PlaceViewInputs(source.cloud, source.normalized, pipeline, views,
                                     kPlaceViewFovDeg, min_points);
}

void DropViews(std::vector<float>& stored, int dim, int views) {
  if (views > 0 && StoredViews(stored.size(), dim, views) == views)
    stored.resize(static_cast<std::size_t>(dim));
}

std::vector<float> StoredDescriptor(std::vector<float> descriptor,
                                    const std::vector<std::optional<std::vector<float>>>& views) {
  const std::size_t dim = descriptor.size();
  descriptor.reserve(dim * (1 + views.size()));
  for (const auto& v : views) {
    if (v && v->size() == dim) {
      descriptor.insert(descriptor.end(), v->begin(), v->end());
    } else {
      descriptor.resize(descriptor.size() + dim, 0.f);
    }
  }
  return descriptor;
}

bool IndexRows::Add(uint64_t id, const std::vector<float>& stored, const IndexedMeta& meta) {
  const int n = StoredViews(stored.size(), dim_, views_);
  if (n < 0) return false;
  const std::size_t d = static_cast<std::size_t>(dim_);
  ids_.push_back(id);
  vecs_.insert(vecs_.end(), stored.begin(), stored.begin() + d);
  meta_.push_back(meta);
  if (id > kMaxViewedPlaceId) return true;
  for (int v = 0; v < n; ++v) {
    const auto first = stored.begin() + d * (1 + v);
    if (std::all_of(first, first + d, [](float x) { return x == 0.f; })) continue;
    view_ids_.push_back(ViewId(id, v));
    view_vecs_.insert(view_vecs_.end(), first, first + d);
    view_meta_.push_back(meta);
  }
  return true;
}

absl::Status IndexRows::AddTo(MapIndex& index, MapIndex* views) {
  absl::Status s = ids_.empty() ? absl::OkStatus() : index.Add(ids_, vecs_.data(), meta_);
  if (views != nullptr && !view_ids_.empty()) {
    absl::Status v = views->Add(view_ids_, view_vecs_.data(), view_meta_);
    if (s.ok() && !v.ok()) s = absl::Status(v.code(), absl::StrCat("place views: ", v.message()));
  }
  ids_.clear();
  vecs_.clear();
  meta_.clear();
  view_ids_.clear();
  view_vecs_.clear();
  view_meta_.clear();
  return s;
}

std::vector<uint64_t> ViewIdsOf(const std::vector<uint64_t>& places, int views) {
  std::vector<uint64_t> out;
  for (uint64_t p : places) {
    if (p > kMaxViewedPlaceId) continue;
    for (int v = 0; v < views; ++v) out.push_back(ViewId(p, v));
  }
  return out;
}

absl::StatusOr<std::vector<std::pair<uint64_t, float>>> SearchViews(const MapIndex& views,
                                                                    const float* query, int k,
                                                                    int views_per_place,
                                                                    const QueryFilter& filter) {
  const int64_t want = static_cast<int64_t>(k) * std::max(views_per_place, 1);
  auto hits = views.Search(query, static_cast<int>(std::min<int64_t>(want, 1 << 20)), filter);
  if (!hits.ok()) return hits.status();
  for (auto& h : *hits) h.first = PlaceOfView(h.first);
  return MergeBest(std::move(*hits), k);
}

std::vector<std::pair<uint64_t, float>> MergeBest(std::vector<std::pair<uint64_t, float>> hits,
                                                  int k) {
  std::unordered_map<uint64_t, float> best;
  for (const auto& [id, score] : hits) {
    auto [it, inserted] = best.emplace(id, score);
    if (!inserted) it->second = std::max(it->second, score);
  }
  std::vector<std::pair<uint64_t, float>> merged(best.begin(), best.end());
  std::sort(merged.begin(), merged.end(), [](const auto& a, const auto& b) {
    return a.second != b.second ? a.second > b.second : a.first < b.first;
  });
  if (merged.size() > static_cast<std::size_t>(std::max(k, 0))) merged.resize(k);
  return merged;
}

}  // namespace hitpr::server
