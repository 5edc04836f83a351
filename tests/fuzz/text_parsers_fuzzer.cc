// libFuzzer target: the text ccbeta parses itself. The token file parser
// (ccbetad --tokens) and the CLI's shape and key parsers ("1024x4", "129,1").
// The input's first line is a shape, its second a key, the rest a token file.
// Invariants: a parsed key lies inside the parsed shape; a parsed token file
// finds none of its own lines' roles as tokens; no error message of the token
// parser repeats a token from the file. (absl parses --flagfile; its parser
// is absl's, fuzzed upstream.)

#include <cstdio>
#include <cstdlib>
#include <string>

#include "absl/strings/str_split.h"
#include "client/cli/cli.h"
#include "server/access/access.h"

namespace {

void Check(bool ok, const char* what) {
  if (!ok) {
    std::fprintf(stderr, "text_parsers_fuzzer: invariant broken: %s\n", what);
    std::abort();
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string input(reinterpret_cast<const char*>(data), size);
  const std::vector<std::string> parts = absl::StrSplit(input, absl::MaxSplits('\n', 2));
  absl::StatusOr<std::vector<uint32_t>> shape = ccbeta::cli::ParseShape(parts[0]);
  if (shape.ok() && parts.size() > 1) {
    uint64_t entries = 1;
    for (uint32_t d : *shape) {
      Check(d > 0, "no zero dimension");
      entries *= d;
    }
    absl::StatusOr<uint64_t> key = ccbeta::cli::ParseKey(parts[1], *shape);
    if (key.ok()) Check(*key < entries, "a parsed key lies inside the shape");
  }
  const std::string tokens = parts.size() > 2 ? parts[2] : input;
  absl::StatusOr<ccbeta::access::TokenTable> table = ccbeta::access::TokenTable::Parse(tokens);
  if (table.ok()) {
    for (const char* role : {"read", "write", "admin"}) {
      Check(table->Find(role) == nullptr, "a role word (too short) is never a token");
    }
  } else {
    // The first field of each line is a token: none may appear in the message.
    for (absl::string_view line : absl::StrSplit(tokens, '\n')) {
      const std::vector<absl::string_view> fields =
          absl::StrSplit(line, absl::ByAnyChar(" \t"), absl::SkipEmpty());
      if (!fields.empty() && fields[0].size() >= 16 && fields[0][0] != '#') {
        Check(table.status().message().find(fields[0]) == absl::string_view::npos,
              "an error message never repeats a token");
      }
    }
  }
  return 0;
}
