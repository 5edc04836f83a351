// Test helper: one rule's steps on a sequence of returns, through a one-entry
// EstimatorTable (the kernel the service runs).

#ifndef CCBETA_TESTS_CORE_FEED_H_
#define CCBETA_TESTS_CORE_FEED_H_

#include <cstdint>
#include <vector>

#include "core/estimator_table.h"
#include "core/step_size_rule.h"
#include "gtest/gtest.h"

namespace ccbeta::testing {

// Every step of one entry: Q_i, beta_i and cc_i, and the entry at the end.
struct Trace {
  std::vector<double> estimates, betas, ccs;
  EntryState last;
};

// Feeds `returns` one at a time to a one-entry table and records every step.
inline Trace Feed(const StepSizeRule& rule, const std::vector<double>& returns,
                  double initial_estimate = 0.0) {
  absl::StatusOr<EstimatorTable> table = EstimatorTable::Create(1, rule, initial_estimate);
  EXPECT_TRUE(table.ok()) << table.status();
  Trace trace;
  for (double z : returns) {
    const uint64_t key = 0;
    EXPECT_TRUE(table->Apply({&key, 1}, {&z, 1}).ok());
    trace.estimates.push_back(table->entry(0).estimate);
    trace.betas.push_back(table->entry(0).beta);
    trace.ccs.push_back(table->entry(0).cc);
  }
  trace.last = table->entry(0);
  return trace;
}

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_CORE_FEED_H_
