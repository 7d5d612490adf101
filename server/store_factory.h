#pragma once

// Opens the store a server is configured with: the one unit that knows every backend, so that
// server/store.h (the interface) includes none of them.

#include <memory>

#include "absl/status/statusor.h"
#include "server/store.h"

namespace hitpr::server {

// SQLite at options.path, or PostgreSQL when options.url is a postgresql:// (or postgres://)
// URL; InvalidArgument naming the URL (its password redacted) for any other scheme.
absl::StatusOr<std::unique_ptr<Store>> OpenStore(const StoreOptions& options);

}  // namespace hitpr::server
