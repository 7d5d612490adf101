// The local spectra's VLAD per radial shell of columns (model/default/README.md, "Where 02 is
// lost"): for every frame of kitti-bev 00, 02 and 06, the VLAD of all its columns' local
// spectra, then for each cut c (in model units: the unit disc is 24.9 m) the VLADs of the
// columns nearer the sensor than c and of the rest. The codebook (32 words, the shipped local
// settings: 5 rings, orders 0-7, radius 0.32, beta 1000) is fitted by k-means on every 5th
// frame of 00 frames 0-2,999 (4 restarts from seed 1). Writes OUT/SEQ.f32: per frame, 7 rows
// of 1,280 float32 (whole; inner and outer at cut 0.25; at 0.4; at 0.55);
// bench/shell_vlad_eval.py scores them.
//   hitpr-shell-vlad KITTI_BEV_ROOT OUT_DIR   (about 3 minutes on one thread)

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "model/config.h"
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

// The distinct (x, y) columns in (x, y) order: the order of LocalSpectra's rows.
std::vector<std::pair<float, float>> Columns(const std::vector<float>& xyz) {
  std::vector<std::pair<float, float>> xy;
  for (std::size_t i = 0; i < xyz.size() / 3; ++i) xy.emplace_back(xyz[3 * i], xyz[3 * i + 1]);
  std::sort(xy.begin(), xy.end());
  xy.erase(std::unique(xy.begin(), xy.end()), xy.end());
  return xy;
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
  hitpr::model::LocalSpectraOptions o;
  o.words = 32;
  o.rings = 5;
  o.orders = 7;
  o.radius = 0.32;
  o.beta = 1000;
  const int dim = o.feature_dim();
  auto train = ModelInputs(absl::StrCat("kitti-bev:", root, "/00#0-2999"));
  if (!train.ok()) return Fail(train.status());
  std::vector<float> features;
  for (std::size_t i = 0; i < train->size(); i += 5) {
    const std::vector<float> s = hitpr::model::LocalSpectra((*train)[i], o);
    features.insert(features.end(), s.begin(), s.end());
  }
  double inertia = 0;
  auto codebook = hitpr::model::FitCodebook(features, dim, o.words, 1, 25, 4, &inertia);
  if (!codebook.ok()) return Fail(codebook.status());
  std::fprintf(stderr, "codebook: %zu rows, inertia %.1f\n", features.size() / dim, inertia);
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
      const auto columns = Columns(xyz);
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
