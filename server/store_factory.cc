#include "server/store_factory.h"

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/status.h"
#include "server/store_postgres.h"
#include "server/store_sqlite.h"

namespace hitpr::server {

absl::StatusOr<std::unique_ptr<Store>> OpenStore(const StoreOptions& options) {
  if (!options.url.empty()) {
    if (!absl::StartsWith(options.url, "postgresql://") &&
        !absl::StartsWith(options.url, "postgres://")) {
      return absl::InvalidArgumentError(absl::StrCat(
          "store ", RedactUrl(options.url),
          ": expected 'sqlite' or a postgresql://user:password@host:port/database URL"));
    }
    HITPR_ASSIGN_OR_RETURN(auto pg, PostgresStore::Open(options));
    return std::unique_ptr<Store>(std::move(pg));
  }
  HITPR_ASSIGN_OR_RETURN(auto sqlite, SqliteStore::Open(options));
  return std::unique_ptr<Store>(std::move(sqlite));
}

}  // namespace hitpr::server
