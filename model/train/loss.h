#pragma once

// The lazy quadruplet loss exactly as PointNetVLAD's official code computes it, on unit
// descriptors with squared L2 distances:
//   d_pos = min_p |q - p|^2                                (the best positive)
//   L = max_j [alpha + d_pos - |q - n_j|^2]_+ + max_j [beta + d_pos - |n* - n_j|^2]_+
// with n* the other negative; alpha = 0.5, beta = 0.2. Internal to model/ (torch).

#include <torch/torch.h>

namespace hitpr::model::train {

// q [B, D], positives [B, P, D], negatives [B, N, D], other [B, D] -> scalar mean over B.
torch::Tensor LazyQuadrupletLoss(const torch::Tensor& q, const torch::Tensor& positives,
                                 const torch::Tensor& negatives, const torch::Tensor& other,
                                 double alpha = 0.5, double beta = 0.2);

}  // namespace hitpr::model::train
