#include "model/polar_spectrum.h"

#include <algorithm>
#include <cmath>
#include <complex>

namespace hitpr::model {

std::vector<float> PolarSpectrum(absl::Span<const float> xyz, int rings, int orders) {
  const int per_ring = orders + 1;
  std::vector<std::complex<double>> c(static_cast<std::size_t>(rings) * per_ring);
  std::vector<std::complex<double>> powers(per_ring);
  for (std::size_t i = 0; i + 2 < xyz.size(); i += 3) {
    const float* p = xyz.data() + i;
    const double g = std::max(0.0, static_cast<double>(p[2]));
    if (g == 0) continue;
    const double x = p[0], y = p[1];
    const double r = std::sqrt(x * x + y * y);
    // e^{-i theta} = (x - i y) / r; a point on the axis has no azimuth, and only its k = 0
    // term is turn-invariant (the others are 0 there by any continuous definition).
    const std::complex<double> unit = r > 0 ? std::complex<double>(x / r, -y / r) : 0.0;
    powers[0] = 1.0;
    for (int k = 1; k < per_ring; ++k) powers[k] = powers[k - 1] * unit;
    // Shared between the two nearest ring centres; inside the first centre and beyond the
    // last, all to that ring.
    const double u = r * rings - 0.5;
    const int j0 = static_cast<int>(std::floor(u));
    const double frac = u - j0;
    for (int side = 0; side < 2; ++side) {
      const int j = std::clamp(j0 + side, 0, rings - 1);
      const double w = g * (side == 0 ? 1 - frac : frac);
      if (w == 0) continue;
      std::complex<double>* row = c.data() + static_cast<std::size_t>(j) * per_ring;
      for (int k = 0; k < per_ring; ++k) row[k] += w * powers[k];
    }
  }
  std::vector<float> out(c.size());
  double norm = 0;
  for (std::size_t q = 0; q < c.size(); ++q) {
    const double v = std::sqrt(std::abs(c[q]));
    out[q] = static_cast<float>(v);
    norm += v * v;
  }
  if (norm > 0) {
    const double inv = 1 / std::sqrt(norm);
    for (float& v : out) v = static_cast<float>(v * inv);
  }
  return out;
}

namespace {

bool AllZero(const std::vector<float>& v) {
  return std::all_of(v.begin(), v.end(), [](float x) { return x == 0; });
}

// The one rule of the fused descriptor: the network's part is unit-norm, each handcrafted part
// (unit-norm, or all zero and then weightless) is weighted, and the whole is scaled to unit
// norm. Returns the common scale; `polar_weight` and `local_weight` become the effective weights.
double FusionScale(const std::vector<float>& polar, double& polar_weight,
                   const std::vector<float>& local, double& local_weight) {
  if (AllZero(polar)) polar_weight = 0;
  if (AllZero(local)) local_weight = 0;
  return 1 / std::sqrt(1 + polar_weight * polar_weight + local_weight * local_weight);
}

}  // namespace

FusionScales PolarFusionScales(const std::vector<float>& spectrum, double weight) {
  double no_local = 0;
  const double scale = FusionScale(spectrum, weight, {}, no_local);
  return {scale, weight * scale};
}

std::vector<float> FuseWithPolarSpectrum(const float* network, int network_dim,
                                         const PointCloud& cloud, int rings, int orders,
                                         double weight) {
  return FuseDescriptor(network, network_dim, PolarSpectrum(cloud, rings, orders), weight, {}, 0);
}

std::vector<float> FuseDescriptor(const float* network, int network_dim,
                                  const std::vector<float>& polar, double polar_weight,
                                  const std::vector<float>& local, double local_weight) {
  double wp = polar_weight, wl = local_weight;
  const double scale = FusionScale(polar, wp, local, wl);
  std::vector<float> out(static_cast<std::size_t>(network_dim) + polar.size() + local.size());
  float* o = out.data();
  for (int i = 0; i < network_dim; ++i) *o++ = static_cast<float>(network[i] * scale);
  for (float v : polar) *o++ = static_cast<float>(v * wp * scale);
  for (float v : local) *o++ = static_cast<float>(v * wl * scale);
  return out;
}

}  // namespace hitpr::model
