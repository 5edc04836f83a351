// ccbeta-bench's failover figure (issue 21, docs/PERFORMANCE.md "Cluster"):
// one producer streams durable batches of 256 into a cluster's table
// through a client that knows the other nodes (Client::Options::seeds),
// while the caller (bench/cluster_bench.sh) kills the table's primary. The
// figure is what a producer sees: the longest time its durable_seq stood
// still, from the last batch made durable on the old primary to the first
// on the node that took over.

#ifndef CCBETA_BENCH_FAILOVER_H_
#define CCBETA_BENCH_FAILOVER_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/time/time.h"

namespace ccbeta::bench {

struct FailoverResult {
  absl::Duration longest_wait;  // durable_seq standing still, at most
  uint64_t updates = 0;         // sent, and all durable at the end
  uint64_t reconnects = 0;
  bool durable = false;  // every batch durable by the end (the drain)
  std::string error;     // why not, if not
};

// Streams for `run` into `table` (batches of 256, about 2,000 a second)
// through `target`, knowing `seeds`; then waits up to `drain` for
// everything to be durable.
FailoverResult MeasureFailover(const std::string& target, const std::vector<std::string>& seeds,
                               const std::string& table, absl::Duration run, absl::Duration drain);

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_FAILOVER_H_
