// The baselines without RPC: what a user without a server would do.

#ifndef CCBETA_BENCH_LOCAL_BASELINES_H_
#define CCBETA_BENCH_LOCAL_BASELINES_H_

#include <string>

#include "bench/workload.h"

namespace ccbeta::bench {

// Updates a second of the core's batch update in this process, batches of
// `batch`, for `seconds`: what the service adds its RPC to.
double InProcess(const Workload& w, int batch, double seconds);

// Updates a second of the state in an SQLite table at `path` (WAL,
// synchronous=FULL), each update a read of the row, the same ccBeta step in
// C++, and an UPSERT, `batch` updates to a transaction. 0 on any error.
double Sqlite(const Workload& w, int batch, double seconds, const std::string& path);

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_LOCAL_BASELINES_H_
