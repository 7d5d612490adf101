#pragma once

#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include "common/point_cloud.h"
#include "model/descriptor_extractor.h"
#include "server/core.h"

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

// A core on `dir` serving the tiny model (a failure is reported; null then).
inline std::unique_ptr<MapCore> OpenTinyCore(const std::string& dir) {
  CoreOptions o;
  o.data_dir = dir;
  o.model = TinyModel();
  auto core = MapCore::Create(o);
  EXPECT_TRUE(core.ok()) << core.status();
  return core.ok() ? std::move(*core) : nullptr;
}

// A deadline no test reaches.
inline MapCore::Deadline Later() {
  return std::chrono::steady_clock::now() + std::chrono::seconds(120);
}

// Adds `group` to `map`, expecting every place to be added; their ids.
inline std::vector<uint64_t> AddAll(MapCore& core, const std::string& map,
                                    std::vector<PlaceInput> group) {
  auto added = core.AddPlaces(map, std::move(group), Later());
  EXPECT_TRUE(added.ok()) << added.status();
  std::vector<uint64_t> ids;
  if (!added.ok()) return ids;
  for (const auto& r : *added) {
    EXPECT_TRUE(r.status.ok()) << r.status;
    ids.push_back(r.id);
  }
  return ids;
}

}  // namespace hitpr::server::testing
