#pragma once

// Status helpers shared by every hitpr library. Library code returns absl::Status /
// absl::StatusOr<T>; these macros keep the early-return plumbing to one line.

#include "absl/status/status.h"
#include "absl/status/statusor.h"

#define HITPR_INTERNAL_CONCAT_IMPL(a, b) a##b
#define HITPR_INTERNAL_CONCAT(a, b) HITPR_INTERNAL_CONCAT_IMPL(a, b)

// Evaluates `expr` (an absl::Status) and returns it from the enclosing function if not OK.
#define HITPR_RETURN_IF_ERROR(expr)                                \
  do {                                                             \
    ::absl::Status hitpr_status_internal = (expr);                 \
    if (!hitpr_status_internal.ok()) return hitpr_status_internal; \
  } while (0)

// `HITPR_ASSIGN_OR_RETURN(auto x, F());` evaluates F() (an absl::StatusOr<T>); on error
// returns its status, otherwise moves the value into the declaration `lhs`.
#define HITPR_ASSIGN_OR_RETURN(lhs, expr) \
  HITPR_INTERNAL_ASSIGN_OR_RETURN(HITPR_INTERNAL_CONCAT(hitpr_statusor_, __LINE__), lhs, expr)

#define HITPR_INTERNAL_ASSIGN_OR_RETURN(tmp, lhs, expr) \
  auto tmp = (expr);                                    \
  if (!tmp.ok()) return std::move(tmp).status();        \
  lhs = std::move(tmp).value()
