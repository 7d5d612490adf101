// hitpr-cloud: inspect, convert and preprocess point-cloud files.
//   hitpr-cloud info FILE            format, point count, bounds, fields
//   hitpr-cloud convert IN OUT       between KITTI .bin, PNV .bin and PCD
//   hitpr-cloud prep IN OUT --pipeline pnv|bev
//   hitpr-cloud bev-iou SCAN.bin IMAGE.png   agreement of the BEV pipeline with a frame
//   hitpr-cloud synth OUT            a synthetic street scan (no real data needed)

#include <CLI/CLI.hpp>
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

  CLI11_PARSE(app, argc, argv);
  if (*info) return Info(in, in_format);
  if (*convert) return Convert(in, out, in_format, out_format, ascii);
  if (*prep) return Prep(in, out, in_format, pipeline, points);
  if (*iou) return BevIou(in, out);
  if (*synth) return Synth(out, x, y, yaw);
  return 2;
}
