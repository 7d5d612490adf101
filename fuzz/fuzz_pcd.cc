// PCD parser (ascii and binary): any bytes give a cloud or an error, never a crash, a leak
// or an allocation beyond what the bytes can back.
#include <cstddef>
#include <cstdint>

#include "pointcloud/io.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  absl::string_view bytes(reinterpret_cast<const char*>(data), size);
  auto cloud = hitpr::pointcloud::ParsePcd(bytes, "fuzz.pcd");
  if (cloud.ok()) {
    // What parses must serialise and parse back to the same number of points.
    auto again =
        hitpr::pointcloud::ParsePcd(hitpr::pointcloud::SerializePcd(*cloud, true), "again.pcd");
    if (!again.ok() || again->size() != cloud->size()) __builtin_trap();
  }
  return 0;
}
