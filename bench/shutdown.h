// How long a ccbetad takes to stop on SIGTERM when idle: plain, with its
// web view, and with the web view and the metrics server (each its own
// HTTP server to stop). Issue 19 measured 1.6 s plain and about 3 s with
// either; systemd and a developer's Ctrl-C both wait for it.

#ifndef CCBETA_BENCH_SHUTDOWN_H_
#define CCBETA_BENCH_SHUTDOWN_H_

#include <string>
#include <vector>

namespace ccbeta::bench {

struct ShutdownTimes {
  std::string config;         // "plain", "http", "http+metrics"
  std::vector<double> ms;     // SIGTERM to exit, one per start, sorted
  std::string error;          // empty unless a start or a stop failed
};

// For each configuration, `starts` times: starts `binary` on a fresh
// database in `dir`, waits until it serves, sends SIGTERM, and times the
// exit (waitpid).
std::vector<ShutdownTimes> MeasureShutdown(const std::string& binary, const std::string& dir,
                                           int starts);

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_SHUTDOWN_H_
