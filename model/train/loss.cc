#include "model/train/loss.h"

#include <limits>

namespace hitpr::model::train {

torch::Tensor LazyQuadrupletLoss(const torch::Tensor& q, const torch::Tensor& positives,
                                 const torch::Tensor& negatives, const torch::Tensor& other,
                                 double alpha, double beta) {
  auto d_pos = (positives - q.unsqueeze(1)).pow(2).sum(-1).amin(1);        // [B]
  auto d_neg = (negatives - q.unsqueeze(1)).pow(2).sum(-1);                // [B, N]
  auto d_other = (negatives - other.unsqueeze(1)).pow(2).sum(-1);          // [B, N]
  auto triplet = torch::relu(alpha + d_pos.unsqueeze(1) - d_neg).amax(1);  // lazy: hardest
  auto second = torch::relu(beta + d_pos.unsqueeze(1) - d_other).amax(1);
  return (triplet + second).mean();
}

namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

// The mean of per_anchor over the anchors with a positive and a negative.
torch::Tensor MeanOverValidAnchors(const torch::Tensor& per_anchor, const torch::Tensor& pos,
                                   const torch::Tensor& neg, const torch::Tensor& d) {
  auto valid = pos.any(1).logical_and(neg.any(1));
  const int64_t n = valid.sum().item<int64_t>();
  if (n == 0) return d.sum() * 0;
  return torch::where(valid, per_anchor, torch::zeros_like(per_anchor)).sum() /
         static_cast<double>(n);
}

// log(1 + sum over kept of exp(x)) per row, exactly 0 for a row with nothing kept.
torch::Tensor LogOnePlusSumExp(const torch::Tensor& x, const torch::Tensor& keep) {
  auto masked = torch::where(keep, x, torch::full_like(x, -kInf));
  auto with_one = torch::cat({torch::zeros({x.size(0), 1}, x.options()), masked}, 1);
  return torch::logsumexp(with_one, 1);
}

}  // namespace

torch::Tensor MultiSimilarityLoss(const torch::Tensor& d, const torch::Tensor& relation,
                                  const MultiSimilarityParams& p) {
  auto s = torch::matmul(d, d.t());
  auto pos = relation.eq(1), neg = relation.eq(-1);
  auto sd = s.detach();
  auto min_pos = torch::where(pos, sd, torch::full_like(sd, kInf)).amin(1, /*keepdim=*/true);
  auto max_neg = torch::where(neg, sd, torch::full_like(sd, -kInf)).amax(1, /*keepdim=*/true);
  auto keep_neg = neg.logical_and(sd + p.eps > min_pos);
  auto keep_pos = pos.logical_and(sd - p.eps < max_neg);
  auto pos_term = LogOnePlusSumExp(-p.alpha * (s - p.lambda), keep_pos) / p.alpha;
  auto neg_term = LogOnePlusSumExp(p.beta * (s - p.lambda), keep_neg) / p.beta;
  return MeanOverValidAnchors(pos_term + neg_term, pos, neg, d);
}

torch::Tensor BatchHardTripletLoss(const torch::Tensor& d, const torch::Tensor& relation,
                                   double margin) {
  auto sq = d.pow(2).sum(1);
  auto d2 = (sq.unsqueeze(1) + sq.unsqueeze(0) - 2 * torch::matmul(d, d.t())).clamp_min(1e-12);
  auto dist = d2.sqrt();
  auto pos = relation.eq(1), neg = relation.eq(-1);
  auto hardest_pos = torch::where(pos, dist, torch::full_like(dist, -kInf)).amax(1);
  auto hardest_neg = torch::where(neg, dist, torch::full_like(dist, kInf)).amin(1);
  auto per_anchor = torch::relu(margin + hardest_pos - hardest_neg);
  // Anchors without a positive or a negative give inf/nan here; they are masked out.
  per_anchor =
      torch::where(pos.any(1).logical_and(neg.any(1)), per_anchor, torch::zeros_like(per_anchor));
  return MeanOverValidAnchors(per_anchor, pos, neg, d);
}

}  // namespace hitpr::model::train
