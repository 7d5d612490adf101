#include "model/train/loss.h"

namespace hitpr::model::train {

torch::Tensor LazyQuadrupletLoss(const torch::Tensor& q, const torch::Tensor& positives,
                                 const torch::Tensor& negatives, const torch::Tensor& other,
                                 double alpha, double beta) {
  auto d_pos = (positives - q.unsqueeze(1)).pow(2).sum(-1).amin(1);        // [B]
  auto d_neg = (negatives - q.unsqueeze(1)).pow(2).sum(-1);                 // [B, N]
  auto d_other = (negatives - other.unsqueeze(1)).pow(2).sum(-1);           // [B, N]
  auto triplet = torch::relu(alpha + d_pos.unsqueeze(1) - d_neg).amax(1);   // lazy: hardest
  auto second = torch::relu(beta + d_pos.unsqueeze(1) - d_other).amax(1);
  return (triplet + second).mean();
}

}  // namespace hitpr::model::train
