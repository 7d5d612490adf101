#pragma once

// Training losses. Internal to model/ (torch).
//
// The lazy quadruplet loss exactly as PointNetVLAD's official code computes it, on unit
// descriptors with squared L2 distances:
//   d_pos = min_p |q - p|^2                                (the best positive)
//   L = max_j [alpha + d_pos - |q - n_j|^2]_+ + max_j [beta + d_pos - |n* - n_j|^2]_+
// with n* the other negative; alpha = 0.5, beta = 0.2.
//
// In-batch losses use every pair of a batch of B descriptors. `relation` [B, B] (int8) says
// what each pair is: 1 the same place (a positive), -1 different places (a negative), 0 a pair
// to ignore (the diagonal, and pairs between the positive and the negative radius). An anchor
// counts only when it has a positive and a negative; the loss is the mean over those anchors
// (0, still differentiable, when there is none).
//
// Multi-similarity (Wang et al., CVPR 2019) on cosine similarities S = d d^T of unit
// descriptors. Mining keeps, for anchor i, the negatives n with S_in + eps > min_p S_ip and
// the positives p with S_ip - eps < max_n S_in; then
//   L_i = 1/alpha log(1 + sum_p exp(-alpha (S_ip - lambda)))
//       + 1/beta  log(1 + sum_n exp( beta (S_in - lambda)))
// over the kept pairs (alpha 2, beta 50, lambda 0.5, eps 0.1, as its authors use).
//
// Batch-hard triplet (Hermans et al. 2017, as MinkLoc3D trains): Euclidean distances,
//   L_i = [margin + max_p |d_i - d_p| - min_n |d_i - d_n|]_+.

#include <torch/torch.h>

namespace hitpr::model::train {

// q [B, D], positives [B, P, D], negatives [B, N, D], other [B, D] -> scalar mean over B.
torch::Tensor LazyQuadrupletLoss(const torch::Tensor& q, const torch::Tensor& positives,
                                 const torch::Tensor& negatives, const torch::Tensor& other,
                                 double alpha = 0.5, double beta = 0.2);

struct MultiSimilarityParams {
  double alpha = 2.0, beta = 50.0, lambda = 0.5, eps = 0.1;
};

// d [B, D] unit descriptors, relation [B, B] int8 -> scalar.
torch::Tensor MultiSimilarityLoss(const torch::Tensor& d, const torch::Tensor& relation,
                                  const MultiSimilarityParams& p = {});
torch::Tensor BatchHardTripletLoss(const torch::Tensor& d, const torch::Tensor& relation,
                                   double margin = 0.2);

}  // namespace hitpr::model::train
