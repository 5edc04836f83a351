// Figures 3 and 4 of Pendrith & Ryan (1997): the estimate over steps 390-440
// of experiment 2 (the noisy step), for fixed beta 0.1-0.4 and reducing beta
// (figure 3) and for ccBeta (figure 4, with its step size on a second axis).
//
// Each figure is written to a folder as three files: `figureN.csv` (the
// series), `figureN.gp` (the gnuplot script, so a user can restyle and
// re-render it) and `figureN.png`, rendered by running `gnuplot` from PATH.

#ifndef CCBETA_SIM_PAPER_FIGURES_H_
#define CCBETA_SIM_PAPER_FIGURES_H_

#include <cstdint>
#include <string>

#include "absl/status/status.h"

namespace ccbeta::paper {

inline constexpr int kFigureFirstStep = 390;
inline constexpr int kFigureLastStep = 440;

struct FigureOptions {
  std::string out_dir = ".";
  uint64_t seed = 1997;
  uint64_t run = 0;  // which noise sequence of `seed`, as in the tables
};

// Writes the CSV and the script for figure `number` (3 or 4), then renders
// the PNG. InvalidArgument for another number; an IO error (Internal, naming
// the file) when a file cannot be written; FailedPrecondition when gnuplot is
// not installed or fails (the CSV and script are left in place).
absl::Status WriteFigure(int number, const FigureOptions& options);

}  // namespace ccbeta::paper

#endif  // CCBETA_SIM_PAPER_FIGURES_H_
