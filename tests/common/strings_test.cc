#include "common/strings.h"

#include <gtest/gtest.h>

#include "tests/test_support.h"

namespace hitpr {
namespace {

TEST(StringsTest, ParseNumbers) {
  EXPECT_DOUBLE_EQ(*ParseDouble("1.5", "x"), 1.5);
  EXPECT_FALSE(ParseDouble("1.5abc", "x").ok());
  EXPECT_NE(ParseDouble("", "field k").status().message().find("field k"), std::string::npos);
  EXPECT_EQ(*ParseInt("-42", "n"), -42);
  EXPECT_FALSE(ParseInt("4.2", "n").ok());
}

TEST(StringsTest, FileRoundTripAndMissingFile) {
  const std::string dir = testing::TempDir("strings");
  ASSERT_TRUE(WriteStringToFile(dir + "/a", std::string("ab\0c", 4)).ok());
  EXPECT_EQ(*ReadFileToString(dir + "/a"), std::string("ab\0c", 4));
  auto missing = ReadFileToString(dir + "/nope");
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kNotFound);
  EXPECT_NE(missing.status().message().find(dir + "/nope"), std::string::npos);
}

TEST(StringsTest, SplitWhitespace) {
  auto v = SplitWhitespace("  a \t b\r\nc ");
  ASSERT_EQ(v.size(), 3u);
  EXPECT_EQ(v[2], "c");
}

}  // namespace
}  // namespace hitpr
