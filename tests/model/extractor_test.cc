#include <gmock/gmock.h>
#include <gtest/gtest.h>
#include <torch/cuda.h>

#include <cmath>
#include <cstdlib>
#include <random>

#include "model/descriptor_extractor.h"
#include "pointcloud/preprocess.h"
#include "pointcloud/synthetic.h"

namespace hitpr::model {
namespace {

using ::testing::HasSubstr;

// HITPR_TEST_DEVICE=cuda:0 runs these on a GPU (scripts/gpu-check.sh).
std::string TestDevice() {
  const char* d = std::getenv("HITPR_TEST_DEVICE");
  return d ? d : "cpu";
}

std::unique_ptr<DescriptorExtractor> Tiny(uint64_t seed = 1, int max_batch = 16) {
  DescriptorExtractorOptions o;
  o.config = "tiny";
  o.seed = seed;
  o.device = TestDevice();
  o.threads = 2;
  o.max_batch = max_batch;
  auto e = DescriptorExtractor::Create(o);
  EXPECT_TRUE(e.ok()) << e.status();
  return std::move(e).value();
}

PointCloud RandomCloud(int n, uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::uniform_real_distribution<float> u(-1.f, 1.f);
  PointCloud c;
  for (int i = 0; i < n; ++i) c.Add(u(rng), u(rng), 0.3f * u(rng));
  return c;
}

float MaxDiff(const float* a, const float* b, int n) {
  float m = 0;
  for (int i = 0; i < n; ++i) m = std::max(m, std::fabs(a[i] - b[i]));
  return m;
}

TEST(ExtractorTest, ShapeAndUnitNorm) {
  auto e = Tiny();
  std::vector<PointCloud> clouds = {RandomCloud(256, 1), RandomCloud(256, 2), RandomCloud(256, 3)};
  auto d = e->Extract(clouds);
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(d->count, 3);
  EXPECT_EQ(d->dim, 64);
  for (int i = 0; i < 3; ++i) {
    double n = 0;
    for (int j = 0; j < 64; ++j) n += d->row(i)[j] * d->row(i)[j];
    EXPECT_NEAR(n, 1.0, 1e-5);
  }
  EXPECT_GT(MaxDiff(d->row(0), d->row(1), 64), 1e-3f);  // different clouds differ
  EXPECT_EQ(e->device(), TestDevice());
  EXPECT_THAT(e->model_version(), ::testing::StartsWith("tiny-"));
}

TEST(ExtractorTest, InvariantToPointOrder) {
  auto e = Tiny();
  PointCloud c = RandomCloud(256, 4);
  std::vector<std::size_t> perm(256);
  for (std::size_t i = 0; i < perm.size(); ++i) perm[i] = i;
  std::shuffle(perm.begin(), perm.end(), std::mt19937_64(5));
  PointCloud s;
  for (std::size_t i : perm) s.AddFrom(c, i);
  auto a = e->Extract({&c, 1});
  auto b = e->Extract({&s, 1});
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_LT(MaxDiff(a->row(0), b->row(0), 64), 1e-5f);
}

TEST(ExtractorTest, AloneEqualsInsideABatchOfEight) {
  auto e = Tiny(1, 3);  // batches of 3: the 8 clouds span three forward passes
  std::vector<PointCloud> clouds;
  for (int i = 0; i < 8; ++i) clouds.push_back(RandomCloud(256, 10 + i));
  auto all = e->Extract(clouds);
  ASSERT_TRUE(all.ok());
  for (int i : {0, 4, 7}) {
    auto one = e->Extract({&clouds[i], 1});
    ASSERT_TRUE(one.ok());
    EXPECT_LT(MaxDiff(one->row(0), all->row(i), 64), 1e-5f) << i;
  }
}

TEST(ExtractorTest, DeterministicAcrossRunsAndInstances) {
  PointCloud c = RandomCloud(256, 20);
  auto a = Tiny(7)->Extract({&c, 1});
  auto b = Tiny(7)->Extract({&c, 1});
  auto other = Tiny(8)->Extract({&c, 1});
  ASSERT_TRUE(a.ok() && b.ok() && other.ok());
  EXPECT_EQ(a->values, b->values);
  EXPECT_NE(a->values, other->values);
}

TEST(ExtractorTest, BadInputIsAStatusNotACrash) {
  auto e = Tiny();
  PointCloud few = RandomCloud(100, 1);
  auto r = e->Extract({&few, 1});
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_THAT(std::string(r.status().message()),
              HasSubstr("cloud 0 has 100 points; the model takes exactly 256"));
  PointCloud nan = RandomCloud(256, 1);
  nan.mutable_xyz()[10] = std::nanf("");
  EXPECT_THAT(std::string(e->Extract({&nan, 1}).status().message()), HasSubstr("point 3"));
  EXPECT_EQ(e->Extract({}).value().count, 0);
}

TEST(ExtractorTest, OptionErrors) {
  DescriptorExtractorOptions o;
  o.config = "tiny";
  o.device = "cuda:0";
  if (!torch::cuda::is_available()) {
    EXPECT_EQ(DescriptorExtractor::Create(o).status().code(),
              absl::StatusCode::kFailedPrecondition);
  }
  o.device = "gpu";
  EXPECT_EQ(DescriptorExtractor::Create(o).status().code(), absl::StatusCode::kInvalidArgument);
  o.device = "cpu";
  o.precision = "bf16";
  EXPECT_THAT(std::string(DescriptorExtractor::Create(o).status().message()),
              HasSubstr("needs a CUDA device"));
  o.precision = "fp32";
  o.max_batch = 0;
  EXPECT_FALSE(DescriptorExtractor::Create(o).ok());
  o.max_batch = 4;
  o.checkpoint = "/nonexistent/model.pt";
  EXPECT_EQ(DescriptorExtractor::Create(o).status().code(), absl::StatusCode::kNotFound);
  o.checkpoint = "";
  o.config = "nope";
  EXPECT_FALSE(DescriptorExtractor::Create(o).ok());
}

}  // namespace
}  // namespace hitpr::model

namespace hitpr::model {
namespace {

// The shipped default checkpoint loads, is the lite configuration in its turn-invariant form,
// and its stored version matches its weights (LoadCheckpoint checks the hash).
TEST(DefaultModelTest, ShippedCheckpointLoads) {
  const std::string path = DefaultCheckpointPath();
  ASSERT_FALSE(path.empty()) << "model/default/hitpr-default.pt not found";
  DescriptorExtractorOptions o;
  o.checkpoint = path;
  o.device = "cpu";
  o.threads = 1;
  auto e = DescriptorExtractor::Create(o);
  ASSERT_TRUE(e.ok()) << e.status();
  // The turn-invariant "isotropic" design, one forward pass per query, with the
  // polar spectrum (8 rings x 11 orders, weight 2) and the local spectra's soft-assignment
  // VLAD (32 words x 5 rings x 8 orders, beta 1000, weight 2.24) appended.
  const std::string name =
      "lite+yaw_invariant=2,polar_rings=8,polar_orders=10,polar_weight_pct=200,local_words=32,"
      "local_rings=5,local_orders=7,local_radius_pct=32,local_weight_pct=224,local_beta=1000";
  EXPECT_EQ((*e)->config().name, name);
  EXPECT_EQ((*e)->config().yaw_invariant, YawInvariance::kIsotropic);
  EXPECT_EQ((*e)->config().query_rotations, 1);
  EXPECT_EQ((*e)->config().polar.rings, 8);
  EXPECT_EQ((*e)->config().local.words, 32);
  EXPECT_EQ((*e)->config().local.beta, 1000);
  EXPECT_EQ((*e)->dim(), 256 + 88 + 32 * 40);
  EXPECT_EQ((*e)->model_version(), name + "-2c8f56fc2829dd44");

  // Turn-invariant by construction: model input turned about z keeps its descriptor, to within
  // 1 % of the distance between two places 40 m apart (synthetic street, bev-disc pipeline).
  const auto scene = pointcloud::MakeStreetScene({});
  auto options = pointcloud::NamedPipeline("bev-disc");
  ASSERT_TRUE(options.ok());
  auto a = pointcloud::Preprocess(pointcloud::ScanScene(scene, 40, 0, 0, {}), *options);
  auto b = pointcloud::Preprocess(pointcloud::ScanScene(scene, 80, 0, 0, {}), *options);
  ASSERT_TRUE(a.ok() && b.ok());
  PointCloud turned = *a;
  pointcloud::RotateAboutZ(turned, 2.3);
  auto d = (*e)->Extract({*a, turned, *b});
  ASSERT_TRUE(d.ok()) << d.status();
  auto dist = [&](int i, int j) {
    double s = 0;
    for (int c = 0; c < d->dim; ++c)
      s += (d->row(i)[c] - d->row(j)[c]) * (d->row(i)[c] - d->row(j)[c]);
    return std::sqrt(s);
  };
  EXPECT_GT(dist(0, 2), 0.05);
  EXPECT_LT(dist(0, 1), 0.01 * dist(0, 2)) << dist(0, 1) << " vs " << dist(0, 2);
}

// The random-weights baseline of a model with local spectra takes the checkpoint's codebook
// (codebook_from), and cannot be made without one.
TEST(DefaultModelTest, RandomNetworkWithTheShippedCodebook) {
  DescriptorExtractorOptions o;
  o.config = "lite";
  o.config_overrides =
      "yaw_invariant=2,polar_rings=8,polar_orders=10,polar_weight_pct=200,local_words=32,"
      "local_rings=5,local_orders=7,local_radius_pct=32,local_weight_pct=224,local_beta=1000";
  o.device = "cpu";
  o.threads = 1;
  auto none = DescriptorExtractor::Create(o);
  ASSERT_FALSE(none.ok());
  EXPECT_NE(none.status().message().find("codebook"), std::string::npos) << none.status();
  o.codebook_from = DefaultCheckpointPath();
  ASSERT_FALSE(o.codebook_from.empty());
  auto e = DescriptorExtractor::Create(o);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ((*e)->dim(), 256 + 88 + 32 * 40);
  const auto scene = pointcloud::MakeStreetScene({});
  auto options = pointcloud::NamedPipeline("bev-disc");
  ASSERT_TRUE(options.ok());
  auto a = pointcloud::Preprocess(pointcloud::ScanScene(scene, 40, 0, 0, {}), *options);
  ASSERT_TRUE(a.ok());
  auto d = (*e)->Extract({*a});
  ASSERT_TRUE(d.ok()) << d.status();
  double local = 0, all = 0;
  for (int c = 0; c < d->dim; ++c) {
    all += d->row(0)[c] * d->row(0)[c];
    if (c >= 256 + 88) local += d->row(0)[c] * d->row(0)[c];
  }
  EXPECT_NEAR(all, 1.0, 1e-5);
  // The local part's share: 2.24^2 / (1 + 2^2 + 2.24^2).
  EXPECT_NEAR(local, 2.24 * 2.24 / (1 + 4 + 2.24 * 2.24), 1e-4);
}

}  // namespace
}  // namespace hitpr::model
