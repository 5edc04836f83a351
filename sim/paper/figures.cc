#include "sim/paper/figures.h"


#include <filesystem>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "sim/paper/experiments.h"
#include "sim/plot/gnuplot.h"

namespace ccbeta::paper {
namespace {

struct Series {
  std::string column;  // CSV header
  std::string title;   // legend
  std::vector<double> values;
  bool right_axis = false;  // step sizes, on the y2 axis
};

std::string Csv(const Signal& signal, const std::vector<Series>& series) {
  std::vector<std::string> header = {"step", "signal", "mean"};
  for (const Series& s : series) header.push_back(s.column);
  std::string out = absl::StrCat(absl::StrJoin(header, ","), "\n");
  for (int t = kFigureFirstStep; t <= kFigureLastStep; ++t) {
    absl::StrAppendFormat(&out, "%d,%.17g,%.17g", t, signal.signal[t - 1], signal.mean[t - 1]);
    for (const Series& s : series) absl::StrAppendFormat(&out, ",%.17g", s.values[t - 1]);
    out += "\n";
  }
  return out;
}

}  // namespace

absl::Status WriteFigure(int number, const FigureOptions& options) {
  if (number != 3 && number != 4) {
    return absl::InvalidArgumentError(absl::StrCat("no figure ", number, "; there are 3 and 4"));
  }
  const std::filesystem::path dir(options.out_dir);
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return absl::InternalError(absl::StrCat("cannot create ", dir.string(), ": ", ec.message()));

  const Signal signal = MakeSignal(options.seed, options.run, /*step_change=*/true);
  std::vector<Series> series;
  std::vector<Series> beta_series;
  for (const PaperRule& rule : PaperRules()) {
    const bool in_figure3 = rule.name.rfind("fixed-", 0) == 0 || rule.name == "reducing";
    const bool in_figure4 = rule.name == "ccbeta";
    if (!(number == 3 ? in_figure3 : in_figure4)) continue;
    RunResult result = RunRule(rule.rule, signal, /*step_change=*/true);
    const std::string title = rule.name == "reducing" ? "reducing beta = 1/i"
                              : in_figure4            ? "ccBeta"
                                                      : "fixed beta = " + rule.name.substr(6);
    series.push_back({rule.name, title, std::move(result.estimates)});
    if (in_figure4) {
      beta_series.push_back({rule.name + "_beta", "ccBeta step size (right axis)",
                             std::move(result.betas), /*right_axis=*/true});
    }
  }
  for (Series& s : beta_series) series.push_back(std::move(s));

  const std::string stem = absl::StrCat("figure", number);
  if (absl::Status s = plot::WriteTextFile(dir / (stem + ".csv"), Csv(signal, series)); !s.ok()) return s;

  std::string gp = absl::StrFormat(
      "# Pendrith & Ryan (1997), figure %d, reproduced by ccbeta-paper (seed %d, run %d).\n"
      "set terminal pngcairo size 960,640 enhanced font 'Sans,11'\n"
      "set output '%s.png'\n"
      "set datafile separator ','\n"
      "set title '%s'\n"
      "set xlabel 'time step t'\n"
      "set ylabel 'estimate'\n"
      "set xrange [%d:%d]\n"
      "set yrange [-0.4:1.6]\n"
      "set key top left box opaque\n"
      "set grid\n",
      number, options.seed, options.run, stem,
      number == 3 ? "Figure 3: fixed beta and reducing beta step response"
                  : "Figure 4: ccBeta step response",
      kFigureFirstStep, kFigureLastStep);
  if (number == 4) {
    gp += "set y2label 'step size beta'\nset y2range [0:1.05]\nset y2tics\nset ytics nomirror\n";
  }
  std::vector<std::string> plots = {
      absl::StrFormat("'%s.csv' using 1:2 with points pt 7 ps 0.5 lc rgb '#b0b0b0' "
                      "title 'signal z_t'",
                      stem),
      absl::StrFormat("'' using 1:3 with steps dt 2 lc rgb 'black' title 'true mean'")};
  for (size_t i = 0; i < series.size(); ++i) {
    const bool right = series[i].right_axis;
    plots.push_back(absl::StrFormat("'' using 1:%d axes x1%s with linespoints lw 2 ps 0.6%s title '%s'",
                                    static_cast<int>(i) + 4, right ? "y2" : "y1",
                                    right ? " dt 3 lc rgb '#d95f02'" : "", series[i].title));
  }
  absl::StrAppend(&gp, "plot ", absl::StrJoin(plots, ", \\\n     "), "\n");
  if (absl::Status s = plot::WriteTextFile(dir / (stem + ".gp"), gp); !s.ok()) return s;
  return plot::RunGnuplot(dir, stem + ".gp");
}

}  // namespace ccbeta::paper
