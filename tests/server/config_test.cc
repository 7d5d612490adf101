#include "server/config.h"

#include <gmock/gmock.h>
#include <gtest/gtest.h>

#include "common/strings.h"
#include "tests/test_support.h"

namespace hitpr::server {
namespace {

using ::testing::HasSubstr;

absl::StatusOr<LoadedConfig> Load(std::vector<std::string> args,
                                  std::vector<std::pair<std::string, std::string>> env = {}) {
  args.insert(args.begin(), "hitpr-server");
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  return LoadServerConfig(static_cast<int>(argv.size()), argv.data(), env);
}

TEST(ServerConfigTest, DefaultsAndPrecedenceFlagOverEnvOverYaml) {
  auto d = Load({});
  ASSERT_TRUE(d.ok()) << d.status();
  EXPECT_EQ(d->server.listen, "127.0.0.1:50051");
  EXPECT_EQ(d->server.core.data_dir, "./hitpr-data");
  EXPECT_EQ(d->server.max_message_bytes, 16 << 20);
  const std::string dir = hitpr::testing::TempDir("cfg");
  ASSERT_TRUE(
      WriteStringToFile(dir + "/c.yaml", "listen: 0.0.0.0:1\nmax_k: 7\nmax_batch_size: 4\n").ok());
  auto y = Load({"--config", dir + "/c.yaml"});
  ASSERT_TRUE(y.ok()) << y.status();
  EXPECT_EQ(y->server.listen, "0.0.0.0:1");
  EXPECT_EQ(y->server.core.limits.max_k, 7);
  EXPECT_EQ(y->server.core.model.max_batch, 4);
  auto e =
      Load({"--config", dir + "/c.yaml"}, {{"HITPR_MAX_K", "9"}, {"HITPR_DATA_DIR", "/tmp/x"}});
  EXPECT_EQ(e->server.core.limits.max_k, 9);
  EXPECT_EQ(e->server.core.data_dir, "/tmp/x");
  auto f = Load({"--config", dir + "/c.yaml", "--max-k", "11"}, {{"HITPR_MAX_K", "9"}});
  EXPECT_EQ(f->server.core.limits.max_k, 11);
}

// `models`: further models as a YAML list or comma-separated, each a path or random:SEED.
TEST(ServerConfigTest, ModelsListAndReembedRate) {
  const std::string dir = hitpr::testing::TempDir("cfg_models");
  ASSERT_TRUE(WriteStringToFile(dir + "/c.yaml",
                                "model: random\nmodels:\n  - random:2\n  - /m/old.pt\n"
                                "reembed_max_rate: 50\n")
                  .ok());
  auto y = Load({"--config", dir + "/c.yaml"});
  ASSERT_TRUE(y.ok()) << y.status();
  const CoreOptions& core = y->server.core;
  ASSERT_EQ(core.extra_models.size(), 2u);
  EXPECT_EQ(core.extra_models[0].checkpoint, "");
  EXPECT_EQ(core.extra_models[0].seed, 2u);
  EXPECT_EQ(core.extra_models[0].config, "lite");  // model_config's default
  EXPECT_EQ(core.extra_models[1].checkpoint, "/m/old.pt");
  EXPECT_EQ(core.reembed_max_rate, 50);
  auto flag = Load({"--model", "random", "--models", "random:3, random:4"});
  ASSERT_TRUE(flag.ok()) << flag.status();
  ASSERT_EQ(flag->server.core.extra_models.size(), 2u);
  EXPECT_EQ(flag->server.core.extra_models[1].seed, 4u);
  EXPECT_THAT(std::string(Load({"--models", "random:x"}).status().message()),
              HasSubstr("expected 'random:SEED'"));
  EXPECT_THAT(std::string(Load({"--reembed-max-rate", "-1"}).status().message()),
              HasSubstr("reembed-max-rate"));
}

// `store`: sqlite or a postgresql:// URL, whose password never reaches the effective
// configuration (which hitpr-server logs) nor an error.
TEST(ServerConfigTest, StoreUrlAndItsPasswordNeverShown) {
  auto d = Load({});
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->server.core.store, "sqlite");
  auto e = Load({}, {{"HITPR_STORE", "postgresql://hitpr:hunter2-secret@db:5432/maps"}});
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->server.core.store, "postgresql://hitpr:hunter2-secret@db:5432/maps");
  bool listed = false;
  for (const auto& [k, v] : e->effective) {
    EXPECT_EQ(v.find("hunter2"), std::string::npos) << k << " = " << v;
    if (k == "store") {
      listed = true;
      EXPECT_EQ(v, "postgresql://hitpr:***@db:5432/maps");
    }
  }
  EXPECT_TRUE(listed);
  auto q = Load({"--store", "postgresql://db/maps?user=u&password=hunter2-secret&sslmode=require"});
  ASSERT_TRUE(q.ok()) << q.status();
  for (const auto& [k, v] : q->effective) EXPECT_EQ(v.find("hunter2"), std::string::npos) << v;
  auto bad = Load({"--store", "mysql://root:hunter2-secret@db/maps"});
  ASSERT_FALSE(bad.ok());
  EXPECT_THAT(std::string(bad.status().message()), HasSubstr("expected sqlite or a postgresql://"));
  EXPECT_EQ(std::string(bad.status().message()).find("hunter2"), std::string::npos);
}

TEST(ServerConfigTest, BadValuesNameTheSource) {
  EXPECT_THAT(std::string(Load({"--max-k", "zero"}).status().message()), HasSubstr("flag --max-k"));
  EXPECT_THAT(std::string(Load({}, {{"HITPR_PRECISION", "int8"}}).status().message()),
              HasSubstr("HITPR_PRECISION"));
  const std::string dir = hitpr::testing::TempDir("cfg_bad");
  ASSERT_TRUE(WriteStringToFile(dir + "/c.yaml", "lisen: x\n").ok());
  EXPECT_THAT(std::string(Load({"--config", dir + "/c.yaml"}).status().message()),
              HasSubstr("unknown option 'lisen'"));
  EXPECT_FALSE(Load({"--no-such-flag", "1"}).ok());
  // Where an IVF map's exact copy goes: a count of places, 0 = always in memory.
  auto exact = Load({"--index-exact-in-memory-max", "1000"});
  ASSERT_TRUE(exact.ok()) << exact.status();
  EXPECT_EQ(exact->server.core.index_exact_in_memory_max, 1000);
  EXPECT_EQ(Load({})->server.core.index_exact_in_memory_max, 65536);
  EXPECT_THAT(std::string(Load({"--index-exact-in-memory-max", "-1"}).status().message()),
              HasSubstr("--index-exact-in-memory-max"));
}

}  // namespace
}  // namespace hitpr::server
