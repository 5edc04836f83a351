// The Redis baseline: the same workload applied by bench/ccbeta.lua, a Lua
// ccBeta, in a Redis server, ping-pong and pipelined.

#ifndef CCBETA_BENCH_REDIS_BASELINE_H_
#define CCBETA_BENCH_REDIS_BASELINE_H_

#include <hiredis/hiredis.h>

#include <memory>
#include <string>

#include "bench/latency_histogram.h"
#include "bench/workload.h"

namespace ccbeta::bench {

struct RedisFree {
  void operator()(redisContext* c) const { redisFree(c); }
};
using Redis = std::unique_ptr<redisContext, RedisFree>;

// `address`: host:port or unix:PATH. Null if it cannot connect.
Redis ConnectRedis(const std::string& address);

// Loads the Lua script at `path`; its SHA, or "" if it cannot.
std::string LoadScript(redisContext* r, const std::string& path);

// Single-update calls: `count` after `count / 10` of warm-up.
LatencyHistogram RedisRoundTrips(redisContext* r, const std::string& sha, const Workload& w,
                                 int count);

// Pipelined: `window` calls of `batch` pairs in flight on one connection;
// updates a second over `seconds`.
double RedisThroughput(redisContext* r, const std::string& sha, const Workload& w, int batch,
                       int window, double seconds);

// The Lua script and the core agree: the same 2,000 pairs, the largest
// difference in the estimates they report (-1 if a call fails).
double RedisAgreement(redisContext* r, const std::string& sha, const Workload& w);

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_REDIS_BASELINE_H_
