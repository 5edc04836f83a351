// What an entry costs a ccbetad: resident memory and database bytes, and the
// time a start-up takes that loads them all.

#ifndef CCBETA_BENCH_FOOTPRINT_H_
#define CCBETA_BENCH_FOOTPRINT_H_

#include <cstdint>
#include <string>

namespace ccbeta::bench {

struct Footprint {
  bool ok = false;
  std::string error;
  uint64_t entries = 0;
  uint64_t rss_empty = 0, rss_created = 0, rss_written = 0, rss_idle = 0, rss_restarted = 0;
  uint64_t db_bytes = 0;  // the database file after a clean stop (WAL checkpointed)
  double create_s = 0, write_s = 0, start_s = 0;
  // Then as many updates again at random keys (one entry of a chunk each:
  // the entry log's worst case), stopped and started again.
  uint64_t log_records = 0;  // in the entry log after the clean stop
  uint64_t full_db_bytes = 0;
  double scatter_s = 0, full_start_s = 0;
};

// Starts a ccbetad of its own (`binary`) on a fresh database in `dir`,
// creates a table of `entries` entries, writes every entry once, stops it,
// and starts it again on the same database: how much memory and disk an
// entry costs, and how long a start-up takes that loads them all. Then
// `entries` updates at random keys fill the entry log to its bound, and it
// is stopped and started again.
Footprint MeasureFootprint(const std::string& binary, const std::string& dir, uint64_t entries);

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_FOOTPRINT_H_
