#pragma once

// The HiTPR network in LibTorch (Hou et al., ICRA 2022). Internal to model/: only model/
// sources include this header (it pulls in <torch/torch.h>). Every layout choice the paper
// leaves open is listed in model/README.md with the equation it implements.
//
// Shapes: B clouds, P = config.num_points points, N = P / tau cells, K neighbours per cell.

#include <torch/torch.h>

#include <vector>

#include "absl/status/status.h"
#include "model/config.h"

namespace hitpr::model::internal {

// Linear over the last dimension followed by BatchNorm1d over the channels and ReLU.
class LinearBnReluImpl : public torch::nn::Module {
 public:
  LinearBnReluImpl(int64_t in, int64_t out, bool bias);
  torch::Tensor forward(const torch::Tensor& x);  // [..., in] -> [..., out]

  torch::nn::Linear lin{nullptr};
  torch::nn::BatchNorm1d bn{nullptr};
};
TORCH_MODULE(LinearBnRelu);

// Short-range transformer (Eq. 2), vector attention over the K neighbours of each cell.
class ShortRangeImpl : public torch::nn::Module {
 public:
  explicit ShortRangeImpl(const HiTPRConfig& c);
  // points [B, P, 3], feats [B, P, E], centers [B, N], neighbors [B, N, K] (int64)
  // -> [B, N, D_S]. `offsets` [B, N, K, 3], when defined, replaces the neighbour offsets
  // p_n - p_nk as the input of the position encoding delta (the yaw-invariant variants pass
  // them in a frame that turns with the cloud). Under InferenceMode / NoGrad it takes a
  // chunked, buffer-reusing path that computes the same values.
  torch::Tensor forward(const torch::Tensor& points, const torch::Tensor& feats,
                        const torch::Tensor& centers, const torch::Tensor& neighbors,
                        const torch::Tensor& offsets = {});

  torch::nn::Linear q{nullptr}, k{nullptr}, v{nullptr};
  torch::nn::Linear delta1{nullptr}, delta2{nullptr};
  torch::nn::Linear attn1{nullptr}, attn2{nullptr};
  torch::nn::LayerNorm norm{nullptr};
  torch::nn::Linear out{nullptr};

 private:
  torch::Tensor ForwardInference(const torch::Tensor& points, const torch::Tensor& feats,
                                 const torch::Tensor& centers, const torch::Tensor& neighbors,
                                 const torch::Tensor& offsets);
  int d_attn_, k_;
  std::vector<torch::Tensor> workspace_;  // reused across chunks and calls (single owner)
};
TORCH_MODULE(ShortRange);

// One long-range block (Eq. 3-5): scaled dot-product attention across cells, then
// Lin + BN + ReLU, added to the block input.
class LongRangeBlockImpl : public torch::nn::Module {
 public:
  explicit LongRangeBlockImpl(const HiTPRConfig& c);
  // x [B, N, d_long] -> same; bias [B, N, N], when defined, is added to the attention logits.
  torch::Tensor forward(const torch::Tensor& x, const torch::Tensor& bias = {});

  torch::nn::Linear q{nullptr}, k{nullptr}, v{nullptr};
  LinearBnRelu out{nullptr};

 private:
  double scale_;
};
TORCH_MODULE(LongRangeBlock);

class HiTPRNetImpl : public torch::nn::Module {
 public:
  explicit HiTPRNetImpl(const HiTPRConfig& config);

  // points [B, P, 3] float; centers [B, N], neighbors [B, N, K] int64 (from Cells or
  // ComputeCellsTensor) -> [B, D_G] unit-norm descriptors.
  torch::Tensor forward(const torch::Tensor& points, const torch::Tensor& centers,
                        const torch::Tensor& neighbors);

  // The stages, for benchmarks: Short -> (PairBias) -> LongRange -> Aggregate.
  // points [B, P, 3], centers [B, N], neighbors [B, N, K] -> [B, N, D_S]: the point embedding
  // and the short-range transformer.
  // `local`: LocalInputs(points, config) when the caller has it (local_input only; computed
  // here when undefined).
  torch::Tensor Short(const torch::Tensor& points, const torch::Tensor& centers,
                      const torch::Tensor& neighbors, const torch::Tensor& local = {});
  // points [B, P, 3], centers [B, N] -> [B, M, N, N] attention bias per long-range block from
  // the cell pairs' invariant offsets; undefined for the paper's network (yaw_invariant 0).
  torch::Tensor PairBias(const torch::Tensor& points, const torch::Tensor& centers);
  // [B, N, D_S] (+ bias [B, M, N, N] or undefined) -> [B, N, D_L]
  torch::Tensor LongRange(const torch::Tensor& short_feats, const torch::Tensor& bias = {});
  // -> [B, D_G], unit norm. centre_local [B, N, F]: the cell centres' LocalInputs rows
  // (local_input 2 and 3, where the pooling takes them).
  torch::Tensor Aggregate(const torch::Tensor& long_feats, const torch::Tensor& centre_local = {});
  // What the pooling takes: [B, N, pool_features()], the aggregation's output with, for
  // local_input 2 and 3, the centres' normalised spectra beside it.
  torch::Tensor PoolInputs(const torch::Tensor& long_feats, const torch::Tensor& centre_local = {});
  // ... of whole clouds, as forward() computes them.
  torch::Tensor PoolInputs(const torch::Tensor& points, const torch::Tensor& centers,
                           const torch::Tensor& neighbors);
  // PoolInputs -> [B, D_G], unit norm: the pooling (max, GeM or NetVLAD).
  torch::Tensor Pool(const torch::Tensor& pool_inputs);
  // NetVLAD and the residual VLAD only: their centres and soft assignment from k-means of
  // `rows` [M, pool_features()] (PoolInputs of training clouds), instead of random ones. The
  // words are fitted on the spectra where the pooling takes them (local_input 2 and 3, rvlad),
  // else on every feature; each NetVLAD centre is its rows' mean, each rvlad word the k-means
  // centre; the assignment is softmax_c(-alpha |x - c|^2) over the fitted part, alpha such
  // that a row's two nearest words differ by 3 in the logits at the median gap (rvlad: beta =
  // alpha). FailedPrecondition for another pooling, InvalidArgument for rows of another width
  // or fewer rows than clusters.
  absl::Status InitVlad(const torch::Tensor& rows, uint64_t seed);

  const HiTPRConfig& config() const { return config_; }
  // Replaces the configuration by `c`, which may differ from it only in the fields no weight
  // depends on (query_rotations, the polar spectrum's; InferenceOnlyChange): InvalidArgument
  // naming the first other field that differs. The model version follows (ModelVersion).
  // A change that needs another local-spectra codebook (LocalCodebookChange), or that turns
  // local spectra off where the network holds a codebook, is refused: SetLocalCodebook.
  absl::Status SetInferenceConfig(const HiTPRConfig& c);
  // SetInferenceConfig(c) with `codebook` (c.local_words x c.local_feature_dim(), row-major)
  // as the buffer "local_codebook", added where the network had none.
  absl::Status SetLocalCodebook(const HiTPRConfig& c, const std::vector<float>& codebook);
  // The codebook, row-major float (empty when local spectra are off).
  std::vector<float> LocalCodebook() const;

  LinearBnRelu embed1{nullptr}, embed2{nullptr};
  ShortRange srt{nullptr};
  LinearBnRelu lrt_in1{nullptr}, lrt_in2{nullptr};
  std::vector<LongRangeBlock> blocks;
  torch::nn::Linear pair{
      nullptr};              // yaw-invariant variants only: pair invariants -> bias per block
  torch::Tensor pair_table;  // pair_bins only: [M, pair_bins + 1] knots of the distance bias
  LinearBnRelu aggregate{nullptr};
  torch::Tensor gem_p;  // pool 1 only: the GeM exponent, [1]
  // pool 2 only (NetVLAD): soft assignment D_G -> C, centres [C, D_G], projection C D_G -> D_G
  // and its batch norm.
  torch::nn::Linear vlad_assign{nullptr};
  torch::Tensor vlad_centres;
  torch::nn::Linear vlad_proj{nullptr};
  torch::nn::BatchNorm1d vlad_bn{nullptr};
  // pool 3 only (residual VLAD): W_r (d_global -> F, no bias; zeros at first), the words
  // [kResidualVladWords, F] and the log of the assignment's sharpness beta, [1].
  torch::nn::Linear rvlad_context{nullptr};
  torch::Tensor rvlad_words;
  torch::Tensor rvlad_log_beta;
  // local_words > 0 only: the local spectra's VLAD codebook [local_words, local_feature_dim],
  // a buffer (fitted by k-means, not by gradients; model/local_spectra.h).
  torch::Tensor local_codebook;
  torch::nn::BatchNorm1d local_bn{nullptr};  // local_input 2 and 3: the centres' spectra

 private:
  HiTPRConfig config_;
};
TORCH_MODULE(HiTPRNet);

// The yaw-invariant inputs (model/README.md, "Yaw-invariant variants"), each unchanged by a
// turn of `points` about the z axis. Per point: (r, z, |p|) with r = |p_xy|, [B, P, 3]. Per
// neighbour of a cell with centre c and offset o = p_nk - c, [B, N, K, 3]: mode 1 (azimuth)
// (o . e_r, o . e_t, o_z) with e_r = c_xy / |c_xy| and e_t = e_z x e_r; mode 2 (isotropic)
// (|o_xy|, o_z, |o|); mode 3 (principal), [B, N, K, 5]: mode 2's three and s |o . a|,
// s |o . a_perp|, with a the cell's principal horizontal axis (the leading eigenvector of
// its offsets' second moments) and s in [0, 1] its anisotropy. Per ordered cell pair (i, j), d =
// c_j - c_i, [B, F, N, N]: kAzimuth (d . e_r(i), d . e_t(i), d_z, |d|); kIsotropic and kPrincipal
// (|d_xy|, d_z, |d|).
torch::Tensor PointInvariants(const torch::Tensor& points);
// local_input: the local spectrum of every point's column (LocalSpectraPerPoint with
// config.local), [B, P, local.feature_dim()], on the points' device; invariant to a turn about
// any vertical axis and to a shift. No gradient flows through it.
torch::Tensor LocalInputs(const torch::Tensor& points, const HiTPRConfig& config);
// x [B, P, F] (LocalInputs), centers [B, N] -> the centres' rows [B, N, F] (what Aggregate
// takes with local_input 2 and 3).
torch::Tensor CentreRows(const torch::Tensor& x, const torch::Tensor& centers);
torch::Tensor CellOffsetInvariants(const torch::Tensor& points, const torch::Tensor& centers,
                                   const torch::Tensor& neighbors, YawInvariance mode);
torch::Tensor PairInvariants(const torch::Tensor& cell_points, YawInvariance mode);

// Cell generation for a batch: points [B, P, 3] -> (centers [B, N], neighbors [B, N, K])
// int64 on the points' device. CPU: the tight C++ implementation of model/cells.h, parallel
// over the batch. CUDA: batched FPS (one arg-max per step for the whole batch) and exact
// squared distances + topk for the kNN.
std::pair<torch::Tensor, torch::Tensor> ComputeCellsTensor(const torch::Tensor& points,
                                                           int num_cells, int k);

}  // namespace hitpr::model::internal
