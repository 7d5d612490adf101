#include "server/verification.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"

namespace hitpr::server {

namespace {

int Sampled(const pointcloud::RegistrationResult& r) {
  return std::min<int>(r.place_points, pointcloud::RegistrationResult::kOverlapSample);
}

// A partial view: the query looked at less of the place than kPartialViewShare of it.
bool Partial(const pointcloud::RegistrationResult& r) {
  return r.overlap_points < MapSettings::kPartialViewShare * Sampled(r);
}

// A narrow view that the narrow-view bounds judge: any narrow view of a narrow place (a map
// made with such a sensor), and one narrower than kNarrowViewOfWholePlaceShare of a whole
// place (a wider one looks at part of it, which the partial-view rules judge).
bool JudgedNarrow(const pointcloud::RegistrationResult& r) {
  if (r.view_share >= MapSettings::kNarrowViewShare) return false;
  return r.place_view_share < MapSettings::kNarrowViewShare ||
         r.view_share < MapSettings::kNarrowViewOfWholePlaceShare;
}

// A narrow view judged by the narrow-view bounds whose place is whole: it can corroborate only
// its sector of the place, so it needs kMinCorroboratedNarrowViewShare of it.
bool NarrowOfWholePlace(const pointcloud::RegistrationResult& r) {
  return JudgedNarrow(r) && r.place_view_share >= MapSettings::kNarrowViewShare;
}

}  // namespace

std::string RejectionReason(const pointcloud::RegistrationResult& r, const MapSettings& s) {
  std::vector<std::string> why;
  const int sampled = Sampled(r);
  const bool partial = Partial(r);
  if (r.fitness < s.verify_min_fitness)
    why.push_back(absl::StrFormat("fitness %.2f < %.2f", r.fitness, s.verify_min_fitness));
  if (r.rmse > s.verify_max_rmse)
    why.push_back(absl::StrFormat("rmse %.2f m > %.2f m", r.rmse, s.verify_max_rmse));
  if (r.ambiguity > s.verify_max_ambiguity)
    why.push_back(absl::StrFormat("ambiguity %.2f > %.2f", r.ambiguity, s.verify_max_ambiguity));
  if (r.overlap < s.verify_min_overlap) {
    why.push_back(absl::StrFormat("overlap %.2f < %.2f (of %d place points where the query looked)",
                                  r.overlap, s.verify_min_overlap, r.overlap_points));
  }
  if (!partial && s.verify_max_ambiguity < MapSettings::kAmbiguityOff &&
      r.overlap >= s.verify_min_overlap && r.ambiguity <= s.verify_max_ambiguity &&
      r.overlap < r.ambiguity - MapSettings::kOverlapUnderAmbiguity) {
    why.push_back(absl::StrFormat(
        "overlap %.2f < ambiguity %.2f - %.2f (another position fits the query better than this "
        "pose explains the place)",
        r.overlap, r.ambiguity, MapSettings::kOverlapUnderAmbiguity));
  }
  if (partial && s.verify_max_ambiguity < MapSettings::kAmbiguityOff &&
      r.overlap >= s.verify_min_overlap &&
      r.overlap < r.ambiguity + MapSettings::kOverlapOverAmbiguity) {
    why.push_back(absl::StrFormat(
        "a partial view (%d of %d place points where it looked): overlap %.2f < ambiguity %.2f "
        "+ %.2f (another position fits the query about as well as this pose explains the place)",
        r.overlap_points, sampled, r.overlap, r.ambiguity, MapSettings::kOverlapOverAmbiguity));
  }
  if (JudgedNarrow(r)) {
    const bool ambiguity_on = s.verify_max_ambiguity < MapSettings::kAmbiguityOff;
    if (r.fitness >= s.verify_min_fitness && r.fitness < MapSettings::kNarrowViewMinFitness) {
      why.push_back(absl::StrFormat(
          "a narrow view (it looked into %.0f%% of the azimuth): fitness %.2f < %.2f",
          100 * r.view_share, r.fitness, MapSettings::kNarrowViewMinFitness));
    }
    if (ambiguity_on && !partial && r.ambiguity <= s.verify_max_ambiguity &&
        r.ambiguity > MapSettings::kNarrowViewMaxAmbiguity) {
      why.push_back(absl::StrFormat(
          "a narrow view of a narrow place (it looked into %.0f%% of the azimuth and at %d of "
          "the place's %d sampled points): ambiguity %.2f > %.2f (a narrow view of a street "
          "fits many streets)",
          100 * r.view_share, r.overlap_points, sampled, r.ambiguity,
          MapSettings::kNarrowViewMaxAmbiguity));
    }
  }
  const int explained = static_cast<int>(std::lround(r.overlap * r.overlap_points));
  const bool narrow_of_whole = NarrowOfWholePlace(r);
  const double share = narrow_of_whole ? MapSettings::kMinCorroboratedNarrowViewShare
                                       : MapSettings::kMinCorroboratedPlaceShare;
  const int needed = static_cast<int>(std::ceil(share * sampled - 1e-9));
  if (explained < needed) {
    why.push_back(
        narrow_of_whole
            ? absl::StrFormat(
                  "a narrow view of a whole place (it looked into %.0f%% of the azimuth): the "
                  "query corroborates %d of the place's %d sampled points; at least %d are "
                  "needed (%.0f%%: too little of the place to close a loop)",
                  100 * r.view_share, explained, sampled, needed, 100 * share)
            : absl::StrFormat(
                  "the query corroborates %d of the place's %d sampled points; at least %d are "
                  "needed (too narrow or too sparse a view to close a loop)",
                  explained, sampled, needed));
  }
  return absl::StrJoin(why, "; ");
}

std::vector<std::string> DecideCandidates(
    const std::vector<const pointcloud::RegistrationResult*>& registered, const MapSettings& s) {
  std::vector<std::string> reasons(registered.size());
  // The best fit among the registered candidates too ambiguous to be trusted.
  const pointcloud::RegistrationResult* ambiguous = nullptr;
  int ambiguous_at = -1;
  for (std::size_t i = 0; i < registered.size(); ++i) {
    const pointcloud::RegistrationResult* r = registered[i];
    if (r == nullptr) continue;
    reasons[i] = RejectionReason(*r, s);
    if (r->ambiguity > s.verify_max_ambiguity && r->rmse <= s.verify_max_rmse &&
        (ambiguous == nullptr || r->fitness > ambiguous->fitness)) {
      ambiguous = r;
      ambiguous_at = static_cast<int>(i);
    }
  }
  // Both comparisons across candidates go with the ambiguity check.
  if (s.verify_max_ambiguity >= MapSettings::kAmbiguityOff) return reasons;
  for (std::size_t i = 0; i < registered.size(); ++i) {
    const pointcloud::RegistrationResult* r = registered[i];
    if (r == nullptr || !reasons[i].empty()) continue;
    if (ambiguous != nullptr &&
        r->fitness + MapSettings::kAmbiguousBetterFitMargin < ambiguous->fitness) {
      reasons[i] = absl::StrFormat(
          "the candidate ranked %d fits the query better (fitness %.2f against %.2f) but is "
          "ambiguous (%.2f > %.2f): the query lies where many positions fit",
          ambiguous_at + 1, ambiguous->fitness, r->fitness, ambiguous->ambiguity,
          s.verify_max_ambiguity);
      continue;
    }
    if (!Partial(*r)) continue;
    // A partial view's overlap over ambiguity, on average over the candidates that fit it
    // about as well (itself included).
    double sum = 0;
    int peers = 0;
    for (const pointcloud::RegistrationResult* p : registered) {
      if (p == nullptr || p->rmse > s.verify_max_rmse ||
          p->fitness < r->fitness - MapSettings::kPartialViewPeerFitness)
        continue;
      sum += p->overlap - p->ambiguity;
      ++peers;
    }
    if (sum / peers < MapSettings::kOverlapOverAmbiguity) {
      reasons[i] = absl::StrFormat(
          "a partial view: the %d candidates that fit it about as well (fitness within %.2f) "
          "have overlap - ambiguity %.2f on average, < %.2f (the view fits several places "
          "about as well)",
          peers, MapSettings::kPartialViewPeerFitness, sum / peers,
          MapSettings::kOverlapOverAmbiguity);
    }
  }
  return reasons;
}

}  // namespace hitpr::server
