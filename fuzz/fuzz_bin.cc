// KITTI (float32 x y z i) and PointNetVLAD (float64 x y z) .bin parsers.
#include <cstddef>
#include <cstdint>

#include "pointcloud/io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  absl::string_view bytes(reinterpret_cast<const char*>(data), size);
  auto kitti = hitpr::pointcloud::ParseKittiBin(bytes, "fuzz.bin");
  if (kitti.ok() && kitti->size() * 16 != size) __builtin_trap();
  auto pnv = hitpr::pointcloud::ParsePnvBin(bytes, "fuzz_pnv.bin");
  (void)pnv;
  return 0;
}
