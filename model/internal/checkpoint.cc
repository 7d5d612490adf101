#include "model/internal/checkpoint.h"

#include <cstdio>
#include <filesystem>
#include <set>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"

namespace hitpr::model::internal {

namespace {

constexpr char kConfigKey[] = "hitpr__config";
constexpr char kVersionKey[] = "hitpr__version";
constexpr char kExtraPrefix[] = "hitpr__extra__";

std::string ArchiveKey(const std::string& name) { return absl::StrReplaceAll(name, {{".", "__"}}); }

std::string ShapeString(const torch::Tensor& t) {
  std::string s = "[";
  for (int64_t i = 0; i < t.dim(); ++i) absl::StrAppend(&s, i ? ", " : "", t.size(i));
  return s + "]";
}

uint64_t Fnv1a(uint64_t h, const void* data, std::size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < n; ++i) {
    h ^= p[i];
    h *= 0x100000001b3ULL;
  }
  return h;
}

}  // namespace

std::map<std::string, torch::Tensor> NamedState(HiTPRNet& net) {
  std::map<std::string, torch::Tensor> state;
  for (const auto& p : net->named_parameters(/*recurse=*/true)) state[p.key()] = p.value();
  for (const auto& b : net->named_buffers(/*recurse=*/true)) state[b.key()] = b.value();
  return state;
}

std::string ModelVersion(HiTPRNet& net) {
  const std::string json = net->config().ToJson();
  uint64_t h = Fnv1a(0xcbf29ce484222325ULL, json.data(), json.size());
  for (const auto& [name, t] : NamedState(net)) {
    h = Fnv1a(h, name.data(), name.size());
    auto c = t.detach().to(torch::kCPU).contiguous();
    h = Fnv1a(h, c.data_ptr(), c.numel() * c.element_size());
  }
  return absl::StrFormat("%s-%016x", net->config().name, h);
}

absl::Status SaveCheckpoint(HiTPRNet& net, const std::string& path,
                            const std::map<std::string, std::string>& extra) {
  try {
    torch::serialize::OutputArchive archive;
    archive.write(kConfigKey, c10::IValue(net->config().ToJson()));
    archive.write(kVersionKey, c10::IValue(ModelVersion(net)));
    for (const auto& [k, v] : extra) archive.write(kExtraPrefix + k, c10::IValue(v));
    std::set<std::string> buffers;
    for (const auto& b : net->named_buffers(true)) buffers.insert(b.key());
    for (const auto& [name, t] : NamedState(net)) {
      archive.write(ArchiveKey(name), t.detach().to(torch::kCPU).to(torch::kFloat32).contiguous(),
                    /*is_buffer=*/buffers.count(name) > 0);
    }
    const std::string tmp = path + ".tmp";
    archive.save_to(tmp);
    std::error_code ec;
    std::filesystem::rename(tmp, path, ec);
    if (ec) {
      return absl::UnavailableError(
          absl::StrCat(path, ": cannot move checkpoint into place: ", ec.message()));
    }
  } catch (const std::exception& e) {
    return absl::UnavailableError(
        absl::StrCat(path, ": writing the checkpoint failed: ", e.what()));
  }
  return absl::OkStatus();
}

absl::StatusOr<LoadedCheckpoint> LoadCheckpoint(const std::string& path,
                                                const HiTPRConfig* expected) {
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    return absl::NotFoundError(absl::StrCat("checkpoint ", path, ": no such file"));
  }
  LoadedCheckpoint out;
  try {
    torch::serialize::InputArchive archive;
    archive.load_from(path);
    c10::IValue config_json, version;
    if (!archive.try_read(kConfigKey, config_json) || !config_json.isString()) {
      return absl::InvalidArgumentError(
          absl::StrCat("checkpoint ", path, ": no configuration ('", kConfigKey, "')"));
    }
    auto config = HiTPRConfig::FromJson(config_json.toStringRef());
    if (!config.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("checkpoint ", path, ": ", config.status().message()));
    }
    if (expected && !(*expected == *config)) {
      return absl::FailedPreconditionError(absl::StrCat("checkpoint ", path,
                                                        " holds configuration ", config->ToJson(),
                                                        "; expected ", expected->ToJson()));
    }
    out.config = *config;
    out.net = HiTPRNet(out.config);
    torch::NoGradGuard no_grad;
    auto state = NamedState(out.net);
    std::set<std::string> expected_keys = {kConfigKey, kVersionKey};
    for (auto& [name, t] : state) {
      const std::string key = ArchiveKey(name);
      expected_keys.insert(key);
      torch::Tensor stored;
      const bool is_buffer = !t.requires_grad();
      if (!archive.try_read(key, stored, is_buffer)) {
        return absl::InvalidArgumentError(absl::StrCat("checkpoint ", path, ": missing key '", name,
                                                       "' of configuration '", out.config.name,
                                                       "'"));
      }
      if (stored.sizes() != t.sizes()) {
        return absl::InvalidArgumentError(
            absl::StrCat("checkpoint ", path, ": key '", name, "' has shape ", ShapeString(stored),
                         "; configuration '", out.config.name, "' needs ", ShapeString(t)));
      }
      t.copy_(stored.to(t.dtype()));
    }
    for (const std::string& key : archive.keys()) {
      if (absl::StartsWith(key, kExtraPrefix)) {
        c10::IValue v;
        if (archive.try_read(key, v) && v.isString()) {
          out.extra[key.substr(sizeof(kExtraPrefix) - 1)] = v.toStringRef();
        }
        continue;
      }
      if (!expected_keys.count(key)) {
        return absl::InvalidArgumentError(absl::StrCat("checkpoint ", path, ": unexpected key '",
                                                       key, "' for configuration '",
                                                       out.config.name, "'"));
      }
    }
    out.version = ModelVersion(out.net);
    if (archive.try_read(kVersionKey, version) && version.isString() &&
        version.toStringRef() != out.version) {
      return absl::DataLossError(absl::StrCat("checkpoint ", path, ": stored version ",
                                              version.toStringRef(), " but the weights hash to ",
                                              out.version, " (corrupt file?)"));
    }
  } catch (const std::exception& e) {
    return absl::InvalidArgumentError(
        absl::StrCat("checkpoint ", path, ": not a readable LibTorch archive: ", e.what()));
  }
  return out;
}

absl::StatusOr<LoadedCheckpoint> AverageCheckpoints(const std::vector<std::string>& paths) {
  if (paths.empty()) return absl::InvalidArgumentError("average: no checkpoints given");
  auto first = LoadCheckpoint(paths[0]);
  if (!first.ok()) return first.status();
  LoadedCheckpoint out = std::move(*first);
  torch::NoGradGuard no_grad;
  auto state = NamedState(out.net);
  std::map<std::string, torch::Tensor> sums;
  for (const auto& [name, t] : state) {
    if (t.is_floating_point()) sums[name] = t.to(torch::kFloat64);
  }
  for (std::size_t i = 1; i < paths.size(); ++i) {
    auto next = LoadCheckpoint(paths[i], &out.config);
    if (!next.ok()) return next.status();
    for (const auto& [name, t] : NamedState(next->net)) {
      if (t.is_floating_point()) {
        sums.at(name) += t.to(torch::kFloat64);
      } else {
        state.at(name).copy_(t);
      }
    }
  }
  const double n = static_cast<double>(paths.size());
  for (auto& [name, sum] : sums) state.at(name).copy_((sum / n).to(state.at(name).dtype()));
  out.version = ModelVersion(out.net);
  out.extra = {{"averaged_from", absl::StrJoin(paths, ",")}};
  return out;
}

}  // namespace hitpr::model::internal
