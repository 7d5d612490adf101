// Preprocessing of hostile clouds: the first byte picks the pipeline (pnv, bev, none), the
// next two the target point count, the rest are float32 x y z triples (NaN, Inf, huge values
// and duplicates included). Either an error or a cloud of exactly the requested size whose
// coordinates are finite.
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <cstring>

#include "common/point_cloud.h"
#include "pointcloud/preprocess.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 3) return 0;
  const char* names[] = {"pnv", "bev", "none"};
  auto pipeline = hitpr::pointcloud::NamedPipeline(names[data[0] % 3]);
  if (!pipeline.ok()) return 0;
  pipeline->num_points = 1 + ((static_cast<std::size_t>(data[1]) << 8 | data[2]) % 4096);
  const std::size_t n = (size - 3) / 12;
  std::vector<float> xyz(3 * n);
  if (n > 0) std::memcpy(xyz.data(), data + 3, 12 * n);
  hitpr::PointCloud cloud(std::move(xyz), {});
  auto out = hitpr::pointcloud::Preprocess(cloud, *pipeline);
  if (out.ok()) {
    if (out->size() != pipeline->num_points) __builtin_trap();
    for (float v : out->xyz())
      if (!std::isfinite(v)) __builtin_trap();
  }
  return 0;
}
