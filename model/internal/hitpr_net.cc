#include "model/internal/hitpr_net.h"

#include <ATen/Parallel.h>

#include <cmath>
#include <cstdlib>

#include "absl/strings/str_cat.h"
#include "absl/types/span.h"
#include "common/status.h"
#include "model/cells.h"
#include "model/local_spectra.h"

namespace hitpr::model::internal {

namespace {

// x [B, P, C], idx [B, M] (int64) -> [B, M, C], gathering along P per batch.
torch::Tensor GatherRows(const torch::Tensor& x, const torch::Tensor& idx) {
  const int64_t b = x.size(0), p = x.size(1), c = x.size(2);
  auto offsets = torch::arange(b, idx.options()).mul_(p).view({b, 1});
  auto flat = (idx.view({b, -1}) + offsets).view(-1);
  auto sizes = idx.sizes().vec();
  sizes.push_back(c);
  return x.reshape({b * p, c}).index_select(0, flat).view(sizes);
}

// The unit azimuth frame of each centre: e_r = c_xy / |c_xy| and e_t = (-e_r.y, e_r.x), both
// [..., 2]. A centre on the axis (|c_xy| < 1e-6) gets a short e_r instead of a NaN.
std::pair<torch::Tensor, torch::Tensor> AzimuthFrame(const torch::Tensor& c) {
  auto xy = c.narrow(-1, 0, 2);
  auto er = xy / xy.norm(2, -1, /*keepdim=*/true).clamp_min(1e-6);
  auto et = torch::stack({-er.select(-1, 1), er.select(-1, 0)}, -1);
  return {er, et};
}

}  // namespace

torch::Tensor LocalInputs(const torch::Tensor& points, const HiTPRConfig& config) {
  // Computed on the CPU, without gradients (a function of the coordinates' lattice, not
  // differentiable), one cloud per task.
  auto pts = points.detach().to(torch::kCPU, torch::kFloat32).contiguous();
  const int64_t b = pts.size(0), p = pts.size(1), dim = config.local.feature_dim();
  auto out = torch::empty({b, p, dim}, torch::kFloat32);
  const float* src = pts.data_ptr<float>();
  float* dst = out.data_ptr<float>();
  at::parallel_for(0, b, 1, [&](int64_t begin, int64_t end) {
    for (int64_t i = begin; i < end; ++i) {
      const std::vector<float> f = LocalSpectraPerPoint(
          absl::MakeConstSpan(src + i * p * 3, static_cast<std::size_t>(p * 3)), config.local);
      std::copy(f.begin(), f.end(), dst + i * p * dim);
    }
  });
  return out.to(points.device(), points.scalar_type());
}

torch::Tensor CentreRows(const torch::Tensor& x, const torch::Tensor& centers) {
  return GatherRows(x, centers);
}

torch::Tensor PointInvariants(const torch::Tensor& points) {
  auto r = points.narrow(-1, 0, 2).norm(2, -1, /*keepdim=*/true);
  return torch::cat({r, points.narrow(-1, 2, 1), points.norm(2, -1, /*keepdim=*/true)}, -1);
}

torch::Tensor CellOffsetInvariants(const torch::Tensor& points, const torch::Tensor& centers,
                                   const torch::Tensor& neighbors, YawInvariance mode) {
  auto c = GatherRows(points, centers);                     // [B, N, 3]
  auto o = GatherRows(points, neighbors) - c.unsqueeze(2);  // [B, N, K, 3]
  auto oxy = o.narrow(-1, 0, 2), oz = o.narrow(-1, 2, 1);
  if (mode == YawInvariance::kAzimuth) {
    auto [er, et] = AzimuthFrame(c);
    auto radial = (oxy * er.unsqueeze(2)).sum(-1, /*keepdim=*/true);
    auto tangential = (oxy * et.unsqueeze(2)).sum(-1, /*keepdim=*/true);
    return torch::cat({radial, tangential, oz}, -1);
  }
  auto iso = torch::cat({oxy.norm(2, -1, true), oz, o.norm(2, -1, true)}, -1);
  if (mode != YawInvariance::kPrincipal) return iso;
  // The cell's principal horizontal axis: the leading eigenvector of the second moments of
  // its offsets, at angle t = atan2(2 cxy, cxx - cyy) / 2; it turns with the cloud (up to a
  // sign, which the absolute values below remove). Its anisotropy
  // s = sqrt((cxx - cyy)^2 + 4 cxy^2) / (cxx + cyy) in [0, 1] weighs the two extra lengths,
  // so they fade to 0 where the axis is undefined (a round cell), and a turn that moves t by
  // rounding noise there moves the features by rounding noise, not by a jump.
  auto ox = oxy.select(-1, 0), oy = oxy.select(-1, 1);  // [B, N, K]
  auto cxx = (ox * ox).mean(-1), cyy = (oy * oy).mean(-1), cxy = (ox * oy).mean(-1);
  auto diff = cxx - cyy;
  auto s = (diff * diff + 4 * cxy * cxy).sqrt() / (cxx + cyy).clamp_min(1e-12);
  auto t = 0.5 * torch::atan2(2 * cxy, diff);
  auto cos_t = t.cos().unsqueeze(-1), sin_t = t.sin().unsqueeze(-1);  // [B, N, 1]
  auto along = (ox * cos_t + oy * sin_t).abs(), across = (oy * cos_t - ox * sin_t).abs();
  auto w = s.unsqueeze(-1);
  return torch::cat({iso, (along * w).unsqueeze(-1), (across * w).unsqueeze(-1)}, -1);
}

torch::Tensor PairInvariants(const torch::Tensor& cell_points, YawInvariance mode) {
  // Built from outer products rather than an explicit [B, N, N, 3] difference tensor: with
  // d = c_j - c_i, d . e(i) = e(i) . c_j - e(i) . c_i.
  auto cxy = cell_points.narrow(-1, 0, 2),
       z = cell_points.narrow(-1, 2, 1);                   // [B, N, 2], [B, N, 1]
  auto dz = z.transpose(1, 2) - z;                         // [B, i, j]
  auto sq = cell_points.pow(2).sum(-1, /*keepdim=*/true);  // [B, N, 1]
  auto dist = (sq + sq.transpose(1, 2) - 2 * torch::bmm(cell_points, cell_points.transpose(1, 2)))
                  .clamp_min(0)
                  .sqrt();  // [B, i, j]
  if (mode == YawInvariance::kAzimuth) {
    auto [er, et] = AzimuthFrame(cell_points);
    auto radial = torch::bmm(er, cxy.transpose(1, 2)) - (er * cxy).sum(-1, /*keepdim=*/true);
    auto tangential = torch::bmm(et, cxy.transpose(1, 2)) - (et * cxy).sum(-1, /*keepdim=*/true);
    return torch::stack({radial, tangential, dz, dist}, 1);  // [B, 4, N, N]
  }
  auto sqxy = cxy.pow(2).sum(-1, /*keepdim=*/true);
  auto dxy =
      (sqxy + sqxy.transpose(1, 2) - 2 * torch::bmm(cxy, cxy.transpose(1, 2))).clamp_min(0).sqrt();
  return torch::stack({dxy, dz, dist}, 1);  // [B, 3, N, N]
}

LinearBnReluImpl::LinearBnReluImpl(int64_t in, int64_t out, bool bias) {
  lin = register_module("lin", torch::nn::Linear(torch::nn::LinearOptions(in, out).bias(bias)));
  bn = register_module("bn", torch::nn::BatchNorm1d(out));
}

torch::Tensor LinearBnReluImpl::forward(const torch::Tensor& x) {
  auto y = lin->forward(x);
  auto shape = y.sizes().vec();
  y = bn->forward(y.reshape({-1, shape.back()}));
  return torch::relu(y).view(shape);
}

ShortRangeImpl::ShortRangeImpl(const HiTPRConfig& c) : d_attn_(c.d_attn), k_(c.k) {
  const int64_t e = c.d_embed, a = c.d_attn;
  q = register_module("q", torch::nn::Linear(e, a));
  k = register_module("k", torch::nn::Linear(e, a));
  v = register_module("v", torch::nn::Linear(e, a));
  delta1 = register_module("delta1", torch::nn::Linear(c.offset_features(), a));
  delta2 = register_module("delta2", torch::nn::Linear(a, a));
  attn1 = register_module("attn1", torch::nn::Linear(a, a));
  attn2 = register_module("attn2", torch::nn::Linear(a, a));
  norm = register_module("norm", torch::nn::LayerNorm(torch::nn::LayerNormOptions({a})));
  out = register_module("out", torch::nn::Linear(a, c.d_short));
}

torch::Tensor ShortRangeImpl::forward(const torch::Tensor& points, const torch::Tensor& feats,
                                      const torch::Tensor& centers, const torch::Tensor& neighbors,
                                      const torch::Tensor& offsets) {
  if (!torch::GradMode::is_enabled() && !is_training()) {
    return ForwardInference(points, feats, centers, neighbors, offsets);
  }
  // Eq. 2, written for autograd. K/V are projected once per point and gathered (equivalent
  // to projecting each neighbour), and the first, linear delta layer splits into per-point
  // terms: W (p_n - p_nk) + b = W p_n - W p_nk + b.
  auto qc = q->forward(GatherRows(feats, centers));                     // [B, N, A]
  auto kp = k->forward(feats), vp = v->forward(feats);                  // [B, P, A]
  auto kg = GatherRows(kp, neighbors), vg = GatherRows(vp, neighbors);  // [B, N, K, A]
  torch::Tensor d1;
  if (offsets.defined()) {
    d1 = delta1->forward(offsets);  // [B, N, K, A]
  } else {
    auto wp = torch::matmul(points, delta1->weight.t());  // [B, P, A]
    d1 = GatherRows(wp, centers).unsqueeze(2) - GatherRows(wp, neighbors) + delta1->bias;
  }
  auto delta = delta2->forward(torch::relu(d1));  // [B, N, K, A]
  auto logits = attn2->forward(torch::relu(attn1->forward(qc.unsqueeze(2) - kg + delta)));
  auto weights = torch::softmax(norm->forward(logits), /*dim=*/2);  // over the K neighbours
  auto s = (weights * (vg + delta)).sum(2);                         // [B, N, A]
  return out->forward(s);
}

torch::Tensor ShortRangeImpl::ForwardInference(const torch::Tensor& points,
                                               const torch::Tensor& feats,
                                               const torch::Tensor& centers,
                                               const torch::Tensor& neighbors,
                                               const torch::Tensor& offsets) {
  const int64_t b = points.size(0), p = points.size(1), n = centers.size(1), kk = k_;
  const int64_t a = d_attn_;
  // Per-point terms, flattened over the batch.
  auto kp = k->forward(feats).reshape({b * p, a});
  auto vp = v->forward(feats).reshape({b * p, a});
  const bool invariant = offsets.defined();
  auto wp =
      invariant ? torch::Tensor() : torch::matmul(points, delta1->weight.t()).reshape({b * p, a});
  auto off =
      invariant ? offsets.reshape({b * n * kk, offsets.size(-1)}).contiguous() : torch::Tensor();
  auto w1t = delta1->weight.t();
  auto base = torch::arange(b, centers.options()).mul_(p).view({b, 1});
  auto cflat = (centers + base).view(-1);                                   // [B N]
  auto nflat = (neighbors.view({b, -1}) + base).view({b * n, kk});          // [B N, K]
  auto qc = q->forward(feats.reshape({b * p, -1}).index_select(0, cflat));  // [B N, A]

  // Chunks of cells: every per-pair buffer is [rows, A] with rows = chunk * K, allocated once
  // and reused (fresh large tensors cost page faults on this hot path).
  const int64_t total = b * n;
  // 4096 rows (8 MB per 512-wide buffer) measured fastest on the 2-core CPU: 380 ms per
  // paper cloud against 617 ms with 16384 rows.
  constexpr int64_t kRows = 4096;
  const int64_t chunk = std::max<int64_t>(1, std::min<int64_t>(total, kRows / kk));
  const int64_t rows = chunk * kk;
  auto opts = points.options();
  if (workspace_.size() != 5 || workspace_[0].size(0) != rows || workspace_[0].size(1) != a ||
      workspace_[0].device() != points.device() || workspace_[0].dtype() != points.dtype()) {
    workspace_.clear();
    for (int i = 0; i < 5; ++i) workspace_.push_back(torch::empty({rows, a}, opts));
  }
  auto result = torch::empty({total, a}, opts);
  auto w2t = delta2->weight.t(), a1t = attn1->weight.t(), a2t = attn2->weight.t();
  for (int64_t start = 0; start < total; start += chunk) {
    const int64_t m = std::min(chunk, total - start);
    const int64_t r = m * kk;
    auto nidx = nflat.narrow(0, start, m).reshape(-1);
    auto cidx = cflat.narrow(0, start, m);
    auto d1 = workspace_[0].narrow(0, 0, r);
    auto delta = workspace_[1].narrow(0, 0, r);
    auto t = workspace_[2].narrow(0, 0, r);
    auto h = workspace_[3].narrow(0, 0, r);
    auto g = workspace_[4].narrow(0, 0, r);
    // delta = W2 relu(W1 p_n - W1 p_nk + b1) + b2, or W2 relu(W1 offsets + b1) + b2
    if (invariant) {
      at::addmm_out(d1, delta1->bias, off.narrow(0, start * kk, r), w1t);
    } else {
      at::index_select_out(d1, wp, 0, nidx);
      d1.view({m, kk, a}).neg_().add_(wp.index_select(0, cidx).unsqueeze(1)).add_(delta1->bias);
    }
    d1.relu_();
    at::addmm_out(delta, delta2->bias, d1, w2t);
    // t = q - k + delta
    at::index_select_out(t, kp, 0, nidx);
    t.view({m, kk, a})
        .neg_()
        .add_(qc.narrow(0, start, m).unsqueeze(1))
        .add_(delta.view({m, kk, a}));
    at::addmm_out(h, attn1->bias, t, a1t);
    h.relu_();
    at::addmm_out(g, attn2->bias, h, a2t);
    auto weights = torch::softmax(
        at::layer_norm(g, {a}, norm->weight, norm->bias, norm->options.eps()).view({m, kk, a}),
        /*dim=*/1);
    // (v + delta), reusing d1's buffer.
    at::index_select_out(d1, vp, 0, nidx);
    d1.add_(delta);
    auto dst = result.narrow(0, start, m);
    at::sum_out(dst, weights.mul_(d1.view({m, kk, a})), {1});
  }
  return out->forward(result).view({b, n, -1});
}

LongRangeBlockImpl::LongRangeBlockImpl(const HiTPRConfig& c)
    : scale_(1.0 / std::sqrt(static_cast<double>(c.d_key))) {
  q = register_module("q",
                      torch::nn::Linear(torch::nn::LinearOptions(c.d_long, c.d_key).bias(false)));
  k = register_module("k",
                      torch::nn::Linear(torch::nn::LinearOptions(c.d_long, c.d_key).bias(false)));
  v = register_module("v", torch::nn::Linear(c.d_long, c.d_value));
  out = register_module("out", LinearBnRelu(c.d_value, c.d_value, /*bias=*/true));
}

torch::Tensor LongRangeBlockImpl::forward(const torch::Tensor& x, const torch::Tensor& bias) {
  // Eq. 3-4: A = softmax(Q K^T / sqrt(D_k) [+ bias]) V across all cells of a cloud.
  auto qx = q->forward(x), kx = k->forward(x), vx = v->forward(x);
  torch::Tensor a;
  if (x.is_cuda()) {
    auto logits = torch::bmm(qx, kx.transpose(1, 2)) * scale_;
    if (bias.defined()) logits = logits + bias;
    auto att = torch::softmax(logits, -1);
    a = torch::bmm(att, vx);
  } else {
    // On the CPU one mm per cloud is 3x faster than bmm (measured at batch 4: 45 vs 143 ms
    // per cloud), whose batched path parallelises badly with OpenBLAS.
    std::vector<torch::Tensor> parts;
    for (int64_t i = 0; i < x.size(0); ++i) {
      auto logits = torch::mm(qx[i], kx[i].t()) * scale_;
      if (bias.defined()) logits = logits + bias[i];
      auto att = torch::softmax(logits, -1);
      parts.push_back(torch::mm(att, vx[i]));
    }
    a = torch::stack(parts);
  }
  // Eq. 5: Lin + BN + ReLU, with a residual connection.
  return x + out->forward(a);
}

absl::Status HiTPRNetImpl::SetInferenceConfig(const HiTPRConfig& c) {
  if (absl::Status s = c.Validate(); !s.ok()) return s;
  if (absl::Status s = InferenceOnlyChange(config_, c); !s.ok()) return s;
  if (LocalCodebookChange(config_, c)) {
    return absl::InvalidArgumentError(absl::StrCat(
        "config '", c.name,
        "': local_words / local_rings / local_orders / local_radius_pct = ", c.local.words, " / ",
        c.local.rings, " / ", c.local.orders, " / ", std::lround(c.local.radius * 100),
        " need a codebook fitted for them (hitpr-model derive --codebook-from DATASET)"));
  }
  if (c.local.words == 0 && local_codebook.defined()) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", c.name,
                     "': local_words = 0, but this network holds a local-spectra codebook; derive "
                     "from the checkpoint it was derived from instead"));
  }
  config_ = c;
  return absl::OkStatus();
}

absl::Status HiTPRNetImpl::SetLocalCodebook(const HiTPRConfig& c,
                                            const std::vector<float>& codebook) {
  if (absl::Status s = c.Validate(); !s.ok()) return s;
  if (absl::Status s = InferenceOnlyChange(config_, c); !s.ok()) return s;
  if (c.local.words == 0 || codebook.size() != static_cast<std::size_t>(c.local.vlad_dim())) {
    return absl::InvalidArgumentError(
        absl::StrCat("config '", c.name, "': a codebook of ", codebook.size(),
                     " values; expected local_words x local_feature_dim = ", c.local.vlad_dim(),
                     " (local_words > 0)"));
  }
  torch::NoGradGuard no_grad;
  auto t = torch::from_blob(const_cast<float*>(codebook.data()),
                            {c.local.words, c.local.feature_dim()}, torch::kFloat32)
               .clone();
  if (local_codebook.defined()) {
    local_codebook.set_data(t.to(local_codebook.device(), local_codebook.dtype()));
  } else {
    local_codebook = register_buffer("local_codebook", t);
  }
  config_ = c;
  return absl::OkStatus();
}

std::vector<float> HiTPRNetImpl::LocalCodebook() const {
  if (!local_codebook.defined()) return {};
  auto c = local_codebook.detach().to(torch::kCPU, torch::kFloat32).contiguous();
  return std::vector<float>(c.data_ptr<float>(), c.data_ptr<float>() + c.numel());
}

HiTPRNetImpl::HiTPRNetImpl(const HiTPRConfig& c) : config_(c) {
  embed1 = register_module("embed1", LinearBnRelu(c.point_features(), c.d_embed, true));
  embed2 = register_module("embed2", LinearBnRelu(c.d_embed, c.d_embed, true));
  srt = register_module("srt", ShortRange(c));
  lrt_in1 = register_module("lrt_in1", LinearBnRelu(c.d_short, c.d_long, false));
  lrt_in2 = register_module("lrt_in2", LinearBnRelu(c.d_long, c.d_long, false));
  for (int m = 0; m < c.num_long_blocks; ++m) {
    blocks.push_back(register_module("lrt_block" + std::to_string(m), LongRangeBlock(c)));
  }
  if (c.yaw_invariant_variant()) {
    // Linear in the pair invariants and without bias (a constant cancels in the softmax).
    pair = register_module(
        "pair", torch::nn::Linear(
                    torch::nn::LinearOptions(c.pair_features(), c.num_long_blocks).bias(false)));
  }
  if (c.pair_bins != 0) {
    // Small random knots, as the linear bias's weights start (and so that an untrained
    // network's invariance test exercises it).
    pair_table =
        register_parameter("pair_table", torch::randn({c.num_long_blocks, c.pair_bins + 1}) * 0.1);
  }
  aggregate = register_module("aggregate", LinearBnRelu(c.d_concat(), c.d_global, false));
  if (c.pool == Pooling::kGeneralisedMean)
    gem_p = register_parameter("gem_p", torch::full({1}, 3.0));
  if (c.pool == Pooling::kNetVlad) {
    const int64_t clusters = HiTPRConfig::kVladClusters;
    const int64_t f = c.pool_features();
    vlad_assign = register_module("vlad_assign", torch::nn::Linear(f, clusters));
    // Centres drawn from N(0, 1 / F), as PointNetVLAD initialises them.
    vlad_centres =
        register_parameter("vlad_centres", torch::randn({clusters, f}) / std::sqrt(double(f)));
    vlad_proj = register_module(
        "vlad_proj",
        torch::nn::Linear(torch::nn::LinearOptions(clusters * f, c.d_global).bias(false)));
    vlad_bn = register_module("vlad_bn", torch::nn::BatchNorm1d(c.d_global));
  }
  if (c.pool == Pooling::kResidualVlad) {
    const int64_t f = c.local.feature_dim();
    rvlad_context = register_module(
        "rvlad_context", torch::nn::Linear(torch::nn::LinearOptions(c.d_global, f).bias(false)));
    torch::NoGradGuard no_grad;
    rvlad_context->weight.zero_();  // at first the features are the spectra themselves
    // Random words on the positive orthant's unit sphere, where the spectra lie (fitted by
    // k-means instead with `train --vlad-init`).
    rvlad_words = register_parameter(
        "rvlad_words",
        torch::nn::functional::normalize(torch::rand({HiTPRConfig::kResidualVladWords, f}),
                                         torch::nn::functional::NormalizeFuncOptions().dim(1)));
    rvlad_log_beta = register_parameter("rvlad_log_beta", torch::full({1}, std::log(10.0)));
  }
  if (c.local_pooled_normalised()) {
    local_bn = register_module("local_bn", torch::nn::BatchNorm1d(c.local.feature_dim()));
  }
  if (c.local.words > 0) {
    // Zeros until fitted (SetLocalCodebook) or loaded from a checkpoint.
    local_codebook =
        register_buffer("local_codebook", torch::zeros({c.local.words, c.local.feature_dim()}));
  }
}

torch::Tensor HiTPRNetImpl::Short(const torch::Tensor& points, const torch::Tensor& centers,
                                  const torch::Tensor& neighbors, const torch::Tensor& local) {
  const YawInvariance mode = config_.yaw_invariant;
  if (mode == YawInvariance::kNone) {
    return srt->forward(points, embed2->forward(embed1->forward(points)), centers, neighbors);
  }
  auto inputs = PointInvariants(points);
  if (config_.local_input == 3) inputs = inputs.narrow(-1, 1, 1).contiguous();  // z alone
  if (config_.local_input != 0)
    inputs = torch::cat({inputs, local.defined() ? local : LocalInputs(points, config_)}, -1);
  auto feats = embed2->forward(embed1->forward(inputs));
  return srt->forward(points, feats, centers, neighbors,
                      CellOffsetInvariants(points, centers, neighbors, mode));
}

torch::Tensor HiTPRNetImpl::PairBias(const torch::Tensor& points, const torch::Tensor& centers) {
  if (!config_.yaw_invariant_variant()) return {};
  auto pairs = PairInvariants(GatherRows(points, centers), config_.yaw_invariant);  // [B, F, N, N]
  const int64_t b = pairs.size(0), f = pairs.size(1), n = pairs.size(2);
  // [M, F] x [B, F, N N] -> [B, M, N, N]
  auto bias = torch::matmul(pair->weight, pairs.view({b, f, n * n})).view({b, -1, n, n});
  if (config_.pair_bins == 0) return bias;
  // The piecewise-linear function of |d_xy| on pair_bins segments over [0, 2]: interpolate
  // between the two knots around each pair's distance (continuous in the distance, so float
  // rounding near a knot moves the bias by a rounding error, not by a step).
  const int bins = config_.pair_bins;
  auto dxy = config_.yaw_invariant == YawInvariance::kAzimuth
                 ? pairs.narrow(1, 0, 2).norm(2, 1)            // radial, tangential
                 : pairs.select(1, 0);                         // |d_xy|
  auto u = (dxy * (bins / 2.0)).clamp(0, bins).reshape({-1});  // [B N N]
  auto lo = u.floor().clamp_max(bins - 1).to(torch::kInt64);
  auto frac = (u - lo.to(u.scalar_type())).unsqueeze(1);
  auto knots = pair_table.t();  // [bins + 1, M]
  auto a = knots.index_select(0, lo), c = knots.index_select(0, lo + 1);
  auto table = (a + (c - a) * frac).view({b, n, n, -1}).permute({0, 3, 1, 2});
  return bias + table;
}

torch::Tensor HiTPRNetImpl::LongRange(const torch::Tensor& short_feats, const torch::Tensor& bias) {
  auto x = lrt_in2->forward(lrt_in1->forward(short_feats));
  std::vector<torch::Tensor> outs;
  for (std::size_t m = 0; m < blocks.size(); ++m) {
    x = blocks[m]->forward(
        x, bias.defined() ? bias.select(1, static_cast<int64_t>(m)) : torch::Tensor());
    outs.push_back(x);
  }
  return torch::cat(outs, /*dim=*/-1);  // Eq. 6: D_L = M * d_value
}

torch::Tensor HiTPRNetImpl::PoolInputs(const torch::Tensor& long_feats,
                                       const torch::Tensor& centre_local) {
  auto x = aggregate->forward(long_feats);  // [B, N, D_G], after ReLU
  if (config_.local_pooled()) {
    TORCH_CHECK(centre_local.defined(),
                "local_input 2/3 or pool=rvlad: the pooling needs the centres' spectra");
    // The centres' spectra beside the transformers' output, batch normalised per component
    // (over the batch and the cells), so that both halves weigh alike at the pooling.
    // The residual VLAD takes the spectra as they are (its words live among them).
    const int64_t b = centre_local.size(0), n = centre_local.size(1), f = centre_local.size(2);
    auto s = config_.local_pooled_normalised()
                 ? local_bn->forward(centre_local.reshape({b * n, f})).view({b, n, f})
                 : centre_local;
    x = torch::cat({x, s}, -1);
  }
  return x;
}

torch::Tensor HiTPRNetImpl::PoolInputs(const torch::Tensor& points, const torch::Tensor& centers,
                                       const torch::Tensor& neighbors) {
  if (config_.local_input == 0)
    return PoolInputs(LongRange(Short(points, centers, neighbors), PairBias(points, centers)));
  auto local = LocalInputs(points, config_);  // once for the embedding and the pooling
  return PoolInputs(LongRange(Short(points, centers, neighbors, local), PairBias(points, centers)),
                    config_.local_pooled() ? GatherRows(local, centers) : torch::Tensor());
}

absl::Status HiTPRNetImpl::InitVlad(const torch::Tensor& rows, uint64_t seed) {
  const bool residual = config_.pool == Pooling::kResidualVlad;
  if (config_.pool != Pooling::kNetVlad && !residual)
    return absl::FailedPreconditionError("InitVlad: the network's pooling is not netvlad or rvlad");
  const int64_t f = config_.pool_features();
  const int64_t clusters = residual ? HiTPRConfig::kResidualVladWords : HiTPRConfig::kVladClusters;
  if (rows.dim() != 2 || rows.size(1) != f || rows.size(0) < clusters) {
    return absl::InvalidArgumentError(
        absl::StrCat("InitVlad: rows are [", rows.dim() > 0 ? rows.size(0) : 0, ", ",
                     rows.dim() > 1 ? rows.size(1) : 0, "]; expected at least ", clusters,
                     " rows of the ", f, " pooled features"));
  }
  // The words are fitted on the spectra where the pooling takes them (local_input 2 and 3),
  // on every feature otherwise; the centres are their rows' means over every feature.
  const int64_t from = config_.local_pooled() ? f - config_.local.feature_dim() : 0;
  auto x = rows.to(torch::kCPU, torch::kFloat32).contiguous();
  auto part = x.narrow(1, from, f - from).contiguous();
  const int dim = static_cast<int>(f - from);
  HITPR_ASSIGN_OR_RETURN(auto words,
                         FitCodebook(absl::MakeConstSpan(part.data_ptr<float>(), part.numel()), dim,
                                     static_cast<int>(clusters), seed));
  auto c = torch::from_blob(words.data(), {clusters, dim}, torch::kFloat32).clone();
  auto d = (part.pow(2).sum(1, true) - 2 * part.matmul(c.t()) + c.pow(2).sum(1).unsqueeze(0))
               .clamp_min(0);  // [M, C]
  auto [sorted, order] = d.topk(2, 1, /*largest=*/false);
  auto nearest = order.select(1, 0);
  // Sharpness: at the median gap between a row's two nearest words, their logits differ by 3
  // (the nearest takes e^3 = 20 times the second's weight).
  const double gap = (sorted.select(1, 1) - sorted.select(1, 0)).median().item<double>();
  const double alpha = 3.0 / std::max(gap, 1e-6);
  torch::NoGradGuard no_grad;
  if (residual) {
    rvlad_words.copy_(c.to(rvlad_words.device()));
    rvlad_log_beta.fill_(std::log(alpha));
    return absl::OkStatus();
  }
  auto centres = torch::zeros({clusters, f});
  centres.index_add_(0, nearest, x);
  auto counts = torch::bincount(nearest, {}, clusters).to(torch::kFloat32).clamp_min(1);
  centres /= counts.unsqueeze(1);
  auto w = torch::zeros({clusters, f});
  w.narrow(1, from, dim).copy_(2 * alpha * c);
  const auto dev = vlad_centres.device();
  vlad_centres.copy_(centres.to(dev));
  vlad_assign->weight.copy_(w.to(dev));
  vlad_assign->bias.copy_((-alpha * c.pow(2).sum(1)).to(dev));
  return absl::OkStatus();
}

torch::Tensor HiTPRNetImpl::Aggregate(const torch::Tensor& long_feats,
                                      const torch::Tensor& centre_local) {
  return Pool(PoolInputs(long_feats, centre_local));
}

torch::Tensor HiTPRNetImpl::Pool(const torch::Tensor& x) {
  namespace F = torch::nn::functional;
  torch::Tensor g;
  if (config_.pool == Pooling::kNetVlad) {
    // NetVLAD: a [B, N, C] = softmax_c(w_c . x_n + b_c); V_c = sum_n a_nc (x_n - mu_c), each
    // V_c L2-normalised (intra-normalisation), the whole C D_G vector L2-normalised, then
    // projected to D_G. A sum over cells of functions of each cell's features: invariant to
    // their order, and to a turn wherever the features are.
    auto a = torch::softmax(vlad_assign->forward(x), -1);  // [B, N, C]
    auto v = torch::matmul(a.transpose(1, 2), x) -         // [B, C, D_G]
             a.sum(1).unsqueeze(-1) * vlad_centres.unsqueeze(0);
    v = F::normalize(v, F::NormalizeFuncOptions().p(2).dim(2).eps(1e-12)).flatten(1);
    v = F::normalize(v, F::NormalizeFuncOptions().p(2).dim(1).eps(1e-12));
    g = vlad_bn->forward(vlad_proj->forward(v));
  } else if (config_.pool == Pooling::kResidualVlad) {
    // f_n = s_n + W_r h_n; a_nw = softmax_w(-beta |f_n - c_w|^2); V_w = sum_n a_nw (f_n - c_w);
    // signed square root (smoothed at 0, so that its gradient stays finite:
    // sign(v) (sqrt(|v| + e) - sqrt(e)), e = 1e-6), each block / max(norm, 0.1), then the
    // whole to unit norm below: LocalVlad's steps (model/local_spectra.h) on learned features.
    const int64_t fd = config_.local.feature_dim();
    auto h = x.narrow(-1, 0, config_.d_global);
    auto f = x.narrow(-1, config_.d_global, fd) + rvlad_context->forward(h);  // [B, N, F]
    auto d = (f.pow(2).sum(-1, true) - 2 * torch::matmul(f, rvlad_words.t()) +
              rvlad_words.pow(2).sum(1).view({1, 1, -1}))
                 .clamp_min(0);                              // [B, N, W]
    auto a = torch::softmax(-rvlad_log_beta.exp() * d, -1);  // [B, N, W]
    auto v = torch::matmul(a.transpose(1, 2), f) -           // [B, W, F]
             a.sum(1).unsqueeze(-1) * rvlad_words.unsqueeze(0);
    constexpr double kEps = 1e-6;
    v = v.sign() * ((v.abs() + kEps).sqrt() - std::sqrt(kEps));
    v = v / v.norm(2, -1, /*keepdim=*/true).clamp_min(0.1);
    g = v.flatten(1);
  } else if (config_.pool == Pooling::kGeneralisedMean) {
    // GeM: (mean_n x^p)^(1/p), p >= 1 (p = 1 is the mean; p -> inf tends to the max).
    auto p = gem_p.clamp_min(1.0);
    g = x.clamp_min(1e-6).pow(p).mean(1).pow(1.0 / p);
  } else {
    g = std::get<0>(x.max(/*dim=*/1));
  }
  return F::normalize(g, F::NormalizeFuncOptions().p(2).dim(1).eps(1e-12));
}

torch::Tensor HiTPRNetImpl::forward(const torch::Tensor& points, const torch::Tensor& centers,
                                    const torch::Tensor& neighbors) {
  if (points.is_cpu() && points.size(0) > 1 && !torch::GradMode::is_enabled() && !is_training()) {
    // CPU inference: one cloud at a time keeps the per-point tensors in cache; batching buys
    // nothing on a CPU whose matrix products are already large (model/README.md: 446 vs
    // 470 ms per paper cloud).
    std::vector<torch::Tensor> out;
    for (int64_t i = 0; i < points.size(0); ++i) {
      out.push_back(
          forward(points.narrow(0, i, 1), centers.narrow(0, i, 1), neighbors.narrow(0, i, 1)));
    }
    return torch::cat(out, 0);
  }
  return Pool(PoolInputs(points, centers, neighbors));
}

std::pair<torch::Tensor, torch::Tensor> ComputeCellsTensor(const torch::Tensor& points,
                                                           int num_cells, int k) {
  const int64_t b = points.size(0), p = points.size(1);
  if (points.device().is_cpu()) {
    auto pts = points.to(torch::kFloat32).contiguous();
    auto centers = torch::empty({b, num_cells}, torch::kInt64);
    auto neighbors = torch::empty({b, num_cells, k}, torch::kInt64);
    const float* base = pts.data_ptr<float>();
    int64_t* cptr = centers.data_ptr<int64_t>();
    int64_t* nptr = neighbors.data_ptr<int64_t>();
    at::parallel_for(0, b, 1, [&](int64_t begin, int64_t end) {
      for (int64_t i = begin; i < end; ++i) {
        Cells cells = ComputeCells(base + i * p * 3, static_cast<int>(p), num_cells, k);
        std::copy(cells.centers.begin(), cells.centers.end(), cptr + i * num_cells);
        std::copy(cells.neighbors.begin(), cells.neighbors.end(), nptr + i * num_cells * k);
      }
    });
    return {centers, neighbors};
  }
  // CUDA: batched over the clouds, one step per centre for the whole batch.
  torch::NoGradGuard no_grad;
  auto pts = points.to(torch::kFloat32);
  auto current = pts.pow(2).sum(-1).argmax(1);  // [B]: farthest from the origin, as on the CPU
  auto min_d = torch::full({b, p}, std::numeric_limits<float>::infinity(), pts.options());
  auto centers = torch::empty({b, num_cells},
                              torch::TensorOptions().dtype(torch::kInt64).device(pts.device()));
  auto batch = torch::arange(b, centers.options());
  for (int s = 0; s < num_cells; ++s) {
    centers.select(1, s).copy_(current);
    auto c = pts.index({batch, current}).unsqueeze(1);  // [B, 1, 3]
    torch::minimum_out(min_d, min_d, (pts - c).pow(2).sum(-1));
    current = min_d.argmax(1);
  }
  auto cpts = GatherRows(pts, centers);  // [B, N, 3]
  // Exact squared differences (not |a|^2 + |b|^2 - 2ab, whose cancellation could put another
  // point before the centre itself), in chunks of cells to bound memory.
  std::vector<torch::Tensor> parts;
  const int64_t chunk = std::max<int64_t>(1, (1 << 24) / std::max<int64_t>(1, b * p * 3));
  for (int64_t s = 0; s < num_cells; s += chunk) {
    const int64_t m = std::min<int64_t>(chunk, num_cells - s);
    auto d = (cpts.narrow(1, s, m).unsqueeze(2) - pts.unsqueeze(1)).pow(2).sum(-1);  // [B, m, P]
    auto idx = std::get<1>(d.topk(k + 1, /*dim=*/-1, /*largest=*/false, /*sorted=*/true));
    parts.push_back(idx.narrow(2, 1, k));
  }
  return {centers, torch::cat(parts, 1)};
}

}  // namespace hitpr::model::internal
