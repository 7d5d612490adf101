#include "bag/messages.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "common/status.h"

namespace hitpr::bag {
namespace {

constexpr uint32_t kMaxFields = 64;
constexpr uint32_t kMaxTransforms = 100'000;

// Reads one message: ROS 1 (packed little-endian) or CDR (aligned, either byte order, after
// a 4-byte encapsulation header that alignment counts from).
class Reader {
 public:
  Reader(absl::string_view bytes, Encoding encoding, const std::string& what)
      : b_(bytes), cdr_(encoding == Encoding::kCdr), what_(what) {}

  absl::Status Begin() {
    if (!cdr_) return absl::OkStatus();
    if (b_.size() < 4) return Error("the CDR encapsulation header", 4);
    const auto kind = static_cast<unsigned char>(b_[1]);
    if (b_[0] != 0 || (kind != 0 && kind != 1)) {
      return absl::InvalidArgumentError(
          absl::StrCat(what_, ": CDR encapsulation 0x",
                       absl::Hex(static_cast<unsigned char>(b_[0]), absl::kZeroPad2),
                       absl::Hex(kind, absl::kZeroPad2),
                       "; expected plain CDR, big- (0x0000) or little-endian (0x0001)"));
    }
    swap_ = kind == 0;  // this host is little-endian
    origin_ = pos_ = 4;
    return absl::OkStatus();
  }

  template <typename T>
  absl::Status Read(T* v, const char* field) {
    if (cdr_) {
      const std::size_t a = std::min<std::size_t>(sizeof(T), 8);
      const std::size_t rel = pos_ - origin_;
      const std::size_t pad = (a - rel % a) % a;
      if (b_.size() - pos_ < pad) return Error(field, pad + sizeof(T));
      pos_ += pad;
    }
    if (b_.size() - pos_ < sizeof(T)) return Error(field, sizeof(T));
    unsigned char tmp[sizeof(T)];
    std::memcpy(tmp, b_.data() + pos_, sizeof(T));
    if (swap_) std::reverse(tmp, tmp + sizeof(T));
    std::memcpy(v, tmp, sizeof(T));
    pos_ += sizeof(T);
    return absl::OkStatus();
  }

  // A length-prefixed run of `n` bytes (the prefix read by the caller).
  absl::Status Bytes(uint32_t n, absl::string_view* out, const char* field) {
    if (b_.size() - pos_ < n) return Error(field, n);
    *out = b_.substr(pos_, n);
    pos_ += n;
    return absl::OkStatus();
  }

  absl::Status String(std::string* out, const char* field) {
    uint32_t n = 0;
    HITPR_RETURN_IF_ERROR(Read(&n, field));
    absl::string_view s;
    HITPR_RETURN_IF_ERROR(Bytes(n, &s, field));
    // CDR strings carry their terminating NUL in the length; ROS 1 strings do not.
    if (cdr_ && !s.empty() && s.back() == '\0') s.remove_suffix(1);
    out->assign(s.data(), s.size());
    return absl::OkStatus();
  }

  absl::Status Stamp(int64_t* ns) {
    if (cdr_) {
      int32_t sec = 0;
      uint32_t nsec = 0;
      HITPR_RETURN_IF_ERROR(Read(&sec, "header.stamp.sec"));
      HITPR_RETURN_IF_ERROR(Read(&nsec, "header.stamp.nanosec"));
      *ns = int64_t{sec} * 1'000'000'000 + nsec;
    } else {
      uint32_t sec = 0, nsec = 0;
      HITPR_RETURN_IF_ERROR(Read(&sec, "header.stamp.secs"));
      HITPR_RETURN_IF_ERROR(Read(&nsec, "header.stamp.nsecs"));
      *ns = int64_t{sec} * 1'000'000'000 + nsec;
    }
    return absl::OkStatus();
  }

  absl::Status Header(int64_t* stamp_ns, std::string* frame_id) {
    if (!cdr_) {
      uint32_t seq = 0;
      HITPR_RETURN_IF_ERROR(Read(&seq, "header.seq"));
    }
    HITPR_RETURN_IF_ERROR(Stamp(stamp_ns));
    return String(frame_id, "header.frame_id");
  }

  // geometry_msgs/Point (or Vector3) then Quaternion: 7 float64, x y z then x y z w.
  absl::Status Pose(pointcloud::Pose* p) {
    const char* names[7] = {"position.x",    "position.y",    "position.z",   "orientation.x",
                            "orientation.y", "orientation.z", "orientation.w"};
    double v[7];
    for (int i = 0; i < 7; ++i) HITPR_RETURN_IF_ERROR(Read(&v[i], names[i]));
    for (int i = 0; i < 7; ++i) {
      if (!std::isfinite(v[i])) {
        return absl::InvalidArgumentError(
            absl::StrCat(what_, ": pose ", names[i], " is ", v[i], "; expected a finite value"));
      }
    }
    const double norm = std::sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]);
    if (norm < 1e-9) {
      return absl::InvalidArgumentError(
          absl::StrCat(what_, ": pose orientation is a zero quaternion; expected a rotation"));
    }
    p->position = {v[0], v[1], v[2]};
    p->orientation = {v[6] / norm, v[3] / norm, v[4] / norm, v[5] / norm};
    return absl::OkStatus();
  }

  absl::Status Error(const char* field, std::size_t need) const {
    return absl::InvalidArgumentError(absl::StrCat(what_, ": truncated at byte ", pos_, " reading ",
                                                   field, " (", need, " bytes needed, ",
                                                   b_.size() - pos_, " left)"));
  }

 private:
  absl::string_view b_;
  bool cdr_;
  bool swap_ = false;
  std::size_t pos_ = 0, origin_ = 0;
  const std::string& what_;
};

bool TypeIs(absl::string_view type, absl::string_view pkg, absl::string_view name) {
  // "pkg/Name" (ROS 1) or "pkg/msg/Name" (ROS 2).
  return type == absl::StrCat(pkg, "/", name) || type == absl::StrCat(pkg, "/msg/", name);
}

}  // namespace

PointCloud2View CloudMessage::view() const {
  PointCloud2View v;
  v.height = height;
  v.width = width;
  v.fields = fields;
  v.is_bigendian = is_bigendian;
  v.point_step = point_step;
  v.row_step = row_step;
  v.data = data;
  v.is_dense = is_dense;
  return v;
}

bool IsCloudType(absl::string_view type) { return TypeIs(type, "sensor_msgs", "PointCloud2"); }
bool IsPoseType(absl::string_view type) {
  return TypeIs(type, "nav_msgs", "Odometry") || TypeIs(type, "geometry_msgs", "PoseStamped");
}
bool IsTfType(absl::string_view type) {
  return TypeIs(type, "tf2_msgs", "TFMessage") || type == "tf/tfMessage";
}

absl::StatusOr<CloudMessage> DecodeCloud(absl::string_view bytes, Encoding encoding,
                                         const std::string& what) {
  Reader r(bytes, encoding, what);
  CloudMessage m;
  HITPR_RETURN_IF_ERROR(r.Begin());
  HITPR_RETURN_IF_ERROR(r.Header(&m.stamp_ns, &m.frame_id));
  HITPR_RETURN_IF_ERROR(r.Read(&m.height, "height"));
  HITPR_RETURN_IF_ERROR(r.Read(&m.width, "width"));
  uint32_t n = 0;
  HITPR_RETURN_IF_ERROR(r.Read(&n, "fields"));
  if (n > kMaxFields) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": ", n, " point fields; at most ", kMaxFields));
  }
  m.fields.resize(n);
  for (PointField& f : m.fields) {
    uint8_t datatype = 0;
    HITPR_RETURN_IF_ERROR(r.String(&f.name, "fields.name"));
    HITPR_RETURN_IF_ERROR(r.Read(&f.offset, "fields.offset"));
    HITPR_RETURN_IF_ERROR(r.Read(&datatype, "fields.datatype"));
    HITPR_RETURN_IF_ERROR(r.Read(&f.count, "fields.count"));
    f.datatype = datatype;
  }
  uint8_t flag = 0;
  HITPR_RETURN_IF_ERROR(r.Read(&flag, "is_bigendian"));
  m.is_bigendian = flag != 0;
  HITPR_RETURN_IF_ERROR(r.Read(&m.point_step, "point_step"));
  HITPR_RETURN_IF_ERROR(r.Read(&m.row_step, "row_step"));
  uint32_t size = 0;
  HITPR_RETURN_IF_ERROR(r.Read(&size, "data"));
  absl::string_view data;
  HITPR_RETURN_IF_ERROR(r.Bytes(size, &data, "data"));
  m.data.assign(data.data(), data.size());
  HITPR_RETURN_IF_ERROR(r.Read(&flag, "is_dense"));
  m.is_dense = flag != 0;
  return m;
}

absl::StatusOr<PoseMessage> DecodePose(absl::string_view type, absl::string_view bytes,
                                       Encoding encoding, const std::string& what) {
  const bool odometry = TypeIs(type, "nav_msgs", "Odometry");
  if (!odometry && !TypeIs(type, "geometry_msgs", "PoseStamped")) {
    return absl::InvalidArgumentError(absl::StrCat(
        what, ": type ", type, "; expected nav_msgs/Odometry or geometry_msgs/PoseStamped"));
  }
  Reader r(bytes, encoding, what);
  PoseMessage m;
  HITPR_RETURN_IF_ERROR(r.Begin());
  HITPR_RETURN_IF_ERROR(r.Header(&m.stamp_ns, &m.frame_id));
  if (odometry) HITPR_RETURN_IF_ERROR(r.String(&m.child_frame_id, "child_frame_id"));
  HITPR_RETURN_IF_ERROR(r.Pose(&m.pose));
  return m;
}

absl::StatusOr<std::vector<PoseMessage>> DecodeTf(absl::string_view bytes, Encoding encoding,
                                                  const std::string& what) {
  Reader r(bytes, encoding, what);
  HITPR_RETURN_IF_ERROR(r.Begin());
  uint32_t n = 0;
  HITPR_RETURN_IF_ERROR(r.Read(&n, "transforms"));
  if (n > kMaxTransforms || n > bytes.size() / 56) {  // 7 float64 each at least
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": ", n, " transforms in ", bytes.size(), " bytes"));
  }
  std::vector<PoseMessage> out(n);
  for (PoseMessage& m : out) {
    HITPR_RETURN_IF_ERROR(r.Header(&m.stamp_ns, &m.frame_id));
    HITPR_RETURN_IF_ERROR(r.String(&m.child_frame_id, "child_frame_id"));
    HITPR_RETURN_IF_ERROR(r.Pose(&m.pose));
  }
  return out;
}

}  // namespace hitpr::bag
