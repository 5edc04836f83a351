// Flag parsing for the programs that run as system services (ccbetad,
// ccbeta-bridge): bad configuration exits with code 2, which their units do
// not restart (RestartPreventExitStatus=2), where Abseil exits with 1.
//
//   int main(int argc, char** argv) {
//     ccbeta::ParseServiceFlags(argc, argv);  // an unknown flag: exit 2
//
// Not thread-safe: call once, first thing in `main`.

#ifndef CCBETA_BASE_SERVICE_FLAGS_H_
#define CCBETA_BASE_SERVICE_FLAGS_H_

#include <vector>

namespace ccbeta {

// absl::ParseCommandLine, except that an unknown flag or a bad value exits
// with code 2 (--help and --version exit as Abseil has them; --version
// prints base/version.h's VersionLine). Returns the positional arguments.
std::vector<char*> ParseServiceFlags(int argc, char** argv);

}  // namespace ccbeta

#endif  // CCBETA_BASE_SERVICE_FLAGS_H_
