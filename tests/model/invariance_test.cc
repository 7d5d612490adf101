// Yaw invariance by construction (model/README.md, "Yaw-invariant variants"): real kitti-bev
// frames turned by random yaws about the sensor's z axis, through the whole path (disc crop,
// rotation-invariant resampling, cylinder clip, cells, network, polar and local spectra), give
// the descriptor of the unturned frame to within 1 % of the median distance between different
// places; the paper's network (yaw_invariant 0) does not, which shows that the check can fail.

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>

#include "model/descriptor_extractor.h"
#include "pointcloud/dataset.h"
#include "pointcloud/preprocess.h"
#include "tests/test_support.h"

namespace hitpr::model {
namespace {

double Distance(const float* a, const float* b, int dim) {
  double s = 0;
  for (int i = 0; i < dim; ++i) s += (static_cast<double>(a[i]) - b[i]) * (a[i] - b[i]);
  return std::sqrt(s);
}

struct Ratios {
  double worst = 0, median_between = 0;
};

// Frames 0, 50, 100, ... of 06: their turned copies against themselves, and the median
// distance between two different frames.
Ratios TurnedAgainstUnturned(const std::string& data, const std::string& overrides) {
  auto ds = pointcloud::OpenDataset(pointcloud::DatasetFormat::kKittiBev, data + "/kitti-bev/06");
  EXPECT_TRUE(ds.ok()) << ds.status();
  DescriptorExtractorOptions o;
  o.config = "lite";
  o.config_overrides = overrides;
  o.codebook_from = DefaultCheckpointPath();  // for the local spectra's codebook
  o.device = "cpu";
  o.threads = 2;
  auto extractor = DescriptorExtractor::Create(o);
  EXPECT_TRUE(extractor.ok()) << extractor.status();
  auto pipeline = pointcloud::PipelineForInput("bev-disc", ds->cloud_format);
  EXPECT_TRUE(pipeline.ok());
  pipeline->num_points = static_cast<std::size_t>((*extractor)->config().num_points);
  std::mt19937_64 rng(3);
  std::vector<PointCloud> plain, turned;
  for (std::size_t f = 0; f < ds->frames.size() && plain.size() < 12; f += 50) {
    auto cloud = pointcloud::ReadFrame(*ds, ds->frames[f]);
    EXPECT_TRUE(cloud.ok()) << cloud.status();
    PointCloud t = *cloud;
    pointcloud::RotateAboutZ(t, std::uniform_real_distribution<double>(0, 2 * M_PI)(rng));
    plain.push_back(*pointcloud::Preprocess(*cloud, *pipeline));
    turned.push_back(*pointcloud::Preprocess(t, *pipeline));
  }
  auto a = (*extractor)->Extract(plain);
  auto b = (*extractor)->Extract(turned);
  EXPECT_TRUE(a.ok() && b.ok());
  const int dim = a->dim;
  std::vector<double> between;
  for (int i = 0; i < a->count; ++i)
    for (int j = i + 1; j < a->count; ++j) between.push_back(Distance(a->row(i), a->row(j), dim));
  std::nth_element(between.begin(), between.begin() + between.size() / 2, between.end());
  Ratios r;
  r.median_between = between[between.size() / 2];
  for (int i = 0; i < a->count; ++i)
    r.worst = std::max(r.worst, Distance(a->row(i), b->row(i), dim));
  return r;
}

TEST(YawInvarianceTest, TurnedRealFramesKeepTheirDescriptor) {
  HITPR_REQUIRE_SHARED_DATA(data);
  for (const char* variant :
       {"yaw_invariant=1", "yaw_invariant=2", "yaw_invariant=2,pool=1,pair_bins=16",
        "yaw_invariant=3", "yaw_invariant=2,pool=2",
        "yaw_invariant=2,local_input=1,local_rings=5,local_orders=7,local_radius_pct=32",
        "yaw_invariant=2,local_input=2,local_rings=5,local_orders=7,local_radius_pct=32,pool=2",
        "yaw_invariant=2,local_input=1,local_rings=5,local_orders=7,local_radius_pct=32,"
        "pool=rvlad",
        "yaw_invariant=2,polar_rings=8,polar_orders=10,polar_weight_pct=200",
        "yaw_invariant=2,polar_rings=8,polar_orders=10,polar_weight_pct=200,local_words=32,"
        "local_rings=5,local_orders=7,local_radius_pct=32,local_weight_pct=224",
        "yaw_invariant=2,polar_rings=8,polar_orders=10,polar_weight_pct=200,local_words=32,"
        "local_rings=5,local_orders=7,local_radius_pct=32,local_weight_pct=224,local_beta=1000"}) {
    const Ratios r = TurnedAgainstUnturned(data, variant);
    EXPECT_LE(r.worst, 0.01 * r.median_between) << variant;
  }
  const Ratios paper = TurnedAgainstUnturned(data, "");
  EXPECT_GT(paper.worst, 0.1 * paper.median_between) << "the check could not fail";
}

}  // namespace
}  // namespace hitpr::model
