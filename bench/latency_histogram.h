// A log-bucketed latency histogram in the spirit of HdrHistogram (Debian
// packages HdrHistogram only for Java and Go): values from 1 ns to about
// 9 minutes (2^39 ns) in buckets 1/64 of a power of two wide, so every
// recorded value is reported within 1.6% of itself. Fixed memory (35 x 64
// counters), O(1) record, mergeable. Not thread-safe: one per thread,
// merged after.

#ifndef CCBETA_BENCH_LATENCY_HISTOGRAM_H_
#define CCBETA_BENCH_LATENCY_HISTOGRAM_H_

#include <array>
#include <cstdint>

namespace ccbeta::bench {

class LatencyHistogram {
 public:
  static constexpr int kSubBits = 6;  // 64 buckets per power of two
  static constexpr int kPowers = 35;  // blocks of 64 buckets: 0..63 ns, then 2^6 .. 2^39 ns

  void Record(uint64_t nanos);
  void Merge(const LatencyHistogram& other);
  uint64_t count() const { return count_; }
  // The value at quantile q in [0, 1] (the bucket's upper edge), in ns.
  uint64_t Quantile(double q) const;
  uint64_t max() const { return max_; }
  double mean() const { return count_ ? static_cast<double>(sum_) / count_ : 0.0; }

 private:
  static int Index(uint64_t nanos);
  static uint64_t UpperEdge(int index);

  std::array<uint64_t, kPowers << kSubBits> counts_ = {};
  uint64_t count_ = 0, sum_ = 0, max_ = 0;
};

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_LATENCY_HISTOGRAM_H_
