// Summary statistics shared by the experiments and the tracking leaderboard.

#ifndef CCBETA_SIM_PAPER_STATS_H_
#define CCBETA_SIM_PAPER_STATS_H_

#include <cmath>
#include <cstddef>
#include <optional>
#include <vector>

namespace ccbeta::paper {

inline double Mean(const std::vector<double>& xs) {
  double sum = 0.0;
  for (double x : xs) sum += x;
  return sum / static_cast<double>(xs.size());
}

// Sample standard deviation (n - 1); 0 for a single value.
inline double SampleSd(const std::vector<double>& xs) {
  if (xs.size() < 2) return 0.0;
  const double mean = Mean(xs);
  double sum = 0.0;
  for (double x : xs) sum += (x - mean) * (x - mean);
  return std::sqrt(sum / static_cast<double>(xs.size() - 1));
}

// Linear-interpolation quantile (Hyndman & Fan type 7) of sorted values, in
// which +infinity stands for "never happened". Absent when it lands on one.
inline std::optional<double> Quantile(const std::vector<double>& sorted, double p) {
  const double h = (static_cast<double>(sorted.size()) - 1.0) * p;
  const size_t lo = static_cast<size_t>(std::floor(h));
  const double frac = h - static_cast<double>(lo);
  double value = sorted[lo];
  if (frac > 0.0) value += frac * (sorted[lo + 1] - sorted[lo]);
  if (!std::isfinite(value)) return std::nullopt;
  return value;
}

}  // namespace ccbeta::paper

#endif  // CCBETA_SIM_PAPER_STATS_H_
