#pragma once

// The loop-closure decision on one registration (docs/verification.md, "The decision"): the
// one rule that the server and hitpr-verify-eval both apply. Plain types only: no core, no
// store, no proto.

#include <string>
#include <vector>

#include "pointcloud/registration.h"
#include "server/types.h"

namespace hitpr::server {

// Why a registration is not a verified loop closure under a map's thresholds, each bound it
// misses with its value, e.g. "fitness 0.61 < 0.80; overlap 0.20 < 0.60 (of 212 place points
// where the query looked)"; empty: verified. A match is verified when
//   fitness >= verify_min_fitness, rmse <= verify_max_rmse, ambiguity <= verify_max_ambiguity,
//   overlap >= verify_min_overlap;
//   for a full view, unless the ambiguity check is off (verify_max_ambiguity >= 10),
//   overlap >= ambiguity - kOverlapUnderAmbiguity;
//   for a partial view (the query looked at less than kPartialViewShare of the place's
//   sampled points), unless the ambiguity check is off,
//   overlap >= ambiguity + kOverlapOverAmbiguity:
//   the pose must explain more of what the place holds where the query looked than another
//   position a few metres along explains of the query. A narrow or sparse view of a street
//   fits many streets (high fitness, ambiguity near 1) but explains little of each;
//   and the place points the query explains (overlap x overlap_points) are at least
//   kMinCorroboratedPlaceShare of the place's sampled points (kMinCorroboratedNarrowViewShare
//   for a view narrower than kNarrowViewOfWholePlaceShare of a whole place, which the
//   narrow-view bounds judge as well and which sees only its sector of the place): a view that
//   corroborates a small part of a place (a 40-degree wedge, a few hundred points) cannot
//   close a loop;
//   and a narrow view (the query looked into less than kNarrowViewShare of the azimuth around
//   its sensor) of a narrow place (the place's own share below kNarrowViewShare), or one
//   narrower than kNarrowViewOfWholePlaceShare of any place, needs fitness >=
//   kNarrowViewMinFitness, and one that looked at its place whole (a map made with the same
//   narrow sensor), unless the ambiguity check is off, ambiguity <= kNarrowViewMaxAmbiguity.
std::string RejectionReason(const pointcloud::RegistrationResult& r, const MapSettings& s);

// The decision on all of one query's registered candidates (nullptr: not registered), each
// reason as RejectionReason gives it, empty: verified. Across candidates, one that passes on
// its own is still rejected when another registered candidate fits the query better by more
// than kAmbiguousBetterFitMargin with its rmse within bound and its ambiguity above
// verify_max_ambiguity (unless the ambiguity check is off): the query lies on a stretch that
// many positions fit, and a lesser fit on it is no evidence. And a partial view that passes
// is still rejected when, on average over the registered candidates whose fitness is at least
// its own minus kPartialViewPeerFitness (itself included, rmse within bound), overlap -
// ambiguity < kOverlapOverAmbiguity: the view fits several places about as well.
std::vector<std::string> DecideCandidates(
    const std::vector<const pointcloud::RegistrationResult*>& registered, const MapSettings& s);

}  // namespace hitpr::server
