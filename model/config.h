#pragma once

// HiTPR hyper-parameters. Torch-free: other folders and tools read configurations without
// pulling in LibTorch. Every hyper-parameter is a field; named configurations are presets.

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace hitpr::model {

// Yaw invariance by construction (model/README.md, "Yaw-invariant variants"). JSON
// "yaw_invariant": the number beside each.
enum class YawInvariance {
  kNone = 0,  // the paper's network: absolute coordinates
  // Points enter as (range, height, norm), cell offsets in a frame turned with the cell
  // centre's azimuth, cell pairs as their offsets in the first cell's azimuth frame (an
  // attention bias).
  kAzimuth = 1,
  kIsotropic = 2,  // as kAzimuth, with offsets reduced to lengths and heights
  // kIsotropic, plus each offset's lengths along and across its cell's principal horizontal
  // axis, weighted by the cell's anisotropy.
  kPrincipal = 3,
};
const char* YawInvarianceName(YawInvariance y);  // none, azimuth, isotropic, principal

// The aggregation over cells. JSON "pool": the number beside each.
enum class Pooling {
  kMax = 0,  // the paper
  // Generalised-mean pooling, (mean_n x_n^p)^(1/p) per channel with a learned exponent p
  // (initially 3; MinkLoc3D's GeM), which weighs every cell instead of one per channel.
  kGeneralisedMean = 1,
  // NetVLAD (Arandjelovic et al.; PointNetVLAD's aggregation): kVladClusters learned centres,
  // each cell's residuals to them summed with soft assignments, intra- and L2-normalised, then
  // Lin(C D_G, D_G) + BN.
  kNetVlad = 2,
  // The residual VLAD of the cells' local shape (model/README.md, "The residual VLAD"): each
  // cell n's feature is its centre's local spectrum plus a learned linear map of the
  // transformers' output, f_n = s(c_n) + W_r h_n (W_r starts at zero); the features' VLAD over
  // kResidualVladWords learned words with a learned sharpness (soft assignment
  // softmax_w(-beta |f_n - c_w|^2)), signed square root, each word's block divided by
  // max(norm, 0.1), the whole to unit norm, is the descriptor (kResidualVladWords x F values,
  // no projection). Needs local_input.
  kResidualVlad = 3,
};
const char* PoolingName(Pooling p);  // max, gem, netvlad, rvlad

// The polar spectrum (model/polar_spectrum.h, model/README.md): rings * (orders + 1)
// turn-invariant values, the magnitudes of the angular Fourier coefficients 0 .. orders of the
// points' heights in `rings` rings, appended to the network's descriptor with `weight` against
// it (the whole scaled to unit norm). Inference only (no weights depend on it); needs a
// yaw-invariant variant (the "bev-disc" input, about the sensor). JSON polar_rings,
// polar_orders, polar_weight_pct (the weight in whole percent), only when rings != 0.
struct PolarSpectrumOptions {
  int rings = 0;  // 0 = off
  int orders = 10;
  double weight = 1.0;
  int dim() const { return rings > 0 ? rings * (orders + 1) : 0; }
};

// Local spectra (model/local_spectra.h, model/README.md): the VLAD, over a `words`-word codebook,
// of every occupied column's local spectrum (`rings` rings, angular orders 0 .. `orders`, within
// `radius` of the model-input disc's radius: 0.32 is about 8 m of the 24.9 m disc), appended
// with `weight` against the network. The codebook is fitted on training clouds (`hitpr-model
// derive --codebook-from`) and stored in the checkpoint as the buffer "local_codebook"; only
// weight and beta can change without refitting it. Needs a yaw-invariant variant. JSON
// local_words, local_rings, local_orders, local_radius_pct, local_weight_pct (whole percent),
// only when words != 0; local_beta only when it is not 0 as well.
struct LocalSpectraOptions {
  int words = 0;  // 0 = off
  int rings = 4;
  int orders = 5;
  double radius = 0.32;
  double weight = 1.0;
  // The assignment of features to words: 0 = hard (each feature to its nearest word); beta > 0
  // = soft, weights proportional to exp(-beta * squared distance), so that the descriptor moves
  // continuously with its features (LocalVlad). Inference only.
  int beta = 0;
  int feature_dim() const { return rings * (orders + 1); }  // values of one local spectrum
  int vlad_dim() const { return words > 0 ? words * feature_dim() : 0; }  // ... of their VLAD
};

struct HiTPRConfig {
  std::string name = "paper";
  int num_points = 4096;    // points per input cloud
  int tau = 4;              // down-sampling ratio: num_cells = num_points / tau
  int k = 32;               // neighbours per cell (a cell is its centre plus k points)
  int d_embed = 64;         // D_I: per-point embedding
  int d_attn = 512;         // width of Q/K/V, delta and the attention MLP (Eq. 2)
  int d_short = 64;         // D_S: short-range transformer output
  int d_long = 256;         // width of the long-range transformer features
  int d_key = 64;           // D_k of the long-range attention
  int d_value = 256;        // D_v of the long-range attention
  int num_long_blocks = 4;  // M
  int d_global = 1024;      // D_G: descriptor size
  // Inference only (no weights depend on it): a query is embedded as this many copies turned
  // about z by 360/R degrees apart and each candidate keeps its best distance, so a place
  // revisited in another heading is still found. 1 = off. Serialised only when != 1, so the
  // JSON (and version) of a configuration without it is what it always was.
  int query_rotations = 1;
  // Serialised only when not kNone (old checkpoints keep their JSON and version hashes).
  YawInvariance yaw_invariant = YawInvariance::kNone;
  Pooling pool = Pooling::kMax;  // serialised only when not kMax
  static constexpr int kVladClusters = 16;
  static constexpr int kResidualVladWords = 32;
  // Yaw-invariant variants only: 0 = the cell-pair attention bias is linear in the pair
  // invariants; n > 0 adds, per long-range block, a learned piecewise-linear function of the
  // horizontal cell distance |d_xy| on n equal segments over [0, 2] (the model-input disc has
  // radius 1), so a block can attend to cells at some distances more than at others, not
  // only monotonically nearer or farther. Serialised only when != 0.
  int pair_bins = 0;
  // 1: every point enters the embedding with the local spectrum of its column (the local
  // options' rings, orders and radius; model/README.md, "Local spectra as the input") beside
  // its (range, height, norm), so the cells, both transformers and the pooling work on
  // turn- and shift-invariant local shape. 2: as 1, and each cell's centre spectrum (batch
  // normalised) also joins the cell's features at the pooling, beside the transformers'
  // output. 3: as 2, with the sensor-relative terms r and |p| left out of the points' input
  // (only the height z beside the spectrum), so that nothing a point brings in changes when the
  // sensor stands elsewhere in the street. Needs a yaw-invariant variant. Weights depend on it (the
  // embedding's and the pooling's input widths). Serialised only when != 0, with local_rings,
  // local_orders and local_radius_pct.
  int local_input = 0;
  PolarSpectrumOptions polar;
  LocalSpectraOptions local;

  bool yaw_invariant_variant() const { return yaw_invariant != YawInvariance::kNone; }
  int num_cells() const { return num_points / tau; }
  // The length of the network's own descriptor: d_global, or the residual VLAD's
  // kResidualVladWords x the local spectrum's values.
  int net_dim() const {
    return pool == Pooling::kResidualVlad ? kResidualVladWords * local.feature_dim() : d_global;
  }
  // The length of a descriptor: the network's, plus the polar spectrum's and the local
  // spectra's values.
  int descriptor_dim() const { return net_dim() + polar.dim() + local.vlad_dim(); }
  // The preprocessing of kitti-bev / KITTI clouds this network is trained and evaluated with:
  // "bev-disc" (turn-invariant, pointcloud/preprocess.h) for the yaw-invariant variants,
  // "bev" for the paper's network.
  const char* bev_pipeline() const { return yaw_invariant_variant() ? "bev-disc" : "bev"; }
  // Yaw-invariant variants: invariants per cell pair, mapped linearly to one attention bias
  // per long-range block.
  int pair_features() const { return yaw_invariant == YawInvariance::kAzimuth ? 4 : 3; }
  // Inputs of the short-range position encoding delta per cell neighbour: the offset (paper),
  // or its invariants (model/README.md).
  int offset_features() const { return yaw_invariant == YawInvariance::kPrincipal ? 5 : 3; }
  int d_concat() const { return d_value * num_long_blocks; }  // D_L
  // Inputs of the point embedding: (x, y, z) or (r, z, |p|), and the local spectrum of the
  // point's column when local_input is on.
  int point_features() const {
    return (local_input == 3 ? 1 : 3) + (local_input != 0 ? local.feature_dim() : 0);
  }
  // local_input 2 and 3, and the residual VLAD: the cell centres' spectra join the pooling.
  bool local_pooled() const { return local_input >= 2 || pool == Pooling::kResidualVlad; }
  // The centres' spectra are batch-normalised before the pooling (a BatchNorm1d of their
  // size): local_pooled, except the residual VLAD, which takes them as they are.
  bool local_pooled_normalised() const { return local_pooled() && pool != Pooling::kResidualVlad; }
  // Features of a cell at the pooling: d_global, and its centre's spectrum when local_pooled.
  int pool_features() const { return d_global + (local_pooled() ? local.feature_dim() : 0); }

  absl::Status Validate() const;

  // Flat JSON object of integers with every field (enums as their numbers, weights and the
  // local radius in whole percent); FromJson accepts exactly that form (unknown keys and
  // missing keys are errors, so a checkpoint cannot silently mean another network).
  std::string ToJson() const;
  // For people and logs: the preset's name (without "+overrides"), the variant and the
  // appended parts, e.g. "lite isotropic +polar 8x11 +local 32x40 (1624-d)". The full
  // configuration is ToJson(), and the model version tells two configurations apart.
  std::string ShortId() const;
  static absl::StatusOr<HiTPRConfig> FromJson(absl::string_view json);

  bool operator==(const HiTPRConfig& o) const { return ToJson() == o.ToJson(); }
};

// "paper" (tau 4, K 32, the paper's widths: 2.72 M parameters), "paper-s8" (tau 8), "lite"
// (the CPU configuration chosen by measurement, see model/README.md), "tiny" (for tests).
absl::StatusOr<HiTPRConfig> NamedConfig(absl::string_view name);

// Applies "key=value,key=value" overrides (the JSON field names and values, e.g. "tau=8,k=16";
// yaw_invariant and pool also by name, "yaw_invariant=isotropic") to a configuration and
// validates the result; the name gets a "+overrides" suffix.
absl::StatusOr<HiTPRConfig> ApplyOverrides(HiTPRConfig config, absl::string_view overrides);

// OK when `to` differs from `from` only in the name and the fields no weight depends on
// (query_rotations, polar, local), so a trained network can take it; InvalidArgument
// naming the first other field that differs. (A change of the local spectra's words, rings,
// orders or radius also needs a new codebook: LocalCodebookChange.)
absl::Status InferenceOnlyChange(const HiTPRConfig& from, const HiTPRConfig& to);
// True when `to` needs another local-spectra codebook than `from` (local.words > 0 in `to` and
// any of local.words, rings, orders, radius differs).
bool LocalCodebookChange(const HiTPRConfig& from, const HiTPRConfig& to);

// Trainable parameters of the network for `config` (weights, biases, norm affine terms),
// counted from the layer shapes; equals the LibTorch module's count (a test checks it).
int64_t CountParameters(const HiTPRConfig& config);

// Multiply-adds per cloud, by stage, as the implementation computes them (K/V projections and
// the first delta layer once per point, the rest per cell-neighbour pair).
struct FlopCount {
  double embed = 0, srt = 0, srt_pairwise = 0, lrt = 0, aggregate = 0;
  double total_macs() const { return embed + srt + lrt + aggregate; }
  double total_gflop() const { return 2 * total_macs() / 1e9; }  // 1 MAC = 2 FLOP
};
FlopCount CountFlops(const HiTPRConfig& config);

}  // namespace hitpr::model
