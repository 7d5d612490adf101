#pragma once

#include <cmath>
#include <random>
#include <vector>

#include "common/point_cloud.h"
#include "model/descriptor_extractor.h"

namespace hitpr::server::testing {

// Model input for the "tiny" configuration: 256 points in [-1, 1].
inline PointCloud ModelInput(uint64_t seed, int n = 256) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  PointCloud c;
  for (int i = 0; i < n; ++i) c.Add(u(rng), u(rng), 0.2f * u(rng));
  return c;
}

// A unit-norm descriptor with Gaussian components (the tiny model's 64 dimensions by default).
inline std::vector<float> UnitDescriptor(uint64_t seed, int dim = 64) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<float> g;
  std::vector<float> d(dim);
  double n = 0;
  for (float& v : d) {
    v = g(rng);
    n += v * v;
  }
  for (float& v : d) v = static_cast<float>(v / std::sqrt(n));
  return d;
}

inline model::DescriptorExtractorOptions TinyModel() {
  model::DescriptorExtractorOptions o;
  o.config = "tiny";
  o.device = "cpu";
  o.threads = 1;
  o.max_batch = 8;
  return o;
}

}  // namespace hitpr::server::testing
