// The `ccbeta` command line: query and manage a ccbetad's estimator tables.
//
//   ccbeta [--server ADDR] [--timeout 5s] COMMAND ...
//
// `RunCli` is the whole program, writing to the given streams, so tests run
// it in process as well as through the binary. Exit codes: 0 success, 1 a
// failed call (the message names the gRPC code and the table or key), 2 bad
// usage.

#ifndef CCBETA_CLIENT_CLI_CLI_H_
#define CCBETA_CLIENT_CLI_CLI_H_

#include <cstdint>
#include <iosfwd>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace ccbeta::cli {

inline constexpr int kExitOk = 0;
inline constexpr int kExitFailed = 1;
inline constexpr int kExitUsage = 2;

// `interactive` says whether `out` is a terminal (human output, prompts).
int RunCli(int argc, const char* const* argv, std::ostream& out, std::ostream& err,
           bool interactive);

// "1024x4" or "1024,4" -> {1024, 4}. InvalidArgument otherwise.
absl::StatusOr<std::vector<uint32_t>> ParseShape(absl::string_view text);

// A flat index ("517") or a multi-index over `shape` ("129,1" for shape
// [1024, 4] is 129 * 4 + 1). InvalidArgument for a malformed key, OutOfRange
// for one outside the shape.
absl::StatusOr<uint64_t> ParseKey(absl::string_view text, const std::vector<uint32_t>& shape);

}  // namespace ccbeta::cli

#endif  // CCBETA_CLIENT_CLI_CLI_H_
