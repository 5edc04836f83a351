// The `ccbeta` binary, as a user runs it, against a real ccbetad process.

#include "client/cli/cli.h"

#include <grpcpp/grpcpp.h>
#include <poll.h>
#include <pty.h>
#include <sys/wait.h>

#include <atomic>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <regex>
#include <thread>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"
#include "server/store/sqlite.h"
#include "tests/support/daemon_process.h"

#ifndef CCBETAD_PATH
#error "CCBETAD_PATH must name the ccbetad binary"
#endif
#ifndef CCBETA_CLI_PATH
#error "CCBETA_CLI_PATH must name the ccbeta binary"
#endif

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

struct Outcome {
  int exit = -1;
  std::string out, err;
};

std::string Slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

class CliTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    dir_ = new fs::path(fs::path(::testing::TempDir()) / ("cli_" + std::to_string(::getpid())));
    fs::remove_all(*dir_);
    fs::create_directories(*dir_ / "backups");
    target_ = new std::string("unix:" + (*dir_ / "sock").string());
    daemon_ = new testing::DaemonProcess(
        CCBETAD_PATH, {"--listen=" + *target_, "--db=" + (*dir_ / "ccbeta.db").string(),
                       "--backup_dir=" + (*dir_ / "backups").string()});
    ASSERT_TRUE(daemon_->Start());
    ASSERT_TRUE(daemon_->WaitServing(*target_, absl::Seconds(30)));
  }
  static void TearDownTestSuite() {
    EXPECT_EQ(daemon_->Stop(), 0);
    delete daemon_;
    fs::remove_all(*dir_);
    delete dir_;
    delete target_;
  }

  // Runs `ccbeta --server=... ARGS` through the shell, as a user would.
  static Outcome Ccbeta(const std::string& args, const std::string& server = "") {
    // Files of its own per call: calls may run at once (watch beside observe).
    static std::atomic<int> calls{0};
    const int n = ++calls;
    const fs::path out = *dir_ / absl::StrCat("out", n, ".txt");
    const fs::path err = *dir_ / absl::StrCat("err", n, ".txt");
    // A generous deadline unless the test sets its own: a loaded machine
    // (CI runs tests two at a time) can take more than the default 5 s to
    // finish a connection's handshake.
    const std::string timeout =
        args.find("--timeout") == std::string::npos ? " --timeout=30s" : "";
    const std::string command = absl::StrCat(
        CCBETA_CLI_PATH, " --server=", server.empty() ? *target_ : server, timeout, " ", args,
        " >", out.string(), " 2>", err.string(), " </dev/null");
    const int status = std::system(command.c_str());
    Outcome r;
    r.exit = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
    r.out = Slurp(out);
    r.err = Slurp(err);
    return r;
  }

  static fs::path* dir_;
  static std::string* target_;
  static testing::DaemonProcess* daemon_;
};
fs::path* CliTest::dir_ = nullptr;
std::string* CliTest::target_ = nullptr;
testing::DaemonProcess* CliTest::daemon_ = nullptr;

TEST_F(CliTest, CreateListAndDescribeInEveryFormat) {
  Outcome r = Ccbeta("create fmt --shape 16x4 --k 0.8 --description 'a test table'");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.out.find("16x4, 64 entries, ccbeta(k=0.8"), std::string::npos) << r.out;
  ASSERT_EQ(Ccbeta("create fixedfmt --shape 10 --rule fixed --beta 0.25").exit, 0);

  r = Ccbeta("tables");
  ASSERT_EQ(r.exit, 0);
  EXPECT_NE(r.out.find("NAME"), std::string::npos);
  EXPECT_NE(r.out.find("fixed(beta=0.25)"), std::string::npos) << r.out;

  r = Ccbeta("tables --format csv");
  ASSERT_EQ(r.exit, 0);
  EXPECT_EQ(r.out.substr(0, r.out.find('\n')), "name,shape,rule,entries,total_updates");
  EXPECT_NE(r.out.find("\nfixedfmt,10,\"fixed(beta=0.25)\",10,0\n"), std::string::npos) << r.out;

  r = Ccbeta("tables --format json");
  ASSERT_EQ(r.exit, 0);
  const nlohmann::json tables = nlohmann::json::parse(r.out);
  ASSERT_TRUE(tables.is_array());
  bool found = false;
  for (const auto& t : tables) {
    if (t["name"] == "fmt") {
      found = true;
      EXPECT_EQ(t["entries"], 64);
      EXPECT_EQ(t["shape"], nlohmann::json::array({16, 4}));
      EXPECT_EQ(t["description"], "a test table");
    }
    // The web API's form (core/table_json.h): the rule's name and its text
    // apart, and the parameters object.
    if (t["name"] == "fixedfmt") {
      EXPECT_EQ(t["rule"], "fixed") << t;
      EXPECT_EQ(t["rule_text"], "fixed(beta=0.25)") << t;
      EXPECT_EQ(t["params"], nlohmann::json::parse(R"({"beta": 0.25})")) << t;
    }
    if (t["name"] == "fmt") {
      EXPECT_EQ(t["rule"], "ccbeta") << t;
      EXPECT_EQ(t["rule_text"].get<std::string>().rfind("ccbeta(k=0.8,", 0), 0u) << t;
      EXPECT_EQ(t["params"]["k"], 0.8) << t;
      EXPECT_EQ(t["params"]["normalisation"], "sign") << t;
    }
  }
  EXPECT_TRUE(found);

  r = Ccbeta("describe fmt --format json");
  ASSERT_EQ(r.exit, 0) << r.err;
  const nlohmann::json d = nlohmann::json::parse(r.out);
  EXPECT_EQ(d["entries_updated"], 0);
  EXPECT_EQ(d["total_updates"], 0);
  r = Ccbeta("describe fmt");
  EXPECT_NE(r.out.find("entries updated:   0 of 64"), std::string::npos) << r.out;
}

// Issue 17, finding 12: a description's escape sequences reached an
// admin's terminal raw (here one that would clear the screen).
TEST_F(CliTest, DescribeEscapesControlCharacters) {
  v1::Table spec;
  spec.set_name("esc");
  spec.add_shape(4);
  spec.set_description("before\x1b[2J\rafter");
  ASSERT_TRUE(Client::Connect(*target_, {})->CreateTable(spec).ok());
  Outcome r = Ccbeta("describe esc");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_EQ(r.out.find('\x1b'), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("before\\x1b[2J\\x0dafter"), std::string::npos) << r.out;
  // C1 controls and bidirectional overrides (U+202E reverses the rest of a
  // line on screen) are escaped too; other UTF-8 is kept.
  spec.set_name("bidi");
  spec.set_description("x\u202eevil\u00e9\u0085y\u2067z");
  ASSERT_TRUE(Client::Connect(*target_, {})->CreateTable(spec).ok());
  r = Ccbeta("describe bidi");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.out.find("x\\u202eevil\u00e9\\u0085y\\u2067z"), std::string::npos) << r.out;
}

// The third outsider review: a typed table name's escapes came back raw in
// the error (`ccbeta get $'\e]0;pwn\a' 0` set the terminal's title).
TEST_F(CliTest, ErrorsEscapeWhatWasTyped) {
  Outcome r = Ccbeta("get 'q\x1b]0;pwn\x07' 0");
  EXPECT_EQ(r.exit, 1) << r.err;
  EXPECT_EQ(r.err.find('\x1b'), std::string::npos) << r.err;
  EXPECT_EQ(r.err.find('\a'), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("\\x1b]0;pwn\\x07"), std::string::npos) << r.err;
}

// Found by the outsider review of issue 17: --param beta=0 for the fixed
// rule was taken for "not given" and became fixed(beta=0.1).
TEST_F(CliTest, AFixedBetaOfZeroIsRefusedNotReplaced) {
  Outcome r = Ccbeta("create fb0 --shape 1 --rule fixed --param beta=0");
  EXPECT_EQ(r.exit, 1) << r.out;
  EXPECT_NE(r.err.find("beta must be in (0, 1]"), std::string::npos) << r.err;
  r = Ccbeta("create fb1 --shape 1 --rule fixed --param beta=0.25");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.out.find("fixed(beta=0.25)"), std::string::npos) << r.out;
}

// Every rule of the API can be chosen, its parameters by name.
TEST_F(CliTest, CreatesATableOfEveryRuleWithNamedParameters) {
  Outcome r = Ccbeta("create meta --shape 8 --rule idbd --param theta=0.02 --param max_beta=0.5");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.out.find("idbd(theta=0.02, initial_beta=0.05, min_beta=1e-06, max_beta=0.5)"),
            std::string::npos)
      << r.out;
  for (const char* rule : {"harmonic", "polynomial", "mcclain", "stc", "kesten", "autostep",
                           "delta_bar_delta", "rmsprop", "adam", "osa", "ccpersist"}) {
    r = Ccbeta(absl::StrCat("create t_", rule, " --shape 4 --rule ", rule));
    EXPECT_EQ(r.exit, 0) << rule << ": " << r.err;
    EXPECT_NE(r.out.find(absl::StrCat(", ", rule, "(")), std::string::npos) << r.out;
  }
  r = Ccbeta("observe meta 3 1.0");
  ASSERT_EQ(r.exit, 0) << r.err;
  r = Ccbeta("get meta 3 --format json");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_NEAR(nlohmann::json::parse(r.out)[0]["beta"].get<double>(), 0.05, 1e-12) << r.out;

  r = Ccbeta("create p --shape 4 --rule harmonic --param b=1");
  EXPECT_EQ(r.exit, 2);
  EXPECT_NE(r.err.find("harmonic has no parameter \"b\"; it has a"), std::string::npos) << r.err;
  r = Ccbeta("create p --shape 4 --rule harmonic --param a=ten");
  EXPECT_EQ(r.exit, 2);
  EXPECT_NE(r.err.find("a must be a number"), std::string::npos) << r.err;
  r = Ccbeta("create p --shape 4 --rule harmonic --param a=0");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("INVALID_ARGUMENT: harmonic: a must be in (0, 1e+12], got 0"),
            std::string::npos)
      << r.err;
  EXPECT_EQ(Ccbeta("create p --shape 4 --rule nosuch").exit, 2);
  EXPECT_EQ(Ccbeta("describe p").exit, 1);  // nothing was created
}

TEST_F(CliTest, ObserveGetAndTopShowTheRuleAtWork) {
  ASSERT_EQ(Ccbeta("create obs --shape 16x4").exit, 0);
  Outcome r = Ccbeta("observe obs 3,1 0.5 0.7 0");
  ASSERT_EQ(r.exit, 0) << r.err;
  // beta_1 = 1, beta_2 = 1/sqrt(1.9) = 0.7255, beta_3 = MIN_BETA (see the rule tests).
  EXPECT_NE(r.out.find("1.0000"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("0.7255"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("0.0100"), std::string::npos) << r.out;

  r = Ccbeta("get obs 13 3,1 --format json");
  ASSERT_EQ(r.exit, 0) << r.err;
  const nlohmann::json e = nlohmann::json::parse(r.out);
  ASSERT_EQ(e.size(), 2u);
  EXPECT_EQ(e[0], e[1]);  // flat 13 is multi-index 3,1 of a 16x4 table
  EXPECT_EQ(e[0]["count"], 3);
  const double q2 = 0.5 + 0.2 / std::sqrt(1.9);
  EXPECT_NEAR(e[0]["estimate"].get<double>(), q2 + 0.01 * (0.0 - q2), 1e-12);
  // JSON and CSV carry the same double, to the last bit.
  const std::string csv = Ccbeta("get obs 13 --format csv").out;
  const std::string row = csv.substr(csv.find("\n13,") + 1);
  const double from_csv = std::stod(row.substr(row.find("\",") + 2));
  EXPECT_EQ(from_csv, e[0]["estimate"].get<double>());

  r = Ccbeta("get obs 13 --format csv");
  EXPECT_EQ(r.out.substr(0, r.out.find('\n')), "key,index,estimate,beta,cc,count,variance");
  EXPECT_NE(r.out.find("\n13,\"3,1\","), std::string::npos) << r.out;

  // Entries never updated are left out unless asked for (--asc listed
  // them first, and they say nothing).
  r = Ccbeta("top obs --by count -n 2 --format csv");
  ASSERT_EQ(r.exit, 0);
  EXPECT_NE(r.out.find("\n13,\"3,1\","), std::string::npos) << r.out;
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 2) << r.out;  // the header, 13
  r = Ccbeta("top obs --by count -n 2 --all -o csv");
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 3) << r.out;
  r = Ccbeta("top obs --by estimate --asc -n 1 --format csv");
  EXPECT_NE(r.out.find("\n13,\"3,1\","), std::string::npos) << r.out;
  r = Ccbeta("top obs --by estimate --asc -n 1 --all --format csv");
  EXPECT_NE(r.out.find("\n0,\"0,0\",0,"), std::string::npos) << r.out;
}

TEST_F(CliTest, DumpStreamsEveryEntryInEachFormat) {
  ASSERT_EQ(Ccbeta("create dumped --shape 5000").exit, 0);
  ASSERT_EQ(Ccbeta("observe dumped 4999 1.5").exit, 0);
  Outcome r = Ccbeta("dump dumped --format csv");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 5002);
  // First the table's configuration, as a comment CSV readers skip, then
  // the columns as they always were.
  const std::vector<std::string> lines = absl::StrSplit(r.out, '\n');
  EXPECT_EQ(lines[0].rfind("# ccbeta table {\"name\":\"dumped\",\"shape\":[5000],\"rule\":", 0),
            0u)
      << lines[0];
  EXPECT_EQ(lines[1],
            "key,index,estimate,beta,cc,count,variance,rule_state_0,rule_state_1,rule_state_2");
  // ccBeta's state after one update: sse = 1, sp = 0, previous sign = +1.
  EXPECT_NE(r.out.find("\n4999,\"4999\",1.5,1,1,1,0,1,0,1\n"), std::string::npos);
  r = Ccbeta("dump dumped --format json");
  const nlohmann::json all = nlohmann::json::parse(r.out);
  ASSERT_EQ(all.size(), 5000u);
  EXPECT_EQ(all[4999]["estimate"], 1.5);
  const fs::path file = *dir_ / "dump.csv";
  r = Ccbeta("dump dumped --format csv --out " + file.string());
  ASSERT_EQ(r.exit, 0);
  EXPECT_TRUE(r.out.empty());
  const Outcome again = Ccbeta("dump dumped --format csv");
  EXPECT_EQ(Slurp(file).size(), again.out.size()) << again.exit << ": " << again.err;
}

TEST_F(CliTest, DumpThenLoadReproducesTheTableBitForBit) {
  ASSERT_EQ(Ccbeta("create original --shape 300x2").exit, 0);
  for (const char* batch : {"observe original 7 0.5 0.7 0.1 0.9", "observe original 599 -3 1e-300",
                            "observe original 0,1 2 2 2 2 2"}) {
    ASSERT_EQ(Ccbeta(batch).exit, 0);
  }
  const fs::path file = *dir_ / "original.csv";
  ASSERT_EQ(Ccbeta("dump original --format csv --out " + file.string()).exit, 0);
  ASSERT_EQ(Ccbeta("create copy --shape 300x2").exit, 0);
  Outcome r = Ccbeta("load copy " + file.string());
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.out.find("loaded 600 entries"), std::string::npos) << r.out;
  // Past the configuration line (it names the table): every number printed
  // with 17 digits, bit for bit.
  auto entries = [](const std::string& dump) { return dump.substr(dump.find('\n') + 1); };
  const std::string a = Ccbeta("dump original --format csv").out;
  const std::string b = Ccbeta("dump copy --format csv").out;
  EXPECT_EQ(entries(a), entries(b));
  EXPECT_EQ(nlohmann::json::parse(Ccbeta("describe copy --format json").out)["total_updates"], 11);
  // And the copy goes on exactly as the original does.
  ASSERT_EQ(Ccbeta("observe original 7 0.3").exit, 0);
  ASSERT_EQ(Ccbeta("observe copy 7 0.3").exit, 0);
  EXPECT_EQ(Ccbeta("get original 7 --format csv").out, Ccbeta("get copy 7 --format csv").out);

  { std::ofstream(*dir_ / "bad.csv") << "key,estimate\n1,2\n"; }
  r = Ccbeta("load copy " + (*dir_ / "bad.csv").string());
  EXPECT_EQ(r.exit, 2);
  EXPECT_NE(r.err.find("no column"), std::string::npos) << r.err;
  // The dump carries its table's configuration (issue 19): a table that
  // does not exist is made as the dumped one was, and one of another shape
  // or rule is refused unless forced.
  r = Ccbeta("load remade " + file.string());
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.err.find("created remade as the dump's table was"), std::string::npos) << r.err;
  EXPECT_EQ(entries(Ccbeta("dump remade --format csv").out), entries(a));
  ASSERT_EQ(Ccbeta("create small --shape 1").exit, 0);
  r = Ccbeta("load small " + file.string());
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("FAILED_PRECONDITION: small is 1 ccbeta("), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("the dump is of 300x2 ccbeta("), std::string::npos) << r.err;
  r = Ccbeta("load small --force " + file.string());
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("OUT_OF_RANGE"), std::string::npos) << r.err;  // forced, it tried
  ASSERT_EQ(Ccbeta("create fixedcopy --shape 300x2 --rule fixed --beta 0.2").exit, 0);
  r = Ccbeta("load fixedcopy " + file.string());
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("fixedcopy is 300x2 fixed(beta=0.2)"), std::string::npos) << r.err;
  // Forced, the server still refuses states its rule cannot produce.
  r = Ccbeta("load fixedcopy --force " + file.string());
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("not a state the table's rule fixed can produce"), std::string::npos)
      << r.err;
  // A dump from before the configuration line still loads into its table.
  std::ofstream(*dir_ / "old.csv") << entries(a);
  EXPECT_EQ(Ccbeta("load copy " + (*dir_ / "old.csv").string()).exit, 0);
  // A hostile first line: not JSON, bytes that are not UTF-8, a field the
  // API lacks, a configuration the server refuses (nothing is made).
  for (const std::string& line :
       {std::string("{not json"), std::string("{\"shape\":[4],\"description\":\"\xff\"}"),
        std::string("{\"bogus\":1}")}) {
    { std::ofstream(*dir_ / "garbled.csv") << "# ccbeta table " << line << "\n" << entries(a); }
    r = Ccbeta("load garbled " + (*dir_ / "garbled.csv").string());
    EXPECT_EQ(r.exit, 2) << line;
    EXPECT_NE(r.err.find("is not a table's configuration"), std::string::npos) << r.err;
  }
  {
    std::ofstream(*dir_ / "huge.csv") << "# ccbeta table {\"shape\":[4294967295,4294967295]}\n"
                                      << entries(a);
  }
  r = Ccbeta("load huge " + (*dir_ / "huge.csv").string());
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("RESOURCE_EXHAUSTED"), std::string::npos) << r.err;
  EXPECT_EQ(Ccbeta("describe huge").exit, 1);
  EXPECT_EQ(Ccbeta("describe garbled").exit, 1);
}

TEST_F(CliTest, DeleteResetSyncHealthBackup) {
  ASSERT_EQ(Ccbeta("create gone --shape 4").exit, 0);
  ASSERT_EQ(Ccbeta("observe gone 1 2.0").exit, 0);
  Outcome r = Ccbeta("reset gone");  // not a terminal: no question asked
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(Ccbeta("get gone 1 --format json").out)[0]["count"], 0);
  EXPECT_EQ(Ccbeta("delete gone --yes").exit, 0);
  r = Ccbeta("get gone 1");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("NOT_FOUND"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("gone"), std::string::npos) << r.err;

  EXPECT_EQ(Ccbeta("sync").exit, 0);
  r = Ccbeta("health");
  EXPECT_EQ(r.exit, 0) << r.err;
  EXPECT_EQ(r.out, "SERVING\n");
  // A server alone is no cluster; it says how many tables it serves.
  r = Ccbeta("cluster status");
  EXPECT_EQ(r.exit, 0) << r.err;
  EXPECT_EQ(r.out.rfind("not a cluster: ", 0), 0u) << r.out;
  EXPECT_NE(r.out.find(" serves its own "), std::string::npos) << r.out;
  EXPECT_EQ(Ccbeta("cluster").exit, 2) << "a command needs its subcommand";
  r = Ccbeta("backup cli-copy.db");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_TRUE(fs::exists(*dir_ / "backups" / "cli-copy.db"));
  r = Ccbeta("backup ../escape.db");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("INVALID_ARGUMENT"), std::string::npos);
}

TEST_F(CliTest, ErrorsHaveSpecificCodesAndExitStatus) {
  ASSERT_EQ(Ccbeta("create errs --shape 16x4").exit, 0);
  Outcome r = Ccbeta("get errs 64");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("OUT_OF_RANGE"), std::string::npos) << r.err;
  r = Ccbeta("get errs 16,0");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("dimension 0"), std::string::npos) << r.err;
  r = Ccbeta("get errs 1,x");
  EXPECT_EQ(r.exit, 2);  // a malformed key is bad usage
  r = Ccbeta("get errs 1,2,3");
  EXPECT_EQ(r.exit, 2);
  r = Ccbeta("create errs --shape 16x5");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("ALREADY_EXISTS"), std::string::npos) << r.err;
  r = Ccbeta("create bad --shape 4 --k 3");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("INVALID_ARGUMENT"), std::string::npos) << r.err;
  EXPECT_EQ(Ccbeta("create bad --shape 4x0").exit, 2);
  EXPECT_EQ(Ccbeta("create bad").exit, 2);  // --shape is required
  r = Ccbeta("frobnicate");
  EXPECT_EQ(r.exit, 2);
  EXPECT_NE(r.err.find("unknown command \"frobnicate\""), std::string::npos) << r.err;
  EXPECT_EQ(Ccbeta("tables --format xml").exit, 2);
  EXPECT_EQ(Ccbeta("--timeout=soon tables").exit, 2);
  r = Ccbeta("observe errs 1 nan");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("INVALID_ARGUMENT"), std::string::npos) << r.err;
  // Counts are whole numbers in decimal, said so (the range was blamed).
  for (const char* n : {"1e8", "0x10", "1.5", "abc", "+5"}) {
    r = Ccbeta(absl::StrCat("top errs -n ", n));
    EXPECT_EQ(r.exit, 2) << n;
    EXPECT_NE(r.err.find("is not a whole number"), std::string::npos) << n << ": " << r.err;
  }
  EXPECT_EQ(Ccbeta("top errs -n 100000000").exit, 0);
  r = Ccbeta("top errs -n 100000001");
  EXPECT_EQ(r.exit, 2);
  EXPECT_NE(r.err.find("not in range"), std::string::npos) << r.err;
  // Text that is not UTF-8 is refused here, before protobuf logs about it.
  r = Ccbeta("create bad --shape 4 --description \"$(printf 'caf\\351')\"");
  EXPECT_EQ(r.exit, 2) << r.err;
  EXPECT_NE(r.err.find("not valid UTF-8"), std::string::npos) << r.err;
  EXPECT_EQ(r.err.find("libprotobuf"), std::string::npos) << r.err;
  r = Ccbeta("get \"$(printf 'caf\\351')\" 1");
  EXPECT_EQ(r.exit, 2) << r.err;
  EXPECT_NE(r.err.find("not valid UTF-8"), std::string::npos) << r.err;
  // A value past the bounds is printed exactly (1e+100 looked within them).
  r = Ccbeta("observe errs 1 1.0000000001e100");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("1.0000000001e+100"), std::string::npos) << r.err;
  EXPECT_EQ(Ccbeta("--help").exit, 0);
  EXPECT_EQ(Ccbeta("get --help").exit, 0);
}

TEST_F(CliTest, AnUnreachableServerFailsWithinTheTimeout) {
  Outcome r = Ccbeta("--timeout=1s tables", "unix:" + (*dir_ / "no-such-socket").string());
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("UNAVAILABLE"), std::string::npos) << r.err;
  r = Ccbeta("--timeout=1s tables", "127.0.0.1:1");
  EXPECT_EQ(r.exit, 1);
  r = Ccbeta("--timeout=1s health", "127.0.0.1:1");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("health: UNAVAILABLE"), std::string::npos) << r.err;
}

TEST_F(CliTest, WatchPrintsALinePerChangeWhenPiped) {
  ASSERT_EQ(Ccbeta("create watched --shape 8").exit, 0);
  Outcome watch;
  std::atomic<bool> watching{true};
  std::thread watcher([&] {
    watch = Ccbeta("watch watched 2 5 --interval-ms 20 --for 3s");
    watching = false;
  });
  // Changes all the while the watch runs (not one after a guess of when it
  // has started): those after its first state are each a line.
  while (watching) {
    ASSERT_EQ(Ccbeta("observe watched 5 1.0 2.0").exit, 0);
    ASSERT_EQ(Ccbeta("observe watched 6 1.0").exit, 0);  // not watched
    absl::SleepFor(absl::Milliseconds(100));
  }
  watcher.join();
  EXPECT_EQ(watch.exit, 0) << watch.err;
  EXPECT_EQ(watch.out.substr(0, watch.out.find('\n')),
            "time,key,index,estimate,beta,cc,count,variance");
  EXPECT_NE(watch.out.find(",5,\"5\","), std::string::npos) << watch.out;
  EXPECT_EQ(watch.out.find(",6,\"6\","), std::string::npos) << watch.out;
}

// Issue 19: the habits kubectl and sqlite3 users bring.
TEST_F(CliTest, GlobalFlagsGoAnywhereOnTheLine) {
  ASSERT_EQ(Ccbeta("create anywhere --shape 2").exit, 0);
  // The --server Ccbeta() puts first is overridden by a later one.
  Outcome r = Ccbeta("tables -o csv --server " + *target_, "unix:/nonexistent");
  EXPECT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.out.find("\nanywhere,2,"), std::string::npos) << r.out;
  r = Ccbeta("describe anywhere --timeout 0");  // 0: no deadline
  EXPECT_EQ(r.exit, 0) << r.err;
  EXPECT_EQ(Ccbeta("tables --timeout -1s").exit, 2);
  // inspect's --db after its command.
  const fs::path copy = *dir_ / "anywhere.db";
  ASSERT_EQ(Ccbeta("backup anywhere.db").exit, 0);
  r = Ccbeta("inspect tables -o csv --db " + (*dir_ / "backups" / "anywhere.db").string());
  EXPECT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.out.find("\nanywhere,2,"), std::string::npos) << r.out;
}

TEST_F(CliTest, VersionHelpAndSuggestions) {
  Outcome r = Ccbeta("--version");
  EXPECT_EQ(r.exit, 0);
  EXPECT_TRUE(std::regex_search(r.out, std::regex("^ccbeta [0-9]+\\.[0-9]+\\.[0-9]+ \\(git "
                                                   "[0-9a-f]{12}(-dirty)?|unknown\\)\n$")))
      << r.out;
  r = Ccbeta("version");
  EXPECT_EQ(r.exit, 0) << r.err;
  EXPECT_TRUE(std::regex_search(r.out, std::regex("\nccbetad [0-9.]+ \\(git [0-9a-f]{12}.*\\) "
                                                   "at unix:.*, up [0-9]+")))
      << r.out;
  r = Ccbeta("version", "unix:" + (*dir_ / "nobody").string());
  EXPECT_EQ(r.exit, 1);
  EXPECT_EQ(r.out.find("ccbeta "), 0u) << r.out;  // its own version still said
  EXPECT_NE(r.err.find("UNAVAILABLE"), std::string::npos) << r.err;
  // help, help COMMAND, help COMMAND COMMAND: without a server.
  const std::string nobody = "unix:" + (*dir_ / "nobody").string();
  r = Ccbeta("help", nobody);
  EXPECT_EQ(r.exit, 0);
  EXPECT_NE(r.out.find("Subcommands:"), std::string::npos) << r.out;
  r = Ccbeta("help top", nobody);
  EXPECT_EQ(r.exit, 0);
  EXPECT_NE(r.out.find("--asc"), std::string::npos) << r.out;
  r = Ccbeta("help inspect dump", nobody);
  EXPECT_EQ(r.exit, 0);
  EXPECT_NE(r.out.find("--out"), std::string::npos) << r.out;
  r = Ccbeta("help frobnicate", nobody);
  EXPECT_EQ(r.exit, 2);
  // A typo gets the command it was meant to be; nonsense gets none.
  r = Ccbeta("tabels");
  EXPECT_EQ(r.exit, 2);
  EXPECT_NE(r.err.find("unknown command \"tabels\"; did you mean \"tables\"?"),
            std::string::npos)
      << r.err;
  r = Ccbeta("dscribe x");
  EXPECT_NE(r.err.find("did you mean \"describe\"?"), std::string::npos) << r.err;
  r = Ccbeta("xyzzy");
  EXPECT_NE(r.err.find("unknown command \"xyzzy\"\n"), std::string::npos) << r.err;
}

TEST_F(CliTest, BashCompletesCommandsFlagsAndTableNames) {
  ASSERT_EQ(Ccbeta("create completed.q --shape 2").exit, 0);
  const Outcome script = Ccbeta("completion bash", "unix:" + (*dir_ / "nobody").string());
  ASSERT_EQ(script.exit, 0) << script.err;
  std::ofstream(*dir_ / "completion.sh") << script.out;
  // Each line typed so far, and what TAB offers.
  auto complete = [&](const std::string& typed) {
    std::ofstream(*dir_ / "typed.txt") << typed;
    const std::string command = absl::StrCat(
        "bash -c 'source ", (*dir_ / "completion.sh").string(),
        "; ccbeta() { ", CCBETA_CLI_PATH, " --server=", *target_, " \"$@\"; }",
        "; line=$(cat ", (*dir_ / "typed.txt").string(), ")",
        "; read -ra COMP_WORDS <<< \"$line\"; [[ $line == *\" \" ]] && COMP_WORDS+=(\"\")",
        "; COMP_CWORD=$((${#COMP_WORDS[@]} - 1)); _ccbeta; echo \"${COMPREPLY[*]}\"' > ",
        (*dir_ / "offered.txt").string());
    EXPECT_EQ(std::system(command.c_str()), 0);
    std::string offered = Slurp(*dir_ / "offered.txt");
    if (!offered.empty() && offered.back() == '\n') offered.pop_back();
    return offered;
  };
  EXPECT_EQ(complete("ccbeta ta"), "tables");
  EXPECT_EQ(complete("ccbeta --timeout 5s des"), "describe");  // a flag's value is skipped
  EXPECT_EQ(complete("ccbeta top x --b"), "--by");
  EXPECT_EQ(complete("ccbeta inspect du"), "dump");
  EXPECT_EQ(complete("ccbeta describe compl"), "completed.q");  // asked of the server
  // inspect's tables come from its --db file, not the server: a table made
  // after the backup is the server's only.
  ASSERT_EQ(Ccbeta("backup completion.db").exit, 0);
  ASSERT_EQ(Ccbeta("create completed.later --shape 2").exit, 0);
  const std::string file = (*dir_ / "backups" / "completion.db").string();
  EXPECT_EQ(complete("ccbeta inspect describe --db " + file + " compl"), "completed.q");
  EXPECT_EQ(complete("ccbeta inspect get --db=" + file + " compl"), "completed.q");
  EXPECT_EQ(complete("ccbeta describe completed.l"), "completed.later");
  // A value flag of any level is skipped when looking for the command.
  EXPECT_NE(Ccbeta("-o csv tabels").err.find("did you mean \"tables\"?"),
            std::string::npos);
  const std::string flags = complete("ccbeta dump completed.q -");
  EXPECT_NE(flags.find("--out"), std::string::npos) << flags;
  EXPECT_NE(flags.find("--server"), std::string::npos) << flags;
  EXPECT_EQ(flags.find("--asc"), std::string::npos) << flags;  // top's, not dump's
}

TEST_F(CliTest, FlagsOfAnotherRuleAreRefusedAndAClashNamesTheField) {
  for (const char* wrong : {"--rule idbd --k 0.5", "--rule fixed --min-beta 0.1",
                            "--rule ccbeta --beta 0.5", "--rule osa --normalise raw"}) {
    const Outcome r = Ccbeta(absl::StrCat("create wrong --shape 4 ", wrong));
    EXPECT_EQ(r.exit, 2) << wrong;
    EXPECT_NE(r.err.find("is a parameter of --rule"), std::string::npos) << wrong << ": " << r.err;
  }
  EXPECT_EQ(Ccbeta("describe wrong").exit, 1);  // nothing was created
  ASSERT_EQ(Ccbeta("create clash --shape 16x4").exit, 0);
  Outcome r = Ccbeta("create clash --shape 16x5");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("its shape is 16x4, not 16x5"), std::string::npos) << r.err;
  r = Ccbeta("create clash --shape 16x4 --rule fixed");
  EXPECT_NE(r.err.find("its rule is ccbeta("), std::string::npos) << r.err;
}

TEST_F(CliTest, LoadReadsStandardInputAndTablesFitLongNames) {
  ASSERT_EQ(Ccbeta("create piped.from.a.rather.long.name --shape 3").exit, 0);
  ASSERT_EQ(Ccbeta("observe piped.from.a.rather.long.name 1 0.25").exit, 0);
  const Outcome dumped = Ccbeta("dump piped.from.a.rather.long.name -o csv");
  ASSERT_EQ(dumped.exit, 0);
  std::ofstream(*dir_ / "piped.csv") << dumped.out;
  ASSERT_EQ(Ccbeta("create piped.copy --shape 3").exit, 0);
  Outcome r = Ccbeta("load piped.copy - < " + (*dir_ / "piped.csv").string());
  // Ccbeta() gives the program /dev/null for input after ours: run it so.
  r = Outcome();
  const std::string command = absl::StrCat("cat ", (*dir_ / "piped.csv").string(), " | ",
                                           CCBETA_CLI_PATH, " --server=", *target_,
                                           " load piped.copy -");
  EXPECT_EQ(std::system(command.c_str()), 0);
  const std::string copied = Ccbeta("dump piped.copy -o csv").out;
  EXPECT_EQ(copied.substr(copied.find('\n')), dumped.out.substr(dumped.out.find('\n')));
  // The listing's columns are as wide as the longest name: the next column
  // starts at the same place on every line.
  r = Ccbeta("tables");
  std::vector<std::string> lines = absl::StrSplit(r.out, '\n', absl::SkipEmpty());
  ASSERT_GE(lines.size(), 3u);
  const size_t shape_at = lines[0].find("SHAPE");
  for (const std::string& line : lines) {
    if (line.rfind("piped.", 0) != 0) continue;
    EXPECT_EQ(line.find_first_not_of(' ', line.find(' ')), shape_at) << r.out;
  }
}

TEST_F(CliTest, InspectReadsADatabaseFileTheDaemonWroteWithoutTouchingIt) {
  const fs::path folder = *dir_ / "inspect";
  fs::create_directories(folder);
  const std::string target = "unix:" + (folder / "sock").string();
  const fs::path db = folder / "ccbeta.db";
  testing::DaemonProcess daemon(CCBETAD_PATH, {"--listen=" + target, "--db=" + db.string()});
  ASSERT_TRUE(daemon.Start());
  ASSERT_TRUE(daemon.WaitServing(target, absl::Seconds(30)));
  ASSERT_EQ(Ccbeta("create seen --shape 50x2", target).exit, 0);
  const Outcome observed = Ccbeta("observe seen 10,1 0.5 0.7 0.2", target);
  ASSERT_EQ(observed.exit, 0) << observed.err;
  const std::string live = Ccbeta("dump seen --format csv", target).out;
  const std::string live_get = Ccbeta("get seen 21 --format json", target).out;
  ASSERT_EQ(daemon.Stop(), 0);

  const std::string before = Slurp(db);
  const std::string inspect = "inspect --db " + db.string() + " ";
  Outcome r = Ccbeta(inspect + "dump seen --format csv");
  ASSERT_EQ(r.exit, 0) << r.err;
  EXPECT_EQ(r.out, live);
  EXPECT_EQ(Ccbeta(inspect + "get seen 10,1 --format json").out, live_get);
  r = Ccbeta(inspect + "tables --format csv");
  EXPECT_NE(r.out.find("\nseen,50x2,"), std::string::npos) << r.out;
  r = Ccbeta(inspect + "top seen --by count -n 1 --format csv");
  EXPECT_NE(r.out.find("\n21,\"10,1\","), std::string::npos) << r.out;
  EXPECT_EQ(Ccbeta(inspect + "describe seen").exit, 0);
  EXPECT_EQ(Ccbeta(inspect + "get nope 1").exit, 1);
  EXPECT_EQ(Slurp(db), before);  // never modified
  EXPECT_FALSE(fs::exists(folder / "ccbeta.db-wal"));
  EXPECT_FALSE(fs::exists(folder / "ccbeta.db-shm"));

  // A description edited into the file by hand, bytes that are not UTF-8:
  // the JSON forms show them as U+FFFD (they ended the program with an
  // uncaught exception before).
  {
    absl::StatusOr<std::unique_ptr<store::Database>> edit = store::Database::Open(db.string(), {});
    ASSERT_TRUE(edit.ok()) << edit.status();
    ASSERT_TRUE((*edit)
                    ->Exec("UPDATE tables SET description = CAST(X'FF2062616420FE' AS TEXT) "
                           "WHERE name = 'seen'")
                    .ok());
  }
  for (const char* command : {"tables --format json", "describe seen --format json"}) {
    r = Ccbeta(inspect + command);
    ASSERT_EQ(r.exit, 0) << command << ": " << r.err;
    const nlohmann::json j = nlohmann::json::parse(r.out);
    const nlohmann::json& t = j.is_array() ? j[0] : j;
    EXPECT_EQ(t["description"], "\xef\xbf\xbd bad \xef\xbf\xbd") << command << ": " << r.out;
  }

  // A configuration that cannot be read: the table is damaged, its shape
  // [1]. `get` says so (it said key 1 was out of range), and a dump that
  // fails leaves the file it was to write as it was (it left "[" there).
  {
    absl::StatusOr<std::unique_ptr<store::Database>> edit = store::Database::Open(db.string(), {});
    ASSERT_TRUE(edit.ok()) << edit.status();
    ASSERT_TRUE((*edit)->Exec("UPDATE tables SET shape = 'garbage' WHERE name = 'seen'").ok());
  }
  r = Ccbeta(inspect + "get seen 1");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("FAILED_PRECONDITION"), std::string::npos) << r.err;
  EXPECT_NE(r.err.find("damaged"), std::string::npos) << r.err;
  std::ofstream(folder / "old.json") << "what was there\n";
  for (const char* format : {"json", "csv"}) {
    r = Ccbeta(inspect + "dump seen --format " + format + " --out " + (folder / "old.json").string());
    EXPECT_EQ(r.exit, 1) << r.err;
    EXPECT_EQ(Slurp(folder / "old.json"), "what was there\n") << format;
  }
  for (const auto& f : fs::directory_iterator(folder)) {
    EXPECT_EQ(f.path().filename().string().find("partial"), std::string::npos) << f.path();
  }

  { std::ofstream(folder / "notes.db") << "not a database"; }
  r = Ccbeta("inspect --db " + (folder / "notes.db").string() + " tables");
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("FAILED_PRECONDITION"), std::string::npos) << r.err;
  EXPECT_EQ(Ccbeta("inspect --db " + (folder / "absent.db").string() + " tables").exit, 1);
  EXPECT_EQ(Ccbeta("inspect tables").exit, 2);  // --db is required
}

// Runs `ccbeta ARGS` on a real pseudo-terminal, as a person at a shell
// would, typing `input` once the program prompts; bounded by `limit`.
Outcome OnTerminal(const std::vector<std::string>& args, const std::string& input,
                   absl::Duration limit) {
  int master = -1;
  const pid_t pid = forkpty(&master, nullptr, nullptr, nullptr);
  if (pid == 0) {
    // A generous deadline, as in Ccbeta().
    static char timeout[] = "--timeout=30s";
    std::vector<char*> argv = {const_cast<char*>(CCBETA_CLI_PATH), timeout};
    for (const std::string& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execv(CCBETA_CLI_PATH, argv.data());
    _exit(127);
  }
  Outcome r;
  bool typed = input.empty();
  const absl::Time end = absl::Now() + limit;
  while (absl::Now() < end) {
    pollfd p = {master, POLLIN, 0};
    if (poll(&p, 1, 50) > 0) {
      char buf[4096];
      const ssize_t n = read(master, buf, sizeof buf);
      if (n <= 0) break;  // the program closed the terminal: it exited
      r.out.append(buf, static_cast<size_t>(n));
    }
    if (!typed && r.out.find("[y/N]") != std::string::npos) {
      const ssize_t w = write(master, input.data(), input.size());
      typed = w == static_cast<ssize_t>(input.size());
    }
  }
  close(master);
  int status = 0;
  if (waitpid(pid, &status, WNOHANG) == 0) {
    kill(pid, SIGKILL);
    waitpid(pid, &status, 0);
  }
  r.exit = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return r;
}

TEST_F(CliTest, OnATerminalDeleteAsksAndWatchRedrawsInPlace) {
  ASSERT_EQ(Ccbeta("create asked --shape 4").exit, 0);
  const std::string server = "--server=" + *target_;
  Outcome r = OnTerminal({server, "delete", "asked"}, "n\n", absl::Seconds(20));
  EXPECT_NE(r.out.find("Delete table asked and all its entries? [y/N]"), std::string::npos)
      << r.out;
  EXPECT_EQ(r.exit, 1);
  EXPECT_EQ(Ccbeta("get asked 0").exit, 0);  // still there
  r = OnTerminal({server, "delete", "asked"}, "y\n", absl::Seconds(20));
  EXPECT_EQ(r.exit, 0) << r.out;
  EXPECT_EQ(Ccbeta("get asked 0").exit, 1);  // gone

  ASSERT_EQ(Ccbeta("create shown --shape 3").exit, 0);
  std::atomic<bool> watching{true};
  std::thread changes([&watching] {
    while (watching) {
      Ccbeta("observe shown 1 0.5 0.9");
      absl::SleepFor(absl::Milliseconds(100));
    }
  });
  r = OnTerminal({server, "watch", "shown", "--interval-ms", "50", "--for", "2s"}, "",
                 absl::Seconds(20));
  watching = false;
  changes.join();
  EXPECT_EQ(r.exit, 0) << r.out;
  EXPECT_NE(r.out.find("recent estimates"), std::string::npos) << r.out;
  EXPECT_NE(r.out.find("\xe2\x96"), std::string::npos) << r.out;  // a sparkline block
  // Redrawn in place: frames that each clear the screen, and a later one
  // shows more updates of key 1 than the first (the first frame alone would
  // pass the checks above).
  std::vector<std::string> frames;
  for (absl::string_view part : absl::StrSplit(r.out, "\x1b[H\x1b[2J")) {
    if (absl::StartsWith(part, "ccbeta watch shown")) frames.emplace_back(part);
  }
  ASSERT_GE(frames.size(), 2u) << r.out;
  auto count_of_key_1 = [](const std::string& frame) {
    std::smatch m;
    const std::regex row("\n +1 +1 +[-0-9.e+]+ +[-0-9.]+ +[-0-9.]+ +([0-9]+)  ");
    return std::regex_search(frame, m, row) ? std::stoi(m[1]) : -1;
  };
  const int first = count_of_key_1(frames.front()), last = count_of_key_1(frames.back());
  EXPECT_GE(first, 0) << frames.front();
  EXPECT_GT(last, first) << frames.back();
}

TEST(CliParseTest, ShapesAndKeys) {
  EXPECT_EQ(*cli::ParseShape("1024x4"), (std::vector<uint32_t>{1024, 4}));
  EXPECT_EQ(*cli::ParseShape("7"), (std::vector<uint32_t>{7}));
  EXPECT_FALSE(cli::ParseShape("4x").ok());
  EXPECT_FALSE(cli::ParseShape("0").ok());
  EXPECT_EQ(*cli::ParseKey("517", {1024, 4}), 517u);
  EXPECT_EQ(*cli::ParseKey("129,1", {1024, 4}), 517u);
  EXPECT_EQ(*cli::ParseKey("1,2,3", {4, 5, 6}), (1u * 5 + 2) * 6 + 3);
  EXPECT_EQ(cli::ParseKey("4096", {1024, 4}).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(cli::ParseKey("1024,0", {1024, 4}).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(cli::ParseKey("-1", {1024, 4}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(cli::ParseKey("1,2,3", {1024, 4}).status().code(), absl::StatusCode::kInvalidArgument);
}

// A ccbetad with mutual TLS and tokens on its own socket, certificates made
// by deploy/make-certs.sh: the CLI's --tls_* and --token_file options.
TEST_F(CliTest, SpeaksMutualTlsAndSendsItsToken) {
  const fs::path pki = *dir_ / "pki";
  ASSERT_EQ(std::system(absl::StrCat("bash ", MAKE_CERTS, " ", pki.string(),
                                     " --client robot >/dev/null")
                            .c_str()),
            0);
  const fs::path tokens = *dir_ / "tokens";
  std::ofstream(tokens) << "admin-token-0123456789 admin\nread-token-0123456789 read\n";
  fs::permissions(tokens, fs::perms::owner_read | fs::perms::owner_write);
  std::ofstream(*dir_ / "admin.token") << "admin-token-0123456789\n";
  std::ofstream(*dir_ / "read.token") << "read-token-0123456789\n";
  const std::string target = "unix:" + (*dir_ / "tls.sock").string();
  testing::DaemonProcess daemon(
      CCBETAD_PATH,
      {"--listen=" + target, "--db=" + (*dir_ / "tls.db").string(),
       "--tls_cert=" + (pki / "server.pem").string(), "--tls_key=" + (pki / "server.key").string(),
       "--tls_client_ca=" + (pki / "ca.pem").string(), "--tokens=" + tokens.string()});
  ASSERT_TRUE(daemon.Start());
  const std::string tls = absl::StrCat("--tls_ca=", (pki / "ca.pem").string(),
                                       " --tls_cert=", (pki / "robot.pem").string(),
                                       " --tls_key=", (pki / "robot.key").string());
  Client::Options admin;
  ASSERT_TRUE(Client::LoadSecurityFiles({(pki / "ca.pem").string(), (pki / "robot.pem").string(),
                                         (pki / "robot.key").string(),
                                         (*dir_ / "admin.token").string()},
                                        &admin)
                  .ok());
  ASSERT_TRUE(daemon.WaitServing(target, absl::Seconds(30), admin));

  const std::string admin_token = " --token_file=" + (*dir_ / "admin.token").string();
  Outcome r = Ccbeta(tls + admin_token + " create robot.q --shape 4x2", target);
  EXPECT_EQ(r.exit, 0) << r.err;
  r = Ccbeta(tls + admin_token + " tables --format csv", target);
  EXPECT_EQ(r.exit, 0) << r.err;
  EXPECT_NE(r.out.find("robot.q"), std::string::npos) << r.out;

  r = Ccbeta(tls + " tables", target);  // no token
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("UNAUTHENTICATED"), std::string::npos) << r.err;
  r = Ccbeta(tls + " --token_file=" + (*dir_ / "read.token").string() + " reset robot.q --yes",
             target);
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("PERMISSION_DENIED: ResetTable needs the admin role"), std::string::npos)
      << r.err;
  // observe with a read token: the refusal at once, not a 30 s drain timeout.
  r = Ccbeta(tls + " --token_file=" + (*dir_ / "read.token").string() + " observe robot.q 1,1 2",
             target);
  EXPECT_EQ(r.exit, 1);
  EXPECT_NE(r.err.find("PERMISSION_DENIED: the server refused the update session"),
            std::string::npos)
      << r.err;
  r = Ccbeta("--tls_ca=" + (pki / "ca.pem").string() + admin_token + " tables", target);
  EXPECT_EQ(r.exit, 1) << "no client certificate";
  EXPECT_NE(r.err.find("UNAVAILABLE"), std::string::npos) << r.err;
  r = Ccbeta(tls + " --token_file=" + (*dir_ / "missing").string() + " tables", target);
  EXPECT_EQ(r.exit, 2);
  EXPECT_NE(r.err.find("cannot read the token file"), std::string::npos) << r.err;
  EXPECT_EQ(daemon.Stop(), 0);
}

// A node that answers Locate with what a broken or hostile one might: a
// node id with a terminal escape (not UTF-8 cannot come: proto3 refuses
// it as it parses), lags that are no number of seconds (NaN,
// infinite, negative, the largest double), and thousands of nodes at
// addresses that never answer.
class HostileLocator final : public v1::Estimators::Service {
 public:
  explicit HostileLocator(std::string self) : self_(std::move(self)) {}
  grpc::Status Locate(grpc::ServerContext*, const v1::LocateRequest*,
                      v1::LocateResponse* response) override {
    ++locates;
    v1::ClusterNode* me = response->add_nodes();
    me->set_node_id("node-\x1b[2J");
    me->set_address(self_);
    for (int i = 0; i < 3000; ++i) {
      v1::ClusterNode* n = response->add_nodes();
      n->set_node_id(absl::StrCat("n", i));
      n->set_address(absl::StrCat("unix:/nonexistent/n", i));
    }
    v1::TableLocation* t = response->add_locations();
    t->set_table("t");
    t->set_primary_node(me->node_id());
    t->set_primary_address(self_);
    t->set_epoch(UINT64_MAX);
    const double lags[] = {std::nan(""), HUGE_VAL, -HUGE_VAL, -1, 1.7976931348623157e308, 5e-324};
    for (int i = 0; i < 6; ++i) {
      const std::string r = absl::StrCat("r", i);
      t->add_replica_nodes(r);
      t->add_in_sync_nodes(r);
      v1::ReplicaLag* lag = t->add_replica_lag();
      lag->set_node_id(r);
      lag->set_seconds(lags[i]);
    }
    return grpc::Status::OK;
  }
  std::atomic<int> locates{0};

 private:
  const std::string self_;
};

TEST_F(CliTest, ClusterStatusShowsAHostileNodesAnswerBoundedAndPrintable) {
  const std::string target = "unix:" + (*dir_ / "hostile.sock").string();
  HostileLocator node(target);
  grpc::ServerBuilder builder;
  builder.AddListeningPort(target, grpc::InsecureServerCredentials());
  builder.RegisterService(&node);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  ASSERT_NE(server, nullptr);
  const absl::Time asked = absl::Now();
  Outcome r = Ccbeta("--timeout=5s cluster status", target);
  const absl::Duration took = absl::Now() - asked;
  EXPECT_EQ(r.exit, 0) << r.err;
  // Every node is listed, each line printable; the lag of each replica as
  // a duration, whatever number came; the replicas, no live node's, down.
  EXPECT_EQ(std::count(r.out.begin(), r.out.end(), '\n'), 1 + 3001 + 1 + 1 + 1)
      << r.out.substr(0, 2000);
  EXPECT_EQ(r.out.find('\x1b'), std::string::npos);
  const std::string table = r.out.substr(r.out.find("\nt "));
  EXPECT_NE(table.find("r0 (down) inf"), std::string::npos) << table;  // NaN: absl's infinite
  EXPECT_NE(table.find("r1 (down) inf"), std::string::npos) << table;
  EXPECT_NE(table.find("r2 (down) -inf"), std::string::npos) << table;
  EXPECT_NE(table.find("r3 (down) -1s"), std::string::npos) << table;
  EXPECT_NE(table.find("r4 (down) inf"), std::string::npos) << table;
  EXPECT_NE(table.find("r5 (down) 0"), std::string::npos) << table;
  EXPECT_NE(table.find("18446744073709551615"), std::string::npos) << table;
  // The 3,000 nodes that cannot answer: a few lines, not 3,000.
  EXPECT_LE(std::count(r.err.begin(), r.err.end(), '\n'), 9) << r.err.substr(0, 2000);
  EXPECT_NE(r.err.find("and 2992 more nodes that did not answer"), std::string::npos) << r.err;
  std::printf("cluster status of 3,001 nodes, 3,000 unreachable: %s, %d Locate calls here\n",
              absl::FormatDuration(took).c_str(), node.locates.load());
  // As JSON: valid, the lags that are no number null.
  r = Ccbeta("--timeout=5s cluster status -o json", target);
  EXPECT_EQ(r.exit, 0) << r.err;
  const nlohmann::json j = nlohmann::json::parse(r.out, nullptr, /*allow_exceptions=*/false);
  ASSERT_FALSE(j.is_discarded()) << r.out.substr(0, 2000);
  ASSERT_EQ(j["nodes"].size(), 3001u);
  const nlohmann::json& lag = j["tables"][0]["lag_seconds"];
  EXPECT_TRUE(lag["r0"].is_null()) << lag;
  EXPECT_TRUE(lag["r1"].is_null()) << lag;
  EXPECT_EQ(lag["r3"], -1.0) << lag;
  EXPECT_EQ(lag["r4"], 1.7976931348623157e308) << lag;
  server->Shutdown();
}

}  // namespace
}  // namespace ccbeta
