#pragma once

#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <optional>
#include <string>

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

// A CA (ca.crt), a server certificate for localhost/127.0.0.1 (server.crt/.key) and a client
// certificate (client.crt/.key) in `dir`, made by the openssl binary. False when that fails
// (openssl missing); the log is dir/openssl.log.
inline bool MakeTestCertificates(const std::string& dir) {
  const std::string cmd =
      "cd '" + dir +
      "' && ("
      "openssl req -x509 -newkey rsa:2048 -nodes -days 2 -subj /CN=hitpr-test-ca -keyout ca.key "
      "-out ca.crt && "
      "openssl req -newkey rsa:2048 -nodes -subj /CN=localhost -keyout server.key -out server.csr "
      "&& "
      "printf 'subjectAltName=DNS:localhost,IP:127.0.0.1' > san.ext && "
      "openssl x509 -req -in server.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 2 -extfile "
      "san.ext "
      "-out server.crt && "
      "openssl req -newkey rsa:2048 -nodes -subj /CN=robot -keyout client.key -out client.csr && "
      "openssl x509 -req -in client.csr -CA ca.crt -CAkey ca.key -CAcreateserial -days 2 -out "
      "client.crt"
      ") > openssl.log 2>&1";
  return std::system(cmd.c_str()) == 0;
}

}  // namespace hitpr::testing

#define HITPR_REQUIRE_SHARED_DATA(var)                                                 \
  auto var##_opt = ::hitpr::testing::SharedDataDir();                                  \
  if (!var##_opt) GTEST_SKIP() << "../shared/data is absent; skipping real-data test"; \
  const std::string var = *var##_opt
