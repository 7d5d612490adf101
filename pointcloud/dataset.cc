#include "pointcloud/dataset.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <map>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr::pointcloud {

namespace fs = std::filesystem;

absl::StatusOr<DatasetFormat> ParseDatasetFormat(absl::string_view name) {
  const std::string n = absl::AsciiStrToLower(name);
  if (n == "kitti-bev") return DatasetFormat::kKittiBev;
  if (n == "kitti") return DatasetFormat::kKitti;
  if (n == "pnv") return DatasetFormat::kPnv;
  if (n == "files") return DatasetFormat::kFiles;
  return absl::InvalidArgumentError(absl::StrCat(
      "dataset format '", name, "' is unknown; expected kitti-bev, kitti, pnv or files"));
}

const char* DatasetFormatName(DatasetFormat format) {
  switch (format) {
    case DatasetFormat::kKittiBev:
      return "kitti-bev";
    case DatasetFormat::kKitti:
      return "kitti";
    case DatasetFormat::kPnv:
      return "pnv";
    case DatasetFormat::kFiles:
      return "files";
  }
  return "unknown";
}

absl::StatusOr<DatasetSpec> ParseDatasetSpec(absl::string_view spec) {
  const auto colon = spec.find(':');
  if (colon == absl::string_view::npos || colon == 0 || colon + 1 == spec.size()) {
    return absl::InvalidArgumentError(
        absl::StrCat("dataset '", spec,
                     "': expected FORMAT:PATH or FORMAT:PATH#FIRST-LAST (e.g. kitti-bev:00)"));
  }
  DatasetSpec out;
  HITPR_ASSIGN_OR_RETURN(out.format, ParseDatasetFormat(spec.substr(0, colon)));
  absl::string_view path = spec.substr(colon + 1);
  const auto hash = path.rfind('#');
  if (hash != absl::string_view::npos) {
    const absl::string_view range = path.substr(hash + 1);
    const auto dash = range.find('-');
    int64_t first = 0, last = 0;
    const auto digits = [](absl::string_view t) {
      return !t.empty() &&
             std::all_of(t.begin(), t.end(), [](char c) { return c >= '0' && c <= '9'; });
    };
    if (dash != absl::string_view::npos && digits(range.substr(0, dash)) &&
        digits(range.substr(dash + 1)) && absl::SimpleAtoi(range.substr(0, dash), &first) &&
        absl::SimpleAtoi(range.substr(dash + 1), &last)) {
      if (last < first) {
        return absl::InvalidArgumentError(absl::StrCat("dataset '", spec, "': frame range ", range,
                                                       " is empty; expected FIRST <= LAST"));
      }
      out.first = first;
      out.last = last;
      path = path.substr(0, hash);
    }
  }
  out.path = std::string(path);
  return out;
}

absl::StatusOr<Dataset> OpenDatasetSpec(const DatasetSpec& spec) {
  HITPR_ASSIGN_OR_RETURN(Dataset ds, OpenDataset(spec.format, spec.path));
  if (!spec.ranged()) return ds;
  const auto n = static_cast<int64_t>(ds.frames.size());
  if (spec.first >= n) {
    return absl::InvalidArgumentError(absl::StrCat("dataset ", spec.path,
                                                   ": frame range starts at ", spec.first,
                                                   " but it has ", n, " frames"));
  }
  const int64_t end = spec.last < 0 ? n : std::min(n, spec.last + 1);
  ds.frames = std::vector<Frame>(ds.frames.begin() + spec.first, ds.frames.begin() + end);
  return ds;
}

absl::StatusOr<Dataset> OpenDatasetSpec(absl::string_view spec) {
  HITPR_ASSIGN_OR_RETURN(DatasetSpec parsed, ParseDatasetSpec(spec));
  return OpenDatasetSpec(parsed);
}

std::array<double, 4> QuaternionFromRotation(const std::array<double, 9>& r) {
  // Shepperd's method: pick the largest diagonal term for numerical stability.
  const double tr = r[0] + r[4] + r[8];
  double w, x, y, z;
  if (tr > 0) {
    const double s = std::sqrt(tr + 1.0) * 2;
    w = 0.25 * s;
    x = (r[7] - r[5]) / s;
    y = (r[2] - r[6]) / s;
    z = (r[3] - r[1]) / s;
  } else if (r[0] > r[4] && r[0] > r[8]) {
    const double s = std::sqrt(1.0 + r[0] - r[4] - r[8]) * 2;
    w = (r[7] - r[5]) / s;
    x = 0.25 * s;
    y = (r[1] + r[3]) / s;
    z = (r[2] + r[6]) / s;
  } else if (r[4] > r[8]) {
    const double s = std::sqrt(1.0 + r[4] - r[0] - r[8]) * 2;
    w = (r[2] - r[6]) / s;
    x = (r[1] + r[3]) / s;
    y = 0.25 * s;
    z = (r[5] + r[7]) / s;
  } else {
    const double s = std::sqrt(1.0 + r[8] - r[0] - r[4]) * 2;
    w = (r[3] - r[1]) / s;
    x = (r[2] + r[6]) / s;
    y = (r[5] + r[7]) / s;
    z = 0.25 * s;
  }
  const double n = std::sqrt(w * w + x * x + y * y + z * z);
  const double sign = w < 0 ? -1.0 : 1.0;
  return {sign * w / n, sign * x / n, sign * y / n, sign * z / n};
}

absl::StatusOr<Pose> PoseFromMatrix3x4(const std::array<double, 12>& m, absl::string_view what) {
  for (double v : m) {
    if (!std::isfinite(v)) {
      return absl::InvalidArgumentError(absl::StrCat(what, ": pose has a non-finite value"));
    }
  }
  std::array<double, 9> r = {m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]};
  const double det = r[0] * (r[4] * r[8] - r[5] * r[7]) - r[1] * (r[3] * r[8] - r[5] * r[6]) +
                     r[2] * (r[3] * r[7] - r[4] * r[6]);
  if (std::fabs(det - 1.0) > 1e-2) {
    return absl::InvalidArgumentError(
        absl::StrCat(what, ": pose rotation has determinant ", det, "; expected 1"));
  }
  Pose p;
  p.position = {m[3], m[7], m[11]};
  p.orientation = QuaternionFromRotation(r);
  return p;
}

namespace {

// Reads lines of 12 numbers (3x4 row-major matrices).
absl::StatusOr<std::vector<std::array<double, 12>>> ReadMatrices(const std::string& path) {
  HITPR_ASSIGN_OR_RETURN(std::string text, ReadFileToString(path));
  std::vector<std::array<double, 12>> out;
  int line_no = 0;
  for (absl::string_view line : absl::StrSplit(text, '\n')) {
    ++line_no;
    std::vector<absl::string_view> tok = SplitWhitespace(line);
    if (tok.empty()) continue;
    if (tok.size() != 12) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": line ", line_no, " has ", tok.size(),
                                                     " values; expected 12 (a 3x4 pose)"));
    }
    std::array<double, 12> m;
    for (int k = 0; k < 12; ++k) {
      if (!absl::SimpleAtod(tok[k], &m[k])) {
        return absl::InvalidArgumentError(absl::StrCat(path, ": line ", line_no, " value ", k + 1,
                                                       " '", tok[k], "' is not a number"));
      }
    }
    out.push_back(m);
  }
  return out;
}

using Mat4 = std::array<double, 16>;

Mat4 ToMat4(const std::array<double, 12>& m) {
  return {m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8], m[9], m[10], m[11], 0, 0, 0, 1};
}
Mat4 Mul(const Mat4& a, const Mat4& b) {
  Mat4 c{};
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j)
      for (int k = 0; k < 4; ++k) c[4 * i + j] += a[4 * i + k] * b[4 * k + j];
  return c;
}
Mat4 InverseRigid(const Mat4& a) {
  Mat4 r{};
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) r[4 * i + j] = a[4 * j + i];
  for (int i = 0; i < 3; ++i)
    r[4 * i + 3] = -(r[4 * i] * a[3] + r[4 * i + 1] * a[7] + r[4 * i + 2] * a[11]);
  r[15] = 1;
  return r;
}
std::array<double, 12> To3x4(const Mat4& m) {
  std::array<double, 12> o;
  std::copy(m.begin(), m.begin() + 12, o.begin());
  return o;
}

std::vector<fs::path> ListFiles(const fs::path& dir, std::initializer_list<const char*> exts) {
  std::vector<fs::path> files;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (!e.is_regular_file()) continue;
    const std::string ext = absl::AsciiStrToLower(e.path().extension().string());
    for (const char* x : exts)
      if (ext == x) files.push_back(e.path());
  }
  std::sort(files.begin(), files.end());
  return files;
}

absl::Status RequireDir(const fs::path& dir, absl::string_view what) {
  std::error_code ec;
  if (!fs::is_directory(dir, ec)) {
    return absl::NotFoundError(absl::StrCat(dir.string(), ": not a directory (", what, ")"));
  }
  return absl::OkStatus();
}

int64_t NumberFromStem(const fs::path& p, int64_t fallback) {
  int64_t v;
  return absl::SimpleAtoi(p.stem().string(), &v) ? v : fallback;
}

// The 12 numbers after `key` on the first line of `path` that starts with it; NotFound when no
// line does.
absl::StatusOr<std::array<double, 12>> ReadCalibration(const std::string& path,
                                                       absl::string_view key) {
  HITPR_ASSIGN_OR_RETURN(std::string calib, ReadFileToString(path));
  for (absl::string_view line : absl::StrSplit(calib, '\n')) {
    if (!absl::StartsWith(line, key)) continue;
    std::vector<absl::string_view> tok = SplitWhitespace(line.substr(key.size()));
    if (tok.size() != 12) {
      return absl::InvalidArgumentError(
          absl::StrCat(path, ": '", key, "' has ", tok.size(), " values; expected 12"));
    }
    std::array<double, 12> m;
    for (int k = 0; k < 12; ++k) {
      if (!absl::SimpleAtod(tok[k], &m[k]) || !std::isfinite(m[k])) {
        return absl::InvalidArgumentError(
            absl::StrCat(path, ": '", key, "' value '", tok[k], "' is not a finite number"));
      }
    }
    return m;
  }
  return absl::NotFoundError(absl::StrCat(path, ": no line starts with '", key, "'"));
}

absl::Status OpenKittiBev(Dataset& ds) {
  const fs::path root(ds.root);
  HITPR_RETURN_IF_ERROR(RequireDir(root / "imgs", "a kitti-bev sequence has imgs/"));
  auto files = ListFiles(root / "imgs", {".png"});
  if (files.empty()) {
    return absl::NotFoundError(absl::StrCat((root / "imgs").string(), ": no .png frames"));
  }
  std::vector<std::array<double, 12>> poses;
  if (fs::exists(root / "pose.txt")) {
    HITPR_ASSIGN_OR_RETURN(poses, ReadMatrices((root / "pose.txt").string()));
  }
  ds.cloud_format = CloudFormat::kBevPng;
  for (std::size_t i = 0; i < files.size(); ++i) {
    Frame f;
    f.path = files[i].string();
    f.key = files[i].filename().string();
    f.index = NumberFromStem(files[i], static_cast<int64_t>(i));
    f.timestamp = 0.1 * static_cast<double>(f.index);  // KITTI scans at 10 Hz
    if (!poses.empty()) {
      if (f.index < 0 || static_cast<std::size_t>(f.index) >= poses.size()) {
        return absl::InvalidArgumentError(absl::StrCat((root / "pose.txt").string(), ": has ",
                                                       poses.size(), " poses; frame ", f.key,
                                                       " needs line ", f.index + 1));
      }
      HITPR_ASSIGN_OR_RETURN(f.pose, PoseFromMatrix3x4(poses[f.index], f.key));
    }
    ds.frames.push_back(std::move(f));
  }
  return absl::OkStatus();
}

absl::Status OpenKitti(Dataset& ds) {
  const fs::path root(ds.root);
  HITPR_RETURN_IF_ERROR(RequireDir(root / "velodyne", "a KITTI sequence has velodyne/"));
  auto files = ListFiles(root / "velodyne", {".bin"});
  if (files.empty()) {
    return absl::NotFoundError(absl::StrCat((root / "velodyne").string(), ": no .bin scans"));
  }
  ds.cloud_format = CloudFormat::kKittiBin;
  // Poses: camera-0 poses; with calib.txt's Tr (velodyne -> camera 0), the LiDAR pose in the
  // first LiDAR frame is Tr^-1 * P * Tr.
  std::vector<std::array<double, 12>> poses;
  fs::path pose_path = root / "poses.txt";
  if (!fs::exists(pose_path)) {
    pose_path = root.parent_path().parent_path() / "poses" / (root.filename().string() + ".txt");
  }
  if (fs::exists(pose_path)) {
    HITPR_ASSIGN_OR_RETURN(poses, ReadMatrices(pose_path.string()));
  }
  // The KITTI camera looks along the LiDAR's x; used when calib.txt has no Tr.
  static constexpr Mat4 kNominalTr = {0, -1, 0, 0, 0, 0, -1, 0, 1, 0, 0, 0, 0, 0, 0, 1};
  Mat4 tr = kNominalTr;
  if (fs::exists(root / "calib.txt")) {
    auto calib = ReadCalibration((root / "calib.txt").string(), "Tr:");
    const bool found = calib.ok();
    if (!found && !absl::IsNotFound(calib.status())) return calib.status();
    if (found) tr = ToMat4(*calib);
    if (!found && !poses.empty()) {
      ds.warnings.push_back(absl::StrCat(
          (root / "calib.txt").string(),
          ": no 'Tr:' line; assuming the nominal velodyne-to-camera axes (x_cam = -y_velo, "
          "y_cam = -z_velo, z_cam = x_velo) without the ~0.3 m lever arm"));
    }
  } else if (!poses.empty()) {
    tr = kNominalTr;
    ds.warnings.push_back(absl::StrCat(root.string(),
                                       ": no calib.txt; assuming the nominal velodyne-to-camera "
                                       "axes for the poses"));
  }
  const Mat4 tr_inv = InverseRigid(tr);
  std::vector<double> times;
  if (fs::exists(root / "times.txt")) {
    HITPR_ASSIGN_OR_RETURN(std::string text, ReadFileToString((root / "times.txt").string()));
    int line_no = 0;
    for (absl::string_view line : absl::StrSplit(text, '\n')) {
      ++line_no;
      line = absl::StripAsciiWhitespace(line);
      if (line.empty()) continue;
      double t;
      if (!absl::SimpleAtod(line, &t)) {
        return absl::InvalidArgumentError(absl::StrCat((root / "times.txt").string(), ": line ",
                                                       line_no, " '", line, "' is not a number"));
      }
      times.push_back(t);
    }
  }
  for (std::size_t i = 0; i < files.size(); ++i) {
    Frame f;
    f.path = files[i].string();
    f.key = files[i].filename().string();
    f.index = NumberFromStem(files[i], static_cast<int64_t>(i));
    const auto idx = static_cast<std::size_t>(f.index);
    if (!times.empty()) {
      if (idx >= times.size()) {
        return absl::InvalidArgumentError(absl::StrCat("times.txt has ", times.size(),
                                                       " lines; scan ", f.key, " needs ", idx + 1));
      }
      f.timestamp = times[idx];
    } else {
      f.timestamp = 0.1 * static_cast<double>(f.index);
    }
    if (!poses.empty()) {
      if (idx >= poses.size()) {
        return absl::InvalidArgumentError(absl::StrCat(pose_path.string(), ": has ", poses.size(),
                                                       " poses; scan ", f.key, " needs line ",
                                                       idx + 1));
      }
      const Mat4 lidar = Mul(Mul(tr_inv, ToMat4(poses[idx])), tr);
      HITPR_ASSIGN_OR_RETURN(f.pose, PoseFromMatrix3x4(To3x4(lidar), f.key));
    }
    ds.frames.push_back(std::move(f));
  }
  return absl::OkStatus();
}

// Splits a CSV header into lower-case column names -> index.
std::map<std::string, int> CsvColumns(absl::string_view header) {
  std::map<std::string, int> cols;
  int k = 0;
  for (absl::string_view c : absl::StrSplit(header, ',')) {
    cols[absl::AsciiStrToLower(absl::StripAsciiWhitespace(c))] = k++;
  }
  return cols;
}

absl::Status OpenPnv(Dataset& ds) {
  const fs::path root(ds.root);
  HITPR_RETURN_IF_ERROR(RequireDir(root, "a PointNetVLAD run folder"));
  std::vector<fs::path> csvs;
  for (const auto& p : ListFiles(root, {".csv"})) {
    if (absl::StartsWith(p.filename().string(), "pointcloud_locations_")) csvs.push_back(p);
  }
  if (csvs.empty()) {
    return absl::NotFoundError(
        absl::StrCat(root.string(),
                     ": no pointcloud_locations_*.csv (expected a PointNetVLAD run folder, "
                     "e.g. benchmark_datasets/oxford/2014-05-19-13-20-57)"));
  }
  const fs::path csv = csvs.front();
  const std::string suffix(absl::StripPrefix(csv.stem().string(), "pointcloud_locations_"));
  const fs::path clouds = root / ("pointcloud_" + suffix);
  HITPR_RETURN_IF_ERROR(RequireDir(clouds, "the submaps named by " + csv.filename().string()));
  HITPR_ASSIGN_OR_RETURN(std::string text, ReadFileToString(csv.string()));
  std::vector<absl::string_view> lines = absl::StrSplit(text, '\n', absl::SkipWhitespace());
  if (lines.empty()) return absl::InvalidArgumentError(absl::StrCat(csv.string(), ": empty"));
  auto cols = CsvColumns(lines[0]);
  if (!cols.count("timestamp") || !cols.count("northing") || !cols.count("easting")) {
    return absl::InvalidArgumentError(absl::StrCat(csv.string(), ": header '", lines[0],
                                                   "'; expected timestamp,northing,easting"));
  }
  ds.cloud_format = CloudFormat::kPnvBin;
  for (std::size_t i = 1; i < lines.size(); ++i) {
    std::vector<absl::string_view> v = absl::StrSplit(lines[i], ',');
    auto field = [&](const char* name, double* out) -> absl::Status {
      const int c = cols[name];
      if (c >= static_cast<int>(v.size()) ||
          !absl::SimpleAtod(absl::StripAsciiWhitespace(v[c]), out)) {
        return absl::InvalidArgumentError(
            absl::StrCat(csv.string(), ": line ", i + 1, ": column ", name, " is not a number"));
      }
      return absl::OkStatus();
    };
    double ts, north, east;
    HITPR_RETURN_IF_ERROR(field("timestamp", &ts));
    HITPR_RETURN_IF_ERROR(field("northing", &north));
    HITPR_RETURN_IF_ERROR(field("easting", &east));
    const std::string stem(absl::StripAsciiWhitespace(v[cols["timestamp"]]));
    Frame f;
    f.path = (clouds / (stem + ".bin")).string();
    f.key = stem + ".bin";
    f.index = static_cast<int64_t>(i - 1);
    f.timestamp = ts * 1e-6;  // microseconds
    Pose pose;
    pose.position = {north, east, 0};
    f.pose = pose;
    ds.frames.push_back(std::move(f));
  }
  return absl::OkStatus();
}

absl::Status OpenFiles(Dataset& ds) {
  const fs::path root(ds.root);
  HITPR_RETURN_IF_ERROR(RequireDir(root, "a folder of .bin/.pcd/.png clouds"));
  auto files = ListFiles(root, {".bin", ".pcd", ".png"});
  if (files.empty()) {
    return absl::NotFoundError(absl::StrCat(root.string(), ": no .bin, .pcd or .png files"));
  }
  std::map<std::string, Frame> meta;
  const fs::path csv = root / "poses.csv";
  if (fs::exists(csv)) {
    HITPR_ASSIGN_OR_RETURN(std::string text, ReadFileToString(csv.string()));
    std::vector<absl::string_view> lines = absl::StrSplit(text, '\n', absl::SkipWhitespace());
    if (lines.empty()) return absl::InvalidArgumentError(absl::StrCat(csv.string(), ": empty"));
    auto cols = CsvColumns(lines[0]);
    if (!cols.count("file")) {
      return absl::InvalidArgumentError(
          absl::StrCat(csv.string(), ": header '", lines[0],
                       "' has no 'file' column; expected file[,timestamp][,x,y,z[,qw,qx,qy,qz]]"));
    }
    const bool has_pos = cols.count("x") && cols.count("y") && cols.count("z");
    const bool has_q = cols.count("qw") && cols.count("qx") && cols.count("qy") && cols.count("qz");
    for (std::size_t i = 1; i < lines.size(); ++i) {
      std::vector<absl::string_view> v = absl::StrSplit(lines[i], ',');
      if (v.size() != cols.size()) {
        return absl::InvalidArgumentError(absl::StrCat(csv.string(), ": line ", i + 1, " has ",
                                                       v.size(), " columns; the header has ",
                                                       cols.size()));
      }
      auto num = [&](const char* name, double* out) -> absl::Status {
        if (!absl::SimpleAtod(absl::StripAsciiWhitespace(v[cols.at(name)]), out) ||
            !std::isfinite(*out)) {
          return absl::InvalidArgumentError(absl::StrCat(csv.string(), ": line ", i + 1,
                                                         ": column ", name, " = '",
                                                         v[cols.at(name)], "' is not a number"));
        }
        return absl::OkStatus();
      };
      Frame f;
      f.key = std::string(absl::StripAsciiWhitespace(v[cols["file"]]));
      if (cols.count("timestamp")) HITPR_RETURN_IF_ERROR(num("timestamp", &f.timestamp));
      if (has_pos) {
        Pose p;
        for (int a = 0; a < 3; ++a) {
          const char* names[] = {"x", "y", "z"};
          HITPR_RETURN_IF_ERROR(num(names[a], &p.position[a]));
        }
        if (has_q) {
          const char* names[] = {"qw", "qx", "qy", "qz"};
          for (int a = 0; a < 4; ++a) HITPR_RETURN_IF_ERROR(num(names[a], &p.orientation[a]));
          const double n =
              std::sqrt(p.orientation[0] * p.orientation[0] + p.orientation[1] * p.orientation[1] +
                        p.orientation[2] * p.orientation[2] + p.orientation[3] * p.orientation[3]);
          if (n < 1e-9) {
            return absl::InvalidArgumentError(
                absl::StrCat(csv.string(), ": line ", i + 1, ": quaternion has zero norm"));
          }
          for (double& q : p.orientation) q /= n;
        }
        f.pose = p;
      }
      meta[f.key] = f;
    }
  }
  for (std::size_t i = 0; i < files.size(); ++i) {
    Frame f;
    const std::string key = files[i].filename().string();
    if (auto it = meta.find(key); it != meta.end()) f = it->second;
    f.path = files[i].string();
    f.key = key;
    f.index = static_cast<int64_t>(i);
    ds.frames.push_back(std::move(f));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::vector<Pose>> ReadKittiLidarPoses(const std::string& poses_path,
                                                      const std::string& calib_path,
                                                      absl::string_view key) {
  using Matrix3x4 = std::array<double, 12>;
  HITPR_ASSIGN_OR_RETURN(std::vector<Matrix3x4> poses, ReadMatrices(poses_path));
  HITPR_ASSIGN_OR_RETURN(Matrix3x4 tr, ReadCalibration(calib_path, key));
  const Mat4 t = ToMat4(tr), t_inv = InverseRigid(t);
  std::vector<Pose> out;
  out.reserve(poses.size());
  for (std::size_t i = 0; i < poses.size(); ++i) {
    HITPR_ASSIGN_OR_RETURN(Pose pose, PoseFromMatrix3x4(To3x4(Mul(Mul(t_inv, ToMat4(poses[i])), t)),
                                                        absl::StrCat(poses_path, " line ", i + 1)));
    out.push_back(pose);
  }
  return out;
}

absl::StatusOr<Dataset> OpenDataset(DatasetFormat format, const std::string& path) {
  Dataset ds;
  ds.format = format;
  ds.root = path;
  switch (format) {
    case DatasetFormat::kKittiBev:
      HITPR_RETURN_IF_ERROR(OpenKittiBev(ds));
      break;
    case DatasetFormat::kKitti:
      HITPR_RETURN_IF_ERROR(OpenKitti(ds));
      break;
    case DatasetFormat::kPnv:
      HITPR_RETURN_IF_ERROR(OpenPnv(ds));
      break;
    case DatasetFormat::kFiles:
      HITPR_RETURN_IF_ERROR(OpenFiles(ds));
      break;
  }
  return ds;
}

absl::StatusOr<PointCloud> ReadFrame(const Dataset& dataset, const Frame& frame) {
  ReadOptions options;
  options.format = dataset.cloud_format;
  return ReadCloud(frame.path, options);
}

}  // namespace hitpr::pointcloud
