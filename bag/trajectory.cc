#include "bag/trajectory.h"

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr::bag {
namespace {

using pointcloud::Pose;

Eigen::Quaterniond Q(const Pose& p) {
  return Eigen::Quaterniond(p.orientation[0], p.orientation[1], p.orientation[2], p.orientation[3]);
}
Eigen::Vector3d P(const Pose& p) { return {p.position[0], p.position[1], p.position[2]}; }
Pose Make(const Eigen::Vector3d& t, Eigen::Quaterniond q) {
  q.normalize();
  Pose p;
  p.position = {t.x(), t.y(), t.z()};
  p.orientation = {q.w(), q.x(), q.y(), q.z()};
  return p;
}
std::string Frame(const std::string& f) { return !f.empty() && f[0] == '/' ? f.substr(1) : f; }

absl::Status CheckPose(const Pose& p, const std::string& where) {
  double n = 0;
  for (double v : p.orientation) n += v * v;
  for (double v : p.position) {
    if (!std::isfinite(v)) return absl::InvalidArgumentError(where + ": a non-finite position");
  }
  if (!std::isfinite(n) || n < 1e-12) {
    return absl::InvalidArgumentError(where + ": the orientation is not a rotation");
  }
  return absl::OkStatus();
}

}  // namespace

Pose Compose(const Pose& a, const Pose& b) { return Make(P(a) + Q(a) * P(b), Q(a) * Q(b)); }
Pose Inverse(const Pose& a) {
  const Eigen::Quaterniond qi = Q(a).conjugate();
  return Make(-(qi * P(a)), qi);
}

void Trajectory::Finish() {
  std::stable_sort(samples_.begin(), samples_.end(),
                   [](const Sample& a, const Sample& b) { return a.t < b.t; });
  std::vector<Sample> out;
  for (const Sample& s : samples_) {
    if (!out.empty() && out.back().t == s.t) {
      out.back() = s;
    } else {
      out.push_back(s);
    }
  }
  samples_ = std::move(out);
}

std::optional<Pose> Trajectory::At(int64_t t, int64_t max_gap_ns) const {
  constexpr int64_t kEdge = 1'000'000;  // 1 ms
  if (samples_.empty()) return std::nullopt;
  auto hi = std::lower_bound(samples_.begin(), samples_.end(), t,
                             [](const Sample& s, int64_t v) { return s.t < v; });
  if (hi != samples_.end() && hi->t == t) return hi->pose;
  if (hi == samples_.begin()) {
    if (hi->t - t <= kEdge) return hi->pose;
    return std::nullopt;
  }
  auto lo = hi - 1;
  if (hi == samples_.end()) {
    if (t - lo->t <= kEdge) return lo->pose;
    return std::nullopt;
  }
  if (t - lo->t > max_gap_ns || hi->t - t > max_gap_ns) return std::nullopt;
  const double u = static_cast<double>(t - lo->t) / static_cast<double>(hi->t - lo->t);
  return Make((1 - u) * P(lo->pose) + u * P(hi->pose), Q(lo->pose).slerp(u, Q(hi->pose)));
}

void TfTree::Add(const PoseMessage& m, bool is_static) {
  Edge& e = edges_[Frame(m.child_frame_id)];
  e.parent = Frame(m.frame_id);
  if (is_static) {
    e.is_static = true;
    e.fixed = m.pose;
  } else {
    e.moving.Add(m.stamp_ns, m.pose);
  }
}

void TfTree::Finish() {
  for (auto& [child, e] : edges_) e.moving.Finish();
}

absl::StatusOr<std::vector<std::pair<std::string, Pose>>> TfTree::Chain(const std::string& frame,
                                                                        int64_t t,
                                                                        int64_t max_gap_ns) const {
  std::vector<std::pair<std::string, Pose>> chain;
  std::string f = Frame(frame);
  Pose acc;  // the frame in f
  chain.push_back({f, acc});
  for (std::size_t depth = 0; depth < 1000; ++depth) {
    auto it = edges_.find(f);
    if (it == edges_.end()) return chain;
    const Edge& e = it->second;
    std::optional<Pose> step =
        e.is_static ? std::optional<Pose>(e.fixed) : e.moving.At(t, max_gap_ns);
    if (!step) {
      return absl::NotFoundError(absl::StrCat("no transform ", Quoted(e.parent), " -> ", Quoted(f),
                                              " within ", max_gap_ns / 1e9, " s of stamp ",
                                              t / 1e9));
    }
    acc = Compose(*step, acc);
    f = e.parent;
    chain.push_back({f, acc});
  }
  return absl::InvalidArgumentError("the transform tree has a cycle");
}

absl::StatusOr<Pose> TfTree::Lookup(const std::string& fixed_frame, const std::string& frame,
                                    int64_t t, int64_t max_gap_ns) const {
  HITPR_ASSIGN_OR_RETURN(auto up, Chain(frame, t, max_gap_ns));
  HITPR_ASSIGN_OR_RETURN(auto fixed_up, Chain(fixed_frame, t, max_gap_ns));
  for (const auto& [anc, frame_in_anc] : up) {
    for (const auto& [anc2, fixed_in_anc] : fixed_up) {
      if (anc == anc2) return Compose(Inverse(fixed_in_anc), frame_in_anc);
    }
  }
  return absl::NotFoundError(absl::StrCat("frames ", Quoted(Frame(frame)), " and ",
                                          Quoted(Frame(fixed_frame)),
                                          " are not connected in the bag's /tf tree"));
}

absl::StatusOr<PoseFileFormat> ParsePoseFileFormat(const std::string& name) {
  if (name == "tum") return PoseFileFormat::kTum;
  if (name == "csv") return PoseFileFormat::kCsv;
  if (name == "kitti") return PoseFileFormat::kKitti;
  return absl::InvalidArgumentError(
      absl::StrCat("pose file format ", Quoted(name), "; expected tum, csv or kitti"));
}

absl::StatusOr<PoseFile> ReadPoseFile(const std::string& path, PoseFileFormat format) {
  std::ifstream in(path);
  if (!in) return absl::NotFoundError(absl::StrCat(Quoted(path), ": cannot open the pose file"));
  PoseFile out;
  std::string line;
  int line_no = 0;
  std::vector<int> cols;  // csv: t x y z qx qy qz qw column indices
  while (std::getline(in, line)) {
    ++line_no;
    const std::string where = absl::StrCat(path, " line ", line_no);
    absl::string_view s = absl::StripAsciiWhitespace(line);
    if (s.empty() || s[0] == '#') continue;
    std::vector<std::string> parts;
    if (format == PoseFileFormat::kCsv) {
      for (auto p : absl::StrSplit(s, ',')) parts.emplace_back(absl::StripAsciiWhitespace(p));
    } else {
      for (auto p : SplitWhitespace(s)) parts.emplace_back(p);
    }
    if (format == PoseFileFormat::kCsv && cols.empty()) {
      const std::vector<std::vector<std::string>> names = {
          {"t", "time", "timestamp", "stamp"}, {"x"}, {"y"}, {"z"}, {"qx"}, {"qy"}, {"qz"}, {"qw"}};
      for (const auto& alts : names) {
        int found = -1;
        for (std::size_t i = 0; i < parts.size(); ++i) {
          if (std::find(alts.begin(), alts.end(), absl::AsciiStrToLower(parts[i])) != alts.end()) {
            found = static_cast<int>(i);
          }
        }
        if (found < 0) {
          return absl::InvalidArgumentError(
              absl::StrCat(where, ": the header has no column ", alts[0],
                           "; expected columns t (or time, timestamp), x, y, z, qx, qy, qz, qw"));
        }
        cols.push_back(found);
      }
      continue;
    }
    std::vector<double> v;
    for (const auto& p : parts) {
      HITPR_ASSIGN_OR_RETURN(double d, ParseDouble(p, where));
      v.push_back(d);
    }
    Pose pose;
    if (format == PoseFileFormat::kKitti) {
      if (v.size() != 12) {
        return absl::InvalidArgumentError(
            absl::StrCat(where, ": ", v.size(), " values; expected 12 (a 3x4 matrix, row-major)"));
      }
      std::array<double, 12> m;
      std::copy(v.begin(), v.end(), m.begin());
      HITPR_ASSIGN_OR_RETURN(pose, pointcloud::PoseFromMatrix3x4(m, where));
      out.by_index.push_back(pose);
      continue;
    }
    double t = 0;
    if (format == PoseFileFormat::kTum) {
      if (v.size() != 8) {
        return absl::InvalidArgumentError(absl::StrCat(
            where, ": ", v.size(), " values; expected 8 (timestamp tx ty tz qx qy qz qw)"));
      }
      t = v[0];
      pose.position = {v[1], v[2], v[3]};
      pose.orientation = {v[7], v[4], v[5], v[6]};
    } else {
      const int need = *std::max_element(cols.begin(), cols.end()) + 1;
      if (static_cast<int>(v.size()) < need) {
        return absl::InvalidArgumentError(
            absl::StrCat(where, ": ", v.size(), " values; the header names ", need, " columns"));
      }
      t = v[cols[0]];
      pose.position = {v[cols[1]], v[cols[2]], v[cols[3]]};
      pose.orientation = {v[cols[7]], v[cols[4]], v[cols[5]], v[cols[6]]};
    }
    HITPR_RETURN_IF_ERROR(CheckPose(pose, where));
    pose = Make(P(pose), Q(pose));
    if (!std::isfinite(t) || std::fabs(t) > 9e9) {
      return absl::InvalidArgumentError(
          absl::StrCat(where, ": timestamp ", t, " s; expected seconds"));
    }
    out.stamped.Add(static_cast<int64_t>(std::llround(t * 1e9)), pose);
  }
  out.stamped.Finish();
  if (out.stamped.empty() && out.by_index.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(Quoted(path), ": no poses"));
  }
  return out;
}

bool KeyframeSelector::Accept(const Pose& pose) {
  if (last_seen_) {
    travelled_ += (P(pose) - P(*last_seen_)).norm();
  }
  last_seen_ = pose;
  bool keep = !last_kept_.has_value() || !options_.enabled();
  if (!keep && options_.every_m > 0 && travelled_ >= options_.every_m) keep = true;
  if (!keep && options_.every_deg > 0) {
    const double deg = Q(*last_kept_).angularDistance(Q(pose)) * 180.0 / M_PI;
    if (deg >= options_.every_deg) keep = true;
  }
  if (keep) {
    last_kept_ = pose;
    travelled_ = 0;
  }
  return keep;
}

}  // namespace hitpr::bag
