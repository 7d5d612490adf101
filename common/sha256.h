#pragma once

// SHA-256 (OpenSSL's libcrypto), incremental. Library hitpr_sha256.

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

namespace hitpr {

class Sha256 {
 public:
  Sha256();
  ~Sha256();
  Sha256(const Sha256&) = delete;
  Sha256& operator=(const Sha256&) = delete;
  void Update(const void* data, std::size_t n);
  std::array<uint8_t, 32> Final();  // once

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

std::string HexDigest(const std::array<uint8_t, 32>& digest);

}  // namespace hitpr
