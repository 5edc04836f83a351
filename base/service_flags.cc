#include "base/service_flags.h"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <system_error>
#include <vector>

#include "absl/flags/parse.h"
#include "absl/flags/usage_config.h"
#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "base/version.h"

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

// The files a --flagfile value names (Abseil takes a comma-separated list).
std::vector<std::string> FlagFiles(absl::string_view value) {
  std::vector<std::string> files;
  for (absl::string_view f : absl::StrSplit(value, ',', absl::SkipEmpty())) files.emplace_back(f);
  return files;
}

// The --flagfile values of one command line or flag file's lines.
std::vector<std::string> FlagFileValues(const std::vector<std::string>& args) {
  std::vector<std::string> values;
  for (size_t i = 0; i < args.size(); ++i) {
    absl::string_view a = absl::StripAsciiWhitespace(args[i]);
    if (a == "--") break;
    if (absl::ConsumePrefix(&a, "--flagfile") || absl::ConsumePrefix(&a, "-flagfile")) {
      if (absl::ConsumePrefix(&a, "=")) {
        values.emplace_back(a);
      } else if (a.empty() && i + 1 < args.size()) {
        values.push_back(args[++i]);
      }
    }
  }
  return values;
}

// Abseil follows a flag file that names itself, directly or through others,
// for ever (ccbetad spun at full CPU and never served). False, with `why`,
// for such a cycle or a chain deeper than 16; files that cannot be read are
// left to Abseil's own message.
bool FlagFilesEnd(const std::vector<std::string>& args, std::vector<std::string>& chain,
                  std::string* why) {
  for (const std::string& value : FlagFileValues(args)) {
    for (const std::string& file : FlagFiles(value)) {
      std::error_code error;
      const std::string canonical = std::filesystem::weakly_canonical(file, error).string();
      if (std::find(chain.begin(), chain.end(), canonical) != chain.end() || chain.size() >= 16) {
        *why = absl::StrCat("--flagfile ", file, " includes itself (", absl::StrJoin(chain, " -> "),
                            " -> ", canonical, ")");
        return false;
      }
      std::ifstream in(file);
      if (!in) continue;
      std::vector<std::string> lines;
      for (std::string line; std::getline(in, line);) lines.push_back(line);
      chain.push_back(canonical);
      if (!FlagFilesEnd(lines, chain, why)) return false;
      chain.pop_back();
    }
  }
  return true;
}

// This file's path as compiled, minus "base/service_flags.cc": the source
// tree's root, which --help leaves out of the files it names.
absl::string_view SourceRoot() {
  absl::string_view self = __FILE__;
  absl::ConsumeSuffix(&self, "base/service_flags.cc");
  return self;
}

// --help lists the program's own flags (from any file of the project, not
// only the one named after the program: the fakebot's said "No flags
// matched"), not Abseil's.
bool OurFlags(absl::string_view file) { return !absl::StrContains(file, "absl/"); }

std::string WithoutRoot(absl::string_view file) {
  absl::ConsumePrefix(&file, SourceRoot());
  return std::string(file);
}

}  // namespace

std::vector<char*> ParseServiceFlags(int argc, char** argv) {
  // --version: the program, the project's version and the git revision.
  absl::FlagsUsageConfig config;
  config.contains_helpshort_flags = OurFlags;
  config.contains_help_flags = OurFlags;
  config.normalize_filename = WithoutRoot;
  const std::string program =
      argc > 0 ? std::filesystem::path(argv[0]).filename().string() : "ccbeta";
  config.version_string = [program] { return VersionLine(program) + "\n"; };
  absl::SetFlagsUsageConfig(config);
  if (AsksForHelp(argc, argv)) return absl::ParseCommandLine(argc, argv);
  std::vector<std::string> chain;
  std::string why;
  if (!FlagFilesEnd(std::vector<std::string>(argv + 1, argv + argc), chain, &why)) {
    std::fprintf(stderr, "%s: %s\n", argc > 0 ? argv[0] : "ccbetad", why.c_str());
    std::exit(2);
  }
  std::atexit(ExitTwoWhileParsing);
  g_parsing = true;
  std::vector<char*> rest = absl::ParseCommandLine(argc, argv);
  g_parsing = false;
  return rest;
}

}  // namespace ccbeta
