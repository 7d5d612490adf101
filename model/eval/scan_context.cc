#include "model/eval/scan_context.h"

#include <algorithm>
#include <cmath>

namespace hitpr::model::eval {

ScanContext MakeScanContext(const PointCloud& cloud, const ScanContextOptions& o) {
  ScanContext sc;
  sc.rings = o.rings;
  sc.sectors = o.sectors;
  sc.bins.assign(static_cast<std::size_t>(o.rings) * o.sectors, 0.f);
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    const double x = cloud.x(i), y = cloud.y(i);
    const double r = std::hypot(x, y);
    if (r >= o.max_range) continue;
    const int ring = std::min(o.rings - 1, static_cast<int>(r / o.max_range * o.rings));
    double a = std::atan2(y, x) + M_PI;  // [0, 2 pi]
    int sector = static_cast<int>(a / (2 * M_PI) * o.sectors);
    if (sector >= o.sectors) sector = o.sectors - 1;
    float& bin = sc.bins[static_cast<std::size_t>(ring) * o.sectors + sector];
    bin = std::max(bin, static_cast<float>(std::max(0.0, cloud.z(i) - o.base_z)));
  }
  return sc;
}

namespace {

// Unit sector columns (zero for empty columns), [sectors, rings] for contiguous dots.
std::vector<float> UnitColumns(const ScanContext& s) {
  std::vector<float> cols(static_cast<std::size_t>(s.sectors) * s.rings, 0.f);
  for (int j = 0; j < s.sectors; ++j) {
    double n = 0;
    for (int r = 0; r < s.rings; ++r)
      n += static_cast<double>(s.bins[r * s.sectors + j]) * s.bins[r * s.sectors + j];
    if (n <= 0) continue;
    const float inv = static_cast<float>(1.0 / std::sqrt(n));
    for (int r = 0; r < s.rings; ++r) cols[j * s.rings + r] = s.bins[r * s.sectors + j] * inv;
  }
  return cols;
}

double Distance(const std::vector<float>& a, const std::vector<float>& b, int sectors, int rings) {
  std::vector<char> na(sectors), nb(sectors);
  for (int j = 0; j < sectors; ++j) {
    na[j] = std::any_of(a.begin() + j * rings, a.begin() + (j + 1) * rings,
                        [](float v) { return v != 0; });
    nb[j] = std::any_of(b.begin() + j * rings, b.begin() + (j + 1) * rings,
                        [](float v) { return v != 0; });
  }
  double best = 1.0;
  for (int s = 0; s < sectors; ++s) {
    double sum = 0;
    int valid = 0;
    for (int j = 0; j < sectors; ++j) {
      const int k = (j + s) % sectors;
      if (!na[j] || !nb[k]) continue;
      const float* pa = a.data() + j * rings;
      const float* pb = b.data() + k * rings;
      float dot = 0;
      for (int r = 0; r < rings; ++r) dot += pa[r] * pb[r];
      sum += 1.0 - dot;
      ++valid;
    }
    if (valid > 0) best = std::min(best, sum / valid);
  }
  return best;
}

}  // namespace

double ScanContextDistance(const ScanContext& a, const ScanContext& b) {
  return Distance(UnitColumns(a), UnitColumns(b), a.sectors, a.rings);
}

std::vector<int> ScanContextNearest(const std::vector<ScanContext>& all, int q, int db, int n) {
  if (db <= 0) return {};
  thread_local std::vector<std::vector<float>> cache;
  thread_local const std::vector<ScanContext>* cached_for = nullptr;
  if (cached_for != &all || cache.size() != all.size()) {
    cache.clear();
    for (const auto& s : all) cache.push_back(UnitColumns(s));
    cached_for = &all;
  }
  std::vector<std::pair<double, int>> d(db);
  for (int j = 0; j < db; ++j)
    d[j] = {Distance(cache[q], cache[j], all[q].sectors, all[q].rings), j};
  const int top = std::min(n, db);
  std::partial_sort(d.begin(), d.begin() + top, d.end());
  std::vector<int> out;
  for (int i = 0; i < top; ++i) out.push_back(d[i].second);
  return out;
}

}  // namespace hitpr::model::eval
