#include "client/cli/cli.h"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <deque>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <queue>
#include <set>
#include <thread>

#include "CLI/CLI.hpp"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/time/clock.h"
#include "base/utf8.h"
#include "base/version.h"
#include "client/cli/table_source.h"
#include "client/client.h"
#include "client/rules.h"
#include "core/table_json.h"
#include "google/protobuf/util/json_util.h"
#include "nlohmann/json.hpp"
#include "server/service/proto_convert.h"

namespace ccbeta::cli {
namespace {

using nlohmann::ordered_json;

// --- parsing ---

absl::StatusOr<double> ParseDouble(absl::string_view text, absl::string_view what) {
  double v;
  if (!absl::SimpleAtod(text, &v)) {
    return absl::InvalidArgumentError(absl::StrCat(what, " \"", text, "\" is not a number"));
  }
  return v;
}

std::string MultiIndex(uint64_t key, const std::vector<uint32_t>& shape) {
  std::vector<uint64_t> index(shape.size());
  for (size_t i = shape.size(); i-- > 0;) {
    index[i] = key % shape[i];
    key /= shape[i];
  }
  return absl::StrJoin(index, ",");
}

std::vector<uint32_t> ShapeOf(const v1::Table& t) {
  return std::vector<uint32_t>(t.shape().begin(), t.shape().end());
}

std::string ShapeText(const v1::Table& t) { return absl::StrJoin(t.shape(), "x"); }

// --- output ---

// Numbers for machines: %.17g round-trips every double exactly.
std::string Exact(double v) { return absl::StrFormat("%.17g", v); }

// A CSV dump's first line: the table's configuration as the API's JSON
// (name, shape, rule with every parameter, initial estimate, description),
// after "# " so that CSV readers skip it as a comment (pandas: comment="#").
// `load` creates the table from it, or refuses one of another rule.
constexpr absl::string_view kDumpConfigPrefix = "# ccbeta table ";

std::string DumpConfigLine(const v1::Table& t) {
  v1::Table config;
  config.set_name(t.name());
  *config.mutable_shape() = t.shape();
  *config.mutable_rule() = t.rule();
  config.set_initial_estimate(t.initial_estimate());
  config.set_description(t.description());
  std::string json;
  (void)google::protobuf::util::MessageToJsonString(config, &json);
  return absl::StrCat(kDumpConfigPrefix, json);
}

absl::StatusOr<v1::Table> ParseDumpConfigLine(absl::string_view line) {
  v1::Table config;
  const auto s = google::protobuf::util::JsonStringToMessage(
      std::string(line.substr(kDumpConfigPrefix.size())), &config);
  if (!s.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("its first line is not a table's configuration: ",
                     std::string(s.message().data(), s.message().size())));
  }
  return config;
}

// What goes to ccbetad in a proto3 string (names, descriptions, producer
// ids, backup paths) must be UTF-8: refused here, before protobuf logs
// about it and the server refuses it.
CLI::Validator Utf8Text() {
  return CLI::Validator(
      [](std::string& text) { return IsUtf8(text) ? std::string() : "not valid UTF-8"; }, "");
}

// JSON text. Bytes that are not UTF-8 (a description in a database file
// edited by hand, read by `inspect`) become U+FFFD, as in the web API,
// instead of an exception that ended the program.
// Rows as lines of columns as wide as their widest cell, as kubectl sizes
// them; the columns from `first_number` on are numbers, right-aligned.
std::vector<std::string> ColumnLines(const std::vector<std::vector<std::string>>& rows,
                                     size_t first_number) {
  std::vector<size_t> width(rows[0].size(), 0);
  for (const auto& row : rows) {
    for (size_t c = 0; c < row.size(); ++c) width[c] = std::max(width[c], row[c].size());
  }
  std::vector<std::string> lines;
  for (const auto& row : rows) {
    std::string line;
    for (size_t c = 0; c < row.size(); ++c) {
      const bool number = c >= first_number;
      const std::string pad(width[c] - row[c].size(), ' ');
      absl::StrAppend(&line, c == 0 ? "" : "  ", number ? pad : "", row[c],
                      number || c + 1 == row.size() ? "" : pad);
    }
    lines.push_back(std::move(line));
  }
  return lines;
}

std::string JsonText(const ordered_json& j, int indent = -1) {
  return j.dump(indent, ' ', false, ordered_json::error_handler_t::replace);
}

ordered_json EntryJson(const v1::Entry& e, const std::vector<uint32_t>& shape) {
  ordered_json j;
  j["key"] = e.key();
  j["index"] = MultiIndex(e.key(), shape);
  j["estimate"] = e.estimate();
  j["beta"] = e.beta();
  j["cc"] = e.cc();
  j["count"] = e.count();
  j["variance"] = e.variance();
  return j;
}

constexpr const char* kEntryCsvHeader = "key,index,estimate,beta,cc,count,variance\n";
constexpr const char* kStateCsvColumns = ",rule_state_0,rule_state_1,rule_state_2";

// Splits one line of the CSV this program writes: numbers, and a quoted
// multi-index that holds commas but never quotes. (A general CSV library
// would add a dependency for a format this narrow; see docs.)
std::vector<std::string> SplitCsvLine(absl::string_view line) {
  std::vector<std::string> fields(1);
  bool quoted = false;
  for (char c : line) {
    if (c == '"') {
      quoted = !quoted;
    } else if (c == ',' && !quoted) {
      fields.emplace_back();
    } else if (c != '\r') {
      fields.back() += c;
    }
  }
  return fields;
}

std::string EntryCsv(const v1::Entry& e, const std::vector<uint32_t>& shape) {
  return absl::StrCat(e.key(), ",\"", MultiIndex(e.key(), shape), "\",", Exact(e.estimate()), ",",
                      Exact(e.beta()), ",", Exact(e.cc()), ",", e.count(), ",",
                      Exact(e.variance()), "\n");
}

constexpr const char* kEntryTableHeader = "%8s %10s %12s %8s %8s %10s %12s\n";

std::string EntryRow(const v1::Entry& e, const std::vector<uint32_t>& shape) {
  return absl::StrFormat("%8d %10s %12.6g %8.4f %8.4f %10d %12.6g\n", e.key(),
                         MultiIndex(e.key(), shape), e.estimate(), e.beta(), e.cc(), e.count(),
                         e.variance());
}

// Writes entries in one of the three formats as they come (so a dump of a
// large table never holds it in memory).
class EntryWriter {
 public:
  // `with_state`: also the rule's state (the export format of dump/load).
  EntryWriter(std::ostream& out, std::string format, std::vector<uint32_t> shape,
              bool with_state = false)
      : out_(out), format_(std::move(format)), shape_(std::move(shape)), with_state_(with_state) {}
  void Begin() {
    if (format_ == "csv") {
      std::string header = kEntryCsvHeader;
      if (with_state_) header.insert(header.size() - 1, kStateCsvColumns);
      out_ << header;
    }
    if (format_ == "table") {
      out_ << absl::StrFormat(kEntryTableHeader, "key", "index", "estimate", "beta", "cc",
                              "count", "variance");
    }
    if (format_ == "json") out_ << "[";
  }
  void Write(const v1::Entry& e) {
    if (format_ == "csv") {
      std::string row = EntryCsv(e, shape_);
      if (with_state_) {
        row.pop_back();
        for (double v : e.rule_state()) absl::StrAppend(&row, ",", Exact(v));
        row += "\n";
      }
      out_ << row;
    } else if (format_ == "json") {
      ordered_json j = EntryJson(e, shape_);
      if (with_state_) j["rule_state"] = std::vector<double>(e.rule_state().begin(), e.rule_state().end());
      out_ << (first_ ? "\n  " : ",\n  ") << JsonText(j);
    } else {
      out_ << EntryRow(e, shape_);
    }
    first_ = false;
  }
  void End() {
    if (format_ == "json") out_ << (first_ ? "]\n" : "\n]\n");
  }

 private:
  std::ostream& out_;
  const std::string format_;
  const std::vector<uint32_t> shape_;
  const bool with_state_;
  bool first_ = true;
};

// The table in the JSON form the web API writes too (core/table_json.h).
ordered_json TableJson(const v1::Table& t) {
  absl::StatusOr<TableConfig> config = service::ConfigFromProto(t);
  if (!config.ok()) {
    // A rule this program does not know (a newer server): what the wire says.
    ordered_json j{{"name", t.name()}, {"shape", ShapeOf(t)}, {"entries", t.entries()},
                   {"rule", RuleText(t.rule())}, {"total_updates", t.total_updates()}};
    if (!t.damage().empty()) j["damage"] = t.damage();
    return j;
  }
  TableInfo info;
  info.config = *std::move(config);
  info.entries = t.entries();
  info.total_updates = t.total_updates();
  info.damage = t.damage();
  return ccbeta::TableJson(info);
}

// Text for a terminal: control characters (an escape sequence in a
// description could rewrite an admin's screen) and bytes that are not UTF-8
// as \xNN, C1 controls and bidirectional overrides as \uNNNN; other UTF-8
// kept.
std::string Printable(absl::string_view text) {
  // Whether code point `cp` changes what a terminal shows rather than
  // showing a character: C1 controls, and the bidirectional overrides and
  // isolates (U+202E turns the rest of the line around).
  auto hidden = [](uint32_t cp) {
    return (cp >= 0x80 && cp <= 0x9f) || cp == 0x061c || cp == 0x200e || cp == 0x200f ||
           (cp >= 0x202a && cp <= 0x202e) || (cp >= 0x2066 && cp <= 0x2069);
  };
  std::string out;
  for (size_t i = 0; i < text.size();) {
    const unsigned char c = static_cast<unsigned char>(text[i]);
    if (c < 0x80) {
      if (c < 0x20 || c == 0x7f) {
        absl::StrAppend(&out, absl::StrFormat("\\x%02x", c));
      } else {
        out.push_back(static_cast<char>(c));
      }
      ++i;
      continue;
    }
    // A UTF-8 sequence: its length from the lead byte, then its code point.
    const size_t length = c >= 0xf0 && c <= 0xf4 ? 4 : c >= 0xe0 ? 3 : c >= 0xc2 ? 2 : 0;
    uint32_t cp = length == 4 ? c & 0x07 : length == 3 ? c & 0x0f : c & 0x1f;
    bool valid = length != 0 && i + length <= text.size();
    for (size_t k = 1; valid && k < length; ++k) {
      const unsigned char next = static_cast<unsigned char>(text[i + k]);
      valid = (next & 0xc0) == 0x80;
      cp = cp << 6 | (next & 0x3f);
    }
    if (!valid) {  // not UTF-8: the byte, escaped
      absl::StrAppend(&out, absl::StrFormat("\\x%02x", c));
      ++i;
    } else if (hidden(cp)) {
      absl::StrAppend(&out, absl::StrFormat("\\u%04x", cp));
      i += length;
    } else {
      out.append(text.data() + i, length);
      i += length;
    }
  }
  return out;
}

std::string ProducerId() {
  char host[256] = "host";
  gethostname(host, sizeof host - 1);
  const char* user = std::getenv("USER");
  return absl::StrCat("ccbeta-cli/", user != nullptr ? user : "user", "@", host);
}

// --- the program ---

struct Globals {
  std::string server = "127.0.0.1:50051";
  std::vector<std::string> seeds;  // other nodes of its cluster
  std::string timeout = "5s";
  Client::SecurityFiles security;
  std::string tls_server_name;
};

class Program {
 public:
  Program(std::ostream& out, std::ostream& err, bool interactive)
      : out_(out), err_(err), interactive_(interactive) {}

  int Run(int argc, const char* const* argv);

 private:
  // A failed call: "ccbeta: VERB TARGET: CODE: message", exit 1. What the
  // user typed and what the server said may hold escapes: printable here.
  int Fail(absl::string_view what, const absl::Status& status) {
    err_ << "ccbeta: " << Printable(what) << ": " << absl::StatusCodeToString(status.code())
         << ": " << Printable(status.message()) << "\n";
    return kExitFailed;
  }
  // A load that stopped at a batch: what was loaded before it, and that
  // the rest was not sent (the session 17 outsider's full disk: the server's
  // "done, but not yet durable" of one batch read as the whole load's).
  int LoadStopped(const std::string& table, uint64_t line, uint64_t loaded,
                  const absl::Status& status) {
    return Fail(absl::StrCat("load ", table, ": stopped at line ", line, " with ", loaded,
                             " entries loaded before the batch ending there, and the rest of the "
                             "file not sent (a load sets entries: run it again once the server "
                             "can take it)"),
                status);
  }
  int Usage(absl::string_view message) {
    err_ << "ccbeta: " << Printable(message) << "\n";
    return kExitUsage;
  }
  // A key that does not parse is bad usage (2); one outside the table is a
  // failed request (1).
  int BadKey(absl::string_view what, const absl::Status& status) {
    if (absl::IsInvalidArgument(status)) return Usage(absl::StrCat(what, ": ", status.message()));
    return Fail(what, status);
  }
  bool Confirm(absl::string_view question) {
    if (!interactive_) return true;
    out_ << question << " [y/N] " << std::flush;
    std::string answer;
    std::getline(std::cin, answer);
    return answer == "y" || answer == "Y" || answer == "yes";
  }
  Client& client() { return *client_; }

  int Tables(const std::string& format);
  int Describe(const std::string& table, const std::string& format);
  int Create(const std::string& table);
  int Delete(const std::string& table, bool yes);
  int Reset(const std::string& table, bool yes);
  int Get(const std::string& table, const std::vector<std::string>& keys,
          const std::string& format);
  int Top(const std::string& table, const std::string& by, int n, bool ascending, bool all,
          const std::string& format);
  int Observe(const std::string& table, const std::string& key,
              const std::vector<std::string>& values, const std::string& producer);
  int Dump(const std::string& table, const std::string& format, const std::string& path);
  int Load(const std::string& table, const std::string& path, bool force);
  // load's first steps: the table to load into (made from the dump's
  // configuration if it is not there), refused if it is not what the dump
  // came from unless forced.
  absl::StatusOr<v1::Table> LoadTarget(const std::string& table,
                                       const std::optional<v1::Table>& dumped, bool force);
  int Watch(const std::string& table, const std::vector<std::string>& keys, int interval_ms,
            const std::string& duration);
  int Health();
  int ClusterStatus(const std::string& format);
  std::map<std::string, std::map<std::string, double>> ReplicationLag(
      const v1::LocateResponse& cluster, std::vector<std::string>* silent);
  int Move(const std::string& table, const std::string& node);
  int Drain(const std::string& node, bool undo, const std::string& wait);
  int Sync(const std::string& producer);
  int Backup(const std::string& path);
  int VersionCommand();
  int Help(const CLI::App& app, const std::vector<std::string>& topic);
  int Completion(const CLI::App& app, const std::string& shell);

  std::ostream& out_;
  std::ostream& err_;
  const bool interactive_;
  std::unique_ptr<Client> client_;
  Client::Options client_options_;             // client_'s: for another node's client
  absl::Duration timeout_ = absl::Seconds(5);  // --timeout, parsed
  std::unique_ptr<TableSource> source_;  // the server, or a file for inspect

  // The steps of Run: the options and commands (each command's callback
  // sets args_.action), a parse error's message, the client.
  void AddGlobalOptions(CLI::App& app);
  void AddReadCommands(CLI::App* parent);
  void AddWriteCommands(CLI::App& app);
  void AddFollowAndServerCommands(CLI::App& app);
  void AddHelpCommands(CLI::App& app);
  int ParseError(const CLI::ParseError& e, const CLI::App& app, int argc,
                 const char* const* argv);
  int Connect();

  Globals globals_;
  std::string db_;  // inspect's file
  bool inspecting_ = false;
  // What the command line set, for the command's action.
  struct Args {
    std::string table, format = "table", by = "estimate", out_path, producer, key, node;
    std::string duration = "0s";
    std::vector<std::string> keys, values;
    bool yes = false, ascending = false, all = false, undo = false;
    std::string wait = "10m";
    int n = 10, interval_ms = 500;
    std::function<int()> action;
    bool offline = false;  // the action needs no server (help, completion)
  } args_;
  // create's rule-specific options, to refuse those that do not apply
  std::vector<std::pair<CLI::Option*, std::string>> rule_options_;

  // create's options
  std::string shape_, rule_ = "ccbeta", normalise_ = "sign", weight_ = "cc", description_;
  std::optional<double> k_, min_beta_, max_beta_;
  std::vector<std::string> params_;
  double beta_ = 0.1, initial_ = 0.0;
};

void Program::AddGlobalOptions(CLI::App& app) {
  if (const char* env = std::getenv("CCBETA_SERVER")) globals_.server = env;
  app.add_option("--server", globals_.server,
                 "the server: host:port or unix:PATH (env CCBETA_SERVER)")
      ->capture_default_str();
  app.add_option("--seeds", globals_.seeds,
                 "in a cluster: other nodes' addresses, comma-separated, asked when the "
                 "--server node does not answer")
      ->delimiter(',')
      ->check(Utf8Text());
  app.add_option("--timeout", globals_.timeout,
                 "deadline for every call, e.g. 5s, 500ms (0: no deadline)")
      ->capture_default_str();
  // Files, never secrets on the command line (other users can read it in ps).
  app.add_option("--tls_ca", globals_.security.tls_ca,
                 "PEM file of the CA that signed the server's certificate: connect with TLS");
  app.add_option("--tls_cert", globals_.security.tls_cert,
                 "PEM file of this client's certificate, for mutual TLS");
  app.add_option("--tls_key", globals_.security.tls_key, "PEM file of this client's private key");
  app.add_option("--tls_server_name", globals_.tls_server_name,
                 "the name the server's certificate must carry, if not the --server host");
  if (const char* env = std::getenv("CCBETA_TOKEN_FILE")) globals_.security.token_file = env;
  app.add_option("--token_file", globals_.security.token_file,
                 "file holding the bearer token to send (env CCBETA_TOKEN_FILE)");
  // Given twice (an alias, then the line), the last one counts, as in kubectl.
  for (CLI::Option* option : app.get_options()) {
    option->multi_option_policy(CLI::MultiOptionPolicy::TakeLast);
  }
}

// The read-only commands, on the server and, under `inspect`, on a file.
void Program::AddReadCommands(CLI::App* parent) {
  const std::vector<std::string> formats = {"table", "csv", "json"};
  auto* tables = parent->add_subcommand("tables", "List the tables: shape, rule, entries, updates");
  tables->add_option("-o,--format", args_.format, "table, csv or json")->check(CLI::IsMember(formats));
  tables->callback([&] { args_.action = [&] { return Tables(args_.format); }; });

  auto* describe = parent->add_subcommand("describe", "A table's configuration and statistics");
  describe->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  describe->add_option("-o,--format", args_.format, "table or json")
      ->check(CLI::IsMember({"table", "json"}));
  describe->callback([&] { args_.action = [&] { return Describe(args_.table, args_.format); }; });

  auto* get =
      parent->add_subcommand("get", "Entries by key: a flat index (517) or a multi-index (129,1)");
  get->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  get->add_option("keys", args_.keys, "keys")->required();
  get->add_option("-o,--format", args_.format, "table, csv or json")->check(CLI::IsMember(formats));
  get->callback([&] { args_.action = [&] { return Get(args_.table, args_.keys, args_.format); }; });

  auto* top = parent->add_subcommand("top", "The entries with the largest (or smallest) values");
  top->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  top->add_option("--by", args_.by, "estimate, beta, count or variance")
      ->capture_default_str()
      ->check(CLI::IsMember({"estimate", "beta", "count", "variance"}));
  top->add_option("-n", args_.n, "how many")
      ->capture_default_str()
      ->check(CLI::Validator(
          [](std::string& text) {
            int64_t n;  // decimal digits only: not 1e8, 0x10 or 1.5
            return absl::SimpleAtoi(text, &n) && text.find_first_of("+ ") == std::string::npos
                       ? std::string()
                       : absl::StrCat("\"", text, "\" is not a whole number");
          },
          "INT"))
      ->check(CLI::Range(1, 100000000));
  top->add_flag("--asc", args_.ascending, "smallest first");
  top->add_flag("--all", args_.all, "entries never updated too (left out unless asked)");
  top->add_option("-o,--format", args_.format, "table, csv or json")->check(CLI::IsMember(formats));
  top->callback([&] {
    args_.action = [&] {
      return Top(args_.table, args_.by, args_.n, args_.ascending, args_.all, args_.format);
    };
  });

  auto* dump = parent->add_subcommand("dump", "Every entry of a table, in key order (streamed)");
  dump->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  dump->add_option("-o,--format", args_.format, "table, csv or json")->check(CLI::IsMember(formats));
  dump->add_option("--out", args_.out_path, "write to this file instead of standard output");
  dump->callback(
      [&] { args_.action = [&] { return Dump(args_.table, args_.format, args_.out_path); }; });
}

void Program::AddWriteCommands(CLI::App& app) {
  auto* create = app.add_subcommand("create", "Create a table");
  create->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  create->add_option("--shape", shape_, "dimensions, e.g. 1024x4")->required();
  create
      ->add_option(
          "--rule", rule_,
          "the step-size rule: " + absl::StrJoin(WireRuleKinds(), ", ") + " (docs/RULES.md)")
      ->capture_default_str()
      ->check(CLI::IsMember(WireRuleKinds()));
  create->add_option("--param", params_,
                     "a parameter of the rule, NAME=VALUE, repeatable (e.g. --rule idbd "
                     "--param theta=0.02); unset ones take their defaults");
  rule_options_ = {
      {create->add_option("--k", k_, "ccbeta: decay of the sums, in [0, 1] (default 0.9)"),
       "ccbeta"},
      {create->add_option("--min-beta", min_beta_, "ccbeta: smallest step size (default 0.01)"),
       "ccbeta"},
      {create->add_option("--max-beta", max_beta_, "ccbeta: largest step size (default 1)"),
       "ccbeta"},
      {create->add_option("--normalise", normalise_, "ccbeta: sign or raw errors")
           ->capture_default_str()
           ->check(CLI::IsMember({"sign", "raw"})),
       "ccbeta"},
      {create->add_option("--weight", weight_, "ccbeta: beta from cc or cc2")
           ->capture_default_str()
           ->check(CLI::IsMember({"cc", "cc2"})),
       "ccbeta"},
      {create->add_option("--beta", beta_, "fixed: the step size, in (0, 1]")->capture_default_str(),
       "fixed"},
  };
  create->add_option("--initial", initial_, "every entry's estimate before its first update")
      ->capture_default_str();
  create->add_option("--description", description_, "free text")->check(Utf8Text());
  create->callback([&] { args_.action = [&] { return Create(args_.table); }; });

  auto* del = app.add_subcommand("delete", "Delete a table and all its entries");
  del->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  del->add_flag("--yes,-y", args_.yes, "do not ask for confirmation");
  del->callback([&] { args_.action = [&] { return Delete(args_.table, args_.yes); }; });

  auto* reset = app.add_subcommand("reset", "Put every entry of a table back to its initial state");
  reset->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  reset->add_flag("--yes,-y", args_.yes, "do not ask for confirmation");
  reset->callback([&] { args_.action = [&] { return Reset(args_.table, args_.yes); }; });

  auto* observe = app.add_subcommand("observe", "Send returns for one entry by hand");
  observe->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  observe->add_option("key", args_.key, "the entry")->required();
  observe->add_option("values", args_.values, "returns, applied in order")->required();
  observe->add_option("--producer", args_.producer, "producer id (default ccbeta-cli/USER@HOST)")
      ->check(Utf8Text());
  observe->callback([&] {
    args_.action = [&] { return Observe(args_.table, args_.key, args_.values, args_.producer); };
  });

  auto* load = app.add_subcommand("load", "Restore entries from a CSV written by dump");
  load->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  load->add_option("file", args_.out_path, "the CSV file ('-': standard input)")->required();
  load->add_flag("--force", args_.yes,
                 "load into a table whose rule or shape differs from the dump's");
  load->callback(
      [&] { args_.action = [&] { return Load(args_.table, args_.out_path, args_.yes); }; });
}

void Program::AddFollowAndServerCommands(CLI::App& app) {
  auto* watch =
      app.add_subcommand("watch", "Follow changing entries (a line per change when piped)");
  watch->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  watch->add_option("keys", args_.keys, "keys to watch (default: all)");
  watch->add_option("--interval-ms", args_.interval_ms, "at most one update per interval")
      ->capture_default_str();
  watch
      ->add_option("--for", args_.duration, "stop after this long, e.g. 10s (0: until interrupted)")
      ->capture_default_str();
  watch->callback([&] {
    args_.action = [&] {
      return Watch(args_.table, args_.keys, args_.interval_ms, args_.duration);
    };
  });

  auto* cluster = app.add_subcommand("cluster", "The cluster the server is a node of");
  cluster->require_subcommand(1);
  auto* status = cluster->add_subcommand("status", "Nodes, and each table's primary and replicas");
  status->add_option("-o,--format", args_.format, "table or json")
      ->check(CLI::IsMember({"table", "json"}));
  status->callback([&] { args_.action = [&] { return ClusterStatus(args_.format); }; });
  auto* move = app.add_subcommand(
      "move",
      "Move a table's primary to another node of the cluster (it catches up first: give a "
      "--timeout long enough for the table to be copied)");
  move->add_option("table", args_.table, "table name")->required()->check(Utf8Text());
  move->add_option("node", args_.node, "the node id to move it to")->required()->check(Utf8Text());
  move->callback([&] { args_.action = [&] { return Move(args_.table, args_.node); }; });

  auto* drain = app.add_subcommand(
      "drain",
      "Drain a node of the cluster: it takes no new tables and its tables move away; waits "
      "until none is placed on it");
  drain->add_option("node", args_.node, "the node id")->required()->check(Utf8Text());
  drain->add_flag("--undo", args_.undo, "end the draining: the node takes new tables again");
  drain->add_option("--wait", args_.wait,
                    "how long to wait for its tables to move away (0: do not wait; inf: until "
                    "they have)");
  drain->callback(
      [&] { args_.action = [&] { return Drain(args_.node, args_.undo, args_.wait); }; });

  auto* health = app.add_subcommand("health", "Whether the server is serving");
  health->callback([&] { args_.action = [&] { return Health(); }; });

  auto* sync = app.add_subcommand("sync", "Wait until everything the server received is durable");
  sync->add_option("--producer", args_.producer, "report this producer's durable seq")
      ->check(Utf8Text());
  sync->callback([&] { args_.action = [&] { return Sync(args_.producer); }; });

  auto* backup = app.add_subcommand(
      "backup", "A consistent copy of the database, in the server's --backup_dir");
  backup->add_option("path", args_.out_path, "file name relative to the backup folder")
      ->required()
      ->check(Utf8Text());
  backup->callback([&] { args_.action = [&] { return Backup(args_.out_path); }; });
}

void Program::AddHelpCommands(CLI::App& app) {
  auto* version = app.add_subcommand("version", "This program's version and the server's");
  version->callback([&] { args_.action = [&] { return VersionCommand(); }; });

  auto* help = app.add_subcommand("help", "Help on ccbeta or on a command (help inspect top)");
  help->add_option("command", args_.keys, "the command");
  help->callback([&] {
    args_.offline = true;
    args_.action = [&] { return Help(app, args_.keys); };
  });

  auto* completion = app.add_subcommand(
      "completion", "Print the shell completion script: source <(ccbeta completion bash)");
  completion->add_option("shell", args_.key, "bash")->required()->check(CLI::IsMember({"bash"}));
  completion->callback([&] {
    args_.offline = true;
    args_.action = [&] { return Completion(app, args_.key); };
  });
}

// The closest of `names` to `typed`, if close enough to be a typo (at
// most two edits, and fewer than half its letters); empty otherwise.
std::string Suggestion(const std::string& typed, const std::set<std::string>& names) {
  std::string best;
  size_t best_distance = 3;
  for (const std::string& name : names) {
    // Levenshtein distance, one row at a time.
    std::vector<size_t> row(name.size() + 1);
    for (size_t j = 0; j <= name.size(); ++j) row[j] = j;
    for (size_t i = 1; i <= typed.size(); ++i) {
      size_t diagonal = row[0];
      row[0] = i;
      for (size_t j = 1; j <= name.size(); ++j) {
        const size_t up = row[j];
        row[j] = std::min({row[j] + 1, row[j - 1] + 1,
                           diagonal + (typed[i - 1] == name[j - 1] ? 0 : 1)});
        diagonal = up;
      }
    }
    if (row[name.size()] < best_distance && 2 * row[name.size()] < typed.size()) {
      best_distance = row[name.size()];
      best = name;
    }
  }
  return best;
}

// The words to complete at each command path ("", "inspect", "inspect top"),
// the flags that take a value (whose next word is not a command), and the
// commands that take a table first (completed from `ccbeta tables`).
struct CompletionWords {
  std::set<std::string> value_flags;
  std::vector<std::pair<std::string, std::string>> cases;  // path, words
  std::set<std::string> takes_table;

  void Walk(const CLI::App& at, const std::string& path) {
    std::vector<std::string> words;
    for (const CLI::App* sub : at.get_subcommands([](const CLI::App*) { return true; })) {
      words.push_back(sub->get_name());
    }
    for (const CLI::App* level = &at; level != nullptr; level = level->get_parent()) {
      for (const CLI::Option* opt : level->get_options()) {
        if (!opt->nonpositional()) {
          if (opt->get_name() == "table" && level == &at) takes_table.insert(path);
          continue;
        }
        std::vector<std::string> names;
        for (const std::string& l : opt->get_lnames()) names.push_back("--" + l);
        for (const std::string& n : opt->get_snames()) names.push_back("-" + n);
        for (const std::string& name : names) {
          words.push_back(name);
          if (opt->get_type_size_max() > 0) value_flags.insert(name);
        }
      }
    }
    std::vector<std::string> unique;  // --help is every level's
    for (const std::string& w : words) {
      if (std::find(unique.begin(), unique.end(), w) == unique.end()) unique.push_back(w);
    }
    cases.emplace_back(path, absl::StrJoin(unique, " "));
    for (const CLI::App* sub : at.get_subcommands([](const CLI::App*) { return true; })) {
      Walk(*sub, path.empty() ? sub->get_name() : absl::StrCat(path, " ", sub->get_name()));
    }
  }
};

// CLI11 reports an unknown command as a missing one: name it instead.
int Program::ParseError(const CLI::ParseError& e, const CLI::App& app, int argc,
                        const char* const* argv) {
  CompletionWords words;  // the flags that take a value, from the app itself
  words.Walk(app, "");
  std::set<std::string> commands;
  for (const CLI::App* sub : app.get_subcommands([](const CLI::App*) { return true; })) {
    commands.insert(sub->get_name());
  }
  std::string unknown;
  for (int i = 1; i < argc && unknown.empty(); ++i) {
    const std::string arg = argv[i];
    if (words.value_flags.count(arg) > 0) {
      ++i;  // skip the option's value
    } else if (!arg.empty() && arg[0] != '-' && commands.count(arg) == 0) {
      unknown = arg;
    } else if (!arg.empty() && arg[0] != '-') {
      break;  // a known command: its own error is the right one
    }
  }
  if (!unknown.empty() && (dynamic_cast<const CLI::RequiredError*>(&e) != nullptr ||
                           dynamic_cast<const CLI::ExtrasError*>(&e) != nullptr)) {
    const std::string suggestion = Suggestion(unknown, commands);
    err_ << "ccbeta: unknown command \"" << Printable(unknown) << "\""
         << (suggestion.empty() ? "" : absl::StrCat("; did you mean \"", suggestion, "\"?"))
         << "\n";
  } else {
    err_ << "ccbeta: " << e.what() << "\n";
  }
  err_ << "Run 'ccbeta --help' (or 'ccbeta COMMAND --help') for usage.\n";
  return kExitUsage;
}

// The client of --server (or, for inspect, the file) that commands use.
int Program::Connect() {
  absl::Duration timeout;
  if (!absl::ParseDuration(globals_.timeout, &timeout) || timeout < absl::ZeroDuration()) {
    return Usage(absl::StrCat("--timeout \"", globals_.timeout,
                              "\" is not a duration like 5s (0: no deadline)"));
  }
  if (timeout == absl::ZeroDuration()) timeout = absl::InfiniteDuration();
  Client::Options options;
  options.timeout = timeout_ = timeout;
  if (absl::Status s = Client::LoadSecurityFiles(globals_.security, &options); !s.ok()) {
    return Usage(s.message());
  }
  options.tls_server_name = globals_.tls_server_name;
  options.seeds = globals_.seeds;
  client_options_ = options;
  client_ = Client::Connect(globals_.server, options);
  if (inspecting_) {
    absl::StatusOr<std::unique_ptr<TableSource>> file = FileSource(db_);
    if (!file.ok()) return Fail(absl::StrCat("inspect ", db_), file.status());
    source_ = std::move(*file);
  } else {
    source_ = ServerSource(client_.get());
  }
  return kExitOk;
}

int Program::Run(int argc, const char* const* argv) {
  CLI::App app{"ccbeta: query and manage the estimator tables of a ccbetad server"};
  app.name("ccbeta");
  app.require_subcommand(1);
  // Global flags anywhere on the line (ccbeta tables --server X), and
  // inspect's --db after its command: the subcommands made below inherit it.
  app.fallthrough();
  app.set_version_flag("--version", VersionLine("ccbeta"));
  AddGlobalOptions(app);
  AddReadCommands(&app);
  auto* inspect = app.add_subcommand(
      "inspect", "Read a database file directly (the daemon need not run); never modifies it");
  inspect->add_option("--db", db_, "the ccbeta database file")->required();
  inspect->require_subcommand(1);
  inspect->callback([&] { inspecting_ = true; });
  AddReadCommands(inspect);

  AddWriteCommands(app);
  AddFollowAndServerCommands(app);
  AddHelpCommands(app);

  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp&) {
    out_ << app.help();
    return kExitOk;
  } catch (const CLI::CallForAllHelp&) {
    out_ << app.help("", CLI::AppFormatMode::All);
    return kExitOk;
  } catch (const CLI::CallForVersion& e) {
    out_ << e.what() << "\n";
    return kExitOk;
  } catch (const CLI::ParseError& e) {
    return ParseError(e, app, argc, argv);
  }
  if (args_.offline) return args_.action();
  if (const int connected = Connect(); connected != kExitOk) return connected;
  return args_.action();
}

int Program::Tables(const std::string& format) {
  absl::StatusOr<std::vector<v1::Table>> tables = source_->ListTables();
  if (!tables.ok()) return Fail("tables", tables.status());
  if (format == "json") {
    ordered_json j = ordered_json::array();
    for (const v1::Table& t : *tables) j.push_back(TableJson(t));
    out_ << JsonText(j, 2) << "\n";
  } else if (format == "csv") {
    out_ << "name,shape,rule,entries,total_updates\n";
    for (const v1::Table& t : *tables) {
      out_ << Printable(t.name()) << "," << ShapeText(t) << ",\"" << RuleText(t.rule()) << "\"," << t.entries()
           << "," << t.total_updates() << "\n";
    }
  } else {
    std::vector<std::vector<std::string>> rows = {{"NAME", "SHAPE", "RULE", "ENTRIES", "UPDATES"}};
    for (const v1::Table& t : *tables) {
      rows.push_back({Printable(t.name()), ShapeText(t), RuleText(t.rule()),
                      absl::StrCat(t.entries()), absl::StrCat(t.total_updates())});
    }
    const std::vector<std::string> lines = ColumnLines(rows, /*first_number=*/3);
    for (size_t r = 0; r < lines.size(); ++r) {
      const bool damaged = r > 0 && !(*tables)[r - 1].damage().empty();
      out_ << lines[r] << (damaged ? "  DAMAGED (ccbeta describe)" : "") << "\n";
    }
  }
  return kExitOk;
}

// Each table's replication lag (replica node, seconds), as its primary
// tells: every live node is asked for its own tables'. A node that does
// not answer is named in `silent`.
std::map<std::string, std::map<std::string, double>> Program::ReplicationLag(
    const v1::LocateResponse& cluster, std::vector<std::string>* silent) {
  // Sixteen at a time, all within 2 s: a node stopped (live until its
  // lease lapses) holds up the answer that long only, and a list of
  // thousands (a broken or hostile node's: the thread each had before)
  // costs sixteen threads and the 2 s.
  constexpr int kAskers = 16;
  Client::Options options = client_options_;
  options.seeds.clear();  // this node's answer, or none
  const absl::Time until = absl::Now() + std::min(timeout_, absl::Seconds(2));
  const int n = cluster.nodes_size();
  std::vector<absl::StatusOr<v1::LocateResponse>> answers(n, absl::UnknownError(""));
  std::atomic<int> next{0};
  std::vector<std::thread> asking;
  for (int w = 0; w < std::min(n, kAskers); ++w) {
    asking.emplace_back([&] {
      for (int i = next++; i < n; i = next++) {
        Client::Options mine = options;
        mine.timeout = until - absl::Now();
        answers[i] = mine.timeout <= absl::ZeroDuration()
                         ? absl::DeadlineExceededError("not asked: the time was up")
                         : Client::Connect(cluster.nodes(i).address(), mine)->Locate();
      }
    });
  }
  for (std::thread& t : asking) t.join();
  std::map<std::string, std::map<std::string, double>> lag;
  for (int i = 0; i < cluster.nodes_size(); ++i) {
    const std::string& node = cluster.nodes(i).node_id();
    if (!answers[i].ok()) {
      silent->push_back(
          absl::StrCat(Printable(node), ": ", Printable(answers[i].status().message())));
      continue;
    }
    for (const v1::TableLocation& l : answers[i]->locations()) {
      if (l.primary_node() != node) continue;
      for (const v1::ReplicaLag& r : l.replica_lag()) lag[l.table()][r.node_id()] = r.seconds();
    }
  }
  return lag;
}

int Program::ClusterStatus(const std::string& format) {
  absl::StatusOr<v1::LocateResponse> cluster = client().Locate();
  if (!cluster.ok()) return Fail("cluster status", cluster.status());
  std::vector<std::string> silent;
  std::map<std::string, std::map<std::string, double>> lag = ReplicationLag(*cluster, &silent);
  constexpr size_t kShown = 8;
  for (size_t i = 0; i < silent.size() && i < kShown; ++i) {
    err_ << "ccbeta: cluster status: node " << silent[i] << " (its tables' lag is not shown)\n";
  }
  if (silent.size() > kShown) {
    err_ << "ccbeta: cluster status: and " << silent.size() - kShown
         << " more nodes that did not answer\n";
  }
  if (format == "json") {
    ordered_json nodes = ordered_json::array(), tables = ordered_json::array();
    for (const v1::ClusterNode& n : cluster->nodes()) {
      nodes.push_back(
          {{"node_id", n.node_id()}, {"address", n.address()}, {"draining", n.draining()}});
    }
    for (const v1::TableLocation& l : cluster->locations()) {
      ordered_json lags = ordered_json::object();
      for (const auto& [node, seconds] : lag[l.table()]) lags[node] = seconds;
      tables.push_back({{"table", l.table()},
                        {"primary", l.primary_node()},
                        {"address", l.primary_address()},
                        {"replicas", std::vector<std::string>(l.replica_nodes().begin(),
                                                              l.replica_nodes().end())},
                        {"in_sync", std::vector<std::string>(l.in_sync_nodes().begin(),
                                                             l.in_sync_nodes().end())},
                        {"lag_seconds", lags},
                        {"epoch", l.epoch()}});
    }
    out_ << JsonText(ordered_json{{"nodes", nodes}, {"tables", tables}}, 2) << "\n";
    return kExitOk;
  }
  if (cluster->nodes_size() == 0) {
    out_ << "not a cluster: " << Printable(globals_.server) << " serves its own "
         << cluster->locations_size() << " tables\n";
    return kExitOk;
  }
  std::map<std::string, int> primaries;
  for (const v1::TableLocation& l : cluster->locations()) ++primaries[l.primary_node()];
  std::vector<std::vector<std::string>> nodes = {{"NODE", "ADDRESS", "TABLES"}};
  for (const v1::ClusterNode& n : cluster->nodes()) {
    nodes.push_back({Printable(n.node_id()) + (n.draining() ? " (draining)" : ""),
                     Printable(n.address()), absl::StrCat(primaries[n.node_id()])});
  }
  for (const std::string& line : ColumnLines(nodes, /*first_number=*/2)) out_ << line << "\n";
  out_ << "\n";
  // A replica out of the in-sync set is marked: down, behind, or being
  // sent a snapshot (it cannot take the table over). Then its lag, as the
  // primary tells it.
  std::vector<std::vector<std::string>> tables = {{"TABLE", "PRIMARY", "REPLICAS (LAG)", "EPOCH"}};
  std::set<std::string> live;
  for (const v1::ClusterNode& n : cluster->nodes()) live.insert(n.node_id());
  for (const v1::TableLocation& l : cluster->locations()) {
    std::vector<std::string> replicas;
    const std::map<std::string, double>& lags = lag[l.table()];
    for (const std::string& r : l.replica_nodes()) {
      const bool in = std::find(l.in_sync_nodes().begin(), l.in_sync_nodes().end(), r) !=
                      l.in_sync_nodes().end();
      // (A dead replica with nothing to catch up on is still in sync: the
      // outsider read "in sync" of a node that was gone.)
      std::string shown =
          Printable(r) + (live.count(r) == 0 ? " (down)" : "") + (in ? "" : " (behind)");
      if (auto it = lags.find(r); it != lags.end()) {
        absl::StrAppend(
            &shown, " ",
            absl::FormatDuration(absl::Trunc(absl::Seconds(it->second), absl::Milliseconds(1))));
      }
      replicas.push_back(std::move(shown));
    }
    tables.push_back({Printable(l.table()),
                      Printable(l.primary_node()) + (l.primary_address().empty() ? " (down)" : ""),
                      replicas.empty() ? "-" : absl::StrJoin(replicas, ","),
                      absl::StrCat(l.epoch())});
  }
  for (const std::string& line : ColumnLines(tables, /*first_number=*/3)) out_ << line << "\n";
  return kExitOk;
}

int Program::Move(const std::string& table, const std::string& node) {
  absl::StatusOr<v1::TableLocation> moved = client().MoveTable(table, node);
  if (!moved.ok()) return Fail(absl::StrCat("move ", table), moved.status());
  std::vector<std::string> replicas;
  for (const std::string& r : moved->replica_nodes()) replicas.push_back(Printable(r));
  out_ << "table " << Printable(table) << ": primary " << Printable(moved->primary_node())
       << ", replicas " << (replicas.empty() ? "-" : absl::StrJoin(replicas, ",")) << ", epoch "
       << moved->epoch() << "\n";
  return kExitOk;
}

// The tables whose placement names `node`, in name order.
std::vector<std::string> PlacedOn(const v1::LocateResponse& cluster, const std::string& node) {
  std::vector<std::string> tables;
  for (const v1::TableLocation& l : cluster.locations()) {
    if (l.primary_node() == node || std::find(l.replica_nodes().begin(), l.replica_nodes().end(),
                                              node) != l.replica_nodes().end()) {
      tables.push_back(l.table());
    }
  }
  return tables;
}

int Program::Drain(const std::string& node, bool undo, const std::string& wait_text) {
  absl::Duration wait;
  if (!absl::ParseDuration(wait_text, &wait) || wait < absl::ZeroDuration()) {
    return Usage(absl::StrCat("--wait \"", Printable(wait_text),
                              "\" is not a duration like 10m (0: do not wait)"));
  }
  absl::StatusOr<bool> was = client().DrainNode(node, undo);
  if (!was.ok()) return Fail(absl::StrCat("drain ", node), was.status());
  if (undo) {
    out_ << "node " << Printable(node)
         << (*was ? " is not drained: it takes new tables again\n"
                  : " was not drained: nothing changed\n");
    return kExitOk;
  }
  out_ << "node " << Printable(node) << " is drained: it takes no new tables" << std::endl;
  // Then its tables move away, each primary moving its own: followed here.
  const absl::Time until = absl::Now() + wait;
  size_t shown = SIZE_MAX;
  std::vector<std::string> left;
  while (true) {
    absl::StatusOr<v1::LocateResponse> cluster = client().Locate();
    if (!cluster.ok()) return Fail(absl::StrCat("drain ", node), cluster.status());
    left = PlacedOn(*cluster, node);
    const bool undone =
        std::none_of(cluster->nodes().begin(), cluster->nodes().end(),
                     [&](const v1::ClusterNode& n) { return n.node_id() == node && n.draining(); });
    if (undone && !left.empty() &&
        std::any_of(cluster->nodes().begin(), cluster->nodes().end(),
                    [&](const v1::ClusterNode& n) { return n.node_id() == node; })) {
      out_ << "node " << Printable(node)
           << " is no longer drained (ccbeta drain --undo): " << left.size() << " table"
           << (left.size() == 1 ? "" : "s") << " stay on it" << std::endl;
      return kExitFailed;
    }
    if (left.empty()) {
      out_ << "node " << Printable(node) << " holds no table now: it may be stopped\n";
      return kExitOk;
    }
    if (absl::Now() >= until) break;
    if (left.size() != shown) {
      out_ << left.size() << " table" << (left.size() == 1 ? "" : "s") << " still placed on "
           << Printable(node) << std::endl;
      shown = left.size();
    }
    absl::SleepFor(std::min(absl::Milliseconds(500), until - absl::Now()));
  }
  if (wait == absl::ZeroDuration()) {
    out_ << left.size() << " table" << (left.size() == 1 ? "" : "s")
         << " still placed on it will move away (ccbeta cluster status)\n";
    return kExitOk;
  }
  std::vector<std::string> names;
  for (const std::string& t : left) names.push_back(Printable(t));
  err_ << "ccbeta: drain " << Printable(node) << ": after " << absl::FormatDuration(wait)
       << ", still placed on it: " << absl::StrJoin(names, ", ")
       << " (a copy stays where no other live node can take it: see the primary's log)\n";
  return kExitFailed;
}

int Program::Describe(const std::string& table, const std::string& format) {
  absl::StatusOr<v1::Table> t = source_->GetTable(table);
  if (!t.ok()) return Fail(absl::StrCat("describe ", table), t.status());
  // Statistics over a streamed scan: nothing of the table is held.
  double min_q = std::numeric_limits<double>::infinity(), max_q = -min_q, sum_q = 0, sum_beta = 0;
  uint64_t updated = 0, scanned = 0;
  v1::Entry most, least;
  bool any = false;
  absl::Status s = source_->Scan(table, [&](const v1::ScanResponse& page) {
    for (const v1::Entry& e : page.entries()) {
      ++scanned;
      min_q = std::min(min_q, e.estimate());
      max_q = std::max(max_q, e.estimate());
      sum_q += e.estimate();
      if (e.count() > 0) {
        ++updated;
        sum_beta += e.beta();
      }
      if (!any || e.count() > most.count()) most = e;
      if (!any || e.count() < least.count()) least = e;
      any = true;
    }
  });
  if (!s.ok()) return Fail(absl::StrCat("describe ", table), s);
  const std::vector<uint32_t> shape = ShapeOf(*t);
  const double mean_beta = updated > 0 ? sum_beta / static_cast<double>(updated) : 0.0;
  if (format == "json") {
    ordered_json j = TableJson(*t);
    j["entries_updated"] = updated;
    j["estimate_min"] = min_q;
    j["estimate_max"] = max_q;
    j["estimate_mean"] = scanned > 0 ? sum_q / static_cast<double>(scanned) : 0.0;
    j["mean_beta_of_updated"] = mean_beta;
    j["most_updated"] = EntryJson(most, shape);
    j["least_updated"] = EntryJson(least, shape);
    out_ << JsonText(j, 2) << "\n";
    return kExitOk;
  }
  out_ << absl::StrFormat(
      "name:              %s\nshape:             %s (%d entries)\nrule:              %s\n"
      "initial estimate:  %g\ndescription:       %s\ntotal updates:     %d\n"
      "entries updated:   %d of %d\nestimate:          min %.6g, max %.6g, mean %.6g\n"
      "mean beta:         %.4f (of updated entries)\n"
      "most updated:      key %d [%s], %d updates, estimate %.6g\n"
      "least updated:     key %d [%s], %d updates, estimate %.6g\n%s",
      t->name(), ShapeText(*t), t->entries(), RuleText(t->rule()), t->initial_estimate(),
      Printable(t->description()), t->total_updates(), updated, scanned, min_q, max_q,
      scanned > 0 ? sum_q / static_cast<double>(scanned) : 0.0, mean_beta, most.key(),
      MultiIndex(most.key(), shape), most.count(), most.estimate(), least.key(),
      MultiIndex(least.key(), shape), least.count(), least.estimate(),
      t->damage().empty() ? std::string()
                          : absl::StrCat("DAMAGED:           ", Printable(t->damage()),
                                         " (reset or delete it)\n"));
  return kExitOk;
}

int Program::Create(const std::string& table) {
  absl::StatusOr<std::vector<uint32_t>> shape = ParseShape(shape_);
  if (!shape.ok()) return Usage(shape.status().message());
  // A flag of another rule is a mistake, not a no-op (--rule idbd --k 0.5).
  for (const auto& [option, rule] : rule_options_) {
    if (option->count() > 0 && rule_ != rule) {
      return Usage(absl::StrCat(option->get_name(), " is a parameter of --rule ", rule,
                                ", not of ", rule_,
                                rule_ == "ccbeta" || rule_ == "fixed" || rule_ == "reducing"
                                    ? ""
                                    : absl::StrCat(" (its parameters: --param NAME=VALUE; "
                                                   "docs/RULES.md)")));
    }
  }
  v1::Table spec;
  spec.set_name(table);
  for (uint32_t d : *shape) spec.add_shape(d);
  spec.set_initial_estimate(initial_);
  spec.set_description(description_);
  absl::StatusOr<v1::Rule> rule = MakeWireRule(rule_, params_);
  if (!rule.ok()) return Usage(rule.status().message());
  *spec.mutable_rule() = *std::move(rule);
  if (rule_ == "fixed") {
    // --beta unless --param beta=... was given (0 included: the server says
    // it is out of range, rather than 0 quietly becoming --beta's default).
    const bool beta_param = std::any_of(params_.begin(), params_.end(), [](const std::string& p) {
      return absl::StartsWith(p, "beta=");
    });
    if (!beta_param) spec.mutable_rule()->mutable_fixed()->set_beta(beta_);
  } else if (rule_ == "ccbeta") {
    v1::CcBetaRule* r = spec.mutable_rule()->mutable_ccbeta();
    if (k_) r->set_k(*k_);
    if (min_beta_) r->set_min_beta(*min_beta_);
    if (max_beta_) r->set_max_beta(*max_beta_);
    r->set_normalisation(normalise_ == "raw" ? v1::NORMALISATION_RAW : v1::NORMALISATION_SIGN);
    r->set_weighting(weight_ == "cc2" ? v1::WEIGHTING_CC2 : v1::WEIGHTING_CC);
  }
  absl::StatusOr<v1::Table> t = client().CreateTable(spec);
  if (!t.ok()) return Fail(absl::StrCat("create ", table), t.status());
  out_ << absl::StrFormat("table %s: %s, %d entries, %s\n", t->name(), ShapeText(*t), t->entries(),
                          RuleText(t->rule()));
  return kExitOk;
}

int Program::Delete(const std::string& table, bool yes) {
  if (!yes && !Confirm(absl::StrCat("Delete table ", table, " and all its entries?"))) {
    err_ << "ccbeta: delete " << table << ": not confirmed; nothing was deleted\n";
    return kExitFailed;
  }
  absl::Status s = client().DeleteTable(table);
  if (!s.ok()) return Fail(absl::StrCat("delete ", table), s);
  out_ << "deleted table " << table << "\n";
  return kExitOk;
}

int Program::Reset(const std::string& table, bool yes) {
  if (!yes && !Confirm(absl::StrCat("Reset every entry of table ", table, "?"))) {
    err_ << "ccbeta: reset " << table << ": not confirmed; nothing was reset\n";
    return kExitFailed;
  }
  absl::StatusOr<v1::Table> t = client().ResetTable(table);
  if (!t.ok()) return Fail(absl::StrCat("reset ", table), t.status());
  out_ << "reset table " << table << " (" << t->entries() << " entries)\n";
  return kExitOk;
}

int Program::Get(const std::string& table, const std::vector<std::string>& texts,
                 const std::string& format) {
  absl::StatusOr<v1::Table> t = source_->GetTable(table);
  if (!t.ok()) return Fail(absl::StrCat("get ", table), t.status());
  if (!t->damage().empty()) {
    // A table whose configuration was lost has shape [1]: say why it
    // cannot be read rather than that the keys are out of range.
    absl::StatusOr<std::vector<v1::Entry>> probe = source_->Lookup(table, {0});
    if (!probe.ok()) return Fail(absl::StrCat("get ", table), probe.status());
  }
  const std::vector<uint32_t> shape = ShapeOf(*t);
  std::vector<uint64_t> keys;
  for (const std::string& text : texts) {
    absl::StatusOr<uint64_t> k = ParseKey(text, shape);
    if (!k.ok()) return BadKey(absl::StrCat("get ", table, " ", text), k.status());
    keys.push_back(*k);
  }
  absl::StatusOr<std::vector<v1::Entry>> entries = source_->Lookup(table, keys);
  if (!entries.ok()) return Fail(absl::StrCat("get ", table), entries.status());
  EntryWriter w(out_, format, shape);
  w.Begin();
  for (const v1::Entry& e : *entries) w.Write(e);
  w.End();
  return kExitOk;
}

int Program::Top(const std::string& table, const std::string& by, int n, bool ascending,
                 bool all, const std::string& format) {
  absl::StatusOr<v1::Table> t = source_->GetTable(table);
  if (!t.ok()) return Fail(absl::StrCat("top ", table), t.status());
  auto value = [&by](const v1::Entry& e) {
    if (by == "beta") return e.beta();
    if (by == "count") return static_cast<double>(e.count());
    if (by == "variance") return e.variance();
    return e.estimate();
  };
  // Keep the n best in a heap whose top is the worst kept; ties go to the
  // lower key.
  auto better = [&](const v1::Entry& a, const v1::Entry& b) {
    const double va = value(a), vb = value(b);
    if (va != vb) return ascending ? va < vb : va > vb;
    return a.key() < b.key();
  };
  std::priority_queue<v1::Entry, std::vector<v1::Entry>, decltype(better)> kept(better);
  absl::Status s = source_->Scan(table, [&](const v1::ScanResponse& page) {
    for (const v1::Entry& e : page.entries()) {
      if (e.count() == 0 && !all) continue;  // its initial state says nothing
      kept.push(e);
      if (kept.size() > static_cast<size_t>(n)) kept.pop();
    }
  });
  if (!s.ok()) return Fail(absl::StrCat("top ", table), s);
  std::vector<v1::Entry> best;
  while (!kept.empty()) {
    best.push_back(kept.top());
    kept.pop();
  }
  std::reverse(best.begin(), best.end());
  EntryWriter w(out_, format, ShapeOf(*t));
  w.Begin();
  for (const v1::Entry& e : best) w.Write(e);
  w.End();
  return kExitOk;
}

int Program::Observe(const std::string& table, const std::string& key_text,
                     const std::vector<std::string>& texts, const std::string& producer_flag) {
  absl::StatusOr<v1::Table> t = client().GetTable(table);
  if (!t.ok()) return Fail(absl::StrCat("observe ", table), t.status());
  absl::StatusOr<uint64_t> key = ParseKey(key_text, ShapeOf(*t));
  if (!key.ok()) return BadKey(absl::StrCat("observe ", table, " ", key_text), key.status());
  std::vector<double> values;
  for (const std::string& text : texts) {
    absl::StatusOr<double> v = ParseDouble(text, "value");
    if (!v.ok()) return Usage(v.status().message());
    values.push_back(*v);
  }
  UpdateStream::Options options;
  options.producer_id = producer_flag.empty() ? ProducerId() : producer_flag;
  options.table = table;
  options.max_batch_updates = values.size();
  absl::Mutex mu;
  std::vector<UpdateStream::Result> results;
  absl::StatusOr<std::unique_ptr<UpdateStream>> stream =
      UpdateStream::Open(&client(), options, [&](const UpdateStream::Result& r) {
        absl::MutexLock lock(&mu);
        results.push_back(r);
      });
  if (!stream.ok()) return Fail("observe", stream.status());
  const std::vector<uint64_t> keys(values.size(), *key);
  if (absl::Status s = (*stream)->AddBatch(table, keys, values); !s.ok()) {
    return Fail("observe", s);
  }
  // Applied and durable within --timeout (a full disk holds it applied).
  if (absl::Status s = (*stream)->Drain(timeout_, /*durable=*/true); !s.ok()) {
    return Fail(absl::StrCat("observe ", table), s);
  }
  (*stream)->Close();
  absl::MutexLock lock(&mu);
  for (const UpdateStream::Result& r : results) {
    if (!r.status.ok()) return Fail(absl::StrCat("observe ", table, " ", key_text), r.status);
    out_ << absl::StrFormat("%12s %12s %8s %8s %8s\n", "return", "estimate", "beta", "cc", "count");
    for (size_t i = 0; i < r.estimates.size(); ++i) {
      out_ << absl::StrFormat("%12.6g %12.6g %8.4f %8.4f %8d\n", values[i], r.estimates[i],
                              r.betas[i], r.ccs[i], r.counts[i]);
    }
  }
  return kExitOk;
}

int Program::Dump(const std::string& table, const std::string& format, const std::string& path) {
  absl::StatusOr<v1::Table> t = source_->GetTable(table);
  if (!t.ok()) return Fail(absl::StrCat("dump ", table), t.status());
  // --out is written whole or not at all: into a file beside it, renamed
  // over it once every entry is in (a failed dump leaves what was there).
  const std::string partial = absl::StrCat(path, ".partial-", ::getpid());
  std::ofstream file;
  if (!path.empty()) {
    file.open(partial, std::ios::binary | std::ios::trunc);
    if (!file) {
      return Fail(absl::StrCat("dump ", table),
                  absl::PermissionDeniedError(absl::StrCat("cannot write ", partial)));
    }
  }
  auto fail = [&](const absl::Status& why) {
    if (!path.empty()) std::remove(partial.c_str());
    return Fail(absl::StrCat("dump ", table), why);
  };
  std::ostream& out = path.empty() ? out_ : file;
  if (format == "csv") out << DumpConfigLine(*t) << "\n";
  EntryWriter w(out, format, ShapeOf(*t), /*with_state=*/true);
  w.Begin();
  uint64_t written = 0;
  const bool progress = interactive_ && !path.empty();
  absl::Status s = source_->Scan(table, [&](const v1::ScanResponse& page) {
    for (const v1::Entry& e : page.entries()) w.Write(e);
    written += page.entries_size();
    if (progress) err_ << "\r" << written << " / " << t->entries() << " entries" << std::flush;
  });
  if (progress) err_ << "\n";
  if (!s.ok()) return fail(s);
  w.End();
  out.flush();
  if (!out) return fail(absl::DataLossError("write failed"));
  if (!path.empty()) {
    file.close();
    if (!file || std::rename(partial.c_str(), path.c_str()) != 0) {
      return fail(absl::DataLossError(absl::StrCat("cannot write ", path)));
    }
  }
  return kExitOk;
}

absl::StatusOr<v1::Table> Program::LoadTarget(const std::string& table,
                                              const std::optional<v1::Table>& dumped,
                                              bool force) {
  absl::StatusOr<v1::Table> t = client().GetTable(table);
  if (absl::IsNotFound(t.status()) && dumped.has_value()) {
    v1::Table spec = *dumped;
    spec.set_name(table);
    t = client().CreateTable(spec);
    if (t.ok()) err_ << "ccbeta: load: created " << table << " as the dump's table was\n";
    return t;
  }
  if (!t.ok() || !dumped.has_value() || force) return t;
  const bool same_shape = std::equal(t->shape().begin(), t->shape().end(),
                                     dumped->shape().begin(), dumped->shape().end());
  if (!same_shape || t->rule().SerializeAsString() != dumped->rule().SerializeAsString()) {
    return absl::FailedPreconditionError(absl::StrCat(
        table, " is ", ShapeText(*t), " ", RuleText(t->rule()), "; the dump is of ",
        ShapeText(*dumped), " ", RuleText(dumped->rule()),
        ": its states mean nothing there (--force loads it anyway)"));
  }
  return t;
}

int Program::Load(const std::string& table, const std::string& path, bool force) {
  std::ifstream file;
  if (path != "-") {
    file.open(path);
    if (!file) return Usage(absl::StrCat("load: cannot read ", path));
  }
  std::istream& in = path == "-" ? std::cin : file;
  std::string line;
  if (!std::getline(in, line)) return Usage(absl::StrCat("load: ", path, " is empty"));
  // A dump's configuration line, if it has one (older dumps do not).
  std::optional<v1::Table> dumped;
  if (absl::StartsWith(line, kDumpConfigPrefix)) {
    absl::StatusOr<v1::Table> config = ParseDumpConfigLine(line);
    if (!config.ok()) return Usage(absl::StrCat("load: ", path, ": ", config.status().message()));
    dumped = *std::move(config);
    if (!std::getline(in, line)) return Usage(absl::StrCat("load: ", path, " has no header"));
  }
  absl::StatusOr<v1::Table> t = LoadTarget(table, dumped, force);
  if (!t.ok()) return Fail(absl::StrCat("load ", table), t.status());
  // Columns by name, so any order (and extra columns) will do.
  const std::vector<std::string> header = SplitCsvLine(line);
  const std::vector<std::string> needed = {"key",  "estimate",     "beta",         "cc",
                                           "count", "variance",    "rule_state_0",
                                           "rule_state_1", "rule_state_2"};
  std::vector<size_t> column;
  for (const std::string& name : needed) {
    auto it = std::find(header.begin(), header.end(), name);
    if (it == header.end()) {
      return Usage(absl::StrCat("load: ", path, " has no column \"", name,
                                "\" (write it with 'ccbeta dump --format csv')"));
    }
    column.push_back(static_cast<size_t>(it - header.begin()));
  }
  std::vector<v1::Entry> batch;
  uint64_t loaded = 0, line_number = 1;
  auto flush = [&]() -> absl::Status {
    if (batch.empty()) return absl::OkStatus();
    absl::StatusOr<uint64_t> n = client().Restore(table, batch);
    if (!n.ok()) return n.status();
    loaded += *n;
    batch.clear();
    if (interactive_) err_ << "\r" << loaded << " / " << t->entries() << " entries" << std::flush;
    return absl::OkStatus();
  };
  while (std::getline(in, line)) {
    ++line_number;
    if (line.empty()) continue;
    const std::vector<std::string> f = SplitCsvLine(line);
    v1::Entry e;
    uint64_t key = 0, count = 0;
    double numbers[7];
    bool ok = f.size() == header.size() && absl::SimpleAtoi(f[column[0]], &key) &&
              absl::SimpleAtoi(f[column[4]], &count);
    const size_t number_columns[] = {1, 2, 3, 5, 6, 7, 8};
    for (int i = 0; i < 7 && ok; ++i) ok = absl::SimpleAtod(f[column[number_columns[i]]], &numbers[i]);
    if (!ok) return Usage(absl::StrCat("load: ", path, " line ", line_number, " is malformed"));
    e.set_key(key);
    e.set_estimate(numbers[0]);
    e.set_beta(numbers[1]);
    e.set_cc(numbers[2]);
    e.set_count(count);
    e.set_variance(numbers[3]);
    for (int i = 4; i < 7; ++i) e.add_rule_state(numbers[i]);
    batch.push_back(std::move(e));
    if (batch.size() == 4096) {
      if (absl::Status s = flush(); !s.ok()) return LoadStopped(table, line_number, loaded, s);
    }
  }
  if (absl::Status s = flush(); !s.ok()) return LoadStopped(table, line_number, loaded, s);
  if (interactive_) err_ << "\n";
  out_ << "loaded " << loaded << " entries into " << table << "\n";
  return kExitOk;
}

int Program::Watch(const std::string& table, const std::vector<std::string>& texts,
                   int interval_ms, const std::string& duration_text) {
  absl::Duration duration;
  if (!absl::ParseDuration(duration_text, &duration)) {
    return Usage(absl::StrCat("--for \"", duration_text, "\" is not a duration"));
  }
  absl::StatusOr<v1::Table> t = client().GetTable(table);
  if (!t.ok()) return Fail(absl::StrCat("watch ", table), t.status());
  const std::vector<uint32_t> shape = ShapeOf(*t);
  v1::WatchRequest request;
  request.set_table(table);
  request.set_min_interval_ms(static_cast<uint32_t>(std::max(interval_ms, 10)));
  for (const std::string& text : texts) {
    absl::StatusOr<uint64_t> k = ParseKey(text, shape);
    if (!k.ok()) return BadKey(absl::StrCat("watch ", table, " ", text), k.status());
    request.add_keys(*k);
  }
  // On a terminal: redraw the watched entries in place, with a sparkline of
  // recent estimates. Piped: one CSV line per changed entry.
  std::map<uint64_t, std::deque<double>> history;
  std::map<uint64_t, v1::Entry> latest;
  bool first = true;
  if (!interactive_) out_ << "time," << kEntryCsvHeader;
  absl::Status s = client().Watch(
      request, duration == absl::ZeroDuration() ? absl::InfiniteDuration() : duration,
      [&](const v1::WatchResponse& r) {
        for (const v1::Entry& e : r.entries()) {
          latest[e.key()] = e;
          std::deque<double>& h = history[e.key()];
          h.push_back(e.estimate());
          if (h.size() > 24) h.pop_front();
          if (!interactive_ && !first) {
            out_ << absl::FormatTime("%H:%M:%E3S", absl::Now(), absl::LocalTimeZone()) << ","
                 << EntryCsv(e, shape);
          }
        }
        if (interactive_ && !r.more()) {  // redraw once per whole update
          static const char* kBars[] = {"▁", "▂", "▃", "▄", "▅", "▆", "▇", "█"};
          out_ << "\x1b[H\x1b[2J" << "ccbeta watch " << table << "  (Ctrl-C to stop)\n\n"
               << absl::StrFormat("%8s %10s %12s %8s %8s %10s  %s\n", "key", "index", "estimate",
                                  "beta", "cc", "count", "recent estimates");
          size_t shown = 0;
          for (const auto& [k, e] : latest) {
            if (++shown > 40) break;
            const std::deque<double>& h = history[k];
            const auto [lo, hi] = std::minmax_element(h.begin(), h.end());
            std::string spark;
            for (double v : h) {
              const int level = *hi > *lo ? static_cast<int>((v - *lo) / (*hi - *lo) * 7.0) : 3;
              spark += kBars[level];
            }
            out_ << absl::StrFormat("%8d %10s %12.6g %8.4f %8.4f %10d  %s\n", k,
                                    MultiIndex(k, shape), e.estimate(), e.beta(), e.cc(),
                                    e.count(), spark);
          }
        }
        // The first state may come in several responses: changes start
        // after the last of them.
        if (!r.more()) first = false;
        out_ << std::flush;
        return true;
      });
  if (!s.ok()) return Fail(absl::StrCat("watch ", table), s);
  return kExitOk;
}

int Program::Health() {
  absl::StatusOr<std::string> health = client().Health();
  if (!health.ok()) return Fail("health", health.status());
  out_ << *health << "\n";
  return *health == "SERVING" ? kExitOk : kExitFailed;
}

int Program::Sync(const std::string& producer) {
  absl::StatusOr<uint64_t> seq = client().Sync(producer);
  if (!seq.ok()) return Fail("sync", seq.status());
  if (producer.empty()) {
    out_ << "durable\n";
  } else {
    out_ << "durable: producer " << producer << " at seq " << *seq << "\n";
  }
  return kExitOk;
}

int Program::Backup(const std::string& path) {
  absl::StatusOr<uint64_t> bytes = client().Backup(path);
  if (!bytes.ok()) return Fail(absl::StrCat("backup ", path), bytes.status());
  out_ << "backup " << path << ": " << *bytes << " bytes\n";
  return kExitOk;
}

int Program::VersionCommand() {
  out_ << VersionLine("ccbeta") << "\n";
  absl::StatusOr<v1::ServerInfo> info = client().GetServerInfo();
  if (!info.ok()) return Fail(absl::StrCat("version: server ", globals_.server), info.status());
  out_ << absl::StrFormat("ccbetad %s (git %s) at %s, up %s\n", Printable(info->version()),
                          Printable(info->revision()), Printable(globals_.server),
                          absl::FormatDuration(std::max(
                              absl::Seconds(1), absl::Trunc(absl::Seconds(info->uptime_seconds()),
                                                            absl::Seconds(1)))));
  return kExitOk;
}

int Program::Help(const CLI::App& app, const std::vector<std::string>& topic) {
  const CLI::App* at = &app;
  for (const std::string& name : topic) {
    const std::vector<const CLI::App*> found =
        at->get_subcommands([&name](const CLI::App* sub) { return sub->get_name() == name; });
    if (found.empty()) {
      return Usage(absl::StrCat("help: no command \"", absl::StrJoin(topic, " "),
                                "\" (ccbeta help lists them)"));
    }
    at = found.front();
  }
  // Not at->help(): that shows the command selected on this line (help).
  const std::string name = absl::StrJoin({std::string("ccbeta"), absl::StrJoin(topic, " ")}, " ");
  out_ << at->get_formatter()->make_help(at, topic.empty() ? "ccbeta" : name,
                                         CLI::AppFormatMode::Normal);
  return kExitOk;
}

// A bash completion script for `app`: commands, flags, and table names
// from the server for the commands that take one.
int Program::Completion(const CLI::App& app, const std::string& shell) {
  (void)shell;  // bash only, checked by the parser
  CompletionWords c;
  c.Walk(app, "");
  const std::set<std::string>& value_flags = c.value_flags;
  out_ << "# bash completion for ccbeta: source <(ccbeta completion bash)\n"
       << "_ccbeta() {\n"
       << "  local cur=\"${COMP_WORDS[COMP_CWORD]}\" path=\"\" args=0 word i words db=\"\"\n"
       << "  for ((i = 1; i < COMP_CWORD; i++)); do\n"
       << "    word=\"${COMP_WORDS[i]}\"\n"
       << "    case \"$word\" in\n"
       << "      --db) db=\"${COMP_WORDS[i+1]}\"; ((i++)) ;;\n"
       << "      --db=*) db=\"${word#--db=}\" ;;\n"
       << "      " << absl::StrJoin(value_flags, "|") << ") ((i++)) ;;\n"
       << "      -*) ;;\n"
       << "      *) if _ccbeta_words \"${path:+$path }$word\" >/dev/null; then\n"
       << "           path=\"${path:+$path }$word\"\n"
       << "         else ((args++)); fi ;;\n"
       << "    esac\n"
       << "  done\n"
       << "  case \"${COMP_WORDS[COMP_CWORD-1]}\" in\n"
       << "    " << absl::StrJoin(value_flags, "|") << ") COMPREPLY=(); return ;;\n"
       << "  esac\n"
       << "  if [[ $cur != -* && $args == 0 ]] && _ccbeta_takes_table \"$path\"; then\n"
       << "    if [[ $path == inspect* ]]; then  # the tables of the file, not the server's\n"
       << "      words=$(ccbeta inspect tables --db \"$db\" -o csv 2>/dev/null | tail -n +2 | cut -d, -f1)\n"
       << "    else\n"
       << "      words=$(ccbeta --timeout=2s tables -o csv 2>/dev/null | tail -n +2 | cut -d, -f1)\n"
       << "    fi\n"
       << "  else\n"
       << "    words=$(_ccbeta_words \"$path\")\n"
       << "  fi\n"
       << "  COMPREPLY=($(compgen -W \"$words\" -- \"$cur\"))\n"
       << "}\n"
       << "_ccbeta_words() {\n"
       << "  case \"$1\" in\n";
  for (const auto& [path, words] : c.cases) {
    out_ << "    \"" << path << "\") echo \"" << words << "\" ;;\n";
  }
  out_ << "    *) return 1 ;;\n"
       << "  esac\n"
       << "}\n"
       << "_ccbeta_takes_table() {\n"
       << "  case \"$1\" in\n"
       << "    ";
  std::vector<std::string> quoted;
  for (const std::string& path : c.takes_table) quoted.push_back(absl::StrCat("\"", path, "\""));
  out_ << absl::StrJoin(quoted, "|") << ") return 0 ;;\n"
       << "    *) return 1 ;;\n"
       << "  esac\n"
       << "}\n"
       << "complete -F _ccbeta ccbeta\n";
  return kExitOk;
}

}  // namespace

absl::StatusOr<std::vector<uint32_t>> ParseShape(absl::string_view text) {
  std::vector<uint32_t> shape;
  for (absl::string_view part : absl::StrSplit(text, absl::ByAnyChar("x,"))) {
    uint32_t d;
    if (!absl::SimpleAtoi(part, &d) || d == 0) {
      return absl::InvalidArgumentError(
          absl::StrCat("shape \"", text, "\" must be dimensions >= 1 like 1024x4"));
    }
    shape.push_back(d);
  }
  return shape;
}

absl::StatusOr<uint64_t> ParseKey(absl::string_view text, const std::vector<uint32_t>& shape) {
  std::vector<absl::string_view> parts = absl::StrSplit(text, ',');
  uint64_t entries = 1;
  for (uint32_t d : shape) entries *= d;
  if (parts.size() == 1) {
    uint64_t key;
    if (!absl::SimpleAtoi(parts[0], &key)) {
      return absl::InvalidArgumentError(
          absl::StrCat("key \"", text, "\" is not an index (517) or a multi-index (129,1)"));
    }
    if (key >= entries) {
      return absl::OutOfRangeError(
          absl::StrCat("key ", key, " is out of range: the table has ", entries, " entries"));
    }
    return key;
  }
  if (parts.size() != shape.size()) {
    return absl::InvalidArgumentError(absl::StrCat("key \"", text, "\" has ", parts.size(),
                                                   " indices; the table has ", shape.size(),
                                                   " dimensions"));
  }
  uint64_t key = 0;
  for (size_t i = 0; i < parts.size(); ++i) {
    uint64_t index;
    if (!absl::SimpleAtoi(parts[i], &index)) {
      return absl::InvalidArgumentError(absl::StrCat("key \"", text, "\": \"", parts[i],
                                                     "\" is not an index"));
    }
    if (index >= shape[i]) {
      return absl::OutOfRangeError(absl::StrCat("key \"", text, "\": index ", index,
                                                " is out of range for dimension ", i, " (size ",
                                                shape[i], ")"));
    }
    key = key * shape[i] + index;
  }
  return key;
}

int RunCli(int argc, const char* const* argv, std::ostream& out, std::ostream& err,
           bool interactive) {
  Program program(out, err, interactive);
  return program.Run(argc, argv);
}

}  // namespace ccbeta::cli
