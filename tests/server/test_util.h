#pragma once

#include <random>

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

inline model::DescriptorExtractorOptions TinyModel() {
  model::DescriptorExtractorOptions o;
  o.config = "tiny";
  o.device = "cpu";
  o.threads = 1;
  o.max_batch = 8;
  return o;
}

}  // namespace hitpr::server::testing
