// The web view's JSON API over real HTTP on loopback, from a real server
// (in process) with a populated table: shapes, ranges, bad ranges (400 with
// a message), unknown tables (404), changes since a version, and tokens.

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "client/client.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"
#include "server/ccbeta_server.h"
#include "tests/service/scrape.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using testing::HttpGet;
using testing::HttpResponse;

class WebApiTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) /
           ("web_" + std::to_string(getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    options_.listen = "unix:" + (dir_ / "sock").string();
    options_.db = (dir_ / "db").string();
    options_.http_listen = "127.0.0.1:0";
  }
  void TearDown() override {
    client_.reset();
    server_.reset();
    fs::remove_all(dir_);
  }

  void StartServer() {
    absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(options_);
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = *std::move(server);
    port_ = server_->http_port();
    ASSERT_GT(port_, 0);
    Client::Options o;
    if (!token_.empty()) o.token = token_;
    client_ = Client::Connect(options_.listen, o);
  }

  // A [16, 4] ccBeta table with keys 5 and 6 updated three times.
  void Populate(const std::string& name) {
    v1::Table spec;
    spec.set_name(name);
    spec.add_shape(16);
    spec.add_shape(4);
    ASSERT_TRUE(client_->CreateTable(spec).ok());
    LockstepStream::Options o;
    o.producer_id = "web-" + name;
    auto stream = *LockstepStream::Open(client_.get(), o);
    const uint64_t keys[] = {5, 6};
    const double values[] = {0.5, -1.0};
    for (int i = 0; i < 3; ++i) ASSERT_TRUE(stream->Apply(name, keys, values).ok());
  }

  json Get(const std::string& path, int want_status, const std::string& headers = "") {
    HttpResponse r = HttpGet(port_, path, headers);
    EXPECT_EQ(r.status, want_status) << path << ": " << r.body;
    return json::parse(r.body, nullptr, /*allow_exceptions=*/false);
  }

  fs::path dir_;
  ServerOptions options_;
  std::string token_;
  std::unique_ptr<CcbetaServer> server_;
  std::unique_ptr<Client> client_;
  int port_ = 0;
};

TEST_F(WebApiTest, TablesTableAndEntries) {
  StartServer();
  Populate("q");
  json tables = Get("/api/tables", 200);
  ASSERT_EQ(tables.size(), 1u);
  EXPECT_EQ(tables[0]["name"], "q");
  EXPECT_EQ(tables[0]["shape"], json::array({16, 4}));
  EXPECT_EQ(tables[0]["entries"], 64);
  EXPECT_EQ(tables[0]["rule"], "ccbeta");
  EXPECT_EQ(tables[0]["params"], json::object());
  EXPECT_EQ(tables[0]["total_updates"], 6);

  json table = Get("/api/tables/q", 200);
  EXPECT_EQ(table["summary"]["entries_updated"], 2);
  EXPECT_EQ(table["summary"]["max_updates"], 3);
  EXPECT_EQ(table["summary"]["estimate_max"], 0.5);
  EXPECT_EQ(table["summary"]["estimate_min"], -1.0);

  json all = Get("/api/tables/q/entries", 200);
  ASSERT_EQ(all["estimate"].size(), 64u);
  EXPECT_EQ(all["from"], 0);
  EXPECT_EQ(all["estimate"][5], 0.5);  // beta_1 = 1, then the same return
  EXPECT_EQ(all["estimate"][6], -1.0);
  EXPECT_EQ(all["updates"][5], 3);
  EXPECT_EQ(all["updates"][7], 0);
  EXPECT_EQ(all["beta"].size(), 64u);
  EXPECT_EQ(all["cc"].size(), 64u);

  json slice = Get("/api/tables/q/entries?from=4&count=3", 200);
  EXPECT_EQ(slice["from"], 4);
  EXPECT_EQ(slice["updates"], json::array({0, 3, 3}));
  // The last entry exactly; the whole table exactly.
  EXPECT_EQ(Get("/api/tables/q/entries?from=63&count=1", 200)["estimate"].size(), 1u);
  EXPECT_EQ(Get("/api/tables/q/entries?from=0&count=64", 200)["estimate"].size(), 64u);

  // A parameter rule's table shows its parameters.
  v1::Table spec;
  spec.set_name("meta");
  spec.add_shape(4);
  spec.mutable_rule()->mutable_idbd()->set_theta(0.02);
  ASSERT_TRUE(client_->CreateTable(spec).ok());
  json meta = Get("/api/tables/meta", 200);
  EXPECT_EQ(meta["rule"], "idbd");
  EXPECT_EQ(meta["params"]["theta"], 0.02);
  EXPECT_EQ(meta["params"]["initial_beta"], 0.05);
}

TEST_F(WebApiTest, BadRequestsGetTheirCodeAndAMessage) {
  StartServer();
  Populate("q");
  struct Case {
    std::string path;
    int status;
    std::string message;  // a part of the error
  };
  const Case cases[] = {
      {"/api/tables/nosuch", 404, "no table named \"nosuch\""},
      {"/api/tables/nosuch/entries", 404, "nosuch"},
      {"/api/tables/nosuch/changes", 404, "nosuch"},
      {"/api/tables/q/entries?from=64", 400, "from (64) must be below the table's 64 entries"},
      {"/api/tables/q/entries?from=60&count=5", 400, "from + count (65) passes"},
      {"/api/tables/q/entries?count=0", 400, "count must be in [1, 262144], got 0"},
      {"/api/tables/q/entries?count=300000", 400, "count must be in [1, 262144]"},
      {"/api/tables/q/entries?from=-1", 400, "from must be a non-negative integer"},
      {"/api/tables/q/entries?from=x", 400, "from must be a non-negative integer, got \"x\""},
      {"/api/tables/q/entries?frm=1", 400, "unknown parameter \"frm\""},
      {"/api/tables/q/changes?since=abc", 400, "since must be a non-negative integer"},
      {"/api/tables/q/nonsense", 404, "no such path"},
      {"/api/nothing", 404, "no such path"},
      {"/elsewhere", 404, "not found"},
  };
  for (const Case& c : cases) {
    json body = Get(c.path, c.status);
    ASSERT_TRUE(body.is_object()) << c.path;
    ASSERT_TRUE(body.contains("error")) << c.path;
    EXPECT_NE(body["error"].get<std::string>().find(c.message), std::string::npos)
        << c.path << ": " << body["error"];
  }
}

TEST_F(WebApiTest, ChangesSinceAVersion) {
  StartServer();
  Populate("q");
  json first = Get("/api/tables/q/changes", 200);
  EXPECT_EQ(first["keys"].size(), 64u);  // since 0: every entry
  const uint64_t version = first["version"];
  json none = Get("/api/tables/q/changes?since=" + std::to_string(version), 200);
  EXPECT_TRUE(none["keys"].empty());
  EXPECT_EQ(none["version"], version);

  LockstepStream::Options o;
  o.producer_id = "more";
  auto stream = *LockstepStream::Open(client_.get(), o);
  const uint64_t key = 40;
  const double value = 2.0;
  ASSERT_TRUE(stream->Apply("q", {&key, 1}, {&value, 1}).ok());
  json later = Get("/api/tables/q/changes?since=" + std::to_string(version), 200);
  EXPECT_GT(later["version"].get<uint64_t>(), version);
  bool found = false;
  for (size_t i = 0; i < later["keys"].size(); ++i) {
    if (later["keys"][i] == 40) {
      found = true;
      EXPECT_EQ(later["estimate"][i], 2.0);
      EXPECT_EQ(later["updates"][i], 1);
    }
  }
  EXPECT_TRUE(found) << later.dump();  // (the whole chunk it lies in comes along)
}

TEST_F(WebApiTest, TokensGuardTheApi) {
  std::ofstream(dir_ / "tokens")
      << "reader-token-0123456789 read q\nadmin-token-0123456789 admin\n";
  fs::permissions(dir_ / "tokens", fs::perms::owner_read | fs::perms::owner_write);
  options_.tokens = (dir_ / "tokens").string();
  token_ = "admin-token-0123456789";
  StartServer();
  Populate("q");
  Populate("other");
  EXPECT_TRUE(Get("/api/tables", 401).contains("error"));
  EXPECT_TRUE(Get("/api/tables", 401, "Authorization: Bearer wrong\r\n").contains("error"));
  // A read token sees its prefix only, and may read inside it.
  const std::string reader = "Authorization: Bearer reader-token-0123456789\r\n";
  json tables = Get("/api/tables", 200, reader);
  ASSERT_EQ(tables.size(), 1u);
  EXPECT_EQ(tables[0]["name"], "q");
  EXPECT_EQ(Get("/api/tables/q/entries?count=4", 200, reader)["estimate"].size(), 4u);
  EXPECT_TRUE(Get("/api/tables/other", 403, reader).contains("error"));
  EXPECT_TRUE(Get("/api/tables/other/entries", 403, reader).contains("error"));
  EXPECT_EQ(Get("/api/tables", 200, "Authorization: Bearer admin-token-0123456789\r\n").size(), 2u);
}

TEST_F(WebApiTest, TokensWithANetworkAddressNeedTheInsecureFlag) {
  std::ofstream(dir_ / "tokens") << "a-token-0123456789 read\n";
  fs::permissions(dir_ / "tokens", fs::perms::owner_read | fs::perms::owner_write);
  options_.tokens = (dir_ / "tokens").string();
  options_.http_listen = "0.0.0.0:0";
  absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(options_);
  EXPECT_EQ(server.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(server.status().message().find("--http_listen"), std::string::npos);
  EXPECT_FALSE(fs::exists(options_.db));  // refused before the database
}

TEST_F(WebApiTest, AnAddressInUseIsUnavailable) {
  StartServer();
  ServerOptions second = options_;
  second.listen = "unix:" + (dir_ / "sock2").string();
  second.db = (dir_ / "db2").string();
  second.http_listen = "127.0.0.1:" + std::to_string(port_);
  absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(second);
  EXPECT_EQ(server.status().code(), absl::StatusCode::kUnavailable) << server.status();
}

}  // namespace
}  // namespace ccbeta
