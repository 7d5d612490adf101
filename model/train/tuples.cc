#include "model/train/tuples.h"

#include <algorithm>
#include <cmath>
#include <unordered_set>

namespace hitpr::model::train {

TupleMiner::TupleMiner(std::vector<std::array<double, 3>> positions, const TupleOptions& options)
    : positions_(std::move(positions)), options_(options) {
  const int n = static_cast<int>(positions_.size());
  positives_.resize(n);
  const double r2 = options.positive_radius * options.positive_radius;
  for (int i = 0; i < n; ++i) {
    int negatives = 0;
    for (int j = 0; j < n; ++j) {
      if (IsNegative(i, j)) ++negatives;
      if (j == i || std::abs(i - j) <= options.exclude_window) continue;
      if (Dist2(i, j) <= r2) positives_[i].push_back(j);
    }
    if (static_cast<int>(positives_[i].size()) >= options.num_positives &&
        negatives >= options.num_negatives) {
      queries_.push_back(i);
    }
  }
}

int TupleMiner::Relation(int i, int j) const {
  const double d2 = Dist2(i, j);
  if (d2 <= options_.positive_radius * options_.positive_radius) return 1;
  return d2 > options_.negative_radius * options_.negative_radius ? -1 : 0;
}

double TupleMiner::Dist2(int i, int j) const {
  const double dx = positions_[i][0] - positions_[j][0], dy = positions_[i][1] - positions_[j][1];
  return dx * dx + dy * dy;
}

bool TupleMiner::IsNegative(int i, int j) const {
  return Dist2(i, j) > options_.negative_radius * options_.negative_radius;
}

Tuple TupleMiner::Sample(int query, std::mt19937_64& rng, const std::vector<int>& hard) const {
  Tuple t;
  t.query = query;
  std::vector<int> pos = positives_[query];
  std::shuffle(pos.begin(), pos.end(), rng);
  pos.resize(std::min<std::size_t>(pos.size(), options_.num_positives));
  t.positives = pos;
  const int n = static_cast<int>(positions_.size());
  std::unordered_set<int> chosen;
  // Hard negatives first (at most half), then random ones.
  const int want_hard = hard.empty() ? 0 : options_.num_negatives / 2;
  for (int j : hard) {
    if (static_cast<int>(t.negatives.size()) >= want_hard) break;
    if (IsNegative(query, j) && chosen.insert(j).second) t.negatives.push_back(j);
  }
  std::uniform_int_distribution<int> pick(0, n - 1);
  for (int tries = 0;
       static_cast<int>(t.negatives.size()) < options_.num_negatives && tries < 100 * n; ++tries) {
    const int j = pick(rng);
    if (IsNegative(query, j) && chosen.insert(j).second) t.negatives.push_back(j);
  }
  // Negatives so rare that random picks missed them: the first ones in frame order (a query
  // has at least num_negatives).
  for (int j = 0; j < n && static_cast<int>(t.negatives.size()) < options_.num_negatives; ++j) {
    if (IsNegative(query, j) && chosen.insert(j).second) t.negatives.push_back(j);
  }
  // The other negative: not the query, nor a positive of the query or of any negative.
  std::unordered_set<int> excluded(positives_[query].begin(), positives_[query].end());
  excluded.insert(query);
  for (int j : t.negatives) {
    excluded.insert(j);
    excluded.insert(positives_[j].begin(), positives_[j].end());
  }
  for (int tries = 0; tries < 100 * n; ++tries) {
    const int j = pick(rng);
    if (!excluded.count(j)) {
      t.other_negative = j;
      break;
    }
  }
  return t;
}

}  // namespace hitpr::model::train
