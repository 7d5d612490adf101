#include "model/train/trainer.h"

#include <ATen/Parallel.h>
#include <torch/torch.h>
#include <unistd.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/string_view.h"
#include "common/runtime.h"
#include "common/status.h"
#include "common/strings.h"
#include "model/cells.h"
#include "model/descriptor_extractor.h"
#include "model/eval/kitti_revisit.h"
#include "model/internal/checkpoint.h"
#include "model/internal/device.h"
#include "model/internal/hitpr_net.h"
#include "model/train/loss.h"
#include "model/train/tuples.h"
#include "pointcloud/dataset.h"
#include "pointcloud/preprocess.h"

namespace hitpr::model::train {

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

// One sequence in memory: model-input clouds, their cells, positions, tuple miner.
struct Sequence {
  std::string name;
  int points = 0, cells = 0, k = 0;
  std::vector<float> xyz;          // [frames, points, 3]
  std::vector<int64_t> centers;    // [frames, cells]
  std::vector<int64_t> neighbors;  // [frames, cells, k]
  std::vector<std::array<double, 3>> positions;
  std::unique_ptr<TupleMiner> miner;
  // Hard-negative cache: frames, their descriptors [pool, D], row of each frame (-1 absent).
  std::vector<int> pool;
  torch::Tensor pool_desc;
  std::vector<int> row_of;
  int frames() const { return static_cast<int>(positions.size()); }
};

// Preprocessing and cells of frame i of `ds` into slot `slot` of `s`.
absl::Status PrepareFrame(const pointcloud::Dataset& ds,
                          const pointcloud::PreprocessOptions& pipeline, int i, Sequence& s,
                          int slot) {
  const auto& f = ds.frames[i];
  if (!f.pose) return absl::InvalidArgumentError(absl::StrCat(f.path, ": no pose"));
  s.positions[slot] = f.pose->position;
  HITPR_ASSIGN_OR_RETURN(auto cloud, pointcloud::ReadFrame(ds, f));
  HITPR_ASSIGN_OR_RETURN(auto input, pointcloud::Preprocess(cloud, pipeline));
  const auto at = static_cast<std::ptrdiff_t>(slot);
  std::copy(input.xyz().begin(), input.xyz().end(), s.xyz.begin() + at * s.points * 3);
  Cells c = ComputeCells(input.xyz().data(), s.points, s.cells, s.k);
  std::copy(c.centers.begin(), c.centers.end(), s.centers.begin() + at * s.cells);
  std::copy(c.neighbors.begin(), c.neighbors.end(), s.neighbors.begin() + at * s.cells * s.k);
  return absl::OkStatus();
}

// Storage for `frames` frames of the given sizes.
void SizeSequence(Sequence& s, int frames, int points, int cells, int k) {
  s.points = points;
  s.cells = cells;
  s.k = k;
  s.xyz.resize(static_cast<std::size_t>(frames) * points * 3);
  s.centers.resize(static_cast<std::size_t>(frames) * cells);
  s.neighbors.resize(static_cast<std::size_t>(frames) * cells * k);
  s.positions.resize(frames);
}

// Whether frame `i` of `a` and slot `j` of `b` hold the same data.
bool SameFrame(const Sequence& a, int i, const Sequence& b, int j) {
  auto eq = [](const auto& x, std::ptrdiff_t xi, const auto& y, std::ptrdiff_t yi,
               std::ptrdiff_t n) {
    return std::equal(x.begin() + xi * n, x.begin() + (xi + 1) * n, y.begin() + yi * n);
  };
  return a.positions[i] == b.positions[j] && eq(a.xyz, i, b.xyz, j, a.points * 3) &&
         eq(a.centers, i, b.centers, j, a.cells) &&
         eq(a.neighbors, i, b.neighbors, j, a.cells * a.k);
}

// --- The sequence cache: one file per (dataset, pipeline, sizes), written whole to a
// temporary name and renamed. A file that does not match in every respect (key, sizes,
// checksum, ranges, and two frames preprocessed again) is ignored and rewritten: it can only cost
// the preprocessing it was meant to save, never training on stale or corrupt data.
constexpr char kCacheMagic[8] = {'H', 'I', 'T', 'P', 'R', 'S', 'Q', '1'};

uint64_t Fnv1a(absl::string_view text) {
  uint64_t h = 1469598103934665603ULL;
  for (unsigned char c : text) h = (h ^ c) * 1099511628211ULL;
  return h;
}

// A running checksum of the payload, 8 bytes at a time (FNV-1a over words).
struct Checksum {
  uint64_t h = 1469598103934665603ULL;
  template <typename T>
  void Add(const std::vector<T>& v) {
    const auto* p = reinterpret_cast<const unsigned char*>(v.data());
    const std::size_t n = v.size() * sizeof(T);
    std::size_t i = 0;
    for (; i + 8 <= n; i += 8) {
      uint64_t w;
      std::memcpy(&w, p + i, 8);
      h = (h ^ w) * 1099511628211ULL;
    }
    for (; i < n; ++i) h = (h ^ p[i]) * 1099511628211ULL;
  }
};

template <typename T>
void WriteVec(std::ofstream& out, const std::vector<T>& v, Checksum& sum) {
  out.write(reinterpret_cast<const char*>(v.data()),
            static_cast<std::streamsize>(v.size() * sizeof(T)));
  sum.Add(v);
}
template <typename T>
bool ReadVec(std::ifstream& in, std::vector<T>& v, Checksum& sum) {
  in.read(reinterpret_cast<char*>(v.data()), static_cast<std::streamsize>(v.size() * sizeof(T)));
  sum.Add(v);
  return static_cast<std::size_t>(in.gcount()) == v.size() * sizeof(T);
}

absl::Status WriteCache(const std::string& path, const std::string& key, const Sequence& s) {
  const std::string tmp = absl::StrCat(path, ".tmp.", getpid());
  {
    std::ofstream out(tmp, std::ios::binary | std::ios::trunc);
    const int64_t header[5] = {static_cast<int64_t>(key.size()), s.frames(), s.points, s.cells,
                               s.k};
    out.write(kCacheMagic, sizeof kCacheMagic);
    out.write(reinterpret_cast<const char*>(header), sizeof header);
    out.write(key.data(), static_cast<std::streamsize>(key.size()));
    std::vector<double> pos;
    for (const auto& p : s.positions) pos.insert(pos.end(), p.begin(), p.end());
    Checksum sum;
    WriteVec(out, pos, sum);
    WriteVec(out, s.xyz, sum);
    WriteVec(out, s.centers, sum);
    WriteVec(out, s.neighbors, sum);
    out.write(reinterpret_cast<const char*>(&sum.h), sizeof sum.h);
    out.close();
    if (!out) return absl::UnavailableError(absl::StrCat(tmp, ": write failed (disk full?)"));
  }
  std::error_code ec;
  fs::rename(tmp, path, ec);
  if (ec) return absl::UnavailableError(absl::StrCat(path, ": ", ec.message()));
  return absl::OkStatus();
}

// Fills `s` (sized already) from the cache file; a reason when it cannot be used.
absl::Status ReadCache(const std::string& path, const std::string& key, Sequence& s) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError("absent");
  char magic[8];
  int64_t header[5];
  in.read(magic, sizeof magic);
  in.read(reinterpret_cast<char*>(header), sizeof header);
  if (!in || !std::equal(magic, magic + 8, kCacheMagic))
    return absl::DataLossError("not a sequence cache");
  if (header[0] != static_cast<int64_t>(key.size()))
    return absl::DataLossError("made for another dataset or pipeline");
  std::string stored(key.size(), '\0');
  in.read(stored.data(), static_cast<std::streamsize>(stored.size()));
  if (stored != key) return absl::DataLossError("made for another dataset or pipeline");
  if (header[1] != s.frames() || header[2] != s.points || header[3] != s.cells ||
      header[4] != s.k) {
    return absl::DataLossError(absl::StrCat("holds ", header[1], " frames of ", header[2],
                                            " points; expected ", s.frames(), " of ", s.points));
  }
  std::vector<double> pos(static_cast<std::size_t>(s.frames()) * 3);
  Checksum sum;
  uint64_t stored_sum = 0;
  if (!ReadVec(in, pos, sum) || !ReadVec(in, s.xyz, sum) || !ReadVec(in, s.centers, sum) ||
      !ReadVec(in, s.neighbors, sum) ||
      !in.read(reinterpret_cast<char*>(&stored_sum), sizeof stored_sum)) {
    return absl::DataLossError("truncated");
  }
  if (stored_sum != sum.h) return absl::DataLossError("checksum mismatch");
  if (in.peek() != std::ifstream::traits_type::eof())
    return absl::DataLossError("longer than its header says");
  for (int i = 0; i < s.frames(); ++i) {
    for (int j = 0; j < 3; ++j) {
      s.positions[i][j] = pos[3 * i + j];
      if (!std::isfinite(pos[3 * i + j]))
        return absl::DataLossError(absl::StrCat("frame ", i, ": position not finite"));
    }
  }
  for (float v : s.xyz) {
    if (!(v >= -1.f && v <= 1.f)) return absl::DataLossError("a coordinate outside [-1, 1]");
  }
  for (const auto* v : {&s.centers, &s.neighbors}) {
    for (int64_t x : *v) {
      if (x < 0 || x >= s.points) return absl::DataLossError("a point index out of range");
    }
  }
  return absl::OkStatus();
}

absl::StatusOr<Sequence> LoadSequence(const std::string& spec, const HiTPRConfig& config,
                                      const TupleOptions& tuples, int limit,
                                      const std::string& cache_dir, bool quiet) {
  const auto colon = spec.find(':');
  if (colon == std::string::npos) {
    return absl::InvalidArgumentError(absl::StrCat("dataset '", spec, "': expected FORMAT:PATH"));
  }
  HITPR_ASSIGN_OR_RETURN(auto format, pointcloud::ParseDatasetFormat(spec.substr(0, colon)));
  HITPR_ASSIGN_OR_RETURN(auto ds, pointcloud::OpenDataset(format, spec.substr(colon + 1)));
  HITPR_ASSIGN_OR_RETURN(auto pipeline,
                         pointcloud::PipelineForInput(config.bev_pipeline(), ds.cloud_format));
  pipeline.num_points = static_cast<std::size_t>(config.num_points);
  Sequence s;
  s.name = spec;
  int n = static_cast<int>(ds.frames.size());
  if (limit > 0) n = std::min(n, limit);
  if (n == 0) return absl::InvalidArgumentError(absl::StrCat(spec, ": no frames"));
  SizeSequence(s, n, config.num_points, config.num_cells(), config.k);
  const auto t0 = Clock::now();
  std::error_code ec;
  const std::string key = absl::StrCat("dataset ", spec.substr(0, colon), ":",
                                       fs::weakly_canonical(spec.substr(colon + 1), ec).string(),
                                       " pipeline ", config.bev_pipeline(), " points ", s.points,
                                       " cells ", s.cells, " k ", s.k, " frames ", n);
  const std::string cache =
      cache_dir.empty() ? "" : absl::StrFormat("%s/%016x.seq", cache_dir, Fnv1a(key));
  bool cached = false;
  if (!cache.empty()) {
    absl::Status r = ReadCache(cache, key, s);
    if (r.ok()) {
      // Two frames preprocessed again must match what is stored (a cache from a build whose
      // preprocessing or cells differ is stale).
      Sequence check;
      SizeSequence(check, 2, s.points, s.cells, s.k);
      HITPR_RETURN_IF_ERROR(PrepareFrame(ds, pipeline, 0, check, 0));
      HITPR_RETURN_IF_ERROR(PrepareFrame(ds, pipeline, n - 1, check, 1));
      if (!SameFrame(s, 0, check, 0) || !SameFrame(s, n - 1, check, 1)) {
        r = absl::DataLossError("stale: this build preprocesses those frames differently");
      }
    }
    cached = r.ok();
    if (!cached && !absl::IsNotFound(r) && !quiet) {
      std::fprintf(stderr, "%s: cache %s not used (%s); preprocessing again\n", spec.c_str(),
                   cache.c_str(), std::string(r.message()).c_str());
    }
  }
  if (!cached) {
    std::vector<absl::Status> errors(n);
    // Preprocessing and cell generation once per cloud, in parallel.
    at::parallel_for(0, n, 1, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i)
        errors[i] = PrepareFrame(ds, pipeline, static_cast<int>(i), s, static_cast<int>(i));
    });
    for (const auto& e : errors) HITPR_RETURN_IF_ERROR(e);
    if (!cache.empty()) {
      fs::create_directories(cache_dir, ec);
      if (absl::Status w = WriteCache(cache, key, s); !w.ok() && !quiet) {
        std::fprintf(stderr, "%s: cache not written: %s\n", spec.c_str(),
                     std::string(w.message()).c_str());
      }
    }
  }
  s.miner = std::make_unique<TupleMiner>(s.positions, tuples);
  if (!quiet) {
    std::fprintf(stderr, "%s: %d frames, %zu queries with >= 2 positives, %s in %.1f s\n",
                 spec.c_str(), n, s.miner->queries().size(),
                 cached ? "read from the cache" : "preprocessed",
                 std::chrono::duration<double>(Clock::now() - t0).count());
  }
  return s;
}

// Unit descriptors of every frame of `s` in eval mode (restores train mode after).
torch::Tensor Embed(internal::HiTPRNet& net, const Sequence& s) {
  net->eval();
  std::vector<torch::Tensor> out;
  {
    torch::NoGradGuard no_grad;
    for (int start = 0; start < s.frames(); start += 16) {
      const int b = std::min(16, s.frames() - start);
      const auto dev = net->parameters().front().device();
      auto pts = torch::from_blob(const_cast<float*>(s.xyz.data()) +
                                      static_cast<std::size_t>(start) * s.points * 3,
                                  {b, s.points, 3}, torch::kFloat32)
                     .to(dev);
      auto c = torch::from_blob(const_cast<int64_t*>(s.centers.data()) +
                                    static_cast<std::size_t>(start) * s.cells,
                                {b, s.cells}, torch::kInt64)
                   .to(dev);
      auto nb = torch::from_blob(const_cast<int64_t*>(s.neighbors.data()) +
                                     static_cast<std::size_t>(start) * s.cells * s.k,
                                 {b, s.cells, s.k}, torch::kInt64)
                    .to(dev);
      out.push_back(net->forward(pts, c, nb).to(torch::kCPU).clone());
    }
  }
  net->train();
  return torch::cat(out, 0);
}

// Descriptors of the given frames in eval mode (restores train mode after).
torch::Tensor EmbedFrames(internal::HiTPRNet& net, const Sequence& s,
                          const std::vector<int>& frames) {
  net->eval();
  std::vector<torch::Tensor> out;
  {
    torch::NoGradGuard no_grad;
    for (std::size_t start = 0; start < frames.size(); start += 16) {
      const int b = static_cast<int>(std::min<std::size_t>(16, frames.size() - start));
      auto pts = torch::empty({b, s.points, 3});
      auto c = torch::empty({b, s.cells}, torch::kInt64);
      auto nb = torch::empty({b, s.cells, s.k}, torch::kInt64);
      for (int i = 0; i < b; ++i) {
        const int f = frames[start + i];
        std::copy_n(s.xyz.begin() + static_cast<std::ptrdiff_t>(f) * s.points * 3, s.points * 3,
                    pts.data_ptr<float>() + i * s.points * 3);
        std::copy_n(s.centers.begin() + static_cast<std::ptrdiff_t>(f) * s.cells, s.cells,
                    c.data_ptr<int64_t>() + i * s.cells);
        std::copy_n(s.neighbors.begin() + static_cast<std::ptrdiff_t>(f) * s.cells * s.k,
                    s.cells * s.k, nb.data_ptr<int64_t>() + i * s.cells * s.k);
      }
      const auto dev = net->parameters().front().device();
      out.push_back(net->forward(pts.to(dev), c.to(dev), nb.to(dev)).to(torch::kCPU).clone());
    }
  }
  net->train();
  return torch::cat(out, 0);
}

void RefreshHardNegatives(internal::HiTPRNet& net, Sequence& s, int pool_size, uint64_t seed,
                          bool quiet) {
  const auto t0 = Clock::now();
  std::vector<int> pool = s.miner->queries();
  std::vector<char> in(s.frames(), 0);
  for (int q : pool) in[q] = 1;
  std::vector<int> others;
  for (int i = 0; i < s.frames(); ++i)
    if (!in[i]) others.push_back(i);
  std::mt19937_64 rng(seed);
  std::shuffle(others.begin(), others.end(), rng);
  others.resize(std::min<std::size_t>(others.size(), static_cast<std::size_t>(pool_size)));
  pool.insert(pool.end(), others.begin(), others.end());
  s.pool = pool;
  s.pool_desc = EmbedFrames(net, s, pool);
  s.row_of.assign(s.frames(), -1);
  for (std::size_t r = 0; r < pool.size(); ++r) s.row_of[pool[r]] = static_cast<int>(r);
  if (!quiet) {
    std::fprintf(stderr, "\nhard negatives: %s: %zu frames embedded in %.1f s\n", s.name.c_str(),
                 pool.size(), std::chrono::duration<double>(Clock::now() - t0).count());
  }
}

// The pool frames nearest to `query` in descriptor space, nearest first (empty without cache).
std::vector<int> HardCandidates(const Sequence& s, int query, int count) {
  if (!s.pool_desc.defined() || s.row_of[query] < 0) return {};
  auto d = (s.pool_desc - s.pool_desc[s.row_of[query]]).pow(2).sum(1);
  auto idx = std::get<1>(d.topk(std::min<int64_t>(count, d.size(0)), 0, /*largest=*/false));
  std::vector<int> out;
  for (int64_t i = 0; i < idx.size(0); ++i) out.push_back(s.pool[idx[i].item<int64_t>()]);
  return out;
}

eval::RevisitResult Validate(internal::HiTPRNet& net, const Sequence& val) {
  auto d = Embed(net, val).contiguous();
  std::vector<float> desc(d.data_ptr<float>(), d.data_ptr<float>() + d.numel());
  return eval::EvaluateRevisit(val.positions, desc, static_cast<int>(d.size(1)));
}

// Augmentation of one training cloud (a copy) in place: point dropout (then its cells are
// recomputed into centers/neighbors), rotation about z, jitter.
void Augment(float* xyz, int64_t* centers, int64_t* neighbors, int points, int cells, int k,
             uint64_t seed, const TrainOptions& o) {
  std::mt19937_64 rng(seed);
  if (o.dropout > 0) {
    const double share = std::uniform_real_distribution<double>(0, o.dropout)(rng);
    std::vector<int> keep, drop;
    std::bernoulli_distribution dropped(share);
    for (int i = 0; i < points; ++i) (dropped(rng) ? drop : keep).push_back(i);
    if (!drop.empty() && static_cast<int>(keep.size()) > k) {
      std::uniform_int_distribution<std::size_t> any(0, keep.size() - 1);
      for (int i : drop) std::copy_n(xyz + 3 * keep[any(rng)], 3, xyz + 3 * i);
      Cells c = ComputeCells(xyz, points, cells, k);
      std::copy(c.centers.begin(), c.centers.end(), centers);
      std::copy(c.neighbors.begin(), c.neighbors.end(), neighbors);
    }
  }
  if (o.yaw_augment) {
    const double m = o.yaw_max_deg * M_PI / 180;
    pointcloud::RotateAboutZ(xyz, points, std::uniform_real_distribution<double>(-m, m)(rng));
  }
  if (o.jitter > 0) {
    std::normal_distribution<double> g(0, o.jitter);
    for (int i = 0; i < 3 * points; ++i)
      xyz[i] = static_cast<float>(std::clamp(xyz[i] + g(rng), -1.0, 1.0));
  }
}

// Copies the weights and buffers of `from` into `to` (same layer shapes).
absl::Status CopyWeights(internal::HiTPRNet& from, internal::HiTPRNet& to,
                         const std::string& what) {
  torch::NoGradGuard no_grad;
  using Dict = torch::OrderedDict<std::string, torch::Tensor>;
  for (auto [src, dst] : {std::pair<Dict, Dict>{from->named_parameters(), to->named_parameters()},
                          std::pair<Dict, Dict>{from->named_buffers(), to->named_buffers()}}) {
    for (auto& t : dst) {
      const auto* s = src.find(t.key());
      if (!s || !s->sizes().equals(t.value().sizes())) {
        return absl::InvalidArgumentError(absl::StrCat(what, ": no matching tensor for ", t.key()));
      }
      t.value().copy_(*s);
    }
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status Train(const TrainOptions& o) {
  HITPR_RETURN_IF_ERROR(o.config.Validate());
  if (o.train.empty()) return absl::InvalidArgumentError("train: no --train dataset");
  if (o.out_dir.empty()) return absl::InvalidArgumentError("train: --out DIR is required");
  if (o.steps < 1 || o.tuples_per_step < 1 || o.checkpoint_every < 1 || o.eval_every < 1) {
    return absl::InvalidArgumentError(
        "train: steps, tuples_per_step, checkpoint_every, eval_every >= 1");
  }
  const bool in_batch = o.loss != "quadruplet";
  if (in_batch && o.loss != "multi-similarity" && o.loss != "batch-hard") {
    return absl::InvalidArgumentError(
        absl::StrCat("train: loss ", Quoted(o.loss),
                     " is unknown; expected quadruplet, multi-similarity or batch-hard"));
  }
  if (in_batch && (o.batch_pairs < 2 || o.batch_pairs > 1024)) {
    return absl::InvalidArgumentError(
        absl::StrCat("train: batch_pairs ", o.batch_pairs, ": expected 2 to 1024"));
  }
  if (!(o.margin > 0 && o.margin < 4)) {
    return absl::InvalidArgumentError(
        absl::StrCat("train: margin ", o.margin, ": expected 0 < margin < 4"));
  }
  SetComputeThreads(o.threads);
  ConfigureAllocatorForTensors();
  std::error_code ec;
  fs::create_directories(o.out_dir, ec);
  if (ec) return absl::FailedPreconditionError(absl::StrCat(o.out_dir, ": ", ec.message()));
  TupleOptions tuples;
  tuples.exclude_window = o.exclude_window;
  tuples.positive_radius = o.positive_radius;
  tuples.negative_radius = o.negative_radius;
  std::vector<Sequence> train;
  for (const auto& spec : o.train) {
    HITPR_ASSIGN_OR_RETURN(
        auto s, LoadSequence(spec, o.config, tuples, o.limit_frames, o.cache_dir, o.quiet));
    if (s.miner->queries().empty()) {
      return absl::InvalidArgumentError(absl::StrCat(spec, ": no frame has 2 positives"));
    }
    train.push_back(std::move(s));
  }
  std::optional<Sequence> val;
  if (!o.val.empty()) {
    TupleOptions vt = tuples;
    vt.exclude_window = 0;
    HITPR_ASSIGN_OR_RETURN(auto v,
                           LoadSequence(o.val, o.config, vt, o.limit_frames, o.cache_dir, o.quiet));
    val = std::move(v);
  }

  torch::manual_seed(o.seed);
  internal::HiTPRNet net(nullptr);
  int step = 0;
  double best_r1 = -1, best_r1p = -1;
  const std::string last = o.out_dir + "/last.pt", optim = o.out_dir + "/last.optim.pt",
                    best = o.out_dir + "/best.pt", log_path = o.out_dir + "/train_log.csv";
  const bool resuming = o.resume && fs::exists(last);
  if (resuming) {
    HITPR_ASSIGN_OR_RETURN(auto loaded, internal::LoadCheckpoint(last, &o.config));
    net = loaded.net;
    // A resume state that cannot be read is refused: silently starting again at step 0 would
    // throw the run away (and overwrite its checkpoints).
    const auto damaged = [&](const char* key) {
      return absl::DataLossError(absl::StrCat(
          last, ": the resume state's '", key, "' is ",
          loaded.extra.count(key) ? absl::StrCat("'", loaded.extra[key], "'") : "missing",
          "; expected a number (a damaged checkpoint: restore it, or train without --resume)"));
    };
    if (!absl::SimpleAtoi(loaded.extra["step"], &step) || step < 0) return damaged("step");
    if (!absl::SimpleAtod(loaded.extra["best_r1"], &best_r1)) return damaged("best_r1");
    if (!absl::SimpleAtod(loaded.extra["best_r1p"], &best_r1p)) return damaged("best_r1p");
  } else {
    net = internal::HiTPRNet(o.config);
    if (!o.init.empty()) {
      HITPR_ASSIGN_OR_RETURN(auto init, internal::LoadCheckpoint(o.init));
      HiTPRConfig same = init.config;
      same.name = o.config.name;
      same.query_rotations = o.config.query_rotations;
      if (!(same == o.config)) {
        return absl::InvalidArgumentError(absl::StrCat("--init ", o.init, " holds configuration ",
                                                       init.config.ToJson(), "; training ",
                                                       o.config.ToJson()));
      }
      HITPR_RETURN_IF_ERROR(CopyWeights(init.net, net, o.init));
      if (!o.quiet)
        std::fprintf(stderr, "initial weights from %s (%s)\n", o.init.c_str(),
                     init.version.c_str());
    }
  }
  HITPR_ASSIGN_OR_RETURN(const torch::Device device, internal::ResolveDevice(o.device));
  net->to(device);
  if (!o.quiet) std::fprintf(stderr, "training on %s\n", device.str().c_str());
  torch::optim::Adam adam(net->parameters(), torch::optim::AdamOptions(o.lr));
  if (resuming) {
    try {
      torch::load(adam, optim, device);
    } catch (const std::exception& e) {
      return absl::DataLossError(absl::StrCat(optim, ": cannot restore the optimizer: ", e.what()));
    }
    if (!o.quiet) std::fprintf(stderr, "resumed from %s at step %d\n", last.c_str(), step);
  } else {
    std::ofstream(log_path) << "step,loss,lr,elapsed_s,val_recall1,val_recall1pct\n";
  }
  net->train();
  std::ofstream log(log_path, std::ios::app);
  const int per = 1 + 2 + 8 + 1;  // query, positives, negatives, other negative
  const int b = in_batch ? 2 * o.batch_pairs : o.tuples_per_step * per;
  std::vector<std::pair<const Sequence*, int>> slots(b);  // (sequence, frame) per batch slot
  const auto& any = train[0];
  std::vector<float> batch_xyz(static_cast<std::size_t>(b) * any.points * 3);
  std::vector<int64_t> batch_c(static_cast<std::size_t>(b) * any.cells);
  std::vector<int64_t> batch_n(static_cast<std::size_t>(b) * any.cells * any.k);
  std::vector<uint64_t> slot_seeds(b);
  const auto t0 = Clock::now();
  const int start_step = step;
  double loss_sum = 0;
  int loss_count = 0;
  auto save = [&](int at) -> absl::Status {
    HITPR_RETURN_IF_ERROR(internal::SaveCheckpoint(net, last,
                                                   {{"step", std::to_string(at)},
                                                    {"best_r1", std::to_string(best_r1)},
                                                    {"best_r1p", std::to_string(best_r1p)}}));
    try {
      torch::save(adam, optim + ".tmp");
      fs::rename(optim + ".tmp", optim);
    } catch (const std::exception& e) {
      return absl::UnavailableError(absl::StrCat(optim, ": writing failed: ", e.what()));
    }
    return absl::OkStatus();
  };
  std::size_t total_queries = 0;
  for (const auto& s : train) total_queries += s.miner->queries().size();
  const std::size_t per_step = in_batch ? o.batch_pairs : o.tuples_per_step;
  const int epoch_steps =
      static_cast<int>(std::max<std::size_t>(1, (total_queries + per_step - 1) / per_step));
  // A sequence in proportion to its queries, then a query of it.
  auto pick_query = [&](std::mt19937_64& rng) -> std::pair<Sequence*, int> {
    std::size_t r = std::uniform_int_distribution<std::size_t>(0, total_queries - 1)(rng);
    for (auto& cand : train) {
      if (r < cand.miner->queries().size()) return {&cand, cand.miner->queries()[r]};
      r -= cand.miner->queries().size();
    }
    return {&train.back(), train.back().miner->queries().back()};
  };
  if (o.hard_every > 0 && step >= o.hard_every) {
    for (auto& s : train) RefreshHardNegatives(net, s, o.hard_pool, o.seed + step, o.quiet);
  }
  while (step < o.steps) {
    if (o.hard_every > 0 && step > 0 && step % o.hard_every == 0 && step != start_step) {
      for (auto& s : train) RefreshHardNegatives(net, s, o.hard_pool, o.seed + step, o.quiet);
    }
    // The sampling of step t depends on (seed, t) alone, so a resumed run continues the
    // same sequence of tuples.
    std::mt19937_64 rng(o.seed * 1000003ULL + static_cast<uint64_t>(step));
    if (in_batch) {
      // Pairs (anchor, one of its positives); every second anchor, with the mining cache, is
      // one of the previous anchor's nearest negatives (the batch then holds hard negatives).
      Sequence* prev_s = nullptr;
      int prev = -1;
      for (int j = 0; j < o.batch_pairs; ++j) {
        Sequence* s = nullptr;
        int anchor = -1;
        if (j % 2 == 1 && prev_s) {
          std::vector<int> hard;
          for (int c : HardCandidates(*prev_s, prev, 64)) {
            if (prev_s->miner->IsNegative(prev, c) && !prev_s->miner->positives(c).empty())
              hard.push_back(c);
          }
          if (!hard.empty()) {
            s = prev_s;
            anchor = hard[std::uniform_int_distribution<std::size_t>(
                0, std::min<std::size_t>(16, hard.size()) - 1)(rng)];
          }
        }
        if (!s) std::tie(s, anchor) = pick_query(rng);
        const auto& ps = s->miner->positives(anchor);
        slots[2 * j] = {s, anchor};
        slots[2 * j + 1] = {s,
                            ps[std::uniform_int_distribution<std::size_t>(0, ps.size() - 1)(rng)]};
        prev_s = s;
        prev = anchor;
      }
    } else {
      for (int t = 0; t < o.tuples_per_step; ++t) {
        auto [s, query] = pick_query(rng);
        const Tuple tup = s->miner->Sample(query, rng, HardCandidates(*s, query, 64));
        std::vector<int> frames = {tup.query};
        frames.insert(frames.end(), tup.positives.begin(), tup.positives.end());
        frames.insert(frames.end(), tup.negatives.begin(), tup.negatives.end());
        frames.push_back(tup.other_negative >= 0 ? tup.other_negative : tup.negatives.back());
        for (int i = 0; i < per; ++i) slots[t * per + i] = {s, frames[i]};
      }
    }
    for (int slot = 0; slot < b; ++slot) {
      const Sequence* s = slots[slot].first;
      const int f = slots[slot].second;
      std::copy_n(s->xyz.begin() + static_cast<std::ptrdiff_t>(f) * s->points * 3, s->points * 3,
                  batch_xyz.begin() + static_cast<std::ptrdiff_t>(slot) * s->points * 3);
      std::copy_n(s->centers.begin() + static_cast<std::ptrdiff_t>(f) * s->cells, s->cells,
                  batch_c.begin() + static_cast<std::ptrdiff_t>(slot) * s->cells);
      std::copy_n(s->neighbors.begin() + static_cast<std::ptrdiff_t>(f) * s->cells * s->k,
                  s->cells * s->k,
                  batch_n.begin() + static_cast<std::ptrdiff_t>(slot) * s->cells * s->k);
      slot_seeds[slot] = rng();
    }
    // Augmentation (with dropout: new cells) of every slot, in parallel.
    at::parallel_for(0, b, 1, [&](int64_t begin, int64_t end) {
      for (int64_t slot = begin; slot < end; ++slot) {
        Augment(batch_xyz.data() + slot * any.points * 3, batch_c.data() + slot * any.cells,
                batch_n.data() + slot * any.cells * any.k, any.points, any.cells, any.k,
                slot_seeds[slot], o);
      }
    });
    const double progress = static_cast<double>(step) / std::max(1, o.steps - 1);
    const double lr = o.lr * std::pow(o.lr_final / o.lr, progress);  // exponential decay
    for (auto& g : adam.param_groups()) static_cast<torch::optim::AdamOptions&>(g.options()).lr(lr);
    auto pts = torch::from_blob(batch_xyz.data(), {b, any.points, 3}, torch::kFloat32).to(device);
    auto c = torch::from_blob(batch_c.data(), {b, any.cells}, torch::kInt64).to(device);
    auto nb = torch::from_blob(batch_n.data(), {b, any.cells, any.k}, torch::kInt64).to(device);
    auto desc = net->forward(pts, c, nb);
    torch::Tensor loss;
    if (in_batch) {
      auto rel = torch::zeros({b, b}, torch::kInt8);
      auto* r = rel.data_ptr<int8_t>();
      for (int i = 0; i < b; ++i) {
        for (int j = 0; j < b; ++j) {
          if (i == j) continue;
          r[i * b + j] = slots[i].first != slots[j].first
                             ? -1
                             : static_cast<int8_t>(slots[i].first->miner->Relation(
                                   slots[i].second, slots[j].second));
        }
      }
      rel = rel.to(device);
      loss = o.loss == "multi-similarity" ? MultiSimilarityLoss(desc, rel)
                                          : BatchHardTripletLoss(desc, rel, o.margin);
    } else {
      auto d = desc.view({o.tuples_per_step, per, -1});
      loss = LazyQuadrupletLoss(d.select(1, 0), d.narrow(1, 1, 2), d.narrow(1, 3, 8),
                                d.select(1, per - 1));
    }
    adam.zero_grad();
    loss.backward();
    adam.step();
    ++step;
    loss_sum += loss.item<double>();
    ++loss_count;
    const double elapsed = std::chrono::duration<double>(Clock::now() - t0).count();
    const bool epoch_end = step % epoch_steps == 0;
    if (epoch_end && !o.quiet)
      std::fprintf(stderr, "\nend of epoch %d (step %d)\n", step / epoch_steps, step);
    const bool do_eval = val && (step % o.eval_every == 0 || step == o.steps || epoch_end);
    std::string r1 = "", r1p = "";
    if (do_eval) {
      auto r = Validate(net, *val);
      r1 = absl::StrCat(100 * r.recall_at[0]);
      r1p = absl::StrCat(100 * r.recall_one_percent);
      if (!o.quiet) {
        std::fprintf(stderr, "\nstep %d: validation recall@1 %.1f recall@1%% %.1f on %s\n", step,
                     100 * r.recall_at[0], 100 * r.recall_one_percent, val->name.c_str());
      }
      if (r.recall_at[0] > best_r1 ||
          (r.recall_at[0] == best_r1 && r.recall_one_percent > best_r1p)) {
        best_r1 = r.recall_at[0];
        best_r1p = r.recall_one_percent;
        HITPR_RETURN_IF_ERROR(internal::SaveCheckpoint(
            net, best,
            {{"step", std::to_string(step)}, {"val_recall1", r1}, {"val_recall1pct", r1p}}));
      }
    }
    if (step % 10 == 0 || do_eval || step == o.steps) {
      log << step << "," << loss_sum / loss_count << "," << lr << "," << elapsed << "," << r1 << ","
          << r1p << "\n";
      log.flush();
      if (!o.quiet) {
        const double rate = (step - start_step) / std::max(elapsed, 1e-9);
        std::fprintf(stderr, "\rstep %d/%d loss %.4f lr %.2e %.2f steps/s ETA %.0f min   ", step,
                     o.steps, loss_sum / loss_count, lr, rate,
                     (o.steps - step) / std::max(rate, 1e-9) / 60);
      }
      loss_sum = 0;
      loss_count = 0;
    }
    if (step % o.checkpoint_every == 0 || step == o.steps || epoch_end)
      HITPR_RETURN_IF_ERROR(save(step));
  }
  if (!o.quiet) std::fprintf(stderr, "\n");
  return absl::OkStatus();
}

}  // namespace hitpr::model::train
