#include "model/config.h"

#include <cctype>
#include <cmath>
#include <map>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace hitpr::model {

namespace {

// One integer of the JSON form: how to read it from a configuration and write it back.
struct Field {
  const char* key;
  int (*get)(const HiTPRConfig&);
  void (*set)(HiTPRConfig&, int);
};

#define HITPR_FIELD(key, member)                             \
  Field {                                                    \
    key, [](const HiTPRConfig& c) { return int{c.member}; }, \
        [](HiTPRConfig& c, int v) { c.member = v; }          \
  }
#define HITPR_ENUM_FIELD(key, member, Enum)                               \
  Field {                                                                 \
    key, [](const HiTPRConfig& c) { return static_cast<int>(c.member); }, \
        [](HiTPRConfig& c, int v) { c.member = static_cast<Enum>(v); }    \
  }
// A share held as a double, written in whole percent (Validate keeps it whole).
#define HITPR_PCT_FIELD(key, member)                                                         \
  Field {                                                                                    \
    key, [](const HiTPRConfig& c) { return static_cast<int>(std::lround(c.member * 100)); }, \
        [](HiTPRConfig& c, int v) { c.member = v / 100.0; }                                  \
  }

// The network's widths, always written, in serialisation order.
const std::vector<Field>& WidthFields() {
  static const std::vector<Field> fields = {HITPR_FIELD("num_points", num_points),
                                            HITPR_FIELD("tau", tau),
                                            HITPR_FIELD("k", k),
                                            HITPR_FIELD("d_embed", d_embed),
                                            HITPR_FIELD("d_attn", d_attn),
                                            HITPR_FIELD("d_short", d_short),
                                            HITPR_FIELD("d_long", d_long),
                                            HITPR_FIELD("d_key", d_key),
                                            HITPR_FIELD("d_value", d_value),
                                            HITPR_FIELD("num_long_blocks", num_long_blocks),
                                            HITPR_FIELD("d_global", d_global)};
  return fields;
}

// The variant's fields (weights depend on them), written only when not the paper's value.
const std::vector<Field>& VariantFields() {
  static const std::vector<Field> fields = {
      HITPR_ENUM_FIELD("yaw_invariant", yaw_invariant, YawInvariance),
      HITPR_ENUM_FIELD("pool", pool, Pooling), HITPR_FIELD("pair_bins", pair_bins),
      HITPR_FIELD("local_input", local_input)};
  return fields;
}

// The fields no weight depends on, in serialisation order.
const std::vector<Field>& InferenceFields() {
  static const std::vector<Field> fields = {HITPR_FIELD("query_rotations", query_rotations),
                                            HITPR_FIELD("polar_rings", polar.rings),
                                            HITPR_FIELD("polar_orders", polar.orders),
                                            HITPR_PCT_FIELD("polar_weight_pct", polar.weight),
                                            HITPR_FIELD("local_words", local.words),
                                            HITPR_FIELD("local_rings", local.rings),
                                            HITPR_FIELD("local_orders", local.orders),
                                            HITPR_PCT_FIELD("local_radius_pct", local.radius),
                                            HITPR_PCT_FIELD("local_weight_pct", local.weight),
                                            HITPR_FIELD("local_beta", local.beta)};
  return fields;
}

#undef HITPR_FIELD
#undef HITPR_ENUM_FIELD
#undef HITPR_PCT_FIELD

// Every field, widths first.
std::vector<Field> AllFields() {
  std::vector<Field> all = WidthFields();
  for (const auto* group : {&VariantFields(), &InferenceFields()})
    all.insert(all.end(), group->begin(), group->end());
  return all;
}

// True when `share` is a whole percent (as the JSON form holds it).
bool WholePercent(double share) { return std::abs(share * 100 - std::round(share * 100)) < 1e-6; }

}  // namespace

const char* YawInvarianceName(YawInvariance y) {
  switch (y) {
    case YawInvariance::kNone:
      return "none";
    case YawInvariance::kAzimuth:
      return "azimuth";
    case YawInvariance::kIsotropic:
      return "isotropic";
    case YawInvariance::kPrincipal:
      return "principal";
  }
  return "unknown";
}

const char* PoolingName(Pooling p) {
  switch (p) {
    case Pooling::kMax:
      return "max";
    case Pooling::kGeneralisedMean:
      return "gem";
    case Pooling::kNetVlad:
      return "netvlad";
    case Pooling::kResidualVlad:
      return "rvlad";
  }
  return "unknown";
}

absl::Status HiTPRConfig::Validate() const {
  for (const Field& f : WidthFields()) {
    if (f.get(*this) < 1 || f.get(*this) > 1 << 20) {
      return absl::InvalidArgumentError(
          absl::StrCat("config '", name, "': ", f.key, " = ", f.get(*this), "; expected 1..2^20"));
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
  const int yaw = static_cast<int>(yaw_invariant);
  if (yaw < 0 || yaw > 3) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': yaw_invariant = ", yaw,
                     "; expected 0 (off), 1 (azimuth), 2 (isotropic) or 3 (principal)"));
  }
  if (static_cast<int>(pool) < 0 || static_cast<int>(pool) > 3) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': pool = ", static_cast<int>(pool),
                     "; expected 0 (max), 1 (generalised mean), 2 (NetVLAD) or 3 (residual VLAD)"));
  }
  if (pool == Pooling::kResidualVlad && local_input == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name,
                     "': pool = 3 (rvlad) needs local_input 1, 2 or 3: its words are taken "
                     "on the cells' local spectra"));
  }
  if (pair_bins < 0 || pair_bins > 256) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': pair_bins = ", pair_bins, "; expected 0..256"));
  }
  if (pair_bins != 0 && !yaw_invariant_variant()) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': pair_bins = ", pair_bins,
                     " needs a yaw-invariant variant (yaw_invariant 1, 2 or 3): the paper's "
                     "network has no cell-pair bias"));
  }
  if (polar.rings < 0 || polar.rings > 64 || polar.orders < 0 || polar.orders > 64 ||
      !(polar.weight >= 0.01 && polar.weight <= 100) || !WholePercent(polar.weight)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config '", name, "': polar_rings = ", polar.rings, ", polar_orders = ", polar.orders,
        ", polar weight = ", polar.weight,
        "; expected polar_rings 0..64 (0 = off), polar_orders 0..64, polar_weight_pct 1..10000 "
        "(a whole percent)"));
  }
  if (polar.rings != 0 && !yaw_invariant_variant()) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': polar_rings = ", polar.rings,
                     " needs a yaw-invariant variant (yaw_invariant 1, 2 or 3): the polar "
                     "spectrum is taken about the sensor, on the bev-disc input"));
  }
  if (local.words < 0 || local.words > 1024 || local.rings < 1 || local.rings > 16 ||
      local.orders < 0 || local.orders > 16 || !(local.radius >= 0.01 && local.radius <= 2) ||
      !WholePercent(local.radius) || !(local.weight >= 0.01 && local.weight <= 100) ||
      !WholePercent(local.weight) || local.beta < 0 || local.beta > 1000000) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config '", name, "': local_words = ", local.words, ", local_rings = ", local.rings,
        ", local_orders = ", local.orders, ", local radius = ", local.radius,
        ", local weight = ", local.weight, ", local_beta = ", local.beta,
        "; expected local_words 0..1024 (0 = off), local_rings 1..16, local_orders 0..16, "
        "local_radius_pct 1..200, local_weight_pct 1..10000 (whole percents), local_beta "
        "0..1000000 (0 = hard assignment)"));
  }
  if (local_input < 0 || local_input > 3) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': local_input = ", local_input,
                     "; expected 0 (off), 1 (the embedding's input), 2 (and the pooling's) or 3 "
                     "(as 2, without the points' ranges)"));
  }
  if (local_input != 0 && !yaw_invariant_variant()) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name,
                     "': local_input needs a yaw-invariant variant (yaw_invariant 1, 2 or 3): "
                     "the local spectra are taken on the bev-disc input"));
  }
  if (local.beta != 0 && local.words == 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': local_beta = ", local.beta,
                     " without local spectra; expected local_words > 0 (the soft assignment is "
                     "the local spectra's)"));
  }
  if (local.words != 0 && !yaw_invariant_variant()) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", name, "': local_words = ", local.words,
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
  auto write = [&](const Field& f) { absl::StrAppend(&out, ", \"", f.key, "\": ", f.get(*this)); };
  for (const Field& f : WidthFields()) write(f);
  // Only what is on, in the order the fields were added over time, so that the JSON (and the
  // version hash) of every configuration stays what it was when it was first written.
  const std::vector<Field>& inference = InferenceFields();
  if (query_rotations != 1) write(inference[0]);
  for (const Field& f : VariantFields())
    if (f.get(*this) != 0) write(f);
  if (polar.rings != 0)
    for (std::size_t i = 1; i <= 3; ++i) write(inference[i]);
  if (local.words != 0) {
    for (std::size_t i = 4; i <= 8; ++i) write(inference[i]);
    if (local.beta != 0) write(inference[9]);
  } else if (local_input != 0) {
    for (std::size_t i = 5; i <= 7; ++i) write(inference[i]);  // the input's rings, orders, radius
  }
  out += "}";
  return out;
}

std::string HiTPRConfig::ShortId() const {
  // The preset's name without its override list (the parts below say what the overrides made).
  std::string id = name.substr(0, name.find('+'));
  if (yaw_invariant_variant()) absl::StrAppend(&id, " ", YawInvarianceName(yaw_invariant));
  if (pool != Pooling::kMax) absl::StrAppend(&id, " ", PoolingName(pool), "-pool");
  if (local_input != 0) absl::StrAppend(&id, " local-input ", local.feature_dim());
  if (polar.rings > 0) absl::StrAppend(&id, " +polar ", polar.rings, "x", polar.orders + 1);
  if (local.words > 0) absl::StrAppend(&id, " +local ", local.words, "x", local.feature_dim());
  absl::StrAppend(&id, " (", descriptor_dim(), "-d)");
  return id;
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
  const std::size_t required = WidthFields().size();
  const std::vector<Field> fields = AllFields();
  for (std::size_t f = 0; f < fields.size(); ++f) {
    auto it = values.find(fields[f].key);
    if (it == values.end()) {
      if (f >= required) continue;  // optional: the default
      return absl::InvalidArgumentError(
          absl::StrCat("model config JSON: missing field '", fields[f].key, "'"));
    }
    int v = 0;
    if (!absl::SimpleAtoi(it->second, &v)) {
      return absl::InvalidArgumentError(absl::StrCat("model config JSON: field '", fields[f].key,
                                                     "' = ", it->second, "; expected an integer"));
    }
    fields[f].set(c, v);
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
    for (const Field& f : AllFields()) {
      if (kv.size() != 2 || kv[0] != f.key) continue;
      int v = 0;
      bool named = false;  // yaw_invariant and pool also by name
      for (int e = 0; e <= 3 && !named; ++e) {
        if ((kv[0] == "yaw_invariant" &&
             kv[1] == YawInvarianceName(static_cast<YawInvariance>(e))) ||
            (kv[0] == "pool" && kv[1] == PoolingName(static_cast<Pooling>(e)))) {
          v = e;
          named = true;
        }
      }
      if (!named && !absl::SimpleAtoi(kv[1], &v)) {
        return absl::InvalidArgumentError(
            absl::StrCat("config override '", item, "': expected an integer value"));
      }
      f.set(config, v);
      found = true;
    }
    if (!found) {
      return absl::InvalidArgumentError(absl::StrCat(
          "config override '", item, "': expected key=value with a key of ", HiTPRConfig().ToJson(),
          ", query_rotations, yaw_invariant, pool, pair_bins, local_input, polar_rings, "
          "polar_orders, "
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
  std::vector<Field> fields = WidthFields();
  fields.insert(fields.end(), VariantFields().begin(), VariantFields().end());
  for (const Field& f : fields) {
    if (f.get(from) != f.get(to)) {
      return absl::InvalidArgumentError(
          absl::StrCat("config '", to.name, "': ", f.key, " = ", f.get(to),
                       " where the trained network has ", f.get(from),
                       "; only query_rotations, polar_* and local_* can change without "
                       "training"));
    }
  }
  // The network's input holds the local spectra: their shape is not an inference setting.
  if (from.local_input != 0 &&
      (from.local.rings != to.local.rings || from.local.orders != to.local.orders ||
       std::lround(from.local.radius * 100) != std::lround(to.local.radius * 100))) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config '", to.name, "': local_rings/local_orders/local_radius_pct = ", to.local.rings, "/",
        to.local.orders, "/", std::lround(to.local.radius * 100),
        " where the trained network's input (local_input) has ", from.local.rings, "/",
        from.local.orders, "/", std::lround(from.local.radius * 100)));
  }
  return absl::OkStatus();
}

bool LocalCodebookChange(const HiTPRConfig& from, const HiTPRConfig& to) {
  return to.local.words > 0 &&
         (from.local.words != to.local.words || from.local.rings != to.local.rings ||
          from.local.orders != to.local.orders ||
          std::lround(from.local.radius * 100) != std::lround(to.local.radius * 100));
}

int64_t CountParameters(const HiTPRConfig& c) {
  auto lin = [](int64_t in, int64_t out, bool bias) { return in * out + (bias ? out : 0); };
  auto norm = [](int64_t ch) { return 2 * ch; };
  int64_t p = 0;
  // Embedding: Lin(3, D_I) + BN + ReLU, Lin(D_I, D_I) + BN + ReLU.
  p += lin(c.point_features(), c.d_embed, true) + norm(c.d_embed) +
       lin(c.d_embed, c.d_embed, true) + norm(c.d_embed);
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
  if (c.yaw_invariant_variant()) p += lin(c.pair_features(), c.num_long_blocks, false);
  // pair_bins: n + 1 knots of the piecewise-linear distance bias per block.
  if (c.pair_bins != 0) p += static_cast<int64_t>(c.pair_bins + 1) * c.num_long_blocks;
  // GeM pooling: its exponent.
  if (c.pool == Pooling::kGeneralisedMean) p += 1;
  // Aggregation: Lin(D_L, D_G, no bias) + BN.
  p += lin(c.d_concat(), c.d_global, false) + norm(c.d_global);
  // local_input 2 and 3: the batch norm of the centres' spectra at the pooling (not with the
  // residual VLAD, which takes them as they are).
  if (c.local_pooled_normalised()) p += norm(c.local.feature_dim());
  // Residual VLAD: W_r (d_global -> F, no bias), the words [W, F], the sharpness.
  if (c.pool == Pooling::kResidualVlad) {
    const int64_t f = c.local.feature_dim(), words = HiTPRConfig::kResidualVladWords;
    p += lin(c.d_global, f, false) + words * f + 1;
  }
  // NetVLAD over F = pool_features(): the soft assignment Lin(F, C), the C centres,
  // Lin(C F, D_G, no bias) + BN.
  if (c.pool == Pooling::kNetVlad) {
    const int64_t clusters = HiTPRConfig::kVladClusters, f = c.pool_features();
    p += lin(f, clusters, true) + clusters * f + lin(clusters * f, c.d_global, false) +
         norm(c.d_global);
  }
  return p;
}

FlopCount CountFlops(const HiTPRConfig& c) {
  const double P = c.num_points, N = c.num_cells(), K = c.k;
  const double A = c.d_attn, E = c.d_embed;
  FlopCount f;
  f.embed = P * (c.point_features() * E + E * E);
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
  if (c.yaw_invariant_variant()) {
    // The pair invariants (three N x N x 2 products) and their linear bias map per pair.
    f.lrt += N * N * (6 + c.pair_features() * c.num_long_blocks);
    // pair_bins: two knots interpolated per pair and block.
    if (c.pair_bins != 0) f.lrt += N * N * 2 * c.num_long_blocks;
  }
  f.aggregate = N * c.d_concat() * c.d_global;
  if (c.pool == Pooling::kNetVlad) {
    // NetVLAD: assignment logits and the weighted residual sums per cell and cluster, then
    // the projection of the C D_G vector.
    const double clusters = HiTPRConfig::kVladClusters;
    f.aggregate += 2 * N * clusters * c.pool_features() + clusters * c.pool_features() * c.d_global;
  }
  if (c.pool == Pooling::kResidualVlad) {
    // W_r h_n, the squared distances to the words and the weighted residual sums per cell.
    const double f_dim = c.local.feature_dim(), words = HiTPRConfig::kResidualVladWords;
    f.aggregate += N * c.d_global * f_dim + 2 * N * words * f_dim;
  }
  return f;
}

}  // namespace hitpr::model
