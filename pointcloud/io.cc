#include "pointcloud/io.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <limits>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr::pointcloud {

absl::StatusOr<CloudFormat> ParseCloudFormat(absl::string_view name) {
  const std::string n = absl::AsciiStrToLower(name);
  if (n == "auto") return CloudFormat::kAuto;
  if (n == "kitti" || n == "kitti-bin") return CloudFormat::kKittiBin;
  if (n == "pnv" || n == "pnv-bin") return CloudFormat::kPnvBin;
  if (n == "pcd") return CloudFormat::kPcd;
  if (n == "bev" || n == "kitti-bev" || n == "png") return CloudFormat::kBevPng;
  return absl::InvalidArgumentError(
      absl::StrCat("format '", name, "' is unknown; expected auto, kitti, pnv, pcd or kitti-bev"));
}

const char* CloudFormatName(CloudFormat format) {
  switch (format) {
    case CloudFormat::kAuto:
      return "auto";
    case CloudFormat::kKittiBin:
      return "kitti";
    case CloudFormat::kPnvBin:
      return "pnv";
    case CloudFormat::kPcd:
      return "pcd";
    case CloudFormat::kBevPng:
      return "kitti-bev";
  }
  return "unknown";
}

namespace {

std::string Lower(absl::string_view s) { return absl::AsciiStrToLower(s); }

// A .bin of exactly 4096 float64 triples whose values all lie in [-1, 1] is a PNV submap;
// KITTI scans of that size are possible in principle but hold metric coordinates and
// reflectance in float32, which do not decode to small finite doubles.
bool LooksLikePnv(absl::string_view bytes) {
  if (bytes.size() != kPnvFileBytes) return false;
  for (std::size_t i = 0; i < kPnvPoints * 3; ++i) {
    double v;
    std::memcpy(&v, bytes.data() + i * sizeof(double), sizeof(double));
    if (!std::isfinite(v) || std::fabs(v) > 1.0 + 1e-6) return false;
  }
  return true;
}

}  // namespace

absl::StatusOr<CloudFormat> DetectFormat(const std::string& path) {
  const std::string p = Lower(path);
  if (absl::EndsWith(p, ".pcd")) return CloudFormat::kPcd;
  if (absl::EndsWith(p, ".png")) return CloudFormat::kBevPng;
  if (absl::EndsWith(p, ".bin")) {
    HITPR_ASSIGN_OR_RETURN(std::string bytes, ReadFileToString(path));
    return LooksLikePnv(bytes) ? CloudFormat::kPnvBin : CloudFormat::kKittiBin;
  }
  return absl::InvalidArgumentError(
      absl::StrCat(path,
                   ": cannot tell the format from the name; expected .bin, .pcd or .png "
                   "(or name the format explicitly)"));
}

absl::StatusOr<PointCloud> ParseKittiBin(absl::string_view bytes, absl::string_view name) {
  constexpr std::size_t kStride = 4 * sizeof(float);
  if (bytes.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(name, ": empty file; expected KITTI points"));
  }
  if (bytes.size() % kStride != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat(name, ": ", bytes.size(),
                     " bytes is not a multiple of 16 (float32 x y z reflectance); "
                     "truncated after byte ",
                     bytes.size() / kStride * kStride));
  }
  const std::size_t n = bytes.size() / kStride;
  std::vector<float> raw(n * 4);
  std::memcpy(raw.data(), bytes.data(), bytes.size());
  std::vector<float> xyz(n * 3), intensity(n);
  for (std::size_t i = 0; i < n; ++i) {
    for (int a = 0; a < 3; ++a) xyz[3 * i + a] = raw[4 * i + a];
    intensity[i] = raw[4 * i + 3];
  }
  PointCloud cloud(std::move(xyz), std::move(intensity));
  if (auto s = cloud.Validate(std::string(name).c_str()); !s.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(s.message(), " (KITTI record size 16 bytes)"));
  }
  return cloud;
}

absl::StatusOr<PointCloud> ParsePnvBin(absl::string_view bytes, absl::string_view name) {
  if (bytes.size() != kPnvFileBytes) {
    return absl::InvalidArgumentError(
        absl::StrCat(name, ": ", bytes.size(), " bytes; a PointNetVLAD submap is exactly ",
                     kPnvFileBytes, " bytes (", kPnvPoints, " points of float64 x y z)"));
  }
  std::vector<float> xyz(kPnvPoints * 3);
  for (std::size_t i = 0; i < kPnvPoints * 3; ++i) {
    double v;
    std::memcpy(&v, bytes.data() + i * sizeof(double), sizeof(double));
    if (!std::isfinite(v)) {
      return absl::InvalidArgumentError(absl::StrCat(name, ": point ", i / 3, " (byte offset ",
                                                     i * sizeof(double), ") is ", v,
                                                     "; coordinates must be finite"));
    }
    xyz[i] = static_cast<float>(v);
  }
  return PointCloud(std::move(xyz));
}

// ---------------------------------------------------------------------------------------
// PCD v0.7

namespace {

struct PcdField {
  std::string name;
  int size = 4;
  char type = 'F';
  int count = 1;
  std::size_t offset = 0;  // byte offset within a binary record
  int column = 0;          // first token index within an ascii line
};

struct PcdHeader {
  std::vector<PcdField> fields;
  std::size_t width = 0, height = 1, points = 0;
  bool have_points = false, have_width = false;
  std::string data;
  std::size_t record_size = 0;
  int tokens_per_line = 0;
  std::size_t data_offset = 0;
};

double ReadScalar(const char* p, const PcdField& f) {
  switch (f.type) {
    case 'F':
      if (f.size == 4) {
        float v;
        std::memcpy(&v, p, 4);
        return v;
      }
      {
        double v;
        std::memcpy(&v, p, 8);
        return v;
      }
    case 'I':
      switch (f.size) {
        case 1: {
          int8_t v;
          std::memcpy(&v, p, 1);
          return v;
        }
        case 2: {
          int16_t v;
          std::memcpy(&v, p, 2);
          return v;
        }
        case 4: {
          int32_t v;
          std::memcpy(&v, p, 4);
          return v;
        }
        default: {
          int64_t v;
          std::memcpy(&v, p, 8);
          return static_cast<double>(v);
        }
      }
    default:
      switch (f.size) {
        case 1: {
          uint8_t v;
          std::memcpy(&v, p, 1);
          return v;
        }
        case 2: {
          uint16_t v;
          std::memcpy(&v, p, 2);
          return v;
        }
        case 4: {
          uint32_t v;
          std::memcpy(&v, p, 4);
          return v;
        }
        default: {
          uint64_t v;
          std::memcpy(&v, p, 8);
          return static_cast<double>(v);
        }
      }
  }
}

absl::StatusOr<PcdHeader> ParsePcdHeader(absl::string_view bytes, absl::string_view name) {
  PcdHeader h;
  std::size_t pos = 0;
  int line_no = 0;
  std::vector<std::string> sizes, types, counts;
  while (pos < bytes.size()) {
    std::size_t eol = bytes.find('\n', pos);
    if (eol == absl::string_view::npos) eol = bytes.size();
    absl::string_view line = bytes.substr(pos, eol - pos);
    pos = std::min(eol + 1, bytes.size());
    ++line_no;
    if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
    if (line.empty() || line[0] == '#') continue;
    std::vector<absl::string_view> tok = SplitWhitespace(line);
    if (tok.empty()) continue;
    const std::string key = absl::AsciiStrToUpper(tok[0]);
    auto where = [&] { return absl::StrCat(name, ": header line ", line_no, " (", key, ")"); };
    if (key == "VERSION") continue;
    if (key == "FIELDS") {
      for (std::size_t i = 1; i < tok.size(); ++i) h.fields.push_back({std::string(tok[i])});
    } else if (key == "SIZE") {
      for (std::size_t i = 1; i < tok.size(); ++i) sizes.emplace_back(tok[i]);
    } else if (key == "TYPE") {
      for (std::size_t i = 1; i < tok.size(); ++i) types.emplace_back(tok[i]);
    } else if (key == "COUNT") {
      for (std::size_t i = 1; i < tok.size(); ++i) counts.emplace_back(tok[i]);
    } else if (key == "WIDTH" || key == "HEIGHT" || key == "POINTS") {
      if (tok.size() != 2) return absl::InvalidArgumentError(where() + ": expected one value");
      long long v;
      if (!absl::SimpleAtoi(tok[1], &v) || v < 0) {
        return absl::InvalidArgumentError(
            absl::StrCat(where(), ": '", tok[1], "' is not a non-negative integer"));
      }
      if (key == "WIDTH") {
        h.width = v;
        h.have_width = true;
      }
      if (key == "HEIGHT") h.height = v;
      if (key == "POINTS") {
        h.points = v;
        h.have_points = true;
      }
    } else if (key == "VIEWPOINT") {
      continue;
    } else if (key == "DATA") {
      if (tok.size() != 2) return absl::InvalidArgumentError(where() + ": expected one value");
      h.data = Lower(tok[1]);
      h.data_offset = pos;
      break;
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat(name, ": header line ", line_no, ": unknown keyword '", tok[0], "'"));
    }
  }
  if (h.data.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(name, ": no DATA line; not a PCD file or its header is truncated"));
  }
  if (h.fields.empty()) return absl::InvalidArgumentError(absl::StrCat(name, ": no FIELDS line"));
  const std::size_t nf = h.fields.size();
  if (sizes.size() != nf || types.size() != nf || (!counts.empty() && counts.size() != nf)) {
    return absl::InvalidArgumentError(absl::StrCat(
        name, ": header declares ", nf, " FIELDS but ", sizes.size(), " SIZE, ", types.size(),
        " TYPE and ", counts.size(), " COUNT entries; expected one each"));
  }
  std::size_t offset = 0;
  int column = 0;
  for (std::size_t i = 0; i < nf; ++i) {
    PcdField& f = h.fields[i];
    if (!absl::SimpleAtoi(sizes[i], &f.size) ||
        (f.size != 1 && f.size != 2 && f.size != 4 && f.size != 8)) {
      return absl::InvalidArgumentError(absl::StrCat(name, ": field '", f.name, "' has SIZE '",
                                                     sizes[i], "'; expected 1, 2, 4 or 8"));
    }
    if (types[i].size() != 1 || std::string("FIU").find(types[i][0]) == std::string::npos) {
      return absl::InvalidArgumentError(absl::StrCat(name, ": field '", f.name, "' has TYPE '",
                                                     types[i], "'; expected F, I or U"));
    }
    f.type = types[i][0];
    if (f.type == 'F' && f.size != 4 && f.size != 8) {
      return absl::InvalidArgumentError(absl::StrCat(
          name, ": field '", f.name, "' is TYPE F with SIZE ", f.size, "; expected 4 or 8"));
    }
    if (!counts.empty() &&
        (!absl::SimpleAtoi(counts[i], &f.count) || f.count < 1 || f.count > 1 << 20)) {
      return absl::InvalidArgumentError(absl::StrCat(name, ": field '", f.name, "' has COUNT '",
                                                     counts[i], "'; expected a positive integer"));
    }
    f.offset = offset;
    f.column = column;
    offset += static_cast<std::size_t>(f.size) * f.count;
    column += f.count;
  }
  h.record_size = offset;
  h.tokens_per_line = column;
  if (!h.have_width) return absl::InvalidArgumentError(absl::StrCat(name, ": no WIDTH line"));
  if (h.have_points && h.points != h.width * h.height) {
    return absl::InvalidArgumentError(absl::StrCat(name, ": POINTS ", h.points,
                                                   " does not equal WIDTH x HEIGHT = ", h.width,
                                                   " x ", h.height));
  }
  if (!h.have_points) h.points = h.width * h.height;
  return h;
}

// Intensity is informational: non-finite becomes 0, out-of-range is clamped to float32 (a
// plain cast of a larger double is undefined behaviour).
float IntensityToFloat(double d) {
  if (!std::isfinite(d)) return 0.f;
  constexpr double kMax = std::numeric_limits<float>::max();
  return static_cast<float>(std::clamp(d, -kMax, kMax));
}

// PCL marks a missing return of an organised scan with x = y = z = NaN (is_dense false);
// such points are skipped. Any other non-finite coordinate is an error.
bool IsNoReturn(const char* rec, const PcdField* const axes[3]) {
  for (int a = 0; a < 3; ++a)
    if (!std::isnan(ReadScalar(rec + axes[a]->offset, *axes[a]))) return false;
  return true;
}

bool IsNoReturnAscii(const std::vector<absl::string_view>& tok, const PcdField* const axes[3]) {
  for (int a = 0; a < 3; ++a)
    if (absl::AsciiStrToLower(tok[axes[a]->column]) != "nan") return false;
  return true;
}

const PcdField* FindField(const PcdHeader& h, std::initializer_list<const char*> names) {
  for (const char* n : names)
    for (const PcdField& f : h.fields)
      if (Lower(f.name) == n) return &f;
  return nullptr;
}

}  // namespace

absl::StatusOr<PointCloud> ParsePcd(absl::string_view bytes, absl::string_view name) {
  HITPR_ASSIGN_OR_RETURN(PcdHeader h, ParsePcdHeader(bytes, name));
  const PcdField* fx = FindField(h, {"x"});
  const PcdField* fy = FindField(h, {"y"});
  const PcdField* fz = FindField(h, {"z"});
  if (!fx || !fy || !fz) {
    std::vector<std::string> names;
    for (const auto& f : h.fields) names.push_back(f.name);
    return absl::InvalidArgumentError(absl::StrCat(
        name, ": FIELDS are '", absl::StrJoin(names, " "), "'; x, y and z are required"));
  }
  const PcdField* fi = FindField(h, {"intensity", "reflectance", "i"});
  if (h.data == "binary_compressed") {
    return absl::UnimplementedError(absl::StrCat(
        name,
        ": DATA binary_compressed is not supported; convert the file to binary or ascii "
        "(e.g. pcl_convert_pcd_ascii_binary FILE OUT 1)"));
  }
  if (h.points == 0) {
    return absl::InvalidArgumentError(absl::StrCat(name, ": header declares 0 points"));
  }
  // Bound the allocation by what the file can hold before trusting the header's count.
  const std::size_t body = bytes.size() - h.data_offset;
  const std::size_t n = h.points;
  PointCloud cloud;
  const char* kAxis[] = {"x", "y", "z"};
  const PcdField* axes[3] = {fx, fy, fz};
  if (h.data == "binary") {
    if (h.record_size == 0 || body / h.record_size < n) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, ": header declares ", n, " points of ", h.record_size, " bytes (",
                       n * h.record_size, " bytes from offset ", h.data_offset, ") but only ", body,
                       " bytes follow; truncated?"));
    }
    cloud.Reserve(n, fi != nullptr);
    for (std::size_t i = 0; i < n; ++i) {
      const char* rec = bytes.data() + h.data_offset + i * h.record_size;
      if (IsNoReturn(rec, axes)) continue;
      float v[3];
      for (int a = 0; a < 3; ++a) {
        const double d = ReadScalar(rec + axes[a]->offset, *axes[a]);
        // Finite and within float32 (a larger double would overflow the conversion).
        if (!std::isfinite(d) || std::fabs(d) > std::numeric_limits<float>::max()) {
          return absl::InvalidArgumentError(absl::StrCat(
              name, ": point ", i, " (byte offset ", h.data_offset + i * h.record_size, ") has ",
              kAxis[a], " = ", d, "; coordinates must be finite float32 values"));
        }
        v[a] = static_cast<float>(d);
      }
      if (fi) {
        cloud.Add(v[0], v[1], v[2], IntensityToFloat(ReadScalar(rec + fi->offset, *fi)));
      } else {
        cloud.Add(v[0], v[1], v[2]);
      }
    }
  } else if (h.data == "ascii") {
    cloud.Reserve(std::min<std::size_t>(n, body / 6 + 1), fi != nullptr);
    std::size_t pos = h.data_offset;
    std::size_t line_no = 0;
    std::size_t read = 0;
    while (pos < bytes.size() && read < n) {
      std::size_t eol = bytes.find('\n', pos);
      if (eol == absl::string_view::npos) eol = bytes.size();
      absl::string_view line = bytes.substr(pos, eol - pos);
      const std::size_t line_offset = pos;
      pos = eol + 1;
      ++line_no;
      std::vector<absl::string_view> tok = SplitWhitespace(line);
      if (tok.empty()) continue;
      if (static_cast<int>(tok.size()) != h.tokens_per_line) {
        return absl::InvalidArgumentError(absl::StrCat(
            name, ": data line ", line_no, " (byte offset ", line_offset, ") has ", tok.size(),
            " values; expected ", h.tokens_per_line, " per the FIELDS/COUNT header"));
      }
      ++read;
      if (IsNoReturnAscii(tok, axes)) continue;
      float v[3];
      for (int a = 0; a < 3; ++a) {
        double d;
        absl::string_view t = tok[axes[a]->column];
        if (!absl::SimpleAtod(t, &d) || !std::isfinite(d) ||
            std::fabs(d) > std::numeric_limits<float>::max()) {
          return absl::InvalidArgumentError(absl::StrCat(name, ": point ", read - 1, " (data line ",
                                                         line_no, ") has ", kAxis[a], " = '", t,
                                                         "'; expected a finite float32 number"));
        }
        v[a] = static_cast<float>(d);
      }
      if (fi) {
        double d = 0;
        if (!absl::SimpleAtod(tok[fi->column], &d)) {
          return absl::InvalidArgumentError(absl::StrCat(name, ": point ", read - 1, " has ",
                                                         fi->name, " = '", tok[fi->column],
                                                         "'; expected a number"));
        }
        cloud.Add(v[0], v[1], v[2], IntensityToFloat(d));
      } else {
        cloud.Add(v[0], v[1], v[2]);
      }
    }
    if (read != n) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, ": header declares ", n, " points but the ascii data holds ", read));
    }
  } else {
    return absl::InvalidArgumentError(
        absl::StrCat(name, ": DATA '", h.data, "'; expected ascii, binary (or binary_compressed)"));
  }
  if (cloud.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat(name, ": all ", n, " points are NaN (no return); the cloud is empty"));
  }
  if (cloud.has_intensity()) {
    if (auto s = cloud.Validate(std::string(name).c_str()); !s.ok()) return s;
  }
  return cloud;
}

// ---------------------------------------------------------------------------------------

absl::StatusOr<PointCloud> ReadCloud(const std::string& path, const ReadOptions& options) {
  CloudFormat format = options.format;
  if (format == CloudFormat::kAuto) {
    HITPR_ASSIGN_OR_RETURN(format, DetectFormat(path));
  }
  HITPR_ASSIGN_OR_RETURN(std::string bytes, ReadFileToString(path));
  switch (format) {
    case CloudFormat::kKittiBin:
      return ParseKittiBin(bytes, path);
    case CloudFormat::kPnvBin:
      return ParsePnvBin(bytes, path);
    case CloudFormat::kPcd:
      return ParsePcd(bytes, path);
    case CloudFormat::kBevPng: {
      HITPR_ASSIGN_OR_RETURN(BevImage image, DecodeBevPng(bytes, path, options.bev));
      PointCloud cloud = LiftBev(image, options.bev);
      if (cloud.empty()) {
        return absl::InvalidArgumentError(
            absl::StrCat(path, ": BEV image has no occupied pixel; the lifted cloud is empty"));
      }
      return cloud;
    }
    case CloudFormat::kAuto:
      break;
  }
  return absl::InternalError("unreachable format");
}

std::string SerializeKittiBin(const PointCloud& cloud) {
  std::string out(cloud.size() * 16, '\0');
  for (std::size_t i = 0; i < cloud.size(); ++i) {
    float rec[4] = {cloud.x(i), cloud.y(i), cloud.z(i),
                    cloud.has_intensity() ? cloud.intensity()[i] : 0.f};
    std::memcpy(out.data() + 16 * i, rec, 16);
  }
  return out;
}

absl::StatusOr<std::string> SerializePnvBin(const PointCloud& cloud) {
  if (cloud.size() != kPnvPoints) {
    return absl::InvalidArgumentError(absl::StrCat("a PointNetVLAD submap holds exactly ",
                                                   kPnvPoints, " points; this cloud has ",
                                                   cloud.size(), " (resample it first)"));
  }
  std::string out(kPnvFileBytes, '\0');
  for (std::size_t i = 0; i < kPnvPoints * 3; ++i) {
    const double v = cloud.xyz()[i];
    std::memcpy(out.data() + i * 8, &v, 8);
  }
  return out;
}

std::string SerializePcd(const PointCloud& cloud, bool binary) {
  const bool wi = cloud.has_intensity();
  std::string out =
      absl::StrCat("# .PCD v0.7 - Point Cloud Data file format (written by hitpr)\nVERSION 0.7\n",
                   wi ? "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                      : "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n",
                   "WIDTH ", cloud.size(), "\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS ",
                   cloud.size(), "\nDATA ", binary ? "binary" : "ascii", "\n");
  if (binary) {
    const std::size_t rec = wi ? 16 : 12;
    const std::size_t base = out.size();
    out.resize(base + rec * cloud.size());
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      std::memcpy(out.data() + base + rec * i, cloud.point(i), 12);
      if (wi) std::memcpy(out.data() + base + rec * i + 12, &cloud.intensity()[i], 4);
    }
  } else {
    for (std::size_t i = 0; i < cloud.size(); ++i) {
      // %.9g round-trips float32 exactly.
      char buf[96];
      int len = wi ? std::snprintf(buf, sizeof(buf), "%.9g %.9g %.9g %.9g\n", cloud.x(i),
                                   cloud.y(i), cloud.z(i), cloud.intensity()[i])
                   : std::snprintf(buf, sizeof(buf), "%.9g %.9g %.9g\n", cloud.x(i), cloud.y(i),
                                   cloud.z(i));
      out.append(buf, static_cast<std::size_t>(len));
    }
  }
  return out;
}

absl::Status WriteCloud(const PointCloud& cloud, const std::string& path, CloudFormat format,
                        bool pcd_binary) {
  if (format == CloudFormat::kAuto) {
    const std::string p = Lower(path);
    if (absl::EndsWith(p, ".pcd")) {
      format = CloudFormat::kPcd;
    } else if (absl::EndsWith(p, ".bin")) {
      // Normalised 4096-point clouds are PNV submaps; anything else is a metric KITTI scan.
      const bool unit = std::all_of(cloud.xyz().begin(), cloud.xyz().end(),
                                    [](float v) { return std::fabs(v) <= 1.f; });
      format = cloud.size() == kPnvPoints && unit ? CloudFormat::kPnvBin : CloudFormat::kKittiBin;
    } else if (absl::EndsWith(p, ".png")) {
      format = CloudFormat::kBevPng;
    } else {
      return absl::InvalidArgumentError(
          absl::StrCat(path, ": cannot tell the output format; use .bin, .pcd or .png"));
    }
  }
  switch (format) {
    case CloudFormat::kKittiBin:
      return WriteStringToFile(path, SerializeKittiBin(cloud));
    case CloudFormat::kPnvBin: {
      HITPR_ASSIGN_OR_RETURN(std::string bytes, SerializePnvBin(cloud));
      return WriteStringToFile(path, bytes);
    }
    case CloudFormat::kPcd:
      return WriteStringToFile(path, SerializePcd(cloud, pcd_binary));
    case CloudFormat::kBevPng:
      return absl::InvalidArgumentError(
          absl::StrCat(path,
                       ": write BEV images with RasterizeBev + EncodeBevPng "
                       "(hitpr-cloud prep --pipeline bev OUT.png)"));
    case CloudFormat::kAuto:
      break;
  }
  return absl::InternalError("unreachable format");
}

}  // namespace hitpr::pointcloud
