#include "client/service_flags.h"

#include <unistd.h>

#include <atomic>
#include <cstdlib>
#include <string>

#include "absl/flags/parse.h"

namespace ccbeta {
namespace {

// Abseil reports a bad flag and calls exit(1); this exit handler, armed
// only while parsing, turns that into 2.
std::atomic<bool> g_parsing{false};
void ExitTwoWhileParsing() {
  if (g_parsing.load()) _exit(2);
}

bool AsksForHelp(int argc, char** argv) {
  for (int i = 1; i < argc; ++i) {
    const std::string arg = argv[i];
    if (arg == "--") break;
    if (arg.rfind("--help", 0) == 0 || arg.rfind("-help", 0) == 0 || arg == "--version" ||
        arg == "-version") {
      return true;
    }
  }
  return false;
}

}  // namespace

std::vector<char*> ParseServiceFlags(int argc, char** argv) {
  if (AsksForHelp(argc, argv)) return absl::ParseCommandLine(argc, argv);
  std::atexit(ExitTwoWhileParsing);
  g_parsing = true;
  std::vector<char*> rest = absl::ParseCommandLine(argc, argv);
  g_parsing = false;
  return rest;
}

}  // namespace ccbeta
