#pragma once

// The sensor_msgs/PointCloud2 layout without ROS headers: a robot forwards `msg.data` and the
// field table as its driver wrote them, and hitpr reads x, y, z and an intensity out of it.
// Used by the server (the wire's POINTCLOUD2 layout), the client (the same struct to the wire,
// bytes untouched) and the bag readers.

#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "common/point_cloud.h"

namespace hitpr {

// sensor_msgs/PointField datatypes (the numbers are the message's constants).
enum class PointFieldType : uint8_t {
  kInt8 = 1,
  kUint8 = 2,
  kInt16 = 3,
  kUint16 = 4,
  kInt32 = 5,
  kUint32 = 6,
  kFloat32 = 7,
  kFloat64 = 8,
};

// Bytes of one element of `datatype` (1..8); 0 for any other number.
int PointFieldSize(uint32_t datatype);

// One sensor_msgs/PointField: `count` elements of `datatype` at byte `offset` of each point.
struct PointField {
  std::string name;
  uint32_t offset = 0;
  uint32_t datatype = 0;  // a PointFieldType number; others are refused
  uint32_t count = 1;
};

// A PointCloud2 message as the driver filled it. `data` is not owned: height rows of
// row_step bytes, each holding width points of point_step bytes.
struct PointCloud2View {
  uint32_t height = 1;
  uint32_t width = 0;
  std::vector<PointField> fields;
  bool is_bigendian = false;
  uint32_t point_step = 0;
  uint32_t row_step = 0;
  std::string_view data;
  bool is_dense = false;  // informational: non-finite points are dropped either way
};

struct PointCloud2Options {
  // Names the input in every error ("cloud", "bag.bag topic /points message 12").
  std::string what = "cloud";
  // At most this many points (height x width, before dropping); checked before allocation.
  int64_t max_points = 10'000'000;
  // Read an intensity (the first field present of kIntensityNames) into the cloud.
  bool intensity = true;
};

// Field names read as intensity, in order of preference: "intensity" (Velodyne, Ouster,
// Hesai, Livox drivers), "reflectivity" (Ouster), "remission" (SemanticKITTI-style), "i".
inline constexpr std::string_view kIntensityNames[] = {"intensity", "reflectivity", "remission",
                                                       "i"};

struct PointCloud2Stats {
  uint64_t points = 0;          // height x width
  uint64_t non_finite = 0;      // dropped: x, y, z or the intensity NaN or infinite
  std::string intensity_field;  // the field read as intensity; empty when none
};

// Checks the layout and decodes it. InvalidArgument naming the field (`what`.fields[i] 'name')
// for: a layout that lies (a field past point_step, two fields that overlap, row_step below
// width x point_step, data of another length than row_step x height), an unknown datatype, a
// count of 0, x/y/z missing, repeated or not float32/float64 with count 1, no points, more
// than max_points. Non-finite points are dropped and counted in `stats`; a cloud with no
// finite point is InvalidArgument too. Big-endian data is byte-swapped. Intensities of any
// datatype become float32 values (the first element when count > 1). Thread-safe (pure).
absl::StatusOr<PointCloud> DecodePointCloud2(const PointCloud2View& cloud,
                                             const PointCloud2Options& options,
                                             PointCloud2Stats* stats = nullptr);

// `cloud` as a dense little-endian PointCloud2: fields x, y, z (and intensity when it has
// one) float32 at offsets 0, 4, 8 (12), height 1. `storage` receives the bytes `data` views.
PointCloud2View EncodePointCloud2(const PointCloud& cloud, std::string* storage);

}  // namespace hitpr
