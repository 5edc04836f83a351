#include "sim/paper/experiments.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "core/estimator_table.h"
#include "sim/paper/stats.h"

namespace ccbeta::paper {
namespace {

StepSizeRule CcBetaVariant(CcBetaRule::Normalisation n, CcBetaRule::Weighting w) {
  CcBetaRule::Params params;  // the paper's K = 0.9, MIN 0.01, MAX 1.0
  params.normalisation = n;
  params.weighting = w;
  return *CcBetaRule::Create(params);
}

std::string Published(const std::optional<double>& v, int decimals) {
  return v ? absl::StrFormat("%.*f", decimals, *v) : std::string("-");
}

// CSV numbers: ten significant digits, plain `%g` form.
std::string Num(double v) { return absl::StrFormat("%.10g", v); }

std::string OrEmpty(const std::optional<double>& v) { return v ? Num(*v) : std::string(); }

}  // namespace

std::vector<PaperRule> PaperRules() {
  using N = CcBetaRule::Normalisation;
  using W = CcBetaRule::Weighting;
  std::vector<PaperRule> rules;
  rules.push_back({"ccbeta", CcBetaVariant(N::kSign, W::kCc), 17.95, 0.042, 21.60, "10"});
  const double fixed[] = {0.1, 0.2, 0.3, 0.4};
  const double tse1[] = {10.42, 22.30, 35.72, 50.85};
  const double sd1[] = {0.032, 0.047, 0.060, 0.071};
  const double tse2[] = {16.19, 25.84, 38.56, 53.35};
  const char* crossing[] = {"35", "15", "9", "8"};
  for (int i = 0; i < 4; ++i) {
    rules.push_back({absl::StrFormat("fixed-%.1f", fixed[i]), *FixedRule::Create(fixed[i]),
                     tse1[i], sd1[i], tse2[i], crossing[i]});
  }
  rules.push_back({"reducing", *ReducingRule::Create(), 0.17, 0.004, 395.73, ">9,600"});
  rules.push_back({"ccbeta-cc2", CcBetaVariant(N::kSign, W::kCc2), std::nullopt, std::nullopt,
                   std::nullopt, std::nullopt});
  rules.push_back({"ccbeta-raw", CcBetaVariant(N::kRaw, W::kCc), std::nullopt, std::nullopt,
                   std::nullopt, std::nullopt});
  return rules;
}

Signal MakeSignal(uint64_t seed, uint64_t run, bool step_change) {
  // seed_seq takes 32-bit words: split both so no seed bit is lost.
  std::seed_seq seq{static_cast<uint32_t>(seed), static_cast<uint32_t>(seed >> 32),
                    static_cast<uint32_t>(run), static_cast<uint32_t>(run >> 32)};
  std::mt19937_64 engine(seq);
  Signal s;
  s.signal.resize(kSteps);
  s.mean.resize(kSteps);
  for (int t = 1; t <= kSteps; ++t) {
    // 53 random bits -> a double uniform on [0, 1), exactly.
    const double u = static_cast<double>(engine() >> 11) * 0x1.0p-53;
    const double mean = step_change && t > kChangeAfter ? 1.0 : 0.0;
    s.mean[t - 1] = mean;
    s.signal[t - 1] = mean + (2.0 * u - 1.0) * kNoiseHalfWidth;
  }
  return s;
}

RunResult RunRule(const StepSizeRule& rule, const Signal& signal, bool step_change) {
  const size_t n = signal.signal.size();
  absl::StatusOr<EstimatorTable> table = EstimatorTable::Create(1, rule, 0.0);
  RunResult result;
  result.estimates.resize(n);
  result.betas.resize(n);
  // The whole run is one batch on key 0: the kernel applies it in order and
  // reports Q_t and beta_t after every step.
  const std::vector<uint64_t> keys(n, 0);
  std::vector<double> ccs(n);
  std::vector<uint64_t> counts(n);
  const absl::Status status =
      table->Apply(keys, signal.signal,
                   {absl::MakeSpan(result.estimates), absl::MakeSpan(result.betas),
                    absl::MakeSpan(ccs), absl::MakeSpan(counts)});
  if (!status.ok()) std::abort();  // the signal is finite by construction

  double sum = 0.0;
  for (size_t t = 0; t < n; ++t) {
    const double err = result.estimates[t] - signal.mean[t];
    result.tse += err * err;
    sum += result.estimates[t];
  }
  const double mean = sum / static_cast<double>(n);
  double sq = 0.0;
  for (double q : result.estimates) sq += (q - mean) * (q - mean);
  result.std_dev = std::sqrt(sq / static_cast<double>(n));
  if (step_change) {
    for (size_t t = kChangeAfter; t < n; ++t) {
      if (result.estimates[t] >= 1.0) {
        result.crossing = static_cast<int>(t + 1 - kChangeAfter);
        break;
      }
    }
  }
  return result;
}

absl::StatusOr<std::vector<RuleSummary>> RunExperiment(const std::vector<PaperRule>& rules,
                                                       bool step_change,
                                                       const ExperimentOptions& options) {
  if (options.runs < 1) {
    return absl::InvalidArgumentError(absl::StrCat("runs must be >= 1, got ", options.runs));
  }
  const size_t runs = static_cast<size_t>(options.runs);
  std::vector<std::vector<double>> tse(rules.size()), sd(rules.size()), cross(rules.size());
  for (size_t run = 0; run < runs; ++run) {
    const Signal signal = MakeSignal(options.seed, run, step_change);
    for (size_t r = 0; r < rules.size(); ++r) {
      const RunResult result = RunRule(rules[r].rule, signal, step_change);
      tse[r].push_back(result.tse);
      sd[r].push_back(result.std_dev);
      cross[r].push_back(result.crossing ? *result.crossing
                                         : std::numeric_limits<double>::infinity());
    }
  }
  std::vector<RuleSummary> rows;
  for (size_t r = 0; r < rules.size(); ++r) {
    RuleSummary row;
    row.rule = &rules[r];
    row.runs = options.runs;
    row.tse_mean = Mean(tse[r]);
    row.tse_sd = SampleSd(tse[r]);
    row.std_dev_mean = Mean(sd[r]);
    row.std_dev_sd = SampleSd(sd[r]);
    if (step_change) {
      std::sort(cross[r].begin(), cross[r].end());
      row.crossing_median = Quantile(cross[r], 0.5);
      row.crossing_p25 = Quantile(cross[r], 0.25);
      row.crossing_p75 = Quantile(cross[r], 0.75);
      row.never_crossed = static_cast<int>(
          std::count(cross[r].begin(), cross[r].end(), std::numeric_limits<double>::infinity()));
    }
    rows.push_back(row);
  }
  return rows;
}

std::string FormatTable1Csv(const std::vector<RuleSummary>& rows) {
  std::string out = "rule,runs,tse,tse_sd,std_dev\n";
  for (const RuleSummary& r : rows) {
    absl::StrAppend(&out, r.rule->name, ",", r.runs, ",", Num(r.tse_mean), ",", Num(r.tse_sd),
                    ",", Num(r.std_dev_mean), "\n");
  }
  return out;
}

std::string FormatTable2Csv(const std::vector<RuleSummary>& rows) {
  std::string out = "rule,runs,tse,tse_sd,crossing_median,never_crossed\n";
  for (const RuleSummary& r : rows) {
    absl::StrAppend(&out, r.rule->name, ",", r.runs, ",", Num(r.tse_mean), ",", Num(r.tse_sd),
                    ",", OrEmpty(r.crossing_median), ",", r.never_crossed, "\n");
  }
  return out;
}

std::string FormatTable1Text(const std::vector<RuleSummary>& rows, const ExperimentOptions& o) {
  std::string out = absl::StrFormat(
      "Table 1: experiment 1, noisy zero (%d steps, U(-0.25, 0.25) noise)\n"
      "measured: mean +- sd over %d runs, seed %d; paper: its single run\n\n",
      kSteps, o.runs, o.seed);
  absl::StrAppendFormat(&out, "%-12s %10s %18s %10s %20s\n", "rule", "paper TSE",
                        "measured TSE", "paper sd", "measured sd");
  for (const RuleSummary& r : rows) {
    absl::StrAppendFormat(&out, "%-12s %10s %9.2f +- %5.2f %10s %10.4f +- %6.4f\n",
                          r.rule->name, Published(r.rule->published_tse1, 2), r.tse_mean,
                          r.tse_sd, Published(r.rule->published_std_dev1, 3),
                          r.std_dev_mean, r.std_dev_sd);
  }
  return out;
}

std::string FormatTable2Text(const std::vector<RuleSummary>& rows, const ExperimentOptions& o) {
  std::string out = absl::StrFormat(
      "Table 2: experiment 2, noisy step (mean 0 -> 1 after step %d of %d)\n"
      "measured: TSE mean +- sd, steps to crossing median [quartiles] over %d runs, seed %d;\n"
      "never = runs that did not reach 1 within the horizon (a quartile shown as never lies\n"
      "among them); paper: its single run\n\n",
      kChangeAfter, kSteps, o.runs, o.seed);
  absl::StrAppendFormat(&out, "%-12s %10s %18s %9s %22s %6s\n", "rule", "paper TSE",
                        "measured TSE", "paper x", "measured crossing", "never");
  auto fmt = [](const std::optional<double>& v) {
    return v ? absl::StrFormat("%g", *v) : std::string("never");
  };
  for (const RuleSummary& r : rows) {
    const std::string crossing = absl::StrCat(fmt(r.crossing_median), " [",
                                              fmt(r.crossing_p25), ", ", fmt(r.crossing_p75),
                                              "]");
    absl::StrAppendFormat(&out, "%-12s %10s %9.2f +- %6.2f %9s %22s %6d\n", r.rule->name,
                          Published(r.rule->published_tse2, 2), r.tse_mean, r.tse_sd,
                          r.rule->published_crossing.value_or("-"), crossing,
                          r.never_crossed);
  }
  return out;
}

}  // namespace ccbeta::paper
