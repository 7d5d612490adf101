#pragma once

// Local spectra: a turn- and shift-tolerant handcrafted part of the descriptor (model/README.md,
// "Local spectra"). Torch-free.
//
// The polar spectrum (polar_spectrum.h) describes the scene about the sensor: a revisit from a
// lane 3 m over, or in a turn, moves every structure to other rings. Here every occupied
// column of the model-input cloud (the "bev-disc" form: stacks of points on a 0.4 m grid,
// scaled onto the unit disc) is itself a centre. About a centre c, each column q within
// `radius` adds its point count n_q to `rings` rings (tents of half-width radius / rings at
// (j + 0.5) radius / rings) as the angular Fourier coefficients
//
//   c_jk(c) = sum_q w_j(|q - c|) n_q e^{-i k theta_{q - c}},  k = 0 .. orders,
//
// whose magnitudes do not change when the cloud turns about any vertical axis. The local
// feature is sqrt(|c_jk|), L2-normalised. The cloud's features are then aggregated as VLAD
// (Jegou et al.) over a codebook fitted by k-means on training clouds: per word, the sum of
// the residuals of the features nearest it, signed-square-rooted and L2-normalised, the whole
// L2-normalised. A sum over centres does not depend on where the sensor stood, so a revisit
// from elsewhere in the street keeps the features of the structures both scans see.

#include <cstdint>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "model/config.h"

namespace hitpr::model {

// One local feature (options.feature_dim() values, unit L2 norm) per distinct (x, y) column of the
// cloud, in (x, y) order; a column whose patch holds only itself still has its k = 0 terms.
// The work is bounded for hostile clouds: beyond 8 million candidate (centre, neighbour)
// pairs (real kitti-bev frames measured at most 3.1 million) only every s-th column is a
// centre, for the least s that keeps within the bound. `xyz`: x, y, z of each point in turn.
// options.radius in model units (the 24.9 m disc is the unit disc: 0.32 is about 8 m); its
// words, weight and beta are the VLAD's, not used here.
std::vector<float> LocalSpectra(absl::Span<const float> xyz, const LocalSpectraOptions& options);

// The cloud's distinct (x, y) columns in (x, y) order: the centre of each of LocalSpectra's
// rows (more than its rows only where its work bound made every s-th column a centre).
std::vector<std::pair<float, float>> LocalSpectraColumns(absl::Span<const float> xyz);

// The local spectrum of every point's column: points x options.feature_dim() values, in the
// points' order (LocalSpectra's rows spread back over the points of each column), the input of
// a network with local_input (model/README.md). Where LocalSpectra's work bound made only every
// s-th column a centre, a column takes the row of the centre before it in (x, y) order.
std::vector<float> LocalSpectraPerPoint(absl::Span<const float> xyz,
                                        const LocalSpectraOptions& options);

// k-means of `features` (rows of `dim`) into `words` centres, row-major: k-means++ initial
// words, then Lloyd, `iterations` rounds; of `restarts` runs (seeds seed, seed + 1, ...), the
// one with the least inertia (the sum of squared distances of the rows to their nearest word,
// written to `inertia` when not null). Deterministic for its arguments. InvalidArgument when
// there are fewer rows than words.
absl::StatusOr<std::vector<float>> FitCodebook(absl::Span<const float> features, int dim, int words,
                                               uint64_t seed, int iterations = 25, int restarts = 1,
                                               double* inertia = nullptr);

// VLAD of `features` (rows of `dim`) over `codebook` (words x dim): words * dim values, unit
// L2 norm, or all zero for no features. beta <= 0: hard assignment (each feature's residual
// to its nearest word); beta > 0: soft, every word w takes the residual f - c_w weighted by
// exp(-beta |f - c_w|^2), normalised over the words; then the signed square root, each word's
// block divided by its norm (soft: by max(norm, 0.1), so that nearly empty words stay small
// and the whole is continuous in the features), the whole to unit norm.
std::vector<float> LocalVlad(absl::Span<const float> features, int dim,
                             absl::Span<const float> codebook, double beta = 0);

// The descriptor as the extractor makes it from the network's unit descriptor (d_global
// values) of the model-input cloud `xyz`: FuseDescriptor with the cloud's polar spectrum
// (polar_rings > 0) and the VLAD of its local spectra over `codebook` (local_words > 0).
std::vector<float> FuseHandcrafted(const float* network, const HiTPRConfig& config,
                                   absl::Span<const float> xyz, absl::Span<const float> codebook);

}  // namespace hitpr::model
