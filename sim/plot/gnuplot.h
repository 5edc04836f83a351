// Writing plot data and rendering it with gnuplot (Debian's gnuplot-nox),
// shared by the paper's figures and the hexapod's.

#ifndef CCBETA_SIM_PLOT_GNUPLOT_H_
#define CCBETA_SIM_PLOT_GNUPLOT_H_

#include <filesystem>
#include <string>

#include "absl/status/status.h"

namespace ccbeta::plot {

// Internal (naming the file) when it cannot be written.
absl::Status WriteTextFile(const std::filesystem::path& path, const std::string& contents);

// Runs `gnuplot script` in `dir`, so the script names its files without
// paths. FailedPrecondition when gnuplot is missing or fails.
absl::Status RunGnuplot(const std::filesystem::path& dir, const std::string& script);

}  // namespace ccbeta::plot

#endif  // CCBETA_SIM_PLOT_GNUPLOT_H_
