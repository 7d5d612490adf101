#include "model/bench_runner.h"

#include <torch/cuda.h>
#include <torch/torch.h>

#include <algorithm>
#include <chrono>
#include <random>
#include <vector>

#include "absl/strings/str_cat.h"
#include "model/descriptor_extractor.h"
#include "model/internal/hitpr_net.h"
#include "model/local_spectra.h"
#include "model/polar_spectrum.h"

namespace hitpr::model {

namespace {

double Now() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

void Sync(const torch::Device& d) {
  if (d.is_cuda()) torch::cuda::synchronize(d.index());
}

// Best of several large matmuls on the same device, threads and precision: the sgemm peak
// that achieved throughput is compared against.
double MeasurePeak(const torch::Device& device, torch::Dtype dtype) {
  const int64_t n = device.is_cuda() ? 8192 : 2048;
  auto a = torch::randn({n, n}, torch::TensorOptions().device(device).dtype(dtype));
  auto b = torch::randn({n, n}, torch::TensorOptions().device(device).dtype(dtype));
  auto c = torch::mm(a, b);
  Sync(device);
  double best = 0;
  for (int i = 0; i < 5; ++i) {
    const double t0 = Now();
    torch::mm_out(c, a, b);
    Sync(device);
    best = std::max(best, 2.0 * n * n * n / (Now() - t0) / 1e9);
  }
  return best;
}

}  // namespace

struct BenchRunner::Impl {
  BenchOptions o;
  std::string device_name;
  torch::Device device{torch::kCPU};
  torch::Dtype dtype = torch::kFloat32;
  internal::HiTPRNet net{nullptr};
  double peak = 0, gflop = 0;
};

BenchRunner::BenchRunner(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
BenchRunner::~BenchRunner() = default;

absl::StatusOr<std::unique_ptr<BenchRunner>> BenchRunner::Create(const BenchOptions& o) {
  if (o.repeats < 1) {
    return absl::InvalidArgumentError(
        absl::StrCat("--repeats = ", o.repeats, "; expected a positive integer"));
  }
  if (o.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("--threads = ", o.threads, "; expected a non-negative integer"));
  }
  // The facade's validation of device and precision.
  DescriptorExtractorOptions options;
  options.config = "tiny";  // validation only; the benchmarked network is built below
  options.device = o.device;
  options.precision = o.precision;
  options.threads = o.threads;
  auto extractor = DescriptorExtractor::Create(options);
  if (!extractor.ok()) return extractor.status();
  auto impl = std::make_unique<Impl>();
  impl->o = o;
  impl->device_name = (*extractor)->device();
  impl->device = torch::Device(impl->device_name);
  impl->dtype = o.precision == "bf16"   ? torch::kBFloat16
                : o.precision == "fp16" ? torch::kFloat16
                                        : torch::kFloat32;
  SetComputeThreads(o.threads);
  c10::InferenceMode guard;
  torch::manual_seed(1);
  impl->net = internal::HiTPRNet(o.config);
  impl->net->eval();
  impl->net->to(impl->device, impl->dtype);
  impl->peak = MeasurePeak(impl->device, impl->dtype);
  impl->gflop = CountFlops(o.config).total_gflop();
  return std::unique_ptr<BenchRunner>(new BenchRunner(std::move(impl)));
}

const std::string& BenchRunner::device() const { return impl_->device_name; }
int BenchRunner::threads() const { return torch::get_num_threads(); }
double BenchRunner::gflop_per_cloud() const { return impl_->gflop; }
double BenchRunner::peak_gflops() const { return impl_->peak; }

absl::StatusOr<BenchRow> BenchRunner::Run(int b) {
  if (b < 1 || b > 1024) {
    return absl::InvalidArgumentError(
        absl::StrCat("--batch: ", b, " is not a batch size in 1..1024"));
  }
  const HiTPRConfig& config = impl_->o.config;
  const torch::Device& device = impl_->device;
  const torch::Dtype dtype = impl_->dtype;
  internal::HiTPRNet& net = impl_->net;
  c10::InferenceMode guard;
  // Random clouds in the unit ball (normalised model input).
  auto pts = torch::randn({b, config.num_points, 3});
  pts = (pts / pts.norm(2, -1, true) * torch::rand({b, config.num_points, 1}).pow(1.0 / 3))
            .to(device);
  std::vector<double> t_cells, t_srt, t_lrt, t_agg, t_polar, t_local, t_total;
  const auto cpu_pts = pts.to(torch::kCPU).contiguous();  // the spectrum's input
  // The local spectra's input: a real frame's model input has about a third as many voxel
  // columns as points (kitti-bev: 1,000-1,500 columns of 4,096 points), on the 0.4 m grid of
  // the 24.9 m disc; here 1-5 points per random column. The codebook: k-means of the cloud's
  // own features (a codebook of zeros would make every word a tie, the soft assignment's
  // worst case, not a real one).
  std::vector<float> columns, codebook(static_cast<std::size_t>(config.local.vlad_dim()), 0.f);
  {
    std::mt19937 rng(1);
    std::uniform_int_distribution<int> cell(-62, 62), height(1, 5);
    while (static_cast<int>(columns.size()) < 3 * config.num_points) {
      const int cx = cell(rng), cy = cell(rng);
      if (cx * cx + cy * cy > 62 * 62) continue;
      for (int k = height(rng); k > 0 && static_cast<int>(columns.size()) < 3 * config.num_points;
           --k)
        columns.insert(columns.end(), {cx / 62.25f, cy / 62.25f, 0.016f * k});
    }
    if (config.local.words > 0) {
      const LocalSpectraOptions& lo = config.local;
      auto fitted =
          FitCodebook(LocalSpectra(columns, lo), lo.feature_dim(), config.local.words, 1, 10);
      if (fitted.ok()) codebook = std::move(*fitted);
    }
  }
  // A network that takes the local spectra as its input gets that column cloud as well: random
  // points have a column each, 3x a real frame's, and would overstate its cost as much.
  if (config.local_input != 0) {
    pts = torch::from_blob(columns.data(), {1, config.num_points, 3}, torch::kFloat32)
              .repeat({b, 1, 1})
              .to(device);
  }
  for (int r = 0; r < impl_->o.repeats + 1; ++r) {  // the first run warms up and is not counted
    Sync(device);
    const double t0 = Now();
    auto [centers, neighbors] = internal::ComputeCellsTensor(pts, config.num_cells(), config.k);
    Sync(device);
    const double t_cells_done = Now();
    // The network's forward runs CPU batches one cloud at a time; so do the stages here.
    const int64_t step = device.is_cpu() ? 1 : b;
    std::vector<torch::Tensor> s(b), l(b), in(b);
    auto x = pts.to(dtype);
    // local_input: the points' local spectra, once per cloud as the forward pass computes them
    // (counted in the "local" column).
    double local_inputs = 0;
    if (config.local_input != 0) {
      const double a = Now();
      for (int64_t i = 0; i < b; i += step)
        in[i] = internal::LocalInputs(x.narrow(0, i, step), config);
      Sync(device);
      local_inputs = Now() - a;
    }
    const double t1 = Now();
    for (int64_t i = 0; i < b; i += step) {
      auto xi = x.narrow(0, i, step);
      s[i] = net->Short(xi, centers.narrow(0, i, step), neighbors.narrow(0, i, step), in[i]);
    }
    Sync(device);
    const double t2 = Now();
    for (int64_t i = 0; i < b; i += step) {
      l[i] = net->LongRange(s[i], net->PairBias(x.narrow(0, i, step), centers.narrow(0, i, step)));
    }
    Sync(device);
    const double t3 = Now();
    for (int64_t i = 0; i < b; i += step) {
      net->Aggregate(l[i], config.local_pooled()
                               ? internal::CentreRows(in[i], centers.narrow(0, i, step))
                               : torch::Tensor());
    }
    Sync(device);
    const double t4 = Now();
    // The polar spectrum, when the configuration appends one (on the CPU, as Extract does).
    if (config.polar.rings > 0) {
      const std::size_t per_cloud = static_cast<std::size_t>(config.num_points) * 3;
      for (int64_t i = 0; i < b; ++i) {
        (void)PolarSpectrum(
            absl::MakeConstSpan(cpu_pts.data_ptr<float>() + i * per_cloud, per_cloud),
            config.polar.rings, config.polar.orders);
      }
    }
    const double t5 = Now();
    if (config.local.words > 0) {
      const LocalSpectraOptions& lo = config.local;
      for (int64_t i = 0; i < b; ++i)
        (void)LocalVlad(LocalSpectra(columns, lo), lo.feature_dim(), codebook, config.local.beta);
    }
    const double t6 = Now();
    if (r == 0) continue;
    t_cells.push_back(t_cells_done - t0);
    t_srt.push_back(t2 - t1);
    t_lrt.push_back(t3 - t2);
    t_agg.push_back(t4 - t3);
    t_polar.push_back(t5 - t4);
    t_local.push_back(t6 - t5 + local_inputs);
    t_total.push_back(t6 - t0);
  }
  const double total = Median(t_total);
  BenchRow row;
  row.batch = b;
  row.clouds_per_s = b / total;
  row.ms_per_cloud = 1e3 * total / b;
  row.ms_cells = 1e3 * Median(t_cells) / b;
  row.ms_srt = 1e3 * Median(t_srt) / b;
  row.ms_lrt = 1e3 * Median(t_lrt) / b;
  row.ms_aggregate = 1e3 * Median(t_agg) / b;
  row.ms_polar = 1e3 * Median(t_polar) / b;
  row.ms_local = 1e3 * Median(t_local) / b;
  row.gflops = impl_->gflop * b / total;
  return row;
}

}  // namespace hitpr::model
