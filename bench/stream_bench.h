// The Update-stream figures, against any server of the API (a ccbetad or the
// bare echo): single-update round trips, throughput, durable throughput and
// lag.

#ifndef CCBETA_BENCH_STREAM_BENCH_H_
#define CCBETA_BENCH_STREAM_BENCH_H_

#include <cstdint>
#include <vector>

#include "bench/latency_histogram.h"
#include "bench/workload.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"

namespace ccbeta::bench {

// Single-update round trips: `count` after `count / 10` of warm-up.
LatencyHistogram RoundTrips(v1::Estimators::Stub* stub, const Workload& w, int count);

// Updates acknowledged per second over `seconds` (after a short warm-up),
// with `streams` streams of batches of `batch`, up to `window` in flight each.
double Throughput(v1::Estimators::Stub* stub, const Workload& w, int streams, int batch, int window,
                  double seconds);

// Durable throughput and lag, one stream, `window` batches in flight:
// batches are sent for `seconds` (after a warm-up), then the stream waits,
// up to `drain` more, for all of them to show in `durable_seq`. Each timed
// batch's lag is from sending it to seeing it durable; the throughput is
// the timed updates over the time until the last of them was durable.
// `undrained` counts timed batches still not durable at the end.
struct Durable {
  double updates_per_s = 0;
  LatencyHistogram lag;
  // The same lags by the second of the run the batch was sent in (from its
  // scheduled moment at an offered rate): where in a run its tail was.
  std::vector<LatencyHistogram> by_second;
  uint64_t undrained = 0;
};

// `rate`: updates/s offered (batches sent on a schedule, lag counted from
// the scheduled moment, so a server that falls behind is not excused by a
// client that waits); 0: as fast as the window allows.
Durable DurableRun(v1::Estimators::Stub* stub, const Workload& w, int batch, int window,
                   double seconds, double drain, int index = 0, double rate = 0);
// `streams` of them at once, each its own producer, offering `rate` / streams
// each: their updates/s summed, their lags in one histogram, their undrained
// batches summed.
Durable DurableStreams(v1::Estimators::Stub* stub, const Workload& w, int streams, int batch,
                       int window, double seconds, double drain, double rate = 0);

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_STREAM_BENCH_H_
