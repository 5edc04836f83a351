// What ccbeta-bench sends and how it reports: the workloads (a table and a
// key distribution), their keys and returns, and the figures as CSV rows.

#ifndef CCBETA_BENCH_WORKLOAD_H_
#define CCBETA_BENCH_WORKLOAD_H_

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "bench/latency_histogram.h"

namespace ccbeta::bench {

using Clock = std::chrono::steady_clock;

// `seconds` from `t0` on the steady clock.
inline Clock::time_point After(Clock::time_point t0, double seconds) {
  return t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
}

inline double SecondsSince(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

struct Workload {
  std::string name;  // "small/uniform": the table and the keys
  std::string table;
  uint64_t entries = 4096;
  bool skewed = false;
};

// A workload's keys, drawn as they are sent (a big table's keys spread over
// all of it, not a few cached ones): uniform, or skewed (key = entries *
// u^4: the lowest 6% of keys get half the updates). And the returns: a
// sawtooth in [0, 1) by the pair's index.
class KeyGen {
 public:
  // Generators of different seeds start far apart in the one sequence
  // all of them walk (splitmix64's). Started at seed * its step, a seed's
  // sequence was the previous seed's one key later: 16 streams sent the
  // same keys, and a commit coalesced them to a sixteenth.
  KeyGen(const Workload& w, uint64_t seed)
      : entries_(w.entries), skewed_(w.skewed), state_(Mix(seed)) {}
  uint64_t Next() {
    ++index_;
    const uint64_t z = Mix(state_ += 0x9e3779b97f4a7c15u);  // splitmix64
    const double u = static_cast<double>(z >> 11) * 0x1.0p-53;
    const uint64_t k =
        static_cast<uint64_t>(static_cast<double>(entries_) * (skewed_ ? u * u * u * u : u));
    return k < entries_ ? k : entries_ - 1;
  }
  // The return paired with the key Next() gave last.
  double Value() const { return static_cast<double>(index_ & 1023) * (1.0 / 1024); }

  // splitmix64's output function.
  static uint64_t Mix(uint64_t z) {
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9u;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebu;
    return z ^ (z >> 31);
  }

 private:
  uint64_t entries_;
  bool skewed_;
  uint64_t state_;
  uint64_t index_ = 0;
};

// A producer id of this process: "ccbeta-bench/PID/what".
std::string ProducerId(const std::string& what);

double Median(std::vector<double> v);

// "1,16,256": the numbers of a comma-separated list into `out`; false if one
// is not a positive integer.
bool ParseList(const std::string& s, std::vector<int>* out);

// Every figure of a run, one CSV row each: who, workload, test, streams,
// batch, metric, value.
class Report {
 public:
  void Row(const std::string& who, const std::string& workload, const std::string& test,
           int streams, int batch, const std::string& metric, double value);
  // p50, p99, p99.9 and the mean, in `unit` ns (1e3: "us", 1e6: "ms").
  void LatencyRows(const std::string& who, const std::string& workload, const std::string& test,
                   int streams, int batch, const LatencyHistogram& h, double unit);
  // The median of repeated runs, with their spread.
  void ThroughputRows(const std::string& who, const std::string& workload, int streams, int batch,
                      const std::vector<double>& runs);
  const std::string& csv() const { return csv_; }

 private:
  std::string csv_ = "target,workload,test,streams,batch,metric,value\n";
};

// One table line: label, p50, p99, p99.9, mean, in `unit` ns.
void PrintLatency(const std::string& label, const LatencyHistogram& h, double unit);

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_WORKLOAD_H_
