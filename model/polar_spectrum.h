#pragma once

// The polar spectrum: a turn-invariant handcrafted part of the descriptor (model/README.md,
// "The polar spectrum"). Torch-free.
//
// For a model-input cloud of the "bev-disc" pipeline (sensor at the origin, the 24.9 m disc
// scaled onto the unit disc), each point p with range r = |p_xy| and azimuth theta adds its
// height weight g = max(z, 0) to `rings` rings over [0, 1] (shared linearly between the two
// nearest ring centres (j + 0.5) / rings, so that the result is continuous in r), as the
// angular Fourier coefficients
//
//   c_jk = sum_p w_j(r_p) g(p) e^{-i k theta_p},  k = 0 .. orders.
//
// A turn by a adds a to every theta and multiplies c_jk by e^{-i k a}: the magnitudes |c_jk|
// do not change, for any a, not only multiples of a sector as in Scan Context's column shift.
// The feature is sqrt(|c_jk|) over j, k, L2-normalised (the square root compresses the
// heights of tall columns, so one building does not outweigh the rest of the scene).

#include <vector>

#include "absl/types/span.h"
#include "common/point_cloud.h"

namespace hitpr::model {

// rings * (orders + 1) values, ring-major, unit L2 norm (all zero for a cloud with no height).
// `xyz`: x, y, z of each point in turn.
std::vector<float> PolarSpectrum(absl::Span<const float> xyz, int rings, int orders);
inline std::vector<float> PolarSpectrum(const PointCloud& cloud, int rings, int orders) {
  return PolarSpectrum(cloud.xyz(), rings, orders);
}

// The factors of the fused descriptor [network * network_scale, spectrum * spectrum_scale]:
// 1 / sqrt(1 + weight^2) and weight / sqrt(1 + weight^2), so that a unit network descriptor
// stays unit-norm; for an all-zero spectrum (a cloud with no height), 1 for the network.
struct FusionScales {
  double network = 1, spectrum = 0;
};
FusionScales PolarFusionScales(const std::vector<float>& spectrum, double weight);

// Appends PolarSpectrum(cloud) scaled by `weight` to the unit descriptor `network` and scales
// the whole to unit norm: [network, weight * spectrum] / sqrt(1 + weight^2) (a cloud with no
// height: [network, 0]); PolarFusionScales gives the factors.
std::vector<float> FuseWithPolarSpectrum(const float* network, int network_dim,
                                         const PointCloud& cloud, int rings, int orders,
                                         double weight);

// The fused descriptor of every part: [network, polar_weight * polar, local_weight * local]
// / sqrt(1 + polar_weight^2 + local_weight^2), where `polar` and `local` are unit-norm (either
// may be empty, or all zero for a cloud without it, and then adds neither values' weight nor,
// when empty, values).
std::vector<float> FuseDescriptor(const float* network, int network_dim,
                                  const std::vector<float>& polar, double polar_weight,
                                  const std::vector<float>& local, double local_weight);

}  // namespace hitpr::model
