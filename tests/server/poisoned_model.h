#pragma once

#include <string>

namespace hitpr::server::testing {

// Writes a "tiny" checkpoint whose aggregation weights are NaN (every descriptor it produces
// is NaN) to `path`; false on failure. For the server's "never store a non-finite descriptor"
// tests: no valid input can make the shipped networks do that.
bool WriteNanModel(const std::string& path);

}  // namespace hitpr::server::testing
