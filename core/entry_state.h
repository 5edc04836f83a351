// `EntryState` is everything the service keeps for one estimated quantity (one
// Q-value, one cell of a table): the estimate itself, what the last update did
// to it, and the state the step-size rule carries from one update to the next.
//
// An entry is exactly one 64-byte cache line, so an update of a random key
// touches one line. Tables hold entries as one contiguous array of these
// (array of structs): see docs/PERFORMANCE.md for the measurement behind that
// choice.
//
// Plain data, no invariants enforced here; `EstimatorTable` owns the updates.

#ifndef CCBETA_CORE_ENTRY_STATE_H_
#define CCBETA_CORE_ENTRY_STATE_H_

#include <cstdint>

namespace ccbeta {

struct alignas(64) EntryState {
  // The current estimate Q_i.
  double estimate = 0.0;
  // The step size beta_i used by the last update; 0 before the first.
  double beta = 0.0;
  // The error autocorrelation cc_i computed by the last update (ccBeta only;
  // other rules leave it 0).
  double cc = 0.0;
  // Exponentially weighted variance of the returns, weighted by the entry's own
  // step sizes: var_i = (1 - beta_i) * (var_{i-1} + beta_i * D_i^2). With
  // beta_i = 1/i this is exactly the population variance of the returns seen
  // so far; with a fixed beta it is the usual EW variance of the same window
  // the estimate averages over.
  double variance = 0.0;
  // Number of updates applied to this entry.
  uint64_t count = 0;
  // State owned by the step-size rule, meaning fixed per rule. ccBeta:
  // [0] sum_square_err_i, [1] sum_product_i, [2] the previous (normalised)
  // error D_i or sgn(D_i). Fixed and reducing beta use none of it.
  double rule_state[3] = {0.0, 0.0, 0.0};
};

static_assert(sizeof(EntryState) == 64, "EntryState must stay one cache line");

// The largest magnitude of a value (a return), an initial estimate and a
// restored estimate. Beyond it an update could overflow: D = z - Q is up to
// twice it, D^2 must stay finite through ccBeta's sums even with k = 1 over
// 2^64 updates (2^64 * (2e100)^2 < 1e308), and so must the variance. No
// entry state can then become infinite or NaN.
inline constexpr double kMaxMagnitude = 1e100;

}  // namespace ccbeta

#endif  // CCBETA_CORE_ENTRY_STATE_H_
