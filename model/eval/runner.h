#pragma once

// The evaluation runner behind `hitpr-model eval` and `embed`: embeds a dataset with a model
// (or Scan Context) and scores it under a protocol, returning a Report; printing, plots and
// CSV files are the caller's. Uses the descriptor facade only (no torch type).

#include <array>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "model/descriptor_extractor.h"
#include "model/eval/kitti_revisit.h"
#include "pointcloud/dataset.h"

namespace hitpr::model::eval {

// Called while frames are embedded: (done, total, frames per second).
using EmbedProgress = std::function<void(std::size_t, std::size_t, double)>;

// Descriptors of every frame (the first `limit` when > 0), in frame order, [frames, dim]
// row-major. With `yaw_seed` each cloud is first turned about z by a random angle from that
// seed. With copies > 1 each frame gives `copies` rows: its model input turned by
// 360 c / copies degrees, c = 0..copies-1 (query-time rotation). `positions` (when not null)
// receives each frame's position; a frame without a pose is then InvalidArgument. With
// fov_deg < 360 each cloud (turned first, when turned) keeps only its points within +-fov_deg / 2
// of forward (pointcloud::CropToFieldOfView), as a forward-looking sensor would see the place;
// a view the pipeline cannot use (too few points) gives rows of zeros, counted on stderr.
// With place_views > 0 each frame gives instead the place_views rows of its place views
// (pointcloud::PlaceViewInputs of its model source, place_view_fov_deg wide, as a map with
// that setting stores them; copies and fov_deg are then 1 and 360); a view too empty to
// describe is a row of zeros.
absl::StatusOr<std::vector<float>> EmbedDataset(DescriptorExtractor& extractor,
                                                const pointcloud::Dataset& dataset, int limit,
                                                std::optional<uint64_t> yaw_seed,
                                                std::vector<std::array<double, 3>>* positions,
                                                int copies = 1, const EmbedProgress& progress = {},
                                                double fov_deg = 360, int place_views = 0,
                                                double place_view_fov_deg = 90);

// The local-spectra codebook (model/local_spectra.h) for `config` (local_words > 0), fitted by
// k-means on the model inputs of `frames` frames spread evenly over `datasets` (in order, as
// one list), with at most `max_features` local features taken evenly from them; the best of
// `restarts` k-means runs from seeds `seed`, `seed` + 1, ... (FitCodebook; its inertia to
// `inertia` when not null). Deterministic for its arguments.
absl::StatusOr<std::vector<float>> FitLocalCodebook(
    const HiTPRConfig& config, const std::vector<pointcloud::Dataset>& datasets, int frames,
    std::size_t max_features, uint64_t seed, int restarts = 1, double* inertia = nullptr,
    const EmbedProgress& progress = {});

struct RunOptions {
  std::string dataset;  // "FORMAT:PATH" (kitti-bev, kitti, pnv)
  // kitti-revisit, bevplace, f1max or pnv; empty: pnv for a pnv dataset, else kitti-revisit.
  std::string protocol;
  int db_frames = 0;  // bevplace: database frames (0: the sequence's known size)
  // Any of hitpr (the checkpoint), random (the same network, random weights), scancontext.
  std::vector<std::string> methods = {"hitpr", "random", "scancontext"};
  std::string checkpoint;  // hitpr's; empty: random weights of `config`
  std::string config = "lite";
  std::string config_overrides;
  std::string device = "auto";
  int threads = 0;
  int limit = 0;  // frames (0: all)
  uint64_t seed = 1;
  std::optional<uint64_t> rotate_queries;  // queries turned by random yaw from this seed
  int query_rotations = 0;                 // copies per query (0: the checkpoint's)
  // Queries as a forward-looking sensor sees the place: only their points within
  // +-query_fov_deg / 2 of forward (360: whole); the database keeps whole frames.
  double query_fov_deg = 360;
  // hitpr's descriptors read from a float32 [frames, dim] .npy (`hitpr-model embed`) instead
  // of embedding: the frames' (and with rotate_queries or query_fov_deg, the queries'
  // `query_descriptors`, from `embed --rotate-queries` with the same seed and `--query-fov`
  // with the same field of view).
  std::string descriptors, query_descriptors;
  // Retrieval counts only reverse revisits: queries whose nearest true match is turned more
  // than 90 degrees from them (a street driven the other way). F1max is unchanged.
  bool reverse_only = false;
  EmbedProgress progress;
};

struct MethodResult {
  std::string label;  // e.g. "lite-0123456789abcdef x8 yaw", "scan context 20x60"
  RevisitResult retrieval;
  F1Result f1;  // with the f1max protocol
  double seconds = 0;
};

struct Report {
  std::string title;  // the protocol, as printed
  bool f1 = false;    // f1 results are filled
  std::vector<MethodResult> methods;
  // The PointNetVLAD protocol (one method: the model).
  bool pnv = false;
  std::size_t runs = 0;
  int pairs = 0;
  long long evaluated = 0;
  std::vector<double> recall_at;  // percent
  double recall_one_percent = 0;  // percent
};

// InvalidArgument for a bad option (the field named), else what reading or embedding says.
absl::StatusOr<Report> Run(const RunOptions& options);

}  // namespace hitpr::model::eval
