#include "model/config.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

namespace hitpr::model {
namespace {

using ::testing::HasSubstr;

TEST(ConfigTest, PaperParameterCountWithinOnePercentOfPaper) {
  auto paper = NamedConfig("paper");
  ASSERT_TRUE(paper.ok());
  const double p = static_cast<double>(CountParameters(*paper));
  EXPECT_NEAR(p, 2.72e6, 0.01 * 2.72e6);
  EXPECT_EQ(paper->num_cells(), 1024);
  EXPECT_EQ(paper->d_concat(), 1024);
}

TEST(ConfigTest, FlopCountAgreesWithHandCount) {
  // By hand for paper: 29.4 G multiply-adds, 25.8 G of them in the two 512-wide per-pair MLPs
  // (delta's second layer and the two attention layers: 3 * 512^2 * 1024 cells * 32 pairs).
  const FlopCount f = CountFlops(*NamedConfig("paper"));
  EXPECT_NEAR(f.srt_pairwise, 3.0 * 512 * 512 * 1024 * 32, 1);
  EXPECT_NEAR(f.total_macs() / 1e9, 29.4, 0.3);
  // tau 8 halves the cells: pairwise work halves, LRT attention quarters.
  const FlopCount s8 = CountFlops(*NamedConfig("paper-s8"));
  EXPECT_NEAR(s8.srt_pairwise * 2, f.srt_pairwise, 1);
}

TEST(ConfigTest, JsonRoundTripAndStrictParsing) {
  for (const char* name : {"paper", "paper-s8", "lite", "tiny"}) {
    auto c = NamedConfig(name);
    ASSERT_TRUE(c.ok());
    auto back = HiTPRConfig::FromJson(c->ToJson());
    ASSERT_TRUE(back.ok()) << back.status();
    EXPECT_EQ(*back, *c);
  }
  std::string json = NamedConfig("tiny")->ToJson();
  std::string unknown = json.substr(0, json.size() - 1) + ", \"dropout\": 1}";
  EXPECT_THAT(std::string(HiTPRConfig::FromJson(unknown).status().message()),
              HasSubstr("unknown field 'dropout'"));
  EXPECT_THAT(std::string(HiTPRConfig::FromJson("{\"name\": \"x\"}").status().message()),
              HasSubstr("missing field"));
  EXPECT_FALSE(HiTPRConfig::FromJson("not json").ok());
  EXPECT_FALSE(NamedConfig("huge").ok());
}

// query_rotations is inference-only: absent from the JSON at 1 (older checkpoints parse, and
// their version hash is unchanged), written and read back otherwise, validated, overridable.
TEST(ConfigTest, QueryRotationsIsOptionalInJson) {
  HiTPRConfig c = *NamedConfig("lite");
  EXPECT_EQ(c.query_rotations, 1);
  EXPECT_EQ(c.ToJson().find("query_rotations"), std::string::npos);
  c.query_rotations = 8;
  const std::string json = c.ToJson();
  EXPECT_THAT(json, HasSubstr("\"query_rotations\": 8"));
  auto back = HiTPRConfig::FromJson(json);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->query_rotations, 8);
  EXPECT_EQ(*back, c);
  c.query_rotations = 0;
  EXPECT_THAT(std::string(c.Validate().message()), HasSubstr("query_rotations = 0"));
  auto over = ApplyOverrides(*NamedConfig("tiny"), "query_rotations=4");
  ASSERT_TRUE(over.ok()) << over.status();
  EXPECT_EQ(over->query_rotations, 4);
  EXPECT_FALSE(ApplyOverrides(*NamedConfig("tiny"), "query_rotations=400").ok());
}

// pool and pair_bins are optional too: a configuration without them keeps its JSON (and its
// checkpoints their version hashes); with them they round-trip, and bad values are refused.
TEST(ConfigTest, PoolAndPairBinsAreOptionalInJson) {
  HiTPRConfig c = *NamedConfig("lite");
  const std::string plain = c.ToJson();
  EXPECT_EQ(plain.find("pool"), std::string::npos);
  EXPECT_EQ(plain.find("pair_bins"), std::string::npos);
  auto over = ApplyOverrides(c, "yaw_invariant=2,pool=1,pair_bins=16");
  ASSERT_TRUE(over.ok()) << over.status();
  auto back = HiTPRConfig::FromJson(over->ToJson());
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->pool, Pooling::kGeneralisedMean);
  EXPECT_EQ(back->pair_bins, 16);
  EXPECT_EQ(*back, *over);
  auto no_pairs = ApplyOverrides(c, "pair_bins=16");  // the paper's network has no pair bias
  ASSERT_FALSE(no_pairs.ok());
  EXPECT_THAT(std::string(no_pairs.status().message()), HasSubstr("pair_bins = 16"));
  EXPECT_FALSE(ApplyOverrides(c, "pool=4").ok());
  // The residual VLAD needs the local spectra as input; its descriptor is its words' VLAD.
  auto bare_rvlad = ApplyOverrides(c, "yaw_invariant=2,pool=rvlad");
  ASSERT_FALSE(bare_rvlad.ok());
  EXPECT_THAT(std::string(bare_rvlad.status().message()), HasSubstr("needs local_input"));
  auto rvlad =
      ApplyOverrides(c, "yaw_invariant=2,local_input=1,local_rings=5,local_orders=7,pool=rvlad");
  ASSERT_TRUE(rvlad.ok()) << rvlad.status();
  EXPECT_EQ(rvlad->pool, Pooling::kResidualVlad);
  EXPECT_EQ(*HiTPRConfig::FromJson(rvlad->ToJson()), *rvlad);
  EXPECT_EQ(rvlad->descriptor_dim(), HiTPRConfig::kResidualVladWords * 40);
  EXPECT_THAT(rvlad->ShortId(), HasSubstr("rvlad-pool"));
  auto vlad = ApplyOverrides(c, "yaw_invariant=2,pool=2");  // NetVLAD
  ASSERT_TRUE(vlad.ok()) << vlad.status();
  EXPECT_EQ(HiTPRConfig::FromJson(vlad->ToJson())->pool, Pooling::kNetVlad);
  EXPECT_FALSE(ApplyOverrides(c, "yaw_invariant=2,pair_bins=-1").ok());
  // The designs: 0 (paper) to 3 (principal).
  auto principal = ApplyOverrides(c, "yaw_invariant=3");
  ASSERT_TRUE(principal.ok()) << principal.status();
  EXPECT_EQ(principal->offset_features(), 5);
  EXPECT_EQ(CountParameters(*principal),
            CountParameters(*ApplyOverrides(c, "yaw_invariant=2")) + 2 * principal->d_attn);
  auto four = ApplyOverrides(c, "yaw_invariant=4");
  ASSERT_FALSE(four.ok());
  EXPECT_THAT(std::string(four.status().message()), HasSubstr("yaw_invariant = 4"));
}

// The JSON form is the checkpoints' identity: a configuration with every optional part on, as
// the shipped default's was written, reads back and writes out byte for byte (so its version
// hash stays), and the nested options hold what the keys say.
TEST(ConfigTest, EveryPartRoundTripsItsJsonExactly) {
  const std::string json =
      "{\"name\": \"lite+yaw_invariant=2\", \"num_points\": 4096, \"tau\": 8, \"k\": 16, "
      "\"d_embed\": 64, \"d_attn\": 128, \"d_short\": 64, \"d_long\": 128, \"d_key\": 64, "
      "\"d_value\": 128, \"num_long_blocks\": 4, \"d_global\": 256, \"query_rotations\": 8, "
      "\"yaw_invariant\": 2, \"pool\": 1, \"pair_bins\": 4, \"polar_rings\": 8, "
      "\"polar_orders\": 10, \"polar_weight_pct\": 200, \"local_words\": 40, "
      "\"local_rings\": 4, \"local_orders\": 5, \"local_radius_pct\": 32, "
      "\"local_weight_pct\": 224, \"local_beta\": 30}";
  auto c = HiTPRConfig::FromJson(json);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->ToJson(), json);
  EXPECT_EQ(c->yaw_invariant, YawInvariance::kIsotropic);
  EXPECT_EQ(c->pool, Pooling::kGeneralisedMean);
  EXPECT_DOUBLE_EQ(c->polar.weight, 2.0);
  EXPECT_DOUBLE_EQ(c->local.weight, 2.24);
  EXPECT_DOUBLE_EQ(c->local.radius, 0.32);
  EXPECT_EQ(c->local.beta, 30);
  EXPECT_EQ(c->polar.dim(), 88);
  EXPECT_EQ(c->local.feature_dim(), 24);
  EXPECT_EQ(c->descriptor_dim(), 256 + 88 + 960);
  EXPECT_EQ(c->ShortId(), "lite isotropic gem-pool +polar 8x11 +local 40x24 (1304-d)");
  // A weight that is not a whole percent has no JSON form: refused, naming it.
  HiTPRConfig bad = *c;
  bad.local.weight = 2.245;
  EXPECT_THAT(std::string(bad.Validate().message()), HasSubstr("local weight = 2.245"));
  // The enums by name in overrides, as by number.
  auto named = ApplyOverrides(*NamedConfig("lite"), "yaw_invariant=principal,pool=netvlad");
  ASSERT_TRUE(named.ok()) << named.status();
  EXPECT_EQ(named->yaw_invariant, YawInvariance::kPrincipal);
  EXPECT_EQ(named->pool, Pooling::kNetVlad);
  EXPECT_EQ(NamedConfig("paper")->ShortId(), "paper (1024-d)");
}

TEST(ConfigTest, ValidateRejectsInconsistentShapes) {
  HiTPRConfig c = *NamedConfig("tiny");
  c.tau = 7;  // 256 is not divisible by 7
  EXPECT_THAT(std::string(c.Validate().message()), HasSubstr("not divisible"));
  c = *NamedConfig("tiny");
  c.d_value = 8;
  EXPECT_FALSE(c.Validate().ok());
  c = *NamedConfig("tiny");
  c.k = 0;
  EXPECT_FALSE(c.Validate().ok());
}

}  // namespace
}  // namespace hitpr::model
