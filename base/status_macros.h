// Small status-propagation macros (Abseil 20220623 ships none).
//
//   CCBETA_RETURN_IF_ERROR(table.Apply(keys, values));
//   CCBETA_ASSIGN_OR_RETURN(Statement stmt, db.Prepare("SELECT 1"));
//
// Both evaluate their argument once and return the error status unchanged.

#ifndef CCBETA_BASE_STATUS_MACROS_H_
#define CCBETA_BASE_STATUS_MACROS_H_

#include "absl/status/status.h"
#include "absl/status/statusor.h"

#define CCBETA_RETURN_IF_ERROR(expr)                          \
  do {                                                        \
    if (::absl::Status ccbeta_status_ = (expr); !ccbeta_status_.ok()) \
      return ccbeta_status_;                                  \
  } while (false)

#define CCBETA_STATUS_CONCAT_INNER(a, b) a##b
#define CCBETA_STATUS_CONCAT(a, b) CCBETA_STATUS_CONCAT_INNER(a, b)

#define CCBETA_ASSIGN_OR_RETURN(lhs, expr) \
  CCBETA_ASSIGN_OR_RETURN_IMPL(CCBETA_STATUS_CONCAT(ccbeta_statusor_, __LINE__), lhs, expr)

#define CCBETA_ASSIGN_OR_RETURN_IMPL(statusor, lhs, expr) \
  auto statusor = (expr);                                 \
  if (!statusor.ok()) return std::move(statusor).status(); \
  lhs = std::move(statusor).value()

#endif  // CCBETA_BASE_STATUS_MACROS_H_
