#pragma once

#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>
#include <unistd.h>

namespace hitpr::testing {

// The real-data folder (../shared/data beside the checkout, or $HITPR_SHARED_DATA), or
// nullopt when it is absent: tests that need it GTEST_SKIP() then.
inline std::optional<std::string> SharedDataDir() {
  const char* env = std::getenv("HITPR_SHARED_DATA");
  std::string dir = env ? env : HITPR_DEFAULT_SHARED_DATA;
  std::error_code ec;
  if (std::filesystem::is_directory(dir, ec)) return dir;
  return std::nullopt;
}

// A fresh, empty temporary directory for one test.
inline std::string TempDir(const std::string& name) {
  auto dir = std::filesystem::temp_directory_path() /
             ("hitpr_test_" + name + "_" + std::to_string(::getpid()));
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

}  // namespace hitpr::testing

#define HITPR_REQUIRE_SHARED_DATA(var)                                         \
  auto var##_opt = ::hitpr::testing::SharedDataDir();                          \
  if (!var##_opt) GTEST_SKIP() << "../shared/data is absent; skipping real-data test"; \
  const std::string var = *var##_opt
