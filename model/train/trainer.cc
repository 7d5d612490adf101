#include "model/train/trainer.h"

#include <ATen/Parallel.h>
#include <torch/torch.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <optional>
#include <random>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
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
#include "model/polar_spectrum.h"
#include "model/train/loss.h"
#include "model/train/tuples.h"
#include "pointcloud/dataset.h"
#include "pointcloud/preprocess.h"

namespace hitpr::model::train {

namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using Notify = std::function<void(const std::string&)>;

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
                                      const std::string& cache_dir, const Notify& note) {
  HITPR_ASSIGN_OR_RETURN(const pointcloud::DatasetSpec parsed, pointcloud::ParseDatasetSpec(spec));
  HITPR_ASSIGN_OR_RETURN(auto ds, pointcloud::OpenDatasetSpec(parsed));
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
  const std::string key =
      absl::StrCat("dataset ", pointcloud::DatasetFormatName(parsed.format), ":",
                   fs::weakly_canonical(parsed.path, ec).string(),
                   parsed.ranged() ? absl::StrCat("#", parsed.first, "-", parsed.last) : "",
                   " pipeline ", config.bev_pipeline(), " version ", pointcloud::kPreprocessVersion,
                   " points ", s.points, " cells ", s.cells, " k ", s.k, " frames ", n);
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
    if (!cached && !absl::IsNotFound(r)) {
      note(absl::StrCat(spec, ": cache ", cache, " not used (", r.message(),
                        "); preprocessing again"));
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
      if (absl::Status w = WriteCache(cache, key, s); !w.ok())
        note(absl::StrCat(spec, ": cache not written: ", w.message()));
    }
  }
  s.miner = std::make_unique<TupleMiner>(s.positions, tuples);
  note(absl::StrFormat("%s: %d frames, %zu queries (>= 2 positives, >= 8 negatives), %s in %.1f s",
                       spec, n, s.miner->queries().size(),
                       cached ? "read from the cache" : "preprocessed",
                       std::chrono::duration<double>(Clock::now() - t0).count()));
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

// With the polar spectrum on (config.polar_rings > 0), the descriptors as the extractor makes
// them (FuseWithPolarSpectrum's factors, PolarFusionScales), the spectrum of each row's cloud
// (`points` xyz triples at xyz[row]); gradients flow through `desc` (the spectrum has no
// weights). Otherwise `desc` itself.
torch::Tensor AppendSpectrum(const HiTPRConfig& c, const torch::Tensor& desc,
                             const std::vector<const float*>& xyz, int points) {
  if (c.polar.rings == 0) return desc;
  const int64_t rows = static_cast<int64_t>(xyz.size());
  const int64_t width = c.descriptor_dim() - c.net_dim();
  const double w = c.polar.weight;
  auto spectrum = torch::empty({rows, width}, torch::kFloat32);
  auto net_scale = torch::empty({rows, 1}, torch::kFloat32);
  for (int64_t i = 0; i < rows; ++i) {
    const std::vector<float> s =
        PolarSpectrum(absl::MakeConstSpan(xyz[i], static_cast<std::size_t>(points) * 3),
                      c.polar.rings, c.polar.orders);
    const FusionScales scales = PolarFusionScales(s, w);
    float* row = spectrum.data_ptr<float>() + i * width;
    for (int64_t q = 0; q < width; ++q) row[q] = static_cast<float>(s[q] * scales.spectrum);
    net_scale.data_ptr<float>()[i] = static_cast<float>(scales.network);
  }
  const auto opts = desc.options();
  return torch::cat(
      {desc * net_scale.to(opts.device(), opts.dtype()), spectrum.to(opts.device(), opts.dtype())},
      1);
}

// The clouds and cells of frames[start, start + b) of `s`, on `dev`.
struct FrameBatch {
  torch::Tensor points, centers, neighbors;
};
FrameBatch Frames(const Sequence& s, const std::vector<int>& frames, std::size_t start, int b,
                  const torch::Device& dev) {
  auto pts = torch::empty({b, s.points, 3});
  auto c = torch::empty({b, s.cells}, torch::kInt64);
  auto nb = torch::empty({b, s.cells, s.k}, torch::kInt64);
  for (int i = 0; i < b; ++i) {
    const int f = frames[start + i];
    std::copy_n(s.xyz.begin() + static_cast<std::ptrdiff_t>(f) * s.points * 3, s.points * 3,
                pts.data_ptr<float>() + i * s.points * 3);
    std::copy_n(s.centers.begin() + static_cast<std::ptrdiff_t>(f) * s.cells, s.cells,
                c.data_ptr<int64_t>() + i * s.cells);
    std::copy_n(s.neighbors.begin() + static_cast<std::ptrdiff_t>(f) * s.cells * s.k, s.cells * s.k,
                nb.data_ptr<int64_t>() + i * s.cells * s.k);
  }
  return {pts.to(dev), c.to(dev), nb.to(dev)};
}

// Descriptors of the given frames in eval mode (restores train mode after).
torch::Tensor EmbedFrames(internal::HiTPRNet& net, const Sequence& s,
                          const std::vector<int>& frames) {
  net->eval();
  std::vector<torch::Tensor> out;
  {
    torch::NoGradGuard no_grad;
    const auto dev = net->parameters().front().device();
    for (std::size_t start = 0; start < frames.size(); start += 16) {
      const int b = static_cast<int>(std::min<std::size_t>(16, frames.size() - start));
      const FrameBatch in = Frames(s, frames, start, b, dev);
      std::vector<const float*> clouds;
      for (int i = 0; i < b; ++i)
        clouds.push_back(s.xyz.data() + static_cast<std::size_t>(frames[start + i]) * s.points * 3);
      out.push_back(AppendSpectrum(net->config(), net->forward(in.points, in.centers, in.neighbors),
                                   clouds, s.points)
                        .to(torch::kCPU)
                        .clone());
    }
  }
  net->train();
  return torch::cat(out, 0);
}

// What the pooling takes from the given frames ([frames x cells, pool_features()]), in train
// mode (batch statistics, as training sees them) without gradients.
torch::Tensor PoolRows(internal::HiTPRNet& net, const Sequence& s, const std::vector<int>& frames) {
  torch::NoGradGuard no_grad;
  std::vector<torch::Tensor> out;
  const auto dev = net->parameters().front().device();
  for (std::size_t start = 0; start < frames.size(); start += 16) {
    const int b = static_cast<int>(std::min<std::size_t>(16, frames.size() - start));
    const FrameBatch in = Frames(s, frames, start, b, dev);
    auto x = net->PoolInputs(in.points, in.centers, in.neighbors);
    out.push_back(x.reshape({-1, x.size(-1)}).to(torch::kCPU).clone());
  }
  return torch::cat(out, 0);
}

void RefreshHardNegatives(internal::HiTPRNet& net, Sequence& s, int pool_size, uint64_t seed,
                          const Notify& note) {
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
  note(absl::StrFormat("hard negatives: %s: %zu frames embedded in %.1f s", s.name, pool.size(),
                       std::chrono::duration<double>(Clock::now() - t0).count()));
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

// The descriptors as the extractor makes them: with the polar spectrum appended when the
// configuration has one (AppendSpectrum).
eval::RevisitResult Validate(internal::HiTPRNet& net, const Sequence& val, int queries_from) {
  std::vector<const float*> clouds;
  for (int f = 0; f < val.frames(); ++f)
    clouds.push_back(val.xyz.data() + static_cast<std::size_t>(f) * val.points * 3);
  auto d = AppendSpectrum(net->config(), Embed(net, val), clouds, val.points).contiguous();
  std::vector<float> desc(d.data_ptr<float>(), d.data_ptr<float>() + d.numel());
  eval::RevisitOptions options;
  options.query_begin = queries_from;
  return eval::EvaluateRevisit(val.positions, desc, static_cast<int>(d.size(1)), options);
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

// The training batch of the quadruplet loss, per tuple: the query, its positives, its
// negatives and the other negative, in this order (PointNetVLAD's layout).
struct TupleLayout {
  static constexpr int kQuery = 0;
  static constexpr int kPositives = 1, kNumPositives = 2;
  static constexpr int kNegatives = kPositives + kNumPositives, kNumNegatives = 8;
  static constexpr int kOtherNegative = kNegatives + kNumNegatives;
  static constexpr int kSize = kOtherNegative + 1;
};

}  // namespace

struct Trainer::Impl {
  TrainOptions o;
  bool in_batch = false;
  std::vector<Sequence> train;
  std::optional<Sequence> val;
  internal::HiTPRNet net{nullptr};
  torch::Device device{torch::kCPU};
  std::unique_ptr<torch::optim::Adam> adam;
  int step = 0;
  double best_r1 = -1, best_r1p = -1;
  std::string last, optim, best, log_path;
  // The batch: `b` slots of (sequence, frame), their clouds and cells, augmentation seeds.
  int b = 0;
  std::vector<std::pair<const Sequence*, int>> slots;
  std::vector<float> batch_xyz;
  std::vector<int64_t> batch_c, batch_n;
  std::vector<uint64_t> slot_seeds;
  std::size_t total_queries = 0;
  int epoch_steps = 1;
  int refreshed_at = -1;  // the step of the last hard-negative refresh
  bool vlad_fitted = false;

  void Note(const std::string& text) const {
    if (!o.on_event) return;
    TrainEvent e;
    e.text = text;
    o.on_event(e);
  }
  // A sequence in proportion to its queries, then a query of it.
  std::pair<Sequence*, int> PickQuery(std::mt19937_64& rng) {
    std::size_t r = std::uniform_int_distribution<std::size_t>(0, total_queries - 1)(rng);
    for (auto& cand : train) {
      if (r < cand.miner->queries().size()) return {&cand, cand.miner->queries()[r]};
      r -= cand.miner->queries().size();
    }
    return {&train.back(), train.back().miner->queries().back()};
  }
  void RefreshHard() {
    const Notify note = [this](const std::string& t) { Note(t); };
    for (auto& s : train) RefreshHardNegatives(net, s, o.hard_pool, o.seed + step, note);
    refreshed_at = step;
  }
  void SampleInBatch(std::mt19937_64& rng);
  void SampleTuples(std::mt19937_64& rng);
};

absl::StatusOr<std::unique_ptr<Trainer>> Trainer::Create(const TrainOptions& o) {
  HITPR_RETURN_IF_ERROR(o.config.Validate());
  if (o.config.local.words != 0) {
    // The codebook is fitted by k-means, not by gradients, and the loss does not see it.
    return absl::InvalidArgumentError(
        absl::StrCat("train: config '", o.config.name, "' has local_words = ", o.config.local.words,
                     "; train the network without local spectra, then fit their codebook with "
                     "hitpr-model derive --codebook-from"));
  }
  if (o.train.empty()) return absl::InvalidArgumentError("train: no --train dataset");
  if (o.out_dir.empty()) return absl::InvalidArgumentError("train: --out DIR is required");
  if (o.steps < 1 || o.tuples_per_step < 1 || o.checkpoint_every < 1 || o.eval_every < 1 ||
      o.keep_every < 0) {
    return absl::InvalidArgumentError(
        "train: steps, tuples_per_step, checkpoint_every, eval_every >= 1, keep_every >= 0");
  }
  const bool in_batch = o.loss != "quadruplet";
  if (in_batch && o.loss != "multi-similarity" && o.loss != "batch-hard") {
    return absl::InvalidArgumentError(
        absl::StrCat("train: loss ", Quoted(o.loss),
                     " is unknown; expected quadruplet, multi-similarity or batch-hard"));
  }
  if (o.vlad_init != 0 && (o.vlad_init < 0 || (o.config.pool != Pooling::kNetVlad &&
                                               o.config.pool != Pooling::kResidualVlad))) {
    return absl::InvalidArgumentError(
        absl::StrCat("train: --vlad-init ", o.vlad_init,
                     " needs a positive cloud count and pool=netvlad or rvlad (the ",
                     "configuration's pool is ", PoolingName(o.config.pool), ")"));
  }
  if (o.config.local_input != 0 && o.jitter > 0) {
    // Jitter moves each point on its own, so the points of one voxel column no longer share
    // their column: the local spectra the network is given would be of another scene.
    return absl::InvalidArgumentError(absl::StrCat(
        "train: --jitter ", o.jitter, " with local_input ", o.config.local_input,
        ": jitter breaks the columns the local spectra are taken on; expected --jitter 0"));
  }
  if (in_batch && (o.batch_pairs < 2 || o.batch_pairs > 1024)) {
    return absl::InvalidArgumentError(
        absl::StrCat("train: batch_pairs ", o.batch_pairs, ": expected 2 to 1024"));
  }
  if (!(o.margin > 0 && o.margin < 4)) {
    return absl::InvalidArgumentError(
        absl::StrCat("train: margin ", o.margin, ": expected 0 < margin < 4"));
  }
  auto impl = std::make_unique<Impl>();
  Impl& t = *impl;
  t.o = o;
  t.in_batch = in_batch;
  const Notify note = [&t](const std::string& text) { t.Note(text); };
  SetComputeThreads(o.threads);
  ConfigureAllocatorForTensors();
  std::error_code ec;
  fs::create_directories(o.out_dir, ec);
  if (ec) return absl::FailedPreconditionError(absl::StrCat(o.out_dir, ": ", ec.message()));
  TupleOptions tuples;
  tuples.exclude_window = o.exclude_window;
  tuples.positive_radius = o.positive_radius;
  tuples.negative_radius = o.negative_radius;
  for (const auto& spec : o.train) {
    HITPR_ASSIGN_OR_RETURN(auto s,
                           LoadSequence(spec, o.config, tuples, o.limit_frames, o.cache_dir, note));
    if (s.miner->queries().empty()) {
      return absl::InvalidArgumentError(absl::StrCat(
          spec, ": no frame has ", tuples.num_positives, " positives (within ",
          tuples.positive_radius, " m, beyond the exclude window) and ", tuples.num_negatives,
          " negatives (beyond ", tuples.negative_radius, " m; --negative-radius)"));
    }
    t.train.push_back(std::move(s));
  }
  if (!o.val.empty()) {
    TupleOptions vt = tuples;
    vt.exclude_window = 0;
    HITPR_ASSIGN_OR_RETURN(auto v,
                           LoadSequence(o.val, o.config, vt, o.limit_frames, o.cache_dir, note));
    t.val = std::move(v);
  }

  torch::manual_seed(o.seed);
  t.last = o.out_dir + "/last.pt";
  t.optim = o.out_dir + "/last.optim.pt";
  t.best = o.out_dir + "/best.pt";
  t.log_path = o.out_dir + "/train_log.csv";
  const bool resuming = o.resume && fs::exists(t.last);
  if (resuming) {
    HiTPRConfig config = o.config;
    HITPR_ASSIGN_OR_RETURN(auto loaded, internal::LoadCheckpoint(t.last, &config));
    t.net = loaded.net;
    // A resume state that cannot be read is refused: silently starting again at step 0 would
    // throw the run away (and overwrite its checkpoints).
    const auto damaged = [&](const char* key) {
      return absl::DataLossError(absl::StrCat(
          t.last, ": the resume state's '", key, "' is ",
          loaded.extra.count(key) ? absl::StrCat("'", loaded.extra[key], "'") : "missing",
          "; expected a number (a damaged checkpoint: restore it, or train without --resume)"));
    };
    if (!absl::SimpleAtoi(loaded.extra["step"], &t.step) || t.step < 0) return damaged("step");
    if (!absl::SimpleAtod(loaded.extra["best_r1"], &t.best_r1)) return damaged("best_r1");
    if (!absl::SimpleAtod(loaded.extra["best_r1p"], &t.best_r1p)) return damaged("best_r1p");
  } else {
    t.net = internal::HiTPRNet(o.config);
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
      HITPR_RETURN_IF_ERROR(CopyWeights(init.net, t.net, o.init));
      t.Note(absl::StrCat("initial weights from ", o.init, " (", init.version, ")"));
    }
  }
  HITPR_ASSIGN_OR_RETURN(t.device, internal::ResolveDevice(o.device));
  t.net->to(t.device);
  t.Note(absl::StrCat("training on ", t.device.str()));
  if (o.vlad_init > 0 && !resuming && o.init.empty()) {
    // Frames spread evenly over the training sequences' frames, in proportion to their sizes.
    const auto t0 = Clock::now();
    int total = 0;
    for (const auto& s : t.train) total += s.frames();
    std::vector<torch::Tensor> rows;
    t.net->train();
    for (const auto& s : t.train) {
      const int n = std::max(
          1, static_cast<int>(std::llround(static_cast<double>(o.vlad_init) * s.frames() / total)));
      std::vector<int> frames;
      for (int i = 0; i < n; ++i)
        frames.push_back(static_cast<int>(static_cast<int64_t>(i) * s.frames() / n));
      rows.push_back(PoolRows(t.net, s, frames));
    }
    auto all = torch::cat(rows, 0);
    HITPR_RETURN_IF_ERROR(t.net->InitVlad(all, o.seed));
    t.vlad_fitted = true;
    t.Note(absl::StrFormat("NetVLAD centres: k-means of %lld pooled rows of %d clouds in %.1f s",
                           static_cast<long long>(all.size(0)), o.vlad_init,
                           std::chrono::duration<double>(Clock::now() - t0).count()));
  }
  std::vector<torch::Tensor> trainable;
  {
    std::vector<int> matched(o.freeze.size(), 0);
    int frozen = 0;
    for (auto& item : t.net->named_parameters()) {
      bool freeze = false;
      for (size_t i = 0; i < o.freeze.size(); ++i) {
        if (absl::StartsWith(item.key(), o.freeze[i])) {
          freeze = true;
          ++matched[i];
        }
      }
      if (freeze) {
        item.value().set_requires_grad(false);
        frozen += static_cast<int>(item.value().numel());
      } else {
        trainable.push_back(item.value());
      }
    }
    for (size_t i = 0; i < o.freeze.size(); ++i) {
      if (matched[i] == 0) {
        std::vector<std::string> names;
        for (const auto& item : t.net->named_parameters()) names.push_back(item.key());
        return absl::InvalidArgumentError(
            absl::StrCat("train: --freeze ", Quoted(o.freeze[i]),
                         " names no parameter of this configuration; its parameters are ",
                         absl::StrJoin(names, ", ")));
      }
    }
    if (trainable.empty()) {
      return absl::InvalidArgumentError("train: --freeze leaves no parameter to train");
    }
    if (!o.freeze.empty()) {
      t.Note(absl::StrCat("frozen: ", frozen, " values (", absl::StrJoin(o.freeze, ", "), ")"));
    }
  }
  t.adam = std::make_unique<torch::optim::Adam>(trainable, torch::optim::AdamOptions(o.lr));
  if (resuming) {
    try {
      torch::load(*t.adam, t.optim, t.device);
    } catch (const std::exception& e) {
      return absl::DataLossError(
          absl::StrCat(t.optim, ": cannot restore the optimizer: ", e.what()));
    }
    t.Note(absl::StrCat("resumed from ", t.last, " at step ", t.step));
  } else {
    std::ofstream(t.log_path) << "step,loss,lr,elapsed_s,val_recall1,val_recall1pct\n";
  }
  t.net->train();
  t.b = in_batch ? 2 * o.batch_pairs : o.tuples_per_step * TupleLayout::kSize;
  t.slots.resize(t.b);
  const auto& any = t.train[0];
  t.batch_xyz.resize(static_cast<std::size_t>(t.b) * any.points * 3);
  t.batch_c.resize(static_cast<std::size_t>(t.b) * any.cells);
  t.batch_n.resize(static_cast<std::size_t>(t.b) * any.cells * any.k);
  t.slot_seeds.resize(t.b);
  for (const auto& s : t.train) t.total_queries += s.miner->queries().size();
  const std::size_t per_step = in_batch ? o.batch_pairs : o.tuples_per_step;
  t.epoch_steps =
      static_cast<int>(std::max<std::size_t>(1, (t.total_queries + per_step - 1) / per_step));
  // A run resumed past a refresh point rebuilds the cache from the restored weights.
  if (o.hard_every > 0 && t.step >= o.hard_every) t.RefreshHard();
  return std::unique_ptr<Trainer>(new Trainer(std::move(impl)));
}

Trainer::Trainer(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
Trainer::~Trainer() = default;

int Trainer::step() const { return impl_->step; }
int Trainer::epoch_steps() const { return impl_->epoch_steps; }
bool Trainer::has_validation() const { return impl_->val.has_value(); }
bool Trainer::vlad_fitted() const { return impl_->vlad_fitted; }
const std::string& Trainer::log_path() const { return impl_->log_path; }

// Pairs (anchor, one of its positives); every second anchor, with the mining cache, is one of
// the previous anchor's nearest negatives (the batch then holds hard negatives).
void Trainer::Impl::SampleInBatch(std::mt19937_64& rng) {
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
    if (!s) std::tie(s, anchor) = PickQuery(rng);
    const auto& ps = s->miner->positives(anchor);
    slots[2 * j] = {s, anchor};
    slots[2 * j + 1] = {s, ps[std::uniform_int_distribution<std::size_t>(0, ps.size() - 1)(rng)]};
    prev_s = s;
    prev = anchor;
  }
}

void Trainer::Impl::SampleTuples(std::mt19937_64& rng) {
  using L = TupleLayout;
  static_assert(L::kNumPositives == 2 && L::kNumNegatives == 8, "TupleMiner's tuple sizes");
  for (int t = 0; t < o.tuples_per_step; ++t) {
    auto [s, query] = PickQuery(rng);
    const Tuple tup = s->miner->Sample(query, rng, HardCandidates(*s, query, 64));
    std::pair<const Sequence*, int>* slot = &slots[t * L::kSize];
    slot[L::kQuery] = {s, tup.query};
    for (int i = 0; i < L::kNumPositives; ++i) slot[L::kPositives + i] = {s, tup.positives[i]};
    for (int i = 0; i < L::kNumNegatives; ++i) slot[L::kNegatives + i] = {s, tup.negatives[i]};
    slot[L::kOtherNegative] = {s,
                               tup.other_negative >= 0 ? tup.other_negative : tup.negatives.back()};
  }
}

absl::StatusOr<TrainStep> Trainer::Step() {
  Impl& t = *impl_;
  const TrainOptions& o = t.o;
  if (t.step >= o.steps) return absl::OutOfRangeError(absl::StrCat("all ", o.steps, " steps done"));
  if (o.hard_every > 0 && t.step > 0 && t.step % o.hard_every == 0 && t.refreshed_at != t.step)
    t.RefreshHard();
  // The sampling of step t depends on (seed, t) alone, so a resumed run continues the same
  // sequence of tuples.
  std::mt19937_64 rng(o.seed * 1000003ULL + static_cast<uint64_t>(t.step));
  if (t.in_batch) {
    t.SampleInBatch(rng);
  } else {
    t.SampleTuples(rng);
  }
  const int b = t.b;
  const auto& any = t.train[0];
  for (int slot = 0; slot < b; ++slot) {
    const Sequence* s = t.slots[slot].first;
    const int f = t.slots[slot].second;
    std::copy_n(s->xyz.begin() + static_cast<std::ptrdiff_t>(f) * s->points * 3, s->points * 3,
                t.batch_xyz.begin() + static_cast<std::ptrdiff_t>(slot) * s->points * 3);
    std::copy_n(s->centers.begin() + static_cast<std::ptrdiff_t>(f) * s->cells, s->cells,
                t.batch_c.begin() + static_cast<std::ptrdiff_t>(slot) * s->cells);
    std::copy_n(s->neighbors.begin() + static_cast<std::ptrdiff_t>(f) * s->cells * s->k,
                s->cells * s->k,
                t.batch_n.begin() + static_cast<std::ptrdiff_t>(slot) * s->cells * s->k);
    t.slot_seeds[slot] = rng();
  }
  // Augmentation (with dropout: new cells) of every slot, in parallel.
  at::parallel_for(0, b, 1, [&](int64_t begin, int64_t end) {
    for (int64_t slot = begin; slot < end; ++slot) {
      Augment(t.batch_xyz.data() + slot * any.points * 3, t.batch_c.data() + slot * any.cells,
              t.batch_n.data() + slot * any.cells * any.k, any.points, any.cells, any.k,
              t.slot_seeds[slot], o);
    }
  });
  const double progress = static_cast<double>(t.step) / std::max(1, o.steps - 1);
  const double lr = o.lr * std::pow(o.lr_final / o.lr, progress);  // exponential decay
  for (auto& g : t.adam->param_groups())
    static_cast<torch::optim::AdamOptions&>(g.options()).lr(lr);
  auto pts = torch::from_blob(t.batch_xyz.data(), {b, any.points, 3}, torch::kFloat32).to(t.device);
  auto c = torch::from_blob(t.batch_c.data(), {b, any.cells}, torch::kInt64).to(t.device);
  auto nb = torch::from_blob(t.batch_n.data(), {b, any.cells, any.k}, torch::kInt64).to(t.device);
  // The loss sees the descriptor as the extractor makes it: with the polar spectrum of the
  // augmented clouds appended when the configuration has one.
  std::vector<const float*> clouds;
  for (int slot = 0; slot < b; ++slot)
    clouds.push_back(t.batch_xyz.data() + static_cast<std::size_t>(slot) * any.points * 3);
  auto desc = AppendSpectrum(t.net->config(), t.net->forward(pts, c, nb), clouds, any.points);
  torch::Tensor loss;
  if (t.in_batch) {
    auto rel = torch::zeros({b, b}, torch::kInt8);
    auto* r = rel.data_ptr<int8_t>();
    for (int i = 0; i < b; ++i) {
      for (int j = 0; j < b; ++j) {
        if (i == j) continue;
        r[i * b + j] = t.slots[i].first != t.slots[j].first
                           ? -1
                           : static_cast<int8_t>(t.slots[i].first->miner->Relation(
                                 t.slots[i].second, t.slots[j].second));
      }
    }
    rel = rel.to(t.device);
    loss = o.loss == "multi-similarity" ? MultiSimilarityLoss(desc, rel)
                                        : BatchHardTripletLoss(desc, rel, o.margin);
  } else {
    using L = TupleLayout;
    auto d = desc.view({o.tuples_per_step, L::kSize, -1});
    loss = LazyQuadrupletLoss(d.select(1, L::kQuery), d.narrow(1, L::kPositives, L::kNumPositives),
                              d.narrow(1, L::kNegatives, L::kNumNegatives),
                              d.select(1, L::kOtherNegative));
  }
  t.adam->zero_grad();
  loss.backward();
  t.adam->step();
  ++t.step;
  return TrainStep{loss.item<double>(), lr};
}

absl::StatusOr<TrainValidation> Trainer::Validate() {
  Impl& t = *impl_;
  if (!t.val) return absl::FailedPreconditionError("train: no validation sequence (--val)");
  const auto r = train::Validate(t.net, *t.val, t.o.val_queries_from);
  TrainValidation v{100 * r.recall_at[0], 100 * r.recall_one_percent, false};
  if (r.recall_at[0] > t.best_r1 ||
      (r.recall_at[0] == t.best_r1 && r.recall_one_percent > t.best_r1p)) {
    t.best_r1 = r.recall_at[0];
    t.best_r1p = r.recall_one_percent;
    HITPR_RETURN_IF_ERROR(
        internal::SaveCheckpoint(t.net, t.best,
                                 {{"step", std::to_string(t.step)},
                                  {"val_recall1", absl::StrCat(v.recall1)},
                                  {"val_recall1pct", absl::StrCat(v.recall1pct)}}));
    v.best = true;
  }
  return v;
}

absl::Status Trainer::Save() {
  Impl& t = *impl_;
  HITPR_RETURN_IF_ERROR(internal::SaveCheckpoint(t.net, t.last,
                                                 {{"step", std::to_string(t.step)},
                                                  {"best_r1", std::to_string(t.best_r1)},
                                                  {"best_r1p", std::to_string(t.best_r1p)}}));
  try {
    torch::save(*t.adam, t.optim + ".tmp");
    fs::rename(t.optim + ".tmp", t.optim);
  } catch (const std::exception& e) {
    return absl::UnavailableError(absl::StrCat(t.optim, ": writing failed: ", e.what()));
  }
  return absl::OkStatus();
}

absl::Status Trainer::Keep() {
  Impl& t = *impl_;
  return internal::SaveCheckpoint(t.net, absl::StrFormat("%s/step-%06d.pt", t.o.out_dir, t.step),
                                  {{"step", std::to_string(t.step)}});
}

absl::Status Train(const TrainOptions& o) {
  HITPR_ASSIGN_OR_RETURN(auto trainer, Trainer::Create(o));
  const auto emit = [&o](TrainEvent e) {
    if (o.on_event) o.on_event(e);
  };
  std::ofstream log(trainer->log_path(), std::ios::app);
  const auto t0 = Clock::now();
  const int start_step = trainer->step();
  const int epoch_steps = trainer->epoch_steps();
  double loss_sum = 0;
  int loss_count = 0;
  if (trainer->vlad_fitted() && trainer->has_validation()) {
    // The fitted pooling's starting point, the row every later one is compared with.
    HITPR_ASSIGN_OR_RETURN(TrainValidation v, trainer->Validate());
    log << "0,,," << std::chrono::duration<double>(Clock::now() - t0).count() << "," << v.recall1
        << "," << v.recall1pct << "\n";
    TrainEvent e;
    e.kind = TrainEvent::kValidation;
    e.recall1 = v.recall1;
    e.recall1pct = v.recall1pct;
    e.text = o.val;
    emit(e);
  }
  const int last_step = o.stop_at > 0 ? std::min(o.stop_at, o.steps) : o.steps;
  while (trainer->step() < last_step) {
    HITPR_ASSIGN_OR_RETURN(TrainStep done, trainer->Step());
    const int step = trainer->step();
    loss_sum += done.loss;
    ++loss_count;
    const double elapsed = std::chrono::duration<double>(Clock::now() - t0).count();
    const bool epoch_end = step % epoch_steps == 0;
    if (epoch_end) {
      TrainEvent e;
      e.kind = TrainEvent::kEpochEnd;
      e.step = step;
      e.epoch = step / epoch_steps;
      emit(e);
    }
    const bool do_eval =
        trainer->has_validation() &&
        (step % o.eval_every == 0 || step == o.steps || step == last_step || epoch_end);
    std::string r1, r1p;
    if (do_eval) {
      HITPR_ASSIGN_OR_RETURN(TrainValidation v, trainer->Validate());
      r1 = absl::StrCat(v.recall1);
      r1p = absl::StrCat(v.recall1pct);
      TrainEvent e;
      e.kind = TrainEvent::kValidation;
      e.step = step;
      e.recall1 = v.recall1;
      e.recall1pct = v.recall1pct;
      e.text = o.val;
      emit(e);
    }
    if (step % 10 == 0 || do_eval || step == last_step) {
      log << step << "," << loss_sum / loss_count << "," << done.lr << "," << elapsed << "," << r1
          << "," << r1p << "\n";
      log.flush();
      TrainEvent e;
      e.kind = TrainEvent::kProgress;
      e.step = step;
      e.steps = o.steps;
      e.loss = loss_sum / loss_count;
      e.lr = done.lr;
      e.steps_per_s = (step - start_step) / std::max(elapsed, 1e-9);
      emit(e);
      loss_sum = 0;
      loss_count = 0;
    }
    if (step % o.checkpoint_every == 0 || step == last_step || epoch_end)
      HITPR_RETURN_IF_ERROR(trainer->Save());
    if (o.keep_every > 0 && step % o.keep_every == 0) HITPR_RETURN_IF_ERROR(trainer->Keep());
  }
  if (!log) return absl::UnavailableError(absl::StrCat(trainer->log_path(), ": writing failed"));
  return absl::OkStatus();
}

}  // namespace hitpr::model::train
