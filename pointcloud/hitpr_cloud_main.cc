// hitpr-cloud: inspect, convert and preprocess point-cloud files.
//   hitpr-cloud info FILE            format, point count, bounds, fields
//   hitpr-cloud convert IN OUT       between KITTI .bin, PNV .bin and PCD
//   hitpr-cloud prep IN OUT --pipeline pnv|bev
//   hitpr-cloud bev-iou SCAN.bin IMAGE.png   agreement of the BEV pipeline with a frame
//   hitpr-cloud synth OUT            a synthetic street scan (no real data needed)
//   hitpr-cloud synth-drive DIR      a synthetic drive: scans, their stamps and poses

#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <iostream>
#include <string>

#include "absl/strings/str_format.h"
#include "common/status.h"
#include "common/strings.h"
#include "pointcloud/bev.h"
#include "pointcloud/io.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/synthetic.h"

namespace hitpr::pointcloud {
namespace {

int Fail(const absl::Status& s) {
  std::cerr << "hitpr-cloud: " << s.message() << "\n";
  return s.code() == absl::StatusCode::kNotFound ? 3 : 2;
}

absl::StatusOr<PointCloud> Read(const std::string& path, const std::string& format) {
  ReadOptions options;
  HITPR_ASSIGN_OR_RETURN(options.format, ParseCloudFormat(format));
  return ReadCloud(path, options);
}

int Info(const std::string& path, const std::string& format) {
  CloudFormat f;
  if (format == "auto") {
    auto detected = DetectFormat(path);
    if (!detected.ok()) return Fail(detected.status());
    f = *detected;
  } else {
    auto parsed = ParseCloudFormat(format);
    if (!parsed.ok()) return Fail(parsed.status());
    f = *parsed;
  }
  ReadOptions options;
  options.format = f;
  auto cloud = ReadCloud(path, options);
  if (!cloud.ok()) return Fail(cloud.status());
  const Bounds b = ComputeBounds(*cloud);
  std::printf("file: %s\nformat: %s\npoints: %zu\nfields: x y z%s\n", path.c_str(),
              CloudFormatName(f), cloud->size(), cloud->has_intensity() ? " intensity" : "");
  std::printf("bounds: x [%.3f, %.3f] y [%.3f, %.3f] z [%.3f, %.3f]\n", b.min[0], b.max[0],
              b.min[1], b.max[1], b.min[2], b.max[2]);
  return 0;
}

int Convert(const std::string& in, const std::string& out, const std::string& in_format,
            const std::string& out_format, bool ascii) {
  auto cloud = Read(in, in_format);
  if (!cloud.ok()) return Fail(cloud.status());
  auto of = ParseCloudFormat(out_format);
  if (!of.ok()) return Fail(of.status());
  if (auto s = WriteCloud(*cloud, out, *of, !ascii); !s.ok()) return Fail(s);
  std::printf("wrote %zu points to %s\n", cloud->size(), out.c_str());
  return 0;
}

int Prep(const std::string& in, const std::string& out, const std::string& in_format,
         const std::string& pipeline, std::size_t points) {
  auto format = ParseCloudFormat(in_format);
  if (!format.ok()) return Fail(format.status());
  if (*format == CloudFormat::kAuto) {
    auto detected = DetectFormat(in);
    if (!detected.ok()) return Fail(detected.status());
    format = *detected;
  }
  ReadOptions read_options;
  read_options.format = *format;
  auto cloud = ReadCloud(in, read_options);
  if (!cloud.ok()) return Fail(cloud.status());
  auto options = PipelineForInput(pipeline, *format);
  if (!options.ok()) return Fail(options.status());
  options->num_points = points;
  const bool want_png = out.size() > 4 && out.substr(out.size() - 4) == ".png";
  if (want_png) {
    if (pipeline != "bev") {
      return Fail(absl::InvalidArgumentError("a .png output needs --pipeline bev"));
    }
    auto image = RasterizeBev(*cloud, options->bev_options);
    if (!image.ok()) return Fail(image.status());
    auto png = EncodeBevPng(*image, options->bev_options.grid);
    if (!png.ok()) return Fail(png.status());
    if (auto s = WriteStringToFile(out, *png); !s.ok()) return Fail(s);
    std::printf("wrote a %dx%d BEV image with %zu occupied columns to %s\n", image->rows,
                image->cols, image->occupied(), out.c_str());
    return 0;
  }
  auto prepared = Preprocess(*cloud, *options);
  if (!prepared.ok()) return Fail(prepared.status());
  if (auto s = WriteCloud(*prepared, out); !s.ok()) return Fail(s);
  std::printf("%s: %zu -> %zu points (pipeline %s), wrote %s\n", in.c_str(), cloud->size(),
              prepared->size(), pipeline.c_str(), out.c_str());
  return 0;
}

int BevIou(const std::string& scan_path, const std::string& png_path) {
  auto scan = ReadCloud(scan_path);
  if (!scan.ok()) return Fail(scan.status());
  auto bytes = ReadFileToString(png_path);
  if (!bytes.ok()) return Fail(bytes.status());
  BevRasterOptions raster = NamedPipeline("bev")->bev_options;
  auto frame = DecodeBevPng(*bytes, png_path, raster.grid);
  if (!frame.ok()) return Fail(frame.status());
  auto image = RasterizeBev(*scan, raster);
  if (!image.ok()) return Fail(image.status());
  auto iou = OccupancyIoU(*image, *frame);
  if (!iou.ok()) return Fail(iou.status());
  std::printf("occupied columns: pipeline %zu, image %zu; IoU %.4f\n", image->occupied(),
              frame->occupied(), *iou);
  return 0;
}

int Synth(const std::string& out, float x, float y, float yaw) {
  const SyntheticScene scene = MakeStreetScene(SceneOptions{});
  const PointCloud cloud = ScanScene(scene, x, y, yaw, LidarOptions{});
  if (auto s = WriteCloud(cloud, out); !s.ok()) return Fail(s);
  std::printf("wrote a synthetic scan of %zu points at (%.1f, %.1f) to %s\n", cloud.size(), x, y,
              out.c_str());
  return 0;
}

// A drive round the synthetic street loop at `speed` m/s, a scan every `spacing` metres for
// `laps` laps (a second lap revisits the first's places): DIR/NNNNNN.bin (KITTI), DIR/clouds.txt
// ("stamp file" per line, seconds from 100 s) and DIR/poses.tum (two odometry samples 10 ms
// either side of each scan, both the scan's pose).
struct DriveArgs {
  float spacing = 4, laps = 1.25f, speed = 4, loop_width = 40, loop_height = 30;
  int beams = 16, azimuth_steps = 360;
};
int SynthDrive(const std::string& dir, const DriveArgs& a) {
  if (!(a.spacing > 0) || !(a.laps > 0) || !(a.speed > 0) || a.beams < 1 || a.azimuth_steps < 1) {
    return Fail(absl::InvalidArgumentError(
        "synth-drive: --spacing, --laps, --speed, --beams and --azimuth-steps must be positive"));
  }
  SceneOptions so;
  so.loop_width = a.loop_width;
  so.loop_height = a.loop_height;
  const SyntheticScene scene = MakeStreetScene(so);
  const auto poses = DrivePoses(scene, a.spacing, a.laps);
  std::string clouds, tum;
  for (std::size_t i = 0; i < poses.size(); ++i) {
    LidarOptions lidar;
    lidar.beams = a.beams;
    lidar.azimuth_steps = a.azimuth_steps;
    lidar.seed = 11 + i;
    const auto& p = poses[i];
    const float yaw =
        2 * std::atan2(static_cast<float>(p.orientation[3]), static_cast<float>(p.orientation[0]));
    const PointCloud scan = ScanScene(scene, p.position[0], p.position[1], yaw, lidar);
    const std::string name = absl::StrFormat("%06d.bin", i);
    if (auto s = WriteCloud(scan, dir + "/" + name); !s.ok()) return Fail(s);
    const double t = 100 + i * a.spacing / a.speed;
    absl::StrAppendFormat(&clouds, "%.6f %s\n", t, name);
    for (const double dt : {-0.01, 0.01}) {
      absl::StrAppendFormat(&tum, "%.6f %.6f %.6f %.6f %.12f %.12f %.12f %.12f\n", t + dt,
                            p.position[0], p.position[1], p.position[2], p.orientation[1],
                            p.orientation[2], p.orientation[3], p.orientation[0]);
    }
  }
  if (auto s = WriteStringToFile(dir + "/clouds.txt", clouds); !s.ok()) return Fail(s);
  if (auto s = WriteStringToFile(dir + "/poses.tum", tum); !s.ok()) return Fail(s);
  std::printf("wrote a synthetic drive of %zu scans (%.0f m loop, %.2f laps) to %s\n", poses.size(),
              2 * (a.loop_width + a.loop_height), a.laps, dir.c_str());
  return 0;
}

}  // namespace
}  // namespace hitpr::pointcloud

int main(int argc, char** argv) {
  using namespace hitpr::pointcloud;
  CLI::App app{"hitpr-cloud: inspect, convert and preprocess LiDAR point clouds"};
  app.require_subcommand(1);
  std::string in, out, in_format = "auto", out_format = "auto", pipeline = "pnv";
  bool ascii = false;
  std::size_t points = 4096;
  float x = 20, y = 0, yaw = 0;

  auto* info = app.add_subcommand("info", "Print format, point count, bounds and fields");
  info->add_option("file", in, "Cloud file (.bin KITTI/PNV, .pcd, .png kitti-bev)")->required();
  info->add_option("--format", in_format, "auto|kitti|pnv|pcd|kitti-bev");

  auto* convert = app.add_subcommand("convert", "Convert between cloud formats");
  convert->add_option("in", in, "Input cloud")->required();
  convert->add_option("out", out, "Output cloud (.bin, .pcd)")->required();
  convert->add_option("--in-format", in_format, "auto|kitti|pnv|pcd|kitti-bev");
  convert->add_option("--out-format", out_format, "auto|kitti|pnv|pcd");
  convert->add_flag("--ascii", ascii, "Write PCD as ascii instead of binary");

  auto* prep = app.add_subcommand("prep", "Preprocess a cloud into model input");
  prep->add_option("in", in, "Input cloud")->required();
  prep->add_option("out", out, "Output cloud (.bin/.pcd), or .png for the BEV image")->required();
  prep->add_option("--in-format", in_format, "auto|kitti|pnv|pcd|kitti-bev");
  prep->add_option("--pipeline", pipeline, "pnv|bev|none")->capture_default_str();
  prep->add_option("--points", points, "Points after resampling (0 keeps all)")
      ->capture_default_str();

  auto* iou = app.add_subcommand("bev-iou", "IoU of occupied columns: BEV pipeline vs a frame");
  iou->add_option("scan", in, "Raw KITTI scan (.bin)")->required();
  iou->add_option("image", out, "kitti-bev frame (.png)")->required();

  auto* synth = app.add_subcommand("synth", "Write a synthetic street scan (KITTI .bin or .pcd)");
  synth->add_option("out", out, "Output file")->required();
  synth->add_option("--x", x, "Sensor x in the scene (m)")->capture_default_str();
  synth->add_option("--y", y, "Sensor y in the scene (m)")->capture_default_str();
  synth->add_option("--yaw", yaw, "Heading (rad)")->capture_default_str();

  DriveArgs drive_args;
  auto* drive = app.add_subcommand("synth-drive", "Write a synthetic drive (scans, stamps, poses)");
  drive->add_option("dir", out, "Output folder (must exist)")->required();
  drive->add_option("--spacing", drive_args.spacing, "metres between scans")->capture_default_str();
  drive->add_option("--laps", drive_args.laps, "laps of the loop")->capture_default_str();
  drive->add_option("--speed", drive_args.speed, "m/s (sets the stamps)")->capture_default_str();
  drive->add_option("--loop-width", drive_args.loop_width, "m")->capture_default_str();
  drive->add_option("--loop-height", drive_args.loop_height, "m")->capture_default_str();
  drive->add_option("--beams", drive_args.beams)->capture_default_str();
  drive->add_option("--azimuth-steps", drive_args.azimuth_steps)->capture_default_str();

  CLI11_PARSE(app, argc, argv);
  if (*drive) return SynthDrive(out, drive_args);
  if (*info) return Info(in, in_format);
  if (*convert) return Convert(in, out, in_format, out_format, ascii);
  if (*prep) return Prep(in, out, in_format, pipeline, points);
  if (*iou) return BevIou(in, out);
  if (*synth) return Synth(out, x, y, yaw);
  return 2;
}
