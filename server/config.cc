#include "server/config.h"

#include <yaml-cpp/yaml.h>

#include <CLI/CLI.hpp>
#include <functional>
#include <iostream>
#include <map>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "common/status.h"
#include "model/descriptor_extractor.h"

namespace hitpr::server {

namespace {

struct Option {
  std::string key;
  std::string help;
  std::function<absl::Status(const std::string&)> set;
  std::function<std::string()> get;
};

template <typename T>
Option Num(const std::string& key, const std::string& help, T* target, T min, T max) {
  return {key, help,
          [key, target, min, max](const std::string& v) -> absl::Status {
            double d;
            if (!absl::SimpleAtod(v, &d) || d < static_cast<double>(min) ||
                d > static_cast<double>(max)) {
              return absl::InvalidArgumentError(absl::StrCat("configuration '", key, "' = '", v,
                                                             "'; expected a number in [", min, ", ",
                                                             max, "]"));
            }
            *target = static_cast<T>(d);
            return absl::OkStatus();
          },
          [target] { return absl::StrCat(*target); }};
}

Option Str(const std::string& key, const std::string& help, std::string* target,
           std::vector<std::string> allowed = {}) {
  return {key, help,
          [key, target, allowed](const std::string& v) -> absl::Status {
            if (!allowed.empty() && std::find(allowed.begin(), allowed.end(), v) == allowed.end()) {
              std::string list;
              for (const auto& a : allowed) absl::StrAppend(&list, list.empty() ? "" : ", ", a);
              return absl::InvalidArgumentError(
                  absl::StrCat("configuration '", key, "' = '", v, "'; expected one of ", list));
            }
            *target = v;
            return absl::OkStatus();
          },
          [target] { return *target; }};
}

// One of an enum's names (`all`, named by `name`), stored as the enum.
template <typename E, std::size_t N>
Option Choice(const std::string& key, const std::string& help, E* target, const E (&all)[N],
              const char* (*name)(E)) {
  std::vector<std::string> names;
  for (E e : all) names.push_back(name(e));
  return {
      key, help,
      [key, target, names, &all](const std::string& v) -> absl::Status {
        for (std::size_t i = 0; i < N; ++i) {
          if (v == names[i]) {
            *target = all[i];
            return absl::OkStatus();
          }
        }
        return absl::InvalidArgumentError(absl::StrCat(
            "configuration '", key, "' = '", v, "'; expected one of ", absl::StrJoin(names, ", ")));
      },
      [target, name] { return std::string(name(*target)); }};
}

std::string EnvName(const std::string& key) { return "HITPR_" + absl::AsciiStrToUpper(key); }

// The YAML file's options (a mapping of keys as named; `models` also as a list).
absl::Status ApplyYaml(const std::string& config_file, const std::vector<Option>& options) {
  if (config_file.empty()) return absl::OkStatus();
  try {
    YAML::Node root = YAML::LoadFile(config_file);
    if (!root.IsMap())
      return absl::InvalidArgumentError(
          absl::StrCat(config_file, ": expected a mapping of options"));
    for (const auto& kv : root) {
      const std::string key = kv.first.as<std::string>();
      auto it = std::find_if(options.begin(), options.end(),
                             [&](const Option& o) { return o.key == key; });
      if (it == options.end()) {
        return absl::InvalidArgumentError(
            absl::StrCat(config_file, ": unknown option '", key, "'"));
      }
      std::string value;
      if (key == "models" && kv.second.IsSequence()) {
        // `models` may also be a YAML list of entries.
        for (const auto& item : kv.second) {
          if (!item.IsScalar()) {
            return absl::InvalidArgumentError(
                absl::StrCat(config_file, ": option 'models': each entry must be a scalar"));
          }
          absl::StrAppend(&value, value.empty() ? "" : ",", item.as<std::string>());
        }
      } else if (!kv.second.IsScalar()) {
        return absl::InvalidArgumentError(
            absl::StrCat(config_file, ": option '", key, "' must be a scalar"));
      } else {
        value = kv.second.as<std::string>();
      }
      auto s = it->set(value);
      if (!s.ok()) return absl::InvalidArgumentError(absl::StrCat(config_file, ": ", s.message()));
    }
  } catch (const YAML::Exception& e) {
    return absl::InvalidArgumentError(absl::StrCat(config_file, ": ", e.what()));
  }
  return absl::OkStatus();
}

// HITPR_<KEY> variables.
absl::Status ApplyEnvironment(const std::vector<std::pair<std::string, std::string>>& env,
                              const std::vector<Option>& options) {
  for (const Option& o : options) {
    for (const auto& [k, v] : env) {
      if (k == EnvName(o.key)) {
        auto s = o.set(v);
        if (!s.ok())
          return absl::InvalidArgumentError(absl::StrCat("environment ", k, ": ", s.message()));
      }
    }
  }
  return absl::OkStatus();
}

// --key-name flags given on the command line.
absl::Status ApplyFlags(const CLI::App& app, std::map<std::string, std::string>& flags,
                        const std::vector<Option>& options) {
  for (const Option& o : options) {
    std::string flag = "--" + o.key;
    std::replace(flag.begin(), flag.end(), '_', '-');
    if (app.count(flag) > 0) {
      auto s = o.set(flags[o.key]);
      if (!s.ok())
        return absl::InvalidArgumentError(absl::StrCat("flag ", flag, ": ", s.message()));
    }
  }
  return absl::OkStatus();
}

// `model` (default, random or a checkpoint) and `models` (more of them) into the extractor
// options; `note` says what was chosen, for the start-up log.
absl::Status ResolveModels(const std::string& model, const std::string& model_config,
                           const std::string& extra_models, CoreOptions& core, std::string* note) {
  if (model == "random") {
    core.model.checkpoint = "";
    core.model.config = model_config;
    *note = absl::StrCat("random-initialised weights of configuration '", model_config,
                         "' (model=random)");
  } else if (model == "default") {
    core.model.checkpoint = model::DefaultCheckpointPath();
    if (core.model.checkpoint.empty()) {
      core.model.config = model_config;
      *note = absl::StrCat(
          "no default checkpoint is installed (model/default/hitpr-default.pt): using "
          "random-initialised weights of configuration '",
          model_config, "'; pass --model PATH");
    } else {
      *note = absl::StrCat("default checkpoint ", core.model.checkpoint);
    }
  } else {
    core.model.checkpoint = model;
    *note = absl::StrCat("checkpoint ", model);
  }
  core.extra_models.clear();
  for (absl::string_view item : absl::StrSplit(extra_models, ',', absl::SkipWhitespace())) {
    std::string name(absl::StripAsciiWhitespace(item));
    model::DescriptorExtractorOptions m = core.model;
    if (absl::StartsWith(name, "random:")) {
      if (!absl::SimpleAtoi(name.substr(7), &m.seed)) {
        return absl::InvalidArgumentError(absl::StrCat(
            "models: '", name, "'; expected 'random:SEED' with an unsigned integer SEED"));
      }
      m.checkpoint = "";
      m.config = model_config;
    } else if (name == "default") {
      m.checkpoint = model::DefaultCheckpointPath();
      if (m.checkpoint.empty()) {
        return absl::InvalidArgumentError(
            "models: 'default', but no default checkpoint is installed "
            "(model/default/hitpr-default.pt)");
      }
    } else {
      m.checkpoint = name;
    }
    core.extra_models.push_back(std::move(m));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<LoadedConfig> LoadServerConfig(
    int argc, char** argv, const std::vector<std::pair<std::string, std::string>>& env) {
  LoadedConfig out;
  ServerConfig& c = out.server;
  CoreOptions& core = c.core;
  std::string model = "default";
  c.metrics_listen = "127.0.0.1:9464";
  std::string model_config = "lite";
  std::string extra_models;
  std::vector<Option> options = {
      Str("listen", "host:port to listen on (port 0 picks a free port)", &c.listen),
      Str("data_dir", "directory of the sqlite store (and of snapshots)", &core.data_dir),
      Str("store",
          "the durable store: sqlite (data_dir/hitpr.db) or a postgresql://user:password@host:port/"
          "database URL shared by replicas (docs/replicas.md)",
          &core.store),
      Str("metrics_listen", "host:port of the Prometheus /metrics endpoint (empty = off)",
          &c.metrics_listen),
      Str("tls_cert", "PEM server certificate chain (with tls_key: TLS on)", &c.tls_cert),
      Str("tls_key", "PEM private key of tls_cert", &c.tls_key),
      Str("tls_client_ca",
          "PEM CA bundle; set: clients must present a certificate it signed (mTLS)",
          &c.tls_client_ca),
      Str("tokens_file",
          "bearer tokens, one 'NAME SCOPE TOKEN' per line (scopes read < write < admin)",
          &c.tokens_file),
      Str("tokens", "bearer tokens inline, 'NAME SCOPE TOKEN' entries separated by ';'", &c.tokens),
      Str("model",
          "checkpoint path, 'default' (the shipped model) or 'random' (random weights of "
          "model_config)",
          &model),
      Str("model_config", "configuration for model=random: paper, paper-s8, lite, tiny",
          &model_config, {"paper", "paper-s8", "lite", "tiny"}),
      Str("models",
          "further models to load, comma-separated: checkpoint paths, 'default', or 'random:SEED' "
          "(random weights of model_config); maps of their descriptors are served with them, and "
          "ReembedMap moves maps between them",
          &extra_models),
      Num("reembed_max_rate", "re-embedding pace, places per second (0 = as fast as the model)",
          &core.reembed_max_rate, 0.0, 1e9),
      Str("device", "auto, cpu or cuda:N", &core.model.device),
      Num("threads", "compute threads for the model and FAISS (0 = all cores)", &core.model.threads,
          0, 1024),
      Str("precision", "fp32, bf16 or fp16 (half precisions on CUDA only)", &core.model.precision,
          {"fp32", "bf16", "fp16"}),
      Num("query_rotations",
          "yaw-turned copies per query cloud, best match kept (0 = what the model says)",
          &core.model.query_rotations, 0, 360),
      Num("max_batch_size", "clouds per forward pass", &core.batcher.max_batch_size, 1, 1024),
      Num("max_queue_delay_us", "longest a request waits for a batch to fill",
          &core.batcher.max_queue_delay_us, int64_t{0}, int64_t{10'000'000}),
      Num("max_queue_requests", "descriptor queue bound (requests)",
          &core.batcher.max_queue_requests, 1, 1 << 20),
      Num("max_queue_bytes", "descriptor queue bound (bytes)", &core.batcher.max_queue_bytes,
          int64_t{1}, int64_t{1} << 40),
      Num("max_message_bytes", "largest gRPC message", &c.max_message_bytes, int64_t{1024},
          int64_t{1} << 30),
      Num("max_points", "most points accepted per cloud", &core.limits.max_points, int64_t{1},
          int64_t{1} << 26),
      Num("max_k", "most matches per query", &core.limits.max_k, 1, 10000),
      Num("max_attributes", "most attributes per place", &core.limits.max_attributes, 0, 4096),
      Num("slow_request_ms", "requests slower than this are logged", &c.slow_request_ms, 0.0, 1e9),
      Num("drain_timeout_s", "how long SIGTERM waits for in-flight requests", &c.drain_timeout_s,
          0.0, 3600.0),
      Choice("default_pipeline", "pipeline of maps created without one",
             &core.default_map_settings.pipeline, kPipelines, &PipelineName),
      Choice("default_index", "index type of maps created without one",
             &core.default_map_settings.index_type, kIndexTypes, &IndexTypeName),
      Num("snapshot_retention", "snapshots kept in data_dir/snapshots (older ones are deleted)",
          &core.snapshot_retention, 1, 10000),
      Num("snapshot_retention_bytes",
          "and at most this many bytes of them; the newest is always kept (0 = no limit)",
          &core.snapshot_retention_bytes, int64_t{0}, int64_t{1} << 50),
      Num("verify_cache_mb",
          "prepared place geometry kept for verification across queries, MiB (0 = off)",
          &core.verify_cache_mb, int64_t{0}, int64_t{1} << 20),
      Num("index_exact_in_memory_max",
          "places up to which an IVF map keeps its exact descriptors in memory; past it, in a "
          "file of data_dir/index read back per query (0 = always in memory)",
          &core.index_exact_in_memory_max, int64_t{0}, int64_t{1} << 40),
      Str("log_level", "trace, debug, info, warn, error", &out.log_level,
          {"trace", "debug", "info", "warn", "error"}),
  };
  core.model.max_batch = core.batcher.max_batch_size;

  CLI::App app{"hitpr-server: the LiDAR place-recognition map server (gRPC)"};
  std::string config_file;
  app.add_option("--config", config_file, "YAML file of the options below (keys as named)")
      ->envname("HITPR_CONFIG");
  std::map<std::string, std::string> flags;
  for (const Option& o : options) {
    std::string flag = "--" + o.key;
    std::replace(flag.begin(), flag.end(), '_', '-');
    app.add_option(flag, flags[o.key],
                   absl::StrCat(o.help, " [env ", EnvName(o.key), ", default ", o.get(), "]"));
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    std::cout << app.help();
    out.help_shown = true;
    return out;
  } catch (const CLI::ParseError& e) {
    return absl::InvalidArgumentError(absl::StrCat("command line: ", e.what()));
  }
  for (const auto& [k, v] : env) {
    if (k == "HITPR_CONFIG" && config_file.empty()) config_file = v;
  }
  // Defaults < YAML < environment < flags.
  HITPR_RETURN_IF_ERROR(ApplyYaml(config_file, options));
  HITPR_RETURN_IF_ERROR(ApplyEnvironment(env, options));
  HITPR_RETURN_IF_ERROR(ApplyFlags(app, flags, options));
  core.model.max_batch = core.batcher.max_batch_size;
  if (core.store != "sqlite" && !absl::StartsWith(core.store, "postgresql://") &&
      !absl::StartsWith(core.store, "postgres://")) {
    return absl::InvalidArgumentError(
        absl::StrCat("store: '", RedactUrl(core.store),
                     "'; expected sqlite or a postgresql://user:password@host:port/database URL"));
  }
  HITPR_RETURN_IF_ERROR(ResolveModels(model, model_config, extra_models, core, &out.model_note));
  for (const Option& o : options) {
    std::string v = o.get();
    if (o.key == "tokens" && !v.empty()) v = "(set, not shown)";  // secrets are never logged
    if (o.key == "store") v = RedactUrl(v);
    out.effective.emplace_back(o.key, v);
  }
  return out;
}

}  // namespace hitpr::server
