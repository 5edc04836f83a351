#include "bench/workload.h"

#include <unistd.h>

#include <algorithm>
#include <cstdio>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"

namespace ccbeta::bench {

std::string ProducerId(const std::string& what) {
  return absl::StrCat("ccbeta-bench/", getpid(), "/", what);
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

bool ParseList(const std::string& s, std::vector<int>* out) {
  out->clear();
  for (absl::string_view part : absl::StrSplit(s, ',')) {
    int n = 0;
    if (!absl::SimpleAtoi(part, &n) || n <= 0) return false;
    out->push_back(n);
  }
  return true;
}

void Report::Row(const std::string& who, const std::string& workload, const std::string& test,
                 int streams, int batch, const std::string& metric, double value) {
  absl::StrAppendFormat(&csv_, "%s,%s,%s,%d,%d,%s,%.6g\n", who, workload, test, streams, batch,
                        metric, value);
}

void Report::LatencyRows(const std::string& who, const std::string& workload,
                         const std::string& test, int streams, int batch,
                         const LatencyHistogram& h, double unit) {
  const char* u = unit == 1e3 ? "us" : "ms";
  Row(who, workload, test, streams, batch, absl::StrCat("p50_", u), h.Quantile(0.5) / unit);
  Row(who, workload, test, streams, batch, absl::StrCat("p99_", u), h.Quantile(0.99) / unit);
  Row(who, workload, test, streams, batch, absl::StrCat("p999_", u), h.Quantile(0.999) / unit);
  Row(who, workload, test, streams, batch, absl::StrCat("mean_", u), h.mean() / unit);
}

void Report::ThroughputRows(const std::string& who, const std::string& workload, int streams,
                            int batch, const std::vector<double>& runs) {
  Row(who, workload, "throughput", streams, batch, "updates_per_s", Median(runs));
  Row(who, workload, "throughput", streams, batch, "updates_per_s_min",
      *std::min_element(runs.begin(), runs.end()));
  Row(who, workload, "throughput", streams, batch, "updates_per_s_max",
      *std::max_element(runs.begin(), runs.end()));
}

void PrintLatency(const std::string& label, const LatencyHistogram& h, double unit) {
  std::printf("  %-24s %9.1f %9.1f %9.1f %9.1f\n", label.c_str(), h.Quantile(0.5) / unit,
              h.Quantile(0.99) / unit, h.Quantile(0.999) / unit, h.mean() / unit);
}

}  // namespace ccbeta::bench
