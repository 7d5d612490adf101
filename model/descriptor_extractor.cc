#include "model/descriptor_extractor.h"

#include <ATen/Parallel.h>
#include <omp.h>
#include <torch/torch.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <mutex>
#include <thread>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/runtime.h"
#include "common/status.h"
#include "model/internal/checkpoint.h"
#include "model/internal/device.h"
#include "model/internal/hitpr_net.h"
#include "model/local_spectra.h"

#ifndef HITPR_SOURCE_DIR
#define HITPR_SOURCE_DIR ""
#endif
#ifndef HITPR_INSTALL_DATADIR
#define HITPR_INSTALL_DATADIR ""
#endif

namespace hitpr::model {

extern "C" void openblas_set_num_threads(int) __attribute__((weak));

void SetComputeThreads(int threads) {
  const int n =
      threads > 0 ? threads : static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  torch::set_num_threads(n);
  omp_set_num_threads(n);
  // OpenBLAS keeps its own thread count, the cores whatever torch was told (the pthread build
  // even its own pool: two 1-thread processes on 2 cores then ran 4+ spinning BLAS threads,
  // training 5x slower). install-deps.sh selects the OpenMP build, which shares libgomp's
  // threads. Weak, so that another BLAS behind libblas.so.3 still links.
  if (openblas_set_num_threads) openblas_set_num_threads(n);
}

std::string DefaultCheckpointPath() {
  for (const std::string& dir :
       {std::string(HITPR_INSTALL_DATADIR), std::string(HITPR_SOURCE_DIR) + "/model/default"}) {
    if (dir.empty() || dir == "/model/default") continue;
    const std::string path = dir + "/hitpr-default.pt";
    std::error_code ec;
    if (std::filesystem::is_regular_file(path, ec)) return path;
  }
  return "";
}

struct DescriptorExtractor::Impl {
  HiTPRConfig config;
  internal::HiTPRNet net{nullptr};
  torch::Device device{torch::kCPU};
  torch::Dtype dtype = torch::kFloat32;
  std::string version;
  int max_batch = 16;
  std::vector<float> codebook;  // the local spectra's (local_words > 0), float, CPU
  std::mutex mu;
};

namespace internal {

absl::StatusOr<torch::Device> ResolveDevice(const std::string& name) {
  if (name == "cpu") return torch::Device(torch::kCPU);
  if (name == "auto") {
    return torch::cuda::is_available() ? torch::Device(torch::kCUDA, 0)
                                       : torch::Device(torch::kCPU);
  }
  if (absl::StartsWith(name, "cuda")) {
    int index = 0;
    if (name != "cuda" &&
        !(name.size() > 5 && name[4] == ':' && absl::SimpleAtoi(name.substr(5), &index))) {
      return absl::InvalidArgumentError(
          absl::StrCat("device '", name, "'; expected auto, cpu, cuda or cuda:N"));
    }
    if (!torch::cuda::is_available()) {
      return absl::FailedPreconditionError(
          absl::StrCat("device '", name,
                       "' was asked for but this machine has no usable CUDA device "
                       "(or LibTorch was built without CUDA); use --device cpu or auto"));
    }
    const int count = static_cast<int>(torch::cuda::device_count());
    if (index < 0 || index >= count) {
      return absl::InvalidArgumentError(
          absl::StrCat("device '", name, "': this machine has ", count, " CUDA device(s)"));
    }
    return torch::Device(torch::kCUDA, static_cast<c10::DeviceIndex>(index));
  }
  return absl::InvalidArgumentError(
      absl::StrCat("device '", name, "'; expected auto, cpu, cuda or cuda:N"));
}

}  // namespace internal

using internal::ResolveDevice;

absl::StatusOr<std::unique_ptr<DescriptorExtractor>> DescriptorExtractor::Create(
    const DescriptorExtractorOptions& options) {
  if (options.max_batch < 1 || options.max_batch > 4096) {
    return absl::InvalidArgumentError(
        absl::StrCat("max_batch = ", options.max_batch, "; expected 1..4096"));
  }
  if (options.threads < 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("threads = ", options.threads, "; expected >= 0"));
  }
  auto impl = std::make_unique<Impl>();
  HITPR_ASSIGN_OR_RETURN(impl->device, ResolveDevice(options.device));
  if (options.precision == "fp32") {
    impl->dtype = torch::kFloat32;
  } else if (options.precision == "bf16" || options.precision == "fp16") {
    if (!impl->device.is_cuda()) {
      return absl::InvalidArgumentError(
          absl::StrCat("precision ", options.precision, " needs a CUDA device; the CPU runs fp32"));
    }
    impl->dtype = options.precision == "bf16" ? torch::kBFloat16 : torch::kFloat16;
  } else {
    return absl::InvalidArgumentError(
        absl::StrCat("precision '", options.precision, "'; expected fp32, bf16 or fp16"));
  }
  SetComputeThreads(options.threads);
  ConfigureAllocatorForTensors();
  try {
    if (!options.checkpoint.empty()) {
      HITPR_ASSIGN_OR_RETURN(auto loaded, internal::LoadCheckpoint(options.checkpoint));
      impl->config = loaded.config;
      impl->net = loaded.net;
      impl->version = loaded.version;
      if (!options.config_overrides.empty()) {
        // Only the fields no weight depends on (the polar spectrum, query_rotations).
        HITPR_ASSIGN_OR_RETURN(HiTPRConfig changed,
                               ApplyOverrides(loaded.config, options.config_overrides));
        HITPR_RETURN_IF_ERROR(impl->net->SetInferenceConfig(changed));
        impl->config = changed;
        impl->version = internal::ModelVersion(impl->net);
      }
    } else {
      HITPR_ASSIGN_OR_RETURN(impl->config, NamedConfig(options.config));
      HITPR_ASSIGN_OR_RETURN(impl->config, ApplyOverrides(impl->config, options.config_overrides));
      torch::manual_seed(options.seed);
      impl->net = internal::HiTPRNet(impl->config);
      if (impl->config.local.words > 0) {
        if (options.codebook_from.empty()) {
          return absl::InvalidArgumentError(absl::StrCat(
              "config '", impl->config.name, "': local_words = ", impl->config.local.words,
              " needs a fitted codebook: load a checkpoint that has one (or name it as "
              "codebook_from for a random-initialised network)"));
        }
        HITPR_ASSIGN_OR_RETURN(auto donor, internal::LoadCheckpoint(options.codebook_from));
        HITPR_RETURN_IF_ERROR(
            impl->net->SetLocalCodebook(impl->config, donor.net->LocalCodebook()));
      }
      impl->version = internal::ModelVersion(impl->net);
    }
    if (options.query_rotations != 0) {
      if (options.query_rotations < 1 || options.query_rotations > 360) {
        return absl::InvalidArgumentError(absl::StrCat(
            "query_rotations = ", options.query_rotations, "; expected 1..360 (0: the model's)"));
      }
      impl->config.query_rotations = options.query_rotations;  // inference only: weights unchanged
    }
    // The handcrafted parts run on the CPU in float, whatever the network's device and dtype.
    impl->codebook = impl->net->LocalCodebook();
    for (std::size_t i = 0; i < impl->codebook.size(); ++i) {
      if (!std::isfinite(impl->codebook[i])) {
        return absl::InvalidArgumentError(absl::StrCat(
            "checkpoint ", options.checkpoint.empty() ? options.codebook_from : options.checkpoint,
            ": local_codebook value ", i, " is ", impl->codebook[i], "; expected a finite number"));
      }
    }
    impl->net->eval();
    impl->net->to(impl->device, impl->dtype);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("loading the model failed: ", e.what()));
  }
  impl->max_batch = options.max_batch;
  return std::unique_ptr<DescriptorExtractor>(new DescriptorExtractor(std::move(impl)));
}

DescriptorExtractor::DescriptorExtractor(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
DescriptorExtractor::~DescriptorExtractor() = default;

const HiTPRConfig& DescriptorExtractor::config() const { return impl_->config; }
std::string DescriptorExtractor::model_version() const { return impl_->version; }
int DescriptorExtractor::max_batch() const { return impl_->max_batch; }
std::string DescriptorExtractor::device() const {
  return impl_->device.is_cuda() ? absl::StrCat("cuda:", static_cast<int>(impl_->device.index()))
                                 : "cpu";
}

absl::StatusOr<Descriptors> DescriptorExtractor::Extract(absl::Span<const PointCloud> clouds) {
  const int p = impl_->config.num_points;
  for (std::size_t i = 0; i < clouds.size(); ++i) {
    if (static_cast<int>(clouds[i].size()) != p) {
      return absl::InvalidArgumentError(absl::StrCat("cloud ", i, " has ", clouds[i].size(),
                                                     " points; the model takes exactly ", p,
                                                     " (preprocess it first)"));
    }
    HITPR_RETURN_IF_ERROR(clouds[i].Validate(absl::StrCat("cloud ", i).c_str()));
  }
  Descriptors out;
  out.count = static_cast<int>(clouds.size());
  out.dim = impl_->config.descriptor_dim();
  const int net_dim = impl_->config.net_dim();
  out.values.resize(static_cast<std::size_t>(out.count) * out.dim);
  if (clouds.empty()) return out;
  std::lock_guard<std::mutex> lock(impl_->mu);
  try {
    // InferenceMode is thread-local: set on the thread that runs the forward pass.
    c10::InferenceMode guard;
    for (std::size_t start = 0; start < clouds.size(); start += impl_->max_batch) {
      const int64_t b = std::min<int64_t>(impl_->max_batch, clouds.size() - start);
      auto points = torch::empty({b, p, 3}, torch::kFloat32);
      float* dst = points.data_ptr<float>();
      for (int64_t i = 0; i < b; ++i) {
        std::copy(clouds[start + i].xyz().begin(), clouds[start + i].xyz().end(), dst + i * p * 3);
      }
      auto dev_points = points.to(impl_->device);
      auto [centers, neighbors] =
          internal::ComputeCellsTensor(dev_points, impl_->config.num_cells(), impl_->config.k);
      auto desc = impl_->net->forward(dev_points.to(impl_->dtype), centers, neighbors)
                      .to(torch::kCPU, torch::kFloat32)
                      .contiguous();
      const float* rows = desc.data_ptr<float>();
      for (int64_t i = 0; i < b; ++i) {
        float* dst_row = out.values.data() + static_cast<std::size_t>(start + i) * out.dim;
        const float* net_row = rows + i * net_dim;
        if (impl_->config.polar.rings == 0 && impl_->config.local.words == 0) {
          std::copy(net_row, net_row + net_dim, dst_row);
          continue;
        }
        const std::vector<float> fused =
            FuseHandcrafted(net_row, impl_->config, clouds[start + i].xyz(), impl_->codebook);
        std::copy(fused.begin(), fused.end(), dst_row);
      }
    }
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("descriptor extraction failed: ", e.what()));
  }
  return out;
}

}  // namespace hitpr::model
