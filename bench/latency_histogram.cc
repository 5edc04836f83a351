#include "bench/latency_histogram.h"

#include <algorithm>
#include <cmath>

namespace ccbeta::bench {

// Values below 2^kSubBits go to their own bucket; above, the bucket is the
// power of two and the next kSubBits bits below the leading one.
int LatencyHistogram::Index(uint64_t nanos) {
  if (nanos < (uint64_t{1} << kSubBits)) return static_cast<int>(nanos);
  const int power = 63 - __builtin_clzll(nanos);  // >= kSubBits
  const int sub = static_cast<int>((nanos >> (power - kSubBits)) & ((1 << kSubBits) - 1));
  const int index = ((power - kSubBits + 1) << kSubBits) + sub;
  return std::min(index, (kPowers << kSubBits) - 1);
}

uint64_t LatencyHistogram::UpperEdge(int index) {
  if (index < (1 << kSubBits)) return static_cast<uint64_t>(index);
  const int power = (index >> kSubBits) + kSubBits - 1;
  const uint64_t sub = static_cast<uint64_t>(index & ((1 << kSubBits) - 1));
  return ((uint64_t{1} << kSubBits) + sub + 1) << (power - kSubBits);
}

void LatencyHistogram::Record(uint64_t nanos) {
  ++counts_[static_cast<size_t>(Index(nanos))];
  ++count_;
  sum_ += nanos;
  max_ = std::max(max_, nanos);
}

void LatencyHistogram::Merge(const LatencyHistogram& other) {
  for (size_t i = 0; i < counts_.size(); ++i) counts_[i] += other.counts_[i];
  count_ += other.count_;
  sum_ += other.sum_;
  max_ = std::max(max_, other.max_);
}

uint64_t LatencyHistogram::Quantile(double q) const {
  if (count_ == 0) return 0;
  const uint64_t rank =
      std::max<uint64_t>(1, static_cast<uint64_t>(std::ceil(q * static_cast<double>(count_))));
  uint64_t seen = 0;
  for (size_t i = 0; i < counts_.size(); ++i) {
    seen += counts_[i];
    if (seen >= rank) return std::min(UpperEdge(static_cast<int>(i)), max_);
  }
  return max_;
}

}  // namespace ccbeta::bench
