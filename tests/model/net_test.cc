#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include <filesystem>

#include "absl/strings/str_replace.h"
#include "common/strings.h"
#include "model/internal/checkpoint.h"
#include "model/internal/hitpr_net.h"
#include "model/local_spectra.h"
#include "tests/test_support.h"

namespace hitpr::model::internal {
namespace {

using ::testing::HasSubstr;

HiTPRConfig Tiny() { return *NamedConfig("tiny"); }

torch::Tensor RandomPoints(int64_t b, int64_t p, uint64_t seed) {
  torch::manual_seed(seed);
  return torch::rand({b, p, 3}) * 2 - 1;
}

torch::Tensor Describe(HiTPRNet& net, const torch::Tensor& pts) {
  auto [c, n] = ComputeCellsTensor(pts, net->config().num_cells(), net->config().k);
  return net->forward(pts, c, n);
}

TEST(NetTest, ModuleParameterCountEqualsAnalyticCount) {
  for (const char* name : {"paper", "paper-s8", "lite", "tiny"}) {
    HiTPRConfig c = *NamedConfig(name);
    HiTPRNet net(c);
    int64_t n = 0;
    for (const auto& p : net->parameters()) n += p.numel();
    EXPECT_EQ(n, CountParameters(c)) << name;
  }
  // The options that add parameters: the distance-bias knots, the GeM exponent and NetVLAD.
  for (const char* overrides :
       {"yaw_invariant=2,pair_bins=16", "pool=1", "yaw_invariant=1,pool=1,pair_bins=4",
        "yaw_invariant=3", "yaw_invariant=2,pool=2", "yaw_invariant=2,local_input=1",
        "yaw_invariant=1,local_input=1,local_rings=2,local_orders=3,pool=2",
        "yaw_invariant=2,local_input=2,pool=2", "yaw_invariant=2,local_input=2",
        "yaw_invariant=2,local_input=3,pool=2", "yaw_invariant=2,local_input=1,pool=rvlad",
        "yaw_invariant=2,local_input=2,pool=rvlad"}) {
    HiTPRConfig c = *ApplyOverrides(*NamedConfig("tiny"), overrides);
    HiTPRNet net(c);
    int64_t n = 0;
    for (const auto& p : net->parameters()) n += p.numel();
    EXPECT_EQ(n, CountParameters(c)) << overrides;
  }
}

// The principal design's cell features (yaw_invariant 3) against hand computation: a cell whose
// neighbours lie on one line has anisotropy 1, each offset's length along that line and 0
// across it; a cell of four neighbours at the corners of a square has no principal axis, and
// its two extra features are 0; turning the cloud leaves every feature as it was.
TEST(NetTest, PrincipalCellFeaturesMatchAHandComputation) {
  const double a = 0.3;  // the line's direction
  std::vector<float> xyz = {0, 0, 0};
  const std::vector<double> along = {1, -2, 0.5, 3};
  for (double t : along) {
    xyz.insert(xyz.end(), {static_cast<float>(t * std::cos(a)), static_cast<float>(t * std::sin(a)),
                           static_cast<float>(0.1 * t)});
  }
  // Cell 2: centre (10, 0, 0), neighbours at (10 +- 1, +-1, 0).
  xyz.insert(xyz.end(), {10, 0, 0, 11, 1, 0, 9, 1, 0, 9, -1, 0, 11, -1, 0});
  auto points = torch::from_blob(xyz.data(), {1, 10, 3}, torch::kFloat32).clone();
  auto centers = torch::tensor({0, 5}, torch::kInt64).view({1, 2});
  auto neighbors = torch::tensor({1, 2, 3, 4, 6, 7, 8, 9}, torch::kInt64).view({1, 2, 4});
  auto f = CellOffsetInvariants(points, centers, neighbors, YawInvariance::kPrincipal);
  ASSERT_EQ(f.sizes(), (std::vector<int64_t>{1, 2, 4, 5}));
  for (int j = 0; j < 4; ++j) {
    const double t = along[j];
    EXPECT_NEAR(f[0][0][j][0].item<float>(), std::abs(t), 1e-5);                    // |o_xy|
    EXPECT_NEAR(f[0][0][j][1].item<float>(), 0.1 * t, 1e-5);                        // o_z
    EXPECT_NEAR(f[0][0][j][2].item<float>(), std::abs(t) * std::sqrt(1.01), 1e-5);  // |o|
    EXPECT_NEAR(f[0][0][j][3].item<float>(), std::abs(t), 1e-5);                    // along
    EXPECT_NEAR(f[0][0][j][4].item<float>(), 0, 1e-5);                              // across
    EXPECT_NEAR(f[0][1][j][0].item<float>(), std::sqrt(2.0), 1e-5);
    EXPECT_NEAR(f[0][1][j][3].item<float>(), 0, 1e-5);
    EXPECT_NEAR(f[0][1][j][4].item<float>(), 0, 1e-5);
  }
  // Turned by 2 rad about z: the same features.
  const double c = std::cos(2.0), s = std::sin(2.0);
  auto rot = torch::tensor({c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0}, torch::kFloat32).view({3, 3});
  auto turned = CellOffsetInvariants(torch::matmul(points, rot), centers, neighbors,
                                     YawInvariance::kPrincipal);
  EXPECT_LT((turned - f).abs().max().item<float>(), 1e-5);
  // The isotropic design's features are the first three.
  auto iso = CellOffsetInvariants(points, centers, neighbors, YawInvariance::kIsotropic);
  EXPECT_LT((iso - f.narrow(-1, 0, 3)).abs().max().item<float>(), 1e-6);
}

// NetVLAD (pool 2) against scalar loops over the same weights: soft assignment, residual
// sums, intra- and L2-normalisation, projection, batch norm (eval), unit norm. Reordering the
// cells changes nothing.
TEST(NetTest, NetVladAggregationMatchesScalarLoops) {
  HiTPRConfig c = *ApplyOverrides(Tiny(), "yaw_invariant=2,pool=2");
  torch::manual_seed(5);
  HiTPRNet net(c);
  net->eval();
  // Non-trivial batch-norm statistics, so that the eval-mode affine map is exercised.
  torch::NoGradGuard no_grad;
  net->vlad_bn->running_mean.uniform_(-0.1, 0.1);
  net->vlad_bn->running_var.uniform_(0.5, 2.0);
  net->vlad_bn->weight.uniform_(0.5, 1.5);
  net->vlad_bn->bias.uniform_(-0.2, 0.2);
  const int64_t n = c.num_cells(), d = c.d_global, cl = HiTPRConfig::kVladClusters;
  auto long_feats = torch::randn({1, n, c.d_concat()});
  auto got = net->Aggregate(long_feats);
  auto x = net->aggregate->forward(long_feats)[0].to(torch::kDouble);  // [N, D]
  auto w = net->vlad_assign->weight.to(torch::kDouble),
       b = net->vlad_assign->bias.to(torch::kDouble);
  auto mu = net->vlad_centres.to(torch::kDouble);
  auto proj = net->vlad_proj->weight.to(torch::kDouble);
  auto xa = x.accessor<double, 2>(), wa = w.accessor<double, 2>(), mua = mu.accessor<double, 2>();
  auto ba = b.accessor<double, 1>();
  auto pa = proj.accessor<double, 2>();
  std::vector<double> v(cl * d, 0.0);
  for (int64_t i = 0; i < n; ++i) {
    std::vector<double> logit(cl);
    double top = -1e300, sum = 0;
    for (int64_t k = 0; k < cl; ++k) {
      logit[k] = ba[k];
      for (int64_t j = 0; j < d; ++j) logit[k] += wa[k][j] * xa[i][j];
      top = std::max(top, logit[k]);
    }
    for (auto& l : logit) sum += (l = std::exp(l - top));
    for (int64_t k = 0; k < cl; ++k)
      for (int64_t j = 0; j < d; ++j) v[k * d + j] += logit[k] / sum * (xa[i][j] - mua[k][j]);
  }
  double all = 0;
  for (int64_t k = 0; k < cl; ++k) {
    double norm = 0;
    for (int64_t j = 0; j < d; ++j) norm += v[k * d + j] * v[k * d + j];
    norm = std::max(std::sqrt(norm), 1e-12);
    for (int64_t j = 0; j < d; ++j) all += (v[k * d + j] /= norm) * v[k * d + j];
  }
  for (auto& e : v) e /= std::sqrt(all);
  std::vector<double> g(d);
  double gn = 0;
  auto& bn = net->vlad_bn;
  for (int64_t o = 0; o < d; ++o) {
    double y = 0;
    for (int64_t j = 0; j < cl * d; ++j) y += pa[o][j] * v[j];
    g[o] = (y - bn->running_mean[o].item<double>()) /
               std::sqrt(bn->running_var[o].item<double>() + bn->options.eps()) *
               bn->weight[o].item<double>() +
           bn->bias[o].item<double>();
    gn += g[o] * g[o];
  }
  for (int64_t o = 0; o < d; ++o)
    EXPECT_NEAR(got[0][o].item<double>(), g[o] / std::sqrt(gn), 1e-5) << o;
  auto shuffled = long_feats.index_select(1, torch::randperm(n));
  EXPECT_TRUE(torch::allclose(net->Aggregate(shuffled), got, 1e-5, 1e-6));
}

TEST(NetTest, InferencePathEqualsAutogradPath) {
  torch::manual_seed(3);
  HiTPRNet net(Tiny());
  net->eval();
  auto pts = RandomPoints(3, 256, 4);
  torch::Tensor reference, fast;
  reference = Describe(net, pts);  // grad mode on: the autograd formulation
  {
    c10::InferenceMode guard;
    fast = Describe(net, pts);  // chunked, buffer-reusing formulation
  }
  EXPECT_TRUE(reference.requires_grad());
  EXPECT_LT((reference.detach() - fast).abs().max().item<float>(), 1e-5);
  EXPECT_EQ(fast.sizes(), (std::vector<int64_t>{3, 64}));
  auto norms = fast.norm(2, 1);
  EXPECT_LT((norms - 1).abs().max().item<float>(), 1e-5);
  // The yaw-invariant designs feed the position encoding with invariants of 3 or 5 features.
  for (const char* overrides :
       {"yaw_invariant=2", "yaw_invariant=3", "yaw_invariant=2,local_input=1",
        "yaw_invariant=2,local_input=2,pool=2", "yaw_invariant=2,local_input=3",
        "yaw_invariant=2,local_input=1,pool=rvlad"}) {
    torch::manual_seed(3);
    HiTPRNet inv(*ApplyOverrides(Tiny(), overrides));
    inv->eval();
    reference = Describe(inv, pts);
    {
      c10::InferenceMode guard;
      fast = Describe(inv, pts);
    }
    EXPECT_LT((reference.detach() - fast).abs().max().item<float>(), 1e-5) << overrides;
  }
}

// local_input: each cloud of a batch gets LocalSpectraPerPoint of its own points, and the
// embedding's extra input columns get gradients (they are used).
TEST(NetTest, LocalInputsAreEachCloudsPerPointSpectra) {
  HiTPRConfig c =
      *ApplyOverrides(Tiny(), "yaw_invariant=2,local_input=1,local_rings=3,local_orders=2");
  // Points on a coarse lattice, several per column, as the bev-disc input stacks them.
  torch::manual_seed(8);
  auto pts = (torch::randint(-8, 9, {2, 256, 3}) / 10.0).to(torch::kFloat32);
  auto f = LocalInputs(pts, c);
  ASSERT_EQ(f.sizes(), (std::vector<int64_t>{2, 256, 9}));
  for (int64_t b = 0; b < 2; ++b) {
    auto cloud = pts[b].contiguous();
    const std::vector<float> want = LocalSpectraPerPoint(
        absl::MakeConstSpan(cloud.data_ptr<float>(), static_cast<std::size_t>(cloud.numel())),
        c.local);
    auto got = f[b].contiguous();
    ASSERT_EQ(static_cast<std::size_t>(got.numel()), want.size());
    for (std::size_t i = 0; i < want.size(); ++i) ASSERT_EQ(got.data_ptr<float>()[i], want[i]) << i;
  }
  EXPECT_GT(f.abs().sum().item<float>(), 0.f);
  torch::manual_seed(9);
  HiTPRNet net(c);
  net->train();
  auto d = Describe(net, pts);
  (d[0] - d[1]).pow(2).sum().backward();
  auto g = net->embed1->lin->weight.grad();
  ASSERT_TRUE(g.defined());
  EXPECT_EQ(g.size(1), 3 + 9);
  EXPECT_GT(g.narrow(1, 3, 9).abs().sum().item<float>(), 0.f);
}

// k-means initialisation of the NetVLAD pooling: on rows in 16 well-separated clusters of
// their spectrum columns (local_input 2), every row's soft assignment picks its own cluster
// with the most weight, each centre is its cluster's mean over every column, and the
// assignment ignores the transformer columns.
TEST(NetTest, VladInitFitsItsCentresToTheClustersOfThePooledRows) {
  HiTPRConfig c = *ApplyOverrides(
      Tiny(), "yaw_invariant=2,local_input=2,local_rings=3,local_orders=2,pool=netvlad");
  torch::manual_seed(3);
  HiTPRNet net(c);
  const int64_t f = c.pool_features(), spec = c.local.feature_dim(), g = f - spec;
  const int64_t clusters = HiTPRConfig::kVladClusters, per = 20;
  ASSERT_EQ(clusters, 16);
  ASSERT_EQ(spec, 9);
  auto rows = torch::randn({clusters * per, f});
  for (int64_t k = 0; k < clusters; ++k) {
    auto block = rows.narrow(0, k * per, per);
    block.narrow(1, 0, g).add_(static_cast<double>(k));  // cluster means differ there too
    auto s = block.narrow(1, g, spec);
    s.mul_(0.1);
    s.select(1, k % spec).add_(k < spec ? 10.0 : -10.0);
  }
  ASSERT_TRUE(net->InitVlad(rows, 1).ok());
  auto a = torch::softmax(net->vlad_assign->forward(rows), -1);  // [M, C]
  auto [top, word] = a.max(1);
  // The two nearest words' logits differ by 3 at the median gap: here, every row's own word
  // takes about e^3 = 20 times the next one's weight.
  auto two = std::get<0>(a.topk(2, 1));
  EXPECT_GT((two.select(1, 0) / two.select(1, 1)).min().item<float>(), 10.f);
  for (int64_t k = 0; k < clusters; ++k) {
    const int64_t w = word[k * per].item<int64_t>();
    for (int64_t i = 0; i < per; ++i) ASSERT_EQ(word[k * per + i].item<int64_t>(), w) << k;
    for (int64_t j = 0; j < k; ++j) ASSERT_NE(word[j * per].item<int64_t>(), w) << j << " " << k;
    auto mean = rows.narrow(0, k * per, per).mean(0);
    EXPECT_LT((net->vlad_centres[w] - mean).abs().max().item<float>(), 1e-4f) << k;
  }
  EXPECT_EQ(net->vlad_assign->weight.narrow(1, 0, g).abs().max().item<float>(), 0.f);
  // The pooling still makes unit descriptors.
  auto d = Describe(net, (torch::randint(-8, 9, {2, 256, 3}) / 10.0).to(torch::kFloat32));
  EXPECT_NEAR(d.norm(2, 1).min().item<float>(), 1.f, 1e-5f);
  // Rows of another width, too few rows, another pooling.
  EXPECT_EQ(net->InitVlad(torch::randn({100, f + 1}), 1).code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(net->InitVlad(torch::randn({clusters - 1, f}), 1).code(),
            absl::StatusCode::kInvalidArgument);
  HiTPRNet max_pooled(*ApplyOverrides(Tiny(), "yaw_invariant=2,local_input=2,local_rings=3"));
  EXPECT_EQ(max_pooled->InitVlad(rows, 1).code(), absl::StatusCode::kFailedPrecondition);
}

// The residual VLAD with its context map at zero (as it starts) is LocalVlad, the handcrafted
// soft VLAD, of the cell centres' spectra with the network's words and sharpness; a non-zero
// context map moves the features, the descriptor with them, and takes gradients; k-means
// initialisation puts the words on the clusters of the spectra columns and leaves the
// context map at zero.
TEST(NetTest, ResidualVladStartsAsTheHandcraftedVladOfTheCentresSpectra) {
  HiTPRConfig c = *ApplyOverrides(
      Tiny(), "yaw_invariant=2,local_input=1,local_rings=3,local_orders=2,pool=rvlad");
  const int64_t fd = c.local.feature_dim(), words = HiTPRConfig::kResidualVladWords;
  ASSERT_EQ(c.net_dim(), words * fd);
  ASSERT_EQ(c.descriptor_dim(), words * fd);
  torch::manual_seed(4);
  HiTPRNet net(c);
  net->eval();
  EXPECT_EQ(net->rvlad_context->weight.abs().max().item<float>(), 0.f);
  auto pts = (torch::randint(-8, 9, {2, 256, 3}) / 10.0).to(torch::kFloat32);
  auto [centers, neighbors] = ComputeCellsTensor(pts, c.num_cells(), c.k);
  torch::Tensor x, got;
  {
    torch::NoGradGuard no_grad;
    // Words on a few of the centres' own spectra, so that the assignment is not uniform.
    x = net->PoolInputs(pts, centers, neighbors);
    auto s0 = x[0].narrow(1, c.d_global, fd);
    for (int64_t w = 0; w < words; ++w) net->rvlad_words[w].copy_(s0[(w * 7) % s0.size(0)]);
    net->rvlad_log_beta.fill_(std::log(40.0));
    got = net->Pool(x);
  }
  ASSERT_EQ(got.sizes(), (std::vector<int64_t>{2, words * fd}));
  auto codebook = net->rvlad_words.contiguous();
  std::vector<float> book(codebook.data_ptr<float>(),
                          codebook.data_ptr<float>() + codebook.numel());
  for (int64_t b = 0; b < 2; ++b) {
    // The spectra of the centres as LocalInputs computes them (an independent path: the
    // per-point rows gathered here, not through PoolInputs).
    auto spectra = CentreRows(LocalInputs(pts, c), centers)[b].contiguous();
    std::vector<float> feats(spectra.data_ptr<float>(),
                             spectra.data_ptr<float>() + spectra.numel());
    const std::vector<float> want = LocalVlad(feats, static_cast<int>(fd), book, 40.0);
    ASSERT_EQ(static_cast<int64_t>(want.size()), words * fd);
    double worst = 0;
    for (int64_t q = 0; q < words * fd; ++q)
      worst = std::max(worst, std::abs(double(want[q]) - got[b][q].item<double>()));
    EXPECT_LT(worst, 2e-3) << b;
  }
  // The context map moves the features: another descriptor, and gradients reach it and the
  // transformers behind it.
  {
    torch::NoGradGuard no_grad;
    net->rvlad_context->weight.normal_(0, 0.05);
  }
  net->train();
  auto moved = net->forward(pts, centers, neighbors);
  EXPECT_GT((moved.detach() - got).abs().max().item<float>(), 1e-3f);
  moved.pow(3).sum().backward();
  EXPECT_GT(net->rvlad_context->weight.grad().abs().max().item<float>(), 0.f);
  EXPECT_GT(net->rvlad_words.grad().abs().max().item<float>(), 0.f);
  EXPECT_GT(net->rvlad_log_beta.grad().abs().max().item<float>(), 0.f);
  EXPECT_GT(net->aggregate->lin->weight.grad().abs().max().item<float>(), 0.f);
  // k-means: rows in 32 clusters of their spectrum columns.
  HiTPRNet fresh(c);
  const int64_t f = c.pool_features(), per = 10;
  auto rows = torch::randn({words * per, f});
  for (int64_t k = 0; k < words; ++k) {
    auto s = rows.narrow(0, k * per, per).narrow(1, c.d_global, fd);
    s.mul_(0.01);
    s.select(1, k % fd).add_(1.0 + k / fd);
  }
  ASSERT_TRUE(fresh->InitVlad(rows, 1).ok());
  EXPECT_EQ(fresh->rvlad_context->weight.abs().max().item<float>(), 0.f);
  for (int64_t k = 0; k < words; ++k) {
    auto mean = rows.narrow(0, k * per, per).narrow(1, c.d_global, fd).mean(0);
    auto dist = (fresh->rvlad_words - mean.unsqueeze(0)).pow(2).sum(1);
    EXPECT_LT(dist.min().item<float>(), 1e-4f) << k;
  }
  // The sharpness: at the median gap between a row's two nearest words, their logits differ
  // by 3.
  auto spec = rows.narrow(1, c.d_global, fd);
  auto d2 = (spec.unsqueeze(1) - fresh->rvlad_words.detach().unsqueeze(0)).pow(2).sum(-1);
  auto two = std::get<0>(d2.topk(2, 1, /*largest=*/false));
  const double gap = (two.select(1, 1) - two.select(1, 0)).median().item<double>();
  EXPECT_NEAR(std::exp(fresh->rvlad_log_beta.item<double>()) * gap, 3.0, 1e-3);
  EXPECT_EQ(fresh->InitVlad(torch::randn({words - 1, f}), 1).code(),
            absl::StatusCode::kInvalidArgument);
}

// Lazy triplet loss on unit descriptors (the training tool has the full quadruplet loss).
torch::Tensor Triplet(const torch::Tensor& d, double margin) {
  auto q = d[0], pos = d[1], neg = d[2];
  return torch::relu(margin + (q - pos).pow(2).sum() - (q - neg).pow(2).sum());
}

TEST(NetTest, OptimiserStepsReduceATripletLossAndGradientsReachEveryBlock) {
  torch::manual_seed(5);
  HiTPRNet net(Tiny());
  net->train();
  // Query and positive: the same cloud with jitter; negative: another cloud.
  auto base = RandomPoints(1, 256, 6);
  auto other = RandomPoints(1, 256, 7);
  auto batch = torch::cat({base, base + 0.01 * torch::randn_like(base), other}, 0);
  auto [c, n] = ComputeCellsTensor(batch, net->config().num_cells(), net->config().k);
  torch::optim::Adam opt(net->parameters(), torch::optim::AdamOptions(1e-3));
  float first = 0, last = 0;
  for (int step = 0; step < 15; ++step) {
    opt.zero_grad();
    auto loss = Triplet(net->forward(batch, c, n), 0.5);
    if (step == 0) {
      first = loss.item<float>();
      loss.backward();
      for (const auto& p : net->named_parameters()) {
        ASSERT_TRUE(p.value().grad().defined()) << p.key();
        EXPECT_GT(p.value().grad().abs().sum().item<float>(), 0.f) << "no gradient at " << p.key();
      }
    } else {
      loss.backward();
    }
    opt.step();
    last = loss.item<float>();
  }
  EXPECT_GT(first, 0.f);
  EXPECT_LT(last, 0.5f * first);
}

TEST(CheckpointTest, RoundTripKeepsDescriptorsAndVersion) {
  const std::string dir = hitpr::testing::TempDir("ckpt");
  torch::manual_seed(8);
  HiTPRNet net(Tiny());
  net->eval();
  const std::string path = dir + "/tiny.pt";
  ASSERT_TRUE(SaveCheckpoint(net, path, {{"step", "12"}}).ok());
  auto loaded = LoadCheckpoint(path);
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  EXPECT_EQ(loaded->config, Tiny());
  EXPECT_EQ(loaded->version, ModelVersion(net));
  EXPECT_THAT(loaded->version, ::testing::StartsWith("tiny-"));
  EXPECT_EQ(loaded->extra.at("step"), "12");
  loaded->net->eval();
  auto pts = RandomPoints(2, 256, 9);
  c10::InferenceMode guard;
  EXPECT_TRUE(torch::equal(Describe(net, pts), Describe(loaded->net, pts)));
  // Another network has another version.
  HiTPRNet other(Tiny());
  EXPECT_NE(ModelVersion(other), ModelVersion(net));
}

TEST(CheckpointTest, MismatchesNameTheFirstBadKey) {
  const std::string dir = hitpr::testing::TempDir("ckpt_bad");
  HiTPRConfig c = Tiny();
  HiTPRNet net(c);
  ASSERT_TRUE(SaveCheckpoint(net, dir + "/ok.pt").ok());
  HiTPRConfig lite = *NamedConfig("lite");
  auto wrong = LoadCheckpoint(dir + "/ok.pt", &lite);
  EXPECT_EQ(wrong.status().code(), absl::StatusCode::kFailedPrecondition);

  // Archives written by hand: the configuration says tiny, the tensors disagree.
  auto write = [&](const std::string& path, const std::string& skip, const std::string& reshape,
                   bool extra) {
    torch::serialize::OutputArchive a;
    a.write("hitpr__config", c10::IValue(c.ToJson()));
    for (const auto& p : net->named_parameters()) {
      if (p.key() == skip) continue;
      auto t = p.value().detach();
      if (p.key() == reshape) t = torch::zeros({3, 3});
      a.write(absl::StrReplaceAll(p.key(), {{".", "__"}}), t);
    }
    for (const auto& b : net->named_buffers()) {
      a.write(absl::StrReplaceAll(b.key(), {{".", "__"}}), b.value().to(torch::kFloat32), true);
    }
    if (extra) a.write("mystery", torch::zeros({1}));
    a.save_to(path);
  };
  write(dir + "/missing.pt", "srt.attn1.weight", "", false);
  EXPECT_THAT(std::string(LoadCheckpoint(dir + "/missing.pt").status().message()),
              HasSubstr("missing key 'srt.attn1.weight'"));
  write(dir + "/shape.pt", "", "srt.q.weight", false);
  EXPECT_THAT(
      std::string(LoadCheckpoint(dir + "/shape.pt").status().message()),
      HasSubstr("key 'srt.q.weight' has shape [3, 3]; configuration 'tiny' needs [32, 16]"));
  write(dir + "/extra.pt", "", "", true);
  EXPECT_THAT(std::string(LoadCheckpoint(dir + "/extra.pt").status().message()),
              HasSubstr("unexpected key 'mystery'"));
  ASSERT_TRUE(hitpr::WriteStringToFile(dir + "/junk.pt", "garbage").ok());
  EXPECT_THAT(std::string(LoadCheckpoint(dir + "/junk.pt").status().message()),
              HasSubstr("not a readable LibTorch archive"));
  EXPECT_EQ(LoadCheckpoint(dir + "/none.pt").status().code(), absl::StatusCode::kNotFound);
}

}  // namespace
}  // namespace hitpr::model::internal
