#include "model/config.h"

#include <cctype>
#include <map>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace hitpr::model {

namespace {

// The integer fields, in serialisation order.
std::vector<std::pair<const char*, int HiTPRConfig::*>> IntFields() {
  return {{"num_points", &HiTPRConfig::num_points},
          {"tau", &HiTPRConfig::tau},
          {"k", &HiTPRConfig::k},
          {"d_embed", &HiTPRConfig::d_embed},
          {"d_attn", &HiTPRConfig::d_attn},
          {"d_short", &HiTPRConfig::d_short},
          {"d_long", &HiTPRConfig::d_long},
          {"d_key", &HiTPRConfig::d_key},
          {"d_value", &HiTPRConfig::d_value},
          {"num_long_blocks", &HiTPRConfig::num_long_blocks},
          {"d_global", &HiTPRConfig::d_global}};
}

// Fields a configuration's JSON holds only when they are on (ToJson).
std::vector<std::pair<const char*, int HiTPRConfig::*>> OptionalFields() {
  return {{"query_rotations", &HiTPRConfig::query_rotations},
          {"yaw_invariant", &HiTPRConfig::yaw_invariant},
          {"pool", &HiTPRConfig::pool},
          {"pair_bins", &HiTPRConfig::pair_bins},
          {"polar_rings", &HiTPRConfig::polar_rings},
          {"polar_orders", &HiTPRConfig::polar_orders},
          {"polar_weight_pct", &HiTPRConfig::polar_weight_pct},
          {"local_words", &HiTPRConfig::local_words},
          {"local_rings", &HiTPRConfig::local_rings},
          {"local_orders", &HiTPRConfig::local_orders},
          {"local_radius_pct", &HiTPRConfig::local_radius_pct},
          {"local_weight_pct", &HiTPRConfig::local_weight_pct},
          {"local_beta", &HiTPRConfig::local_beta}};
}

}  // namespace

absl::Status HiTPRConfig::Validate() const {
  for (const auto& [key, field] : IntFields()) {
    if (this->*field < 1 || this->*field > 1 << 20) {
      return absl::InvalidArgumentError(
          absl::StrCat("config '", name, "': ", key, " = ", this->*field, "; expected 1..2^20"));
    }
  }
  if (num_points % tau != 0) {
    return absl::InvalidArgumentError(absl::StrCat("config '", name, "': num_points ", num_points,
                                                   " is not divisible by tau ", tau));
  }
  if (d_value != d_long) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': d_value ", d_value, " must equal d_long ", d_long,
                     " (each long-range block adds its output to its input)"));
  }
  if (query_rotations < 1 || query_rotations > 360) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config '", name, "': query_rotations = ", query_rotations, "; expected 1..360"));
  }
  if (yaw_invariant < 0 || yaw_invariant > 3) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': yaw_invariant = ", yaw_invariant,
                     "; expected 0 (off), 1 (azimuth), 2 (isotropic) or 3 (principal)"));
  }
  if (pool < 0 || pool > 2) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': pool = ", pool,
                     "; expected 0 (max), 1 (generalised mean) or 2 (NetVLAD)"));
  }
  if (pair_bins < 0 || pair_bins > 256) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': pair_bins = ", pair_bins, "; expected 0..256"));
  }
  if (pair_bins != 0 && yaw_invariant == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': pair_bins = ", pair_bins,
                     " needs a yaw-invariant variant (yaw_invariant 1, 2 or 3): the paper's "
                     "network has no cell-pair bias"));
  }
  if (polar_rings < 0 || polar_rings > 64 || polar_orders < 0 || polar_orders > 64 ||
      polar_weight_pct < 1 || polar_weight_pct > 10000) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config '", name, "': polar_rings = ", polar_rings, ", polar_orders = ", polar_orders,
        ", polar_weight_pct = ", polar_weight_pct,
        "; expected polar_rings 0..64 (0 = off), polar_orders 0..64, polar_weight_pct 1..10000"));
  }
  if (polar_rings != 0 && yaw_invariant == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': polar_rings = ", polar_rings,
                     " needs a yaw-invariant variant (yaw_invariant 1, 2 or 3): the polar "
                     "spectrum is taken about the sensor, on the bev-disc input"));
  }
  if (local_words < 0 || local_words > 1024 || local_rings < 1 || local_rings > 16 ||
      local_orders < 0 || local_orders > 16 || local_radius_pct < 1 || local_radius_pct > 200 ||
      local_weight_pct < 1 || local_weight_pct > 10000 || local_beta < 0 || local_beta > 1000000) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config '", name, "': local_words = ", local_words, ", local_rings = ", local_rings,
        ", local_orders = ", local_orders, ", local_radius_pct = ", local_radius_pct,
        ", local_weight_pct = ", local_weight_pct, ", local_beta = ", local_beta,
        "; expected local_words 0..1024 (0 = off), local_rings 1..16, local_orders 0..16, "
        "local_radius_pct 1..200, local_weight_pct 1..10000, local_beta 0..1000000 (0 = hard "
        "assignment)"));
  }
  if (local_beta != 0 && local_words == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': local_beta = ", local_beta,
                     " without local spectra; expected local_words > 0 (the soft assignment is "
                     "the local spectra's)"));
  }
  if (local_words != 0 && yaw_invariant == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': local_words = ", local_words,
                     " needs a yaw-invariant variant (yaw_invariant 1, 2 or 3): the local "
                     "spectra are taken on the bev-disc input"));
  }
  if (k + 1 > num_points) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': k + 1 = ", k + 1, " exceeds num_points ", num_points));
  }
  return absl::OkStatus();
}

std::string HiTPRConfig::ToJson() const {
  std::string out = absl::StrCat("{\"name\": \"", name, "\"");
  for (const auto& [key, field] : IntFields())
    absl::StrAppend(&out, ", \"", key, "\": ", this->*field);
  if (query_rotations != 1) absl::StrAppend(&out, ", \"query_rotations\": ", query_rotations);
  if (yaw_invariant != 0) absl::StrAppend(&out, ", \"yaw_invariant\": ", yaw_invariant);
  if (pool != 0) absl::StrAppend(&out, ", \"pool\": ", pool);
  if (pair_bins != 0) absl::StrAppend(&out, ", \"pair_bins\": ", pair_bins);
  if (polar_rings != 0) {
    absl::StrAppend(&out, ", \"polar_rings\": ", polar_rings, ", \"polar_orders\": ", polar_orders,
                    ", \"polar_weight_pct\": ", polar_weight_pct);
  }
  if (local_words != 0) {
    absl::StrAppend(&out, ", \"local_words\": ", local_words, ", \"local_rings\": ", local_rings,
                    ", \"local_orders\": ", local_orders,
                    ", \"local_radius_pct\": ", local_radius_pct,
                    ", \"local_weight_pct\": ", local_weight_pct);
    if (local_beta != 0) absl::StrAppend(&out, ", \"local_beta\": ", local_beta);
  }
  out += "}";
  return out;
}

absl::StatusOr<HiTPRConfig> HiTPRConfig::FromJson(absl::string_view json) {
  // A flat object of string and integer values: all this format ever holds.
  std::map<std::string, std::string> values;
  std::size_t i = 0;
  auto err = [&](absl::string_view what) {
    return absl::InvalidArgumentError(absl::StrCat("model config JSON: ", what, " at offset ", i,
                                                   " in '", json.substr(0, 200), "'"));
  };
  auto skip = [&] {
    while (i < json.size() && std::isspace(static_cast<unsigned char>(json[i]))) ++i;
  };
  auto read_string = [&](std::string* out) -> bool {
    if (i >= json.size() || json[i] != '"') return false;
    ++i;
    out->clear();
    while (i < json.size() && json[i] != '"') {
      if (json[i] == '\\' || static_cast<unsigned char>(json[i]) < 0x20) return false;
      out->push_back(json[i++]);
    }
    if (i >= json.size()) return false;
    ++i;
    return true;
  };
  skip();
  if (i >= json.size() || json[i] != '{') return err("expected '{'");
  ++i;
  skip();
  bool first = true;
  while (i < json.size() && json[i] != '}') {
    if (!first) {
      if (json[i] != ',') return err("expected ','");
      ++i;
      skip();
    }
    first = false;
    std::string key, value;
    if (!read_string(&key)) return err("expected a quoted key");
    skip();
    if (i >= json.size() || json[i] != ':') return err("expected ':'");
    ++i;
    skip();
    if (i < json.size() && json[i] == '"') {
      if (!read_string(&value)) return err("bad string value");
      value = "\"" + value;  // mark as string
    } else {
      while (i < json.size() &&
             (std::isdigit(static_cast<unsigned char>(json[i])) || json[i] == '-')) {
        value.push_back(json[i++]);
      }
      if (value.empty()) return err("expected a string or an integer");
    }
    if (values.count(key)) return err(absl::StrCat("duplicate key '", key, "'"));
    values[key] = value;
    skip();
  }
  if (i >= json.size()) return err("expected '}'");
  HiTPRConfig c;
  auto name = values.find("name");
  if (name == values.end() || name->second.empty() || name->second[0] != '"') {
    return absl::InvalidArgumentError("model config JSON: missing string field 'name'");
  }
  c.name = name->second.substr(1);
  values.erase(name);
  for (const auto& [key, field] : IntFields()) {
    auto it = values.find(key);
    if (it == values.end()) {
      return absl::InvalidArgumentError(
          absl::StrCat("model config JSON: missing field '", key, "'"));
    }
    if (!absl::SimpleAtoi(it->second, &(c.*field))) {
      return absl::InvalidArgumentError(absl::StrCat("model config JSON: field '", key,
                                                     "' = ", it->second, "; expected an integer"));
    }
    values.erase(it);
  }
  for (const auto& [key, field] : OptionalFields()) {
    auto it = values.find(key);
    if (it == values.end()) continue;
    if (!absl::SimpleAtoi(it->second, &(c.*field))) {
      return absl::InvalidArgumentError(absl::StrCat("model config JSON: field '", key,
                                                     "' = ", it->second, "; expected an integer"));
    }
    values.erase(it);
  }
  if (!values.empty()) {
    return absl::InvalidArgumentError(
        absl::StrCat("model config JSON: unknown field '", values.begin()->first, "'"));
  }
  if (auto s = c.Validate(); !s.ok()) return s;
  return c;
}

absl::StatusOr<HiTPRConfig> NamedConfig(absl::string_view name) {
  HiTPRConfig c;
  c.name = std::string(name);
  if (name == "paper") return c;
  if (name == "paper-s8") {
    c.tau = 8;
    return c;
  }
  if (name == "lite") {
    // Chosen by measurement on the 2-core CPU (model/README.md): 8x fewer per-pair
    // multiply-adds than paper through tau 8, K 16 and 128-wide attention.
    c.tau = 8;
    c.k = 16;
    c.d_attn = 128;
    c.d_long = 128;
    c.d_value = 128;
    c.d_global = 256;
    return c;
  }
  if (name == "tiny") {
    c.num_points = 256;
    c.tau = 8;
    c.k = 8;
    c.d_embed = 16;
    c.d_attn = 32;
    c.d_short = 16;
    c.d_long = 32;
    c.d_key = 16;
    c.d_value = 32;
    c.num_long_blocks = 2;
    c.d_global = 64;
    return c;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("model config '", name, "' is unknown; expected paper, paper-s8, lite or tiny"));
}

absl::StatusOr<HiTPRConfig> ApplyOverrides(HiTPRConfig config, absl::string_view overrides) {
  if (overrides.empty()) return config;
  for (absl::string_view item : absl::StrSplit(overrides, ',', absl::SkipEmpty())) {
    std::vector<absl::string_view> kv = absl::StrSplit(item, absl::MaxSplits('=', 1));
    bool found = false;
    auto fields = IntFields();
    for (const auto& f : OptionalFields()) fields.push_back(f);
    for (const auto& [key, field] : fields) {
      if (kv.size() == 2 && kv[0] == key) {
        if (!absl::SimpleAtoi(kv[1], &(config.*field))) {
          return absl::InvalidArgumentError(
              absl::StrCat("config override '", item, "': expected an integer value"));
        }
        found = true;
      }
    }
    if (!found) {
      return absl::InvalidArgumentError(absl::StrCat(
          "config override '", item, "': expected key=value with a key of ", HiTPRConfig().ToJson(),
          ", query_rotations, yaw_invariant, pool, pair_bins, polar_rings, polar_orders, "
          "polar_weight_pct, local_words, local_rings, local_orders, local_radius_pct, "
          "local_weight_pct or local_beta"));
    }
  }
  // "name+a=1,b=2": the part after '+' is again a valid override list (the random-weights
  // baseline of a checkpoint is built from it), also when overrides are applied twice.
  config.name =
      absl::StrCat(config.name, config.name.find('+') == std::string::npos ? "+" : ",", overrides);
  if (auto s = config.Validate(); !s.ok()) return s;
  return config;
}

absl::Status InferenceOnlyChange(const HiTPRConfig& from, const HiTPRConfig& to) {
  auto fields = IntFields();
  fields.emplace_back("yaw_invariant", &HiTPRConfig::yaw_invariant);
  fields.emplace_back("pool", &HiTPRConfig::pool);
  fields.emplace_back("pair_bins", &HiTPRConfig::pair_bins);
  for (const auto& [key, field] : fields) {
    if (from.*field != to.*field) {
      return absl::InvalidArgumentError(
          absl::StrCat("config '", to.name, "': ", key, " = ", to.*field,
                       " where the trained network has ", from.*field,
                       "; only query_rotations, polar_* and local_* can change without "
                       "training"));
    }
  }
  return absl::OkStatus();
}

bool LocalCodebookChange(const HiTPRConfig& from, const HiTPRConfig& to) {
  return to.local_words > 0 &&
         (from.local_words != to.local_words || from.local_rings != to.local_rings ||
          from.local_orders != to.local_orders || from.local_radius_pct != to.local_radius_pct);
}

int64_t CountParameters(const HiTPRConfig& c) {
  auto lin = [](int64_t in, int64_t out, bool bias) { return in * out + (bias ? out : 0); };
  auto norm = [](int64_t ch) { return 2 * ch; };
  int64_t p = 0;
  // Embedding: Lin(3, D_I) + BN + ReLU, Lin(D_I, D_I) + BN + ReLU.
  p +=
      lin(3, c.d_embed, true) + norm(c.d_embed) + lin(c.d_embed, c.d_embed, true) + norm(c.d_embed);
  // SRT: q, k, v; delta (two layers); attention MLP (two layers); LayerNorm; output.
  p += 3 * lin(c.d_embed, c.d_attn, true);
  p += lin(c.offset_features(), c.d_attn, true) + lin(c.d_attn, c.d_attn, true);
  p += 2 * lin(c.d_attn, c.d_attn, true);
  p += norm(c.d_attn);
  p += lin(c.d_attn, c.d_short, true);
  // LRT input MLP: two Lin(no bias) + BN.
  p += lin(c.d_short, c.d_long, false) + norm(c.d_long) + lin(c.d_long, c.d_long, false) +
       norm(c.d_long);
  // Blocks: q, k (no bias), v and output transform (bias), BN. Block input width: d_long for
  // the first, d_value after (each block's output feeds the next).
  for (int m = 0; m < c.num_long_blocks; ++m) {
    const int64_t in = m == 0 ? c.d_long : c.d_value;
    p += 2 * lin(in, c.d_key, false) + lin(in, c.d_value, true) + lin(c.d_value, c.d_value, true) +
         norm(c.d_value);
  }
  // Yaw-invariant variants: the cell-pair attention bias, Lin(F, M) without bias.
  if (c.yaw_invariant != 0) p += lin(c.pair_features(), c.num_long_blocks, false);
  // pair_bins: n + 1 knots of the piecewise-linear distance bias per block.
  if (c.pair_bins != 0) p += static_cast<int64_t>(c.pair_bins + 1) * c.num_long_blocks;
  // GeM pooling: its exponent.
  if (c.pool == 1) p += 1;
  // Aggregation: Lin(D_L, D_G, no bias) + BN.
  p += lin(c.d_concat(), c.d_global, false) + norm(c.d_global);
  // NetVLAD: the soft assignment Lin(D_G, C), the C centres, Lin(C D_G, D_G, no bias) + BN.
  if (c.pool == 2) {
    const int64_t clusters = HiTPRConfig::kVladClusters;
    p += lin(c.d_global, clusters, true) + clusters * c.d_global +
         lin(clusters * c.d_global, c.d_global, false) + norm(c.d_global);
  }
  return p;
}

FlopCount CountFlops(const HiTPRConfig& c) {
  const double P = c.num_points, N = c.num_cells(), K = c.k;
  const double A = c.d_attn, E = c.d_embed;
  FlopCount f;
  f.embed = P * (3 * E + E * E);
  // Per point: k and v projections, first delta layer (3 -> A; the invariant variants apply
  // it per pair, counted as per point as it always was).
  const double per_point = P * (2 * E * A + c.offset_features() * A);
  // Per cell: q projection, output projection.
  const double per_cell = N * (E * A + A * c.d_short);
  // Per pair: second delta layer, two attention MLP layers.
  f.srt_pairwise = N * K * (3 * A * A);
  f.srt = per_point + per_cell + f.srt_pairwise;
  f.lrt = N * (c.d_short * c.d_long + c.d_long * c.d_long);
  for (int m = 0; m < c.num_long_blocks; ++m) {
    const double in = m == 0 ? c.d_long : c.d_value;
    f.lrt += N * (2 * in * c.d_key + in * c.d_value + c.d_value * c.d_value);  // projections
    f.lrt += N * N * (c.d_key + c.d_value);                                    // Q K^T and A V
  }
  if (c.yaw_invariant != 0) {
    // The pair invariants (three N x N x 2 products) and their linear bias map per pair.
    f.lrt += N * N * (6 + c.pair_features() * c.num_long_blocks);
    // pair_bins: two knots interpolated per pair and block.
    if (c.pair_bins != 0) f.lrt += N * N * 2 * c.num_long_blocks;
  }
  f.aggregate = N * c.d_concat() * c.d_global;
  if (c.pool == 2) {
    // NetVLAD: assignment logits and the weighted residual sums per cell and cluster, then
    // the projection of the C D_G vector.
    const double clusters = HiTPRConfig::kVladClusters;
    f.aggregate += 2 * N * clusters * c.d_global + clusters * c.d_global * c.d_global;
  }
  return f;
}

}  // namespace hitpr::model
