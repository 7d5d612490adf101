// The local spectra's VLAD per radial shell of columns (model/default/README.md, "Where 02 is
// lost"): for every frame of kitti-bev 00, 02 and 06, the VLAD of all its columns' local
// spectra, then for each cut c (in model units: the unit disc is 24.9 m) the VLADs of the
// columns nearer the sensor than c and of the rest. The codebook (32 words, the shipped local
// settings: 5 rings, orders 0-7, radius 0.32, beta 1000) is the one `hitpr-model derive
// --codebook-from kitti-bev:ROOT/00#0-2999 --seed 1` fits (eval::FitLocalCodebook on its
// defaults: 600 frames, 50,000 features, 4 restarts). Writes OUT/SEQ.f32: per frame, 7 rows
// of 1,280 float32 (whole; inner and outer at cut 0.25; at 0.4; at 0.55);
// bench/shell_vlad_eval.py scores them.
//   hitpr-shell-vlad KITTI_BEV_ROOT OUT_DIR   (about 3 minutes on one thread)

#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "model/config.h"
#include "model/eval/runner.h"
#include "model/local_spectra.h"
#include "pointcloud/dataset.h"
#include "pointcloud/preprocess.h"

namespace {

using hitpr::PointCloud;

// The model input of every frame of `spec` (the bev-disc form, 4,096 points), as xyz rows.
absl::StatusOr<std::vector<std::vector<float>>> ModelInputs(const std::string& spec) {
  auto dataset = hitpr::pointcloud::OpenDatasetSpec(spec);
  if (!dataset.ok()) return dataset.status();
  auto pipeline = hitpr::pointcloud::PipelineForInput("bev-disc", dataset->cloud_format);
  if (!pipeline.ok()) return pipeline.status();
  pipeline->num_points = 4096;
  std::vector<std::vector<float>> out;
  for (const auto& f : dataset->frames) {
    auto cloud = hitpr::pointcloud::ReadFrame(*dataset, f);
    if (!cloud.ok()) return cloud.status();
    auto input = hitpr::pointcloud::Preprocess(*cloud, *pipeline);
    if (!input.ok())
      return absl::Status(input.status().code(),
                          absl::StrCat(f.path, ": ", input.status().message()));
    std::vector<float> xyz;
    for (std::size_t i = 0; i < input->size(); ++i) {
      xyz.push_back(input->x(i));
      xyz.push_back(input->y(i));
      xyz.push_back(input->z(i));
    }
    out.push_back(std::move(xyz));
  }
  return out;
}

int Fail(const absl::Status& s) {
  std::fprintf(stderr, "hitpr-shell-vlad: %s\n", std::string(s.message()).c_str());
  return 1;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: hitpr-shell-vlad KITTI_BEV_ROOT OUT_DIR\n");
    return 2;
  }
  const std::string root = argv[1], out_dir = argv[2];
  auto config = hitpr::model::NamedConfig("lite");
  if (config.ok()) {
    config = hitpr::model::ApplyOverrides(
        *config,
        "yaw_invariant=2,local_words=32,local_rings=5,local_orders=7,local_radius_pct=32,"
        "local_beta=1000");
  }
  if (!config.ok()) return Fail(config.status());
  const hitpr::model::LocalSpectraOptions& o = config->local;
  const int dim = o.feature_dim();
  auto train = hitpr::pointcloud::OpenDatasetSpec(absl::StrCat("kitti-bev:", root, "/00#0-2999"));
  if (!train.ok()) return Fail(train.status());
  double inertia = 0;
  auto codebook =
      hitpr::model::eval::FitLocalCodebook(*config, {*train}, 600, 50000, 1, 4, &inertia);
  if (!codebook.ok()) return Fail(codebook.status());
  std::fprintf(stderr, "codebook: inertia %.1f\n", inertia);
  constexpr double kCuts[] = {0.25, 0.4, 0.55};
  for (const char* seq : {"00", "02", "06"}) {
    auto frames = ModelInputs(absl::StrCat("kitti-bev:", root, "/", seq));
    if (!frames.ok()) return Fail(frames.status());
    const std::string path = absl::StrCat(out_dir, "/", seq, ".f32");
    std::ofstream out(path, std::ios::binary);
    auto write = [&](const std::vector<float>& v) {
      out.write(reinterpret_cast<const char*>(v.data()),
                static_cast<std::streamsize>(v.size() * sizeof(float)));
    };
    for (const std::vector<float>& xyz : *frames) {
      const std::vector<float> s = hitpr::model::LocalSpectra(xyz, o);
      const auto columns = hitpr::model::LocalSpectraColumns(xyz);
      if (columns.size() * dim != s.size()) {
        return Fail(absl::InternalError("the columns and the local spectra's rows differ"));
      }
      write(hitpr::model::LocalVlad(s, dim, *codebook, o.beta));
      for (double cut : kCuts) {
        std::vector<float> inner, outer;
        for (std::size_t c = 0; c < columns.size(); ++c) {
          auto& shell = std::hypot(columns[c].first, columns[c].second) < cut ? inner : outer;
          shell.insert(shell.end(), s.begin() + c * dim, s.begin() + (c + 1) * dim);
        }
        write(hitpr::model::LocalVlad(inner, dim, *codebook, o.beta));
        write(hitpr::model::LocalVlad(outer, dim, *codebook, o.beta));
      }
    }
    if (!out) return Fail(absl::DataLossError(absl::StrCat(path, ": write failed")));
    std::fprintf(stderr, "%s: %zu frames -> %s\n", seq, frames->size(), path.c_str());
  }
  return 0;
}
