#include "model/eval/runner.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <limits>
#include <map>
#include <random>

#include "absl/strings/str_cat.h"
#include "common/npy.h"
#include "common/status.h"
#include "model/eval/pnv_protocol.h"
#include "model/eval/scan_context.h"
#include "model/local_spectra.h"
#include "pointcloud/io.h"
#include "pointcloud/preprocess.h"

namespace hitpr::model::eval {

namespace {
double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// The positions of the first n frames; a frame without a pose is InvalidArgument.
absl::StatusOr<std::vector<std::array<double, 3>>> FramePositions(const pointcloud::Dataset& d,
                                                                  std::size_t n) {
  std::vector<std::array<double, 3>> positions;
  for (std::size_t i = 0; i < n; ++i) {
    const auto& f = d.frames[i];
    if (!f.pose) return absl::InvalidArgumentError(absl::StrCat("frame ", f.key, " has no pose"));
    positions.push_back(f.pose->position);
  }
  return positions;
}
}  // namespace

absl::StatusOr<std::vector<float>> EmbedDataset(
    DescriptorExtractor& extractor, const pointcloud::Dataset& dataset, int limit,
    std::optional<uint64_t> yaw_seed, std::vector<std::array<double, 3>>* positions, int copies,
    const EmbedProgress& progress, double fov_deg, int place_views, double place_view_fov_deg) {
  // kitti-bev frames are already in the BEV form; raw KITTI scans go through the
  // BEV-compatible pipeline so that both meet the model in the same representation.
  HITPR_ASSIGN_OR_RETURN(
      auto pipeline,
      pointcloud::PipelineForInput(extractor.config().bev_pipeline(), dataset.cloud_format));
  pipeline.num_points = static_cast<std::size_t>(extractor.config().num_points);
  std::size_t n = dataset.frames.size();
  if (limit > 0) n = std::min<std::size_t>(n, static_cast<std::size_t>(limit));
  std::vector<float> descriptors;
  std::vector<PointCloud> batch;
  std::mt19937_64 rng(yaw_seed.value_or(0));
  const double t0 = Now();
  int unusable_views = 0;
  auto flush = [&]() -> absl::Status {
    if (batch.empty()) return absl::OkStatus();
    HITPR_ASSIGN_OR_RETURN(auto d, extractor.Extract(batch));
    descriptors.insert(descriptors.end(), d.values.begin(), d.values.end());
    batch.clear();
    return absl::OkStatus();
  };
  for (std::size_t i = 0; i < n; ++i) {
    const auto& f = dataset.frames[i];
    if (positions) {
      if (!f.pose) return absl::InvalidArgumentError(absl::StrCat("frame ", f.key, " has no pose"));
      positions->push_back(f.pose->position);
    }
    HITPR_ASSIGN_OR_RETURN(PointCloud cloud, pointcloud::ReadFrame(dataset, f));
    if (yaw_seed)
      pointcloud::RotateAboutZ(cloud, std::uniform_real_distribution<double>(0, 2 * M_PI)(rng));
    if (fov_deg < 360) cloud = pointcloud::CropToFieldOfView(cloud, fov_deg);
    if (place_views > 0) {
      PointCloud source;
      auto whole = pointcloud::Preprocess(cloud, pipeline, nullptr, nullptr, &source);
      if (!whole.ok())
        return absl::InvalidArgumentError(absl::StrCat(f.path, ": ", whole.status().message()));
      // The server's own cut (server/place_views.h), of the metric source.
      auto views = pointcloud::PlaceViewInputs(source, /*normalized=*/false, pipeline, place_views,
                                               place_view_fov_deg,
                                               static_cast<std::size_t>(extractor.config().k) + 1);
      for (auto& view : views) {
        if (!view) {
          // Rows stay in frame order: what is batched goes first.
          HITPR_RETURN_IF_ERROR(flush());
          descriptors.resize(descriptors.size() + extractor.dim(), 0.f);
          ++unusable_views;
          continue;
        }
        batch.push_back(std::move(*view));
        if (batch.size() >= 16) HITPR_RETURN_IF_ERROR(flush());
      }
      if (progress && ((i + 1) % 100 == 0 || i + 1 == n))
        progress(i + 1, n, (i + 1) / (Now() - t0));
      continue;
    }
    auto input = pointcloud::Preprocess(cloud, pipeline);
    if (!input.ok() && fov_deg < 360) {
      // Too little of the place in view for the pipeline: a server refuses such a cloud, so
      // the frame is no place and finds none (a row of zeros, as far from every row as any).
      HITPR_RETURN_IF_ERROR(flush());
      descriptors.resize(descriptors.size() + copies * extractor.dim(), 0.f);
      ++unusable_views;
      continue;
    }
    if (!input.ok())
      return absl::InvalidArgumentError(absl::StrCat(f.path, ": ", input.status().message()));
    for (int c = 1; c < copies; ++c) {
      PointCloud turned = *input;
      pointcloud::RotateAboutZ(turned, 2 * M_PI * c / copies);
      batch.push_back(std::move(turned));
    }
    batch.insert(batch.end() - (copies - 1), std::move(*input));
    if (batch.size() >= 16) HITPR_RETURN_IF_ERROR(flush());
    if (progress && ((i + 1) % 100 == 0 || i + 1 == n)) progress(i + 1, n, (i + 1) / (Now() - t0));
  }
  HITPR_RETURN_IF_ERROR(flush());
  if (unusable_views > 0 && place_views > 0) {
    std::fprintf(stderr, "%s: %d of %zu place views keep too few points; their rows are zeros\n",
                 dataset.root.c_str(), unusable_views, n * place_views);
  } else if (unusable_views > 0) {
    std::fprintf(stderr,
                 "%s: %d of %zu frames keep too few points within the %g-degree view for the "
                 "pipeline; their rows are zeros\n",
                 dataset.root.c_str(), unusable_views, n, fov_deg);
  }
  return descriptors;
}

absl::StatusOr<std::vector<float>> FitLocalCodebook(
    const HiTPRConfig& config, const std::vector<pointcloud::Dataset>& datasets, int frames,
    std::size_t max_features, uint64_t seed, int restarts, double* inertia,
    const EmbedProgress& progress) {
  if (config.local.words <= 0) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config '", config.name, "': local_words = ", config.local.words, "; expected > 0"));
  }
  std::vector<std::pair<const pointcloud::Dataset*, std::size_t>> all;
  for (const auto& d : datasets)
    for (std::size_t i = 0; i < d.frames.size(); ++i) all.emplace_back(&d, i);
  if (frames <= 0 || all.empty()) {
    return absl::InvalidArgumentError(absl::StrCat("codebook: ", frames, " frames of ", all.size(),
                                                   "; expected frames > 0 of a "
                                                   "non-empty dataset"));
  }
  const std::size_t n = std::min<std::size_t>(frames, all.size());
  const LocalSpectraOptions& lo = config.local;
  // Each dataset's pipeline, once.
  std::map<const pointcloud::Dataset*, pointcloud::PreprocessOptions> pipelines;
  for (const auto& d : datasets) {
    HITPR_ASSIGN_OR_RETURN(auto pipeline,
                           pointcloud::PipelineForInput(config.bev_pipeline(), d.cloud_format));
    pipeline.num_points = static_cast<std::size_t>(config.num_points);
    pipelines.emplace(&d, std::move(pipeline));
  }
  std::vector<float> features;
  const double t0 = Now();
  for (std::size_t s = 0; s < n; ++s) {
    const auto& [dataset, index] = all[s * all.size() / n];
    const auto& f = dataset->frames[index];
    HITPR_ASSIGN_OR_RETURN(PointCloud cloud, pointcloud::ReadFrame(*dataset, f));
    auto input = pointcloud::Preprocess(cloud, pipelines.at(dataset));
    if (!input.ok())
      return absl::InvalidArgumentError(absl::StrCat(f.path, ": ", input.status().message()));
    const std::vector<float> local = LocalSpectra(input->xyz(), lo);
    features.insert(features.end(), local.begin(), local.end());
    if (progress && ((s + 1) % 100 == 0 || s + 1 == n)) progress(s + 1, n, (s + 1) / (Now() - t0));
  }
  const int dim = lo.feature_dim();
  const std::size_t rows = features.size() / dim;
  if (rows > max_features && max_features > 0) {
    std::vector<float> kept;
    kept.reserve(max_features * dim);
    for (std::size_t k = 0; k < max_features; ++k) {
      const float* row = features.data() + (k * rows / max_features) * dim;
      kept.insert(kept.end(), row, row + dim);
    }
    features.swap(kept);
  }
  return FitCodebook(features, dim, config.local.words, seed, /*iterations=*/25, restarts, inertia);
}

namespace {

// How a method is scored: the retrieval protocol (revisit or BEVPlace split) and, for
// --protocol f1max, the LoGG3D-Net detection protocol as well.
struct Scoring {
  RevisitOptions retrieval;
  bool f1 = false;
  F1Options f1_options;
};
struct Scored {
  RevisitResult retrieval;
  F1Result f1;
};

absl::StatusOr<Scored> EvalDescriptors(DescriptorExtractor& extractor,
                                       const pointcloud::Dataset& dataset, int limit,
                                       std::optional<uint64_t> rotate, double fov_deg, int copies,
                                       const Scoring& scoring, const EmbedProgress& progress,
                                       double* seconds) {
  std::vector<std::array<double, 3>> positions;
  const double t0 = Now();
  const int dim = extractor.dim();
  HITPR_ASSIGN_OR_RETURN(auto db, EmbedDataset(extractor, dataset, limit, std::nullopt, &positions,
                                               rotate || fov_deg < 360 ? 1 : copies, progress));
  std::vector<float> queries = db;
  if (rotate || fov_deg < 360) {
    HITPR_ASSIGN_OR_RETURN(queries, EmbedDataset(extractor, dataset, limit, rotate, nullptr, copies,
                                                 progress, fov_deg));
  } else if (copies > 1) {  // the database is copy 0 of every frame
    std::vector<float> first;
    for (std::size_t row = 0; row < db.size() / dim; row += copies) {
      first.insert(first.end(), db.begin() + row * dim, db.begin() + (row + 1) * dim);
    }
    db = std::move(first);
  }
  *seconds = Now() - t0;
  Scored out;
  out.retrieval = EvaluateRevisit(positions, queries, db, dim, scoring.retrieval, copies);
  if (scoring.f1) {
    out.f1 = EvaluateF1Max(positions,
                           Top1ByDescriptor(queries, db, dim, scoring.f1_options.exclude, copies),
                           scoring.f1_options);
  }
  return out;
}

// Scores descriptors read from .npy files (one row per frame, in frame order): `db_path` for
// the database and `query_path` for the queries (empty: the database's rows).
absl::StatusOr<Scored> EvalPrecomputed(const pointcloud::Dataset& dataset, int limit,
                                       const std::string& db_path, const std::string& query_path,
                                       const Scoring& scoring, int* dim, double* seconds) {
  const double t0 = Now();
  int n = static_cast<int>(dataset.frames.size());
  if (limit > 0) n = std::min(n, limit);
  HITPR_ASSIGN_OR_RETURN(auto positions, FramePositions(dataset, static_cast<std::size_t>(n)));
  HITPR_ASSIGN_OR_RETURN(auto db, ReadNpyFile(db_path, "--descriptors", n));
  *dim = db.cols;
  db.values.resize(static_cast<std::size_t>(n) * db.cols);
  std::vector<float> queries;
  if (!query_path.empty()) {
    HITPR_ASSIGN_OR_RETURN(auto q, ReadNpyFile(query_path, "--query-descriptors", n));
    if (q.cols != db.cols) {
      return absl::InvalidArgumentError(absl::StrCat("--query-descriptors: ", q.cols,
                                                     " columns, expected ", db.cols,
                                                     " (those of --descriptors)"));
    }
    q.values.resize(db.values.size());
    queries = std::move(q.values);
  }
  const std::vector<float>& query_rows = query_path.empty() ? db.values : queries;
  Scored out;
  out.retrieval = EvaluateRevisit(positions, query_rows, db.values, db.cols, scoring.retrieval, 1);
  if (scoring.f1) {
    out.f1 = EvaluateF1Max(
        positions, Top1ByDescriptor(query_rows, db.values, db.cols, scoring.f1_options.exclude, 1),
        scoring.f1_options);
  }
  *seconds = Now() - t0;
  return out;
}

absl::StatusOr<Scored> EvalScanContext(const pointcloud::Dataset& dataset, int limit,
                                       std::optional<uint64_t> rotate, double fov_deg,
                                       const Scoring& scoring, double* seconds) {
  const double t0 = Now();
  std::size_t n = dataset.frames.size();
  if (limit > 0) n = std::min<std::size_t>(n, static_cast<std::size_t>(limit));
  HITPR_ASSIGN_OR_RETURN(auto positions, FramePositions(dataset, n));
  std::vector<ScanContext> db, queries;
  std::mt19937_64 rng(rotate.value_or(0));
  for (std::size_t i = 0; i < n; ++i) {
    HITPR_ASSIGN_OR_RETURN(PointCloud cloud, pointcloud::ReadFrame(dataset, dataset.frames[i]));
    db.push_back(MakeScanContext(cloud));
    if (rotate || fov_deg < 360) {
      if (rotate)
        pointcloud::RotateAboutZ(cloud, std::uniform_real_distribution<double>(0, 2 * M_PI)(rng));
      queries.push_back(MakeScanContext(pointcloud::CropToFieldOfView(cloud, fov_deg)));
    }
  }
  const bool own_queries = !queries.empty();
  Scored out;
  out.retrieval = EvaluateRevisitWith(
      positions,
      [&](int q, int k) {
        const int size = DatabaseSize(scoring.retrieval, q);
        if (!own_queries) return ScanContextNearest(db, q, size, k);
        std::vector<std::pair<double, int>> d(std::max(size, 0));
        for (int j = 0; j < size; ++j) d[j] = {ScanContextDistance(queries[q], db[j]), j};
        const int top = std::min<int>(k, static_cast<int>(d.size()));
        std::partial_sort(d.begin(), d.begin() + top, d.end());
        std::vector<int> nearest;
        for (int i = 0; i < top; ++i) nearest.push_back(d[i].second);
        return nearest;
      },
      scoring.retrieval);
  if (scoring.f1) {
    std::vector<std::pair<int, double>> top1(db.size(), {-1, 0.0});
    for (std::size_t q = 0; q < db.size(); ++q) {
      const auto& query = own_queries ? queries[q] : db[q];
      double best = std::numeric_limits<double>::infinity();
      for (int j = 0; j <= static_cast<int>(q) - scoring.f1_options.exclude; ++j) {
        const double d = ScanContextDistance(query, db[j]);
        if (d < best) {
          best = d;
          top1[q] = {j, d};
        }
      }
    }
    out.f1 = EvaluateF1Max(positions, top1, scoring.f1_options);
  }
  *seconds = Now() - t0;
  return out;
}

// The PointNetVLAD protocol on a benchmark_datasets folder: the runs are the folders of
// ROOT/oxford with a pointcloud_locations_20m.csv (sorted by name), every submap is embedded
// once (queries are a subset of their run's database), recall averaged over run pairs.
absl::StatusOr<Report> RunPnv(const RunOptions& o, const std::string& root) {
  namespace fs = std::filesystem;
  std::vector<std::string> runs;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(root + "/oxford", ec)) {
    if (fs::is_regular_file(e.path() / "pointcloud_locations_20m.csv"))
      runs.push_back(e.path().filename().string());
  }
  if (ec || runs.size() < 2) {
    return absl::InvalidArgumentError(absl::StrCat(
        root,
        "/oxford: expected at least two run folders with pointcloud_locations_20m.csv (the "
        "PointNetVLAD benchmark_datasets layout)"));
  }
  std::sort(runs.begin(), runs.end());
  HITPR_ASSIGN_OR_RETURN(auto sets, BuildPnvSetsFromBenchmark(root, runs));
  DescriptorExtractorOptions options;
  options.checkpoint = o.checkpoint;
  options.config_overrides = o.config_overrides;  // inference-only fields on a checkpoint
  const bool random = std::find(o.methods.begin(), o.methods.end(), "random") != o.methods.end() &&
                      o.methods.size() == 1;
  if (options.checkpoint.empty() || random) {
    options.checkpoint.clear();
    options.codebook_from = o.checkpoint;
    options.config = o.config;
    options.config_overrides = o.config_overrides;
  }
  options.device = o.device;
  options.threads = o.threads;
  HITPR_ASSIGN_OR_RETURN(auto extractor, DescriptorExtractor::Create(options));
  // Benchmark submaps are already model input (4096 normalised points): only resampled when
  // the configuration takes another count.
  HITPR_ASSIGN_OR_RETURN(auto pipeline, pointcloud::NamedPipeline("none"));
  pipeline.num_points = static_cast<std::size_t>(extractor->config().num_points);
  const int dim = extractor->dim();
  std::vector<std::vector<float>> db(runs.size()), queries(runs.size());
  std::size_t total = 0, done = 0;
  for (const auto& r : sets.database) total += r.size();
  const double t0 = Now();
  for (std::size_t r = 0; r < runs.size(); ++r) {
    std::vector<PointCloud> batch;
    auto flush = [&]() -> absl::Status {
      HITPR_ASSIGN_OR_RETURN(auto d, extractor->Extract(batch));
      db[r].insert(db[r].end(), d.values.begin(), d.values.end());
      batch.clear();
      return absl::OkStatus();
    };
    for (const auto& s : sets.database[r]) {
      pointcloud::ReadOptions ro;
      ro.format = pointcloud::CloudFormat::kPnvBin;
      HITPR_ASSIGN_OR_RETURN(auto cloud, pointcloud::ReadCloud(root + "/" + s.file, ro));
      auto input = pointcloud::Preprocess(cloud, pipeline);
      if (!input.ok()) {
        return absl::InvalidArgumentError(absl::StrCat(s.file, ": ", input.status().message()));
      }
      batch.push_back(std::move(*input));
      if (batch.size() == 16) HITPR_RETURN_IF_ERROR(flush());
      if (o.progress && (++done % 100 == 0 || done == total))
        o.progress(done, total, done / (Now() - t0));
    }
    if (!batch.empty()) HITPR_RETURN_IF_ERROR(flush());
    // Query rows: the same submaps' descriptors (queries are database submaps of the run).
    std::map<std::string, int> row;
    for (const auto& s : sets.database[r]) row[s.file] = s.index;
    for (const auto& q : sets.queries[r]) {
      const int i = row.at(q.file);
      queries[r].insert(queries[r].end(), db[r].begin() + static_cast<std::ptrdiff_t>(i) * dim,
                        db[r].begin() + static_cast<std::ptrdiff_t>(i + 1) * dim);
    }
  }
  const auto result = EvaluatePnv(sets, BuildPnvNeighbours(sets), db, queries, dim);
  Report report;
  report.pnv = true;
  report.title = "PointNetVLAD protocol";
  report.runs = runs.size();
  report.pairs = result.pairs;
  report.evaluated = result.evaluated;
  report.recall_at = result.recall_at;
  report.recall_one_percent = result.recall_one_percent;
  MethodResult m;
  m.label = extractor->model_version();
  m.seconds = Now() - t0;
  report.methods.push_back(std::move(m));
  return report;
}

}  // namespace

absl::StatusOr<Report> Run(const RunOptions& o) {
  const std::string& spec = o.dataset;
  if (spec.find(':') == std::string::npos)
    return absl::InvalidArgumentError("--dataset FORMAT:PATH is required");
  HITPR_ASSIGN_OR_RETURN(const pointcloud::DatasetSpec parsed, pointcloud::ParseDatasetSpec(spec));
  const std::string kind = pointcloud::DatasetFormatName(parsed.format), path = parsed.path;
  const std::string protocol = !o.protocol.empty() ? o.protocol
                               : kind == "pnv"     ? "pnv"
                                                   : "kitti-revisit";
  if (protocol == "pnv") {
    if (!o.descriptors.empty() || !o.query_descriptors.empty())
      return absl::InvalidArgumentError("--descriptors: not for the pnv protocol (it embeds)");
    if (kind != "pnv")
      return absl::InvalidArgumentError("--protocol pnv needs --dataset pnv:BENCHMARK_ROOT");
    return RunPnv(o, path);
  }
  if (protocol != "kitti-revisit" && protocol != "bevplace" && protocol != "f1max") {
    return absl::InvalidArgumentError("--protocol: kitti-revisit, bevplace, f1max or pnv");
  }
  Scoring scoring;
  Report report;
  report.title = "KITTI revisit protocol";
  if (protocol == "bevplace") {
    std::string seq = path;
    while (!seq.empty() && seq.back() == '/') seq.pop_back();
    seq = seq.substr(seq.rfind('/') + 1);
    const int n = o.db_frames > 0 ? o.db_frames : BevPlaceDatabaseFrames(seq);
    if (n <= 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("--protocol bevplace: no database size is known for sequence '", seq,
                       "' (00, 02, 05, 06); give --db-frames N"));
    }
    scoring.retrieval = BevPlaceProtocol(n);
    report.title = absl::StrCat("BEVPlace protocol (database frames 0..", n - 1, ", queries from ",
                                n + 200, ", 5 m)");
  } else if (protocol == "f1max") {
    scoring.f1 = true;
    report.title =
        "KITTI revisit protocol + LoGG3D-Net F1max (revisit 3 m, far 20 m, last 30 s excluded)";
  }
  report.f1 = scoring.f1;
  HITPR_ASSIGN_OR_RETURN(auto dataset, pointcloud::OpenDatasetSpec(parsed));
  if (o.reverse_only) {
    for (const auto& f : dataset.frames) {
      if (!f.pose) return absl::InvalidArgumentError(absl::StrCat("frame ", f.key, " has no pose"));
      scoring.retrieval.reverse_orientations.push_back(f.pose->orientation);
    }
    report.title += ", reverse revisits only (the nearest true match turned more than 90 deg)";
  }
  const auto has = [&](const char* m) {
    return std::find(o.methods.begin(), o.methods.end(), m) != o.methods.end();
  };
  if (!o.descriptors.empty() && !has("hitpr"))
    return absl::InvalidArgumentError(
        "--descriptors stands in for the hitpr method; add hitpr to --methods");
  if (!o.descriptors.empty() && o.query_rotations > 1)
    return absl::InvalidArgumentError(
        "--descriptors holds one row per frame; --query-rotations must be 1 with it");
  if (o.descriptors.empty() && !o.query_descriptors.empty())
    return absl::InvalidArgumentError("--query-descriptors needs --descriptors");
  if (!(o.query_fov_deg > 0 && o.query_fov_deg <= 360))
    return absl::InvalidArgumentError(
        absl::StrCat("--query-fov = ", o.query_fov_deg, "; expected degrees in (0, 360]"));
  const bool own_queries = o.rotate_queries || o.query_fov_deg < 360;
  if (!o.descriptors.empty() && own_queries && o.query_descriptors.empty()) {
    return absl::InvalidArgumentError(
        "--descriptors with --rotate-queries SEED or --query-fov DEG needs --query-descriptors "
        "(hitpr-model embed with the same --rotate-queries SEED and --query-fov DEG)");
  }
  if (!o.query_descriptors.empty() && !own_queries) {
    return absl::InvalidArgumentError(
        "--query-descriptors needs --rotate-queries SEED or --query-fov DEG (those it was "
        "embedded with)");
  }
  // "random": the checkpoint's network with random weights (its configuration, overrides and
  // handcrafted parts), whichever methods come with it and in whatever order; without a
  // checkpoint, `config`.
  std::string config_name = o.config;
  if (has("random") && !o.checkpoint.empty()) {
    DescriptorExtractorOptions options;
    options.checkpoint = o.checkpoint;
    options.config_overrides = o.config_overrides;
    options.device = o.device;
    HITPR_ASSIGN_OR_RETURN(auto extractor, DescriptorExtractor::Create(options));
    config_name = extractor->config().name;
  }
  for (const std::string& m : o.methods) {
    double secs = 0;
    if (m == "hitpr" && !o.descriptors.empty()) {
      int dim = 0;
      HITPR_ASSIGN_OR_RETURN(auto r, EvalPrecomputed(dataset, o.limit, o.descriptors,
                                                     o.query_descriptors, scoring, &dim, &secs));
      report.methods.push_back(
          {absl::StrCat("descriptors ", std::filesystem::path(o.descriptors).filename().string(),
                        " (", dim, "-d)"),
           r.retrieval, r.f1, secs});
      continue;
    }
    if (m == "scancontext") {
      HITPR_ASSIGN_OR_RETURN(auto r, EvalScanContext(dataset, o.limit, o.rotate_queries,
                                                     o.query_fov_deg, scoring, &secs));
      report.methods.push_back({"scan context 20x60", r.retrieval, r.f1, secs});
      continue;
    }
    if (m != "hitpr" && m != "random")
      return absl::InvalidArgumentError("--methods: hitpr, random, scancontext");
    DescriptorExtractorOptions options;
    options.threads = o.threads;
    options.device = o.device;
    options.seed = o.seed;
    if (m == "hitpr" && !o.checkpoint.empty()) {
      options.checkpoint = o.checkpoint;
      options.config_overrides = o.config_overrides;  // inference-only fields on a checkpoint
    } else {
      if (m == "hitpr" && has("random")) continue;  // the same network
      // A checkpoint's configuration name carries its overrides after '+'.
      const auto plus = config_name.find('+');
      options.config = config_name.substr(0, plus);
      options.config_overrides =
          plus == std::string::npos ? o.config_overrides : config_name.substr(plus + 1);
      options.codebook_from = o.checkpoint;  // the handcrafted part of the checkpoint's model
    }
    HITPR_ASSIGN_OR_RETURN(auto extractor, DescriptorExtractor::Create(options));
    const int copies =
        o.query_rotations > 0 ? o.query_rotations : extractor->config().query_rotations;
    HITPR_ASSIGN_OR_RETURN(
        auto r, EvalDescriptors(*extractor, dataset, o.limit, o.rotate_queries, o.query_fov_deg,
                                copies, scoring, o.progress, &secs));
    report.methods.push_back(
        {absl::StrCat(options.checkpoint.empty() ? "random " : "", extractor->model_version(),
                      copies > 1 ? absl::StrCat(" x", copies, " yaw") : ""),
         r.retrieval, r.f1, secs});
  }
  if (report.methods.empty()) return absl::InvalidArgumentError("no method to evaluate");
  return report;
}

}  // namespace hitpr::model::eval
