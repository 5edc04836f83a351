// The web view's JSON API over real HTTP on loopback, from a real server
// (in process) with a populated table: shapes, ranges, bad ranges (400 with
// a message), unknown tables (404), changes since a version, and tokens.

#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include "client/client.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"
#include "server/ccbeta_server.h"
#include "server/web/http_listen.h"
#include "server/web/http_server.h"
#include "tests/support/scrape.h"
#include "tests/support/server_fixture.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;
using json = nlohmann::json;
using testing::ConnectLoopback;
using testing::HttpGet;
using testing::HttpRaw;
using testing::HttpResponse;

class WebApiTest : public testing::ServerFixture {
 protected:
  WebApiTest() : ServerFixture("web") {}
  void SetUp() override {
    ServerFixture::SetUp();
    options_.http_listen = "127.0.0.1:0";
  }

  void StartServer() {
    Client::Options o;
    o.token = token_;
    ASSERT_NO_FATAL_FAILURE(ServerFixture::StartServer(o));
    port_ = server_->http_port();
    ASSERT_GT(port_, 0);
  }

  // A [16, 4] ccBeta table with keys 5 and 6 updated three times.
  void Populate(const std::string& name) {
    ASSERT_TRUE(client_->CreateTable(testing::Spec(name)).ok());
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

  std::string token_;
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
  // Every rule's parameters (issue 19: {} for ccbeta and fixed tables).
  EXPECT_EQ(tables[0]["params"], json::parse(R"({"k": 0.9, "min_beta": 0.01, "max_beta": 1.0,
                                                 "normalisation": "sign", "weighting": "cc"})"));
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
  v1::Table spec = testing::Spec("meta", {4});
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

TEST_F(WebApiTest, MethodsOtherThanGetAre405AndChangeNothing) {
  StartServer();
  Populate("q");
  const std::string before = testing::HttpRaw(port_, "GET /api/tables/q HTTP/1.1\r\n"
                                                     "Host: localhost\r\nConnection: close\r\n\r\n")
                                 .body;
  for (const char* method : {"POST", "PUT", "DELETE", "PATCH"}) {
    for (const char* path : {"/api/tables", "/api/tables/q", "/api/tables/q/entries"}) {
      const testing::HttpResponse r = testing::HttpRaw(
          port_, absl::StrCat(method, " ", path,
                              " HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n"
                              "Content-Length: 2\r\n\r\n{}"));
      EXPECT_EQ(r.status, 405) << method << " " << path;
      EXPECT_NE(r.body.find("the web API is read-only: GET only"), std::string::npos)
          << method << " " << path << ": " << r.body;
    }
  }
  EXPECT_TRUE(client_->GetTable("q").ok());
  EXPECT_EQ(testing::HttpRaw(port_, "GET /api/tables/q HTTP/1.1\r\nHost: localhost\r\n"
                                    "Connection: close\r\n\r\n")
                .body,
            before);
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

// Issue 17, finding 1: `/api/%ff` aborted ccbetad (an error message echoed
// the decoded path, and the JSON encoder threw on the byte that is not
// UTF-8). Now every byte string in a path or query is answered, and the
// server goes on.
TEST_F(WebApiTest, BytesThatAreNotUtf8AreAnsweredNotFatal) {
  StartServer();
  Populate("q");
  for (const std::string path :
       {"/api/%ff", "/api/tables/%ff%fe", "/api/tables/%c3%28/entries", "/api/tables/q/%80",
        "/api/tables/q/entries?from=%ff", "/api/tables/q/entries?%ff=1",
        "/api/tables/q/changes?since=%fe%ff", "/api/tables/q/entries?from=1&from=%00"}) {
    HttpResponse r = HttpGet(port_, path);
    EXPECT_TRUE(r.status == 400 || r.status == 404) << path << ": " << r.status;
    json body = json::parse(r.body, nullptr, /*allow_exceptions=*/false);
    EXPECT_TRUE(body.is_object() && body.contains("error")) << path << ": " << r.body;
  }
  // Random request lines and headers: every one answered or refused, none
  // fatal.
  std::mt19937 random(17);
  for (int i = 0; i < 300; ++i) {
    std::string junk(random() % 200, '\0');
    for (char& c : junk) c = static_cast<char>(random());
    const std::string prefixes[] = {"GET /api/tables/", "GET /api/", "GET /", ""};
    HttpRaw(port_, prefixes[i % 4] + junk + " HTTP/1.0\r\nX: " + junk + "\r\n\r\n");
  }
  EXPECT_EQ(Get("/api/tables", 200).size(), 1u);  // still serving
}

// Issue 17, finding 12: the API checked neither Host nor Origin, so a page
// whose domain was rebound to 127.0.0.1 could read the tables.
TEST_F(WebApiTest, HostAndOriginMustNameThisServer) {
  options_.web.allowed_hosts = {"robot.lab"};
  StartServer();
  Populate("q");
  auto get = [&](const std::string& headers) {
    return HttpRaw(port_, "GET /api/tables HTTP/1.1\r\n" + headers +
                              "Connection: close\r\n\r\n")
        .status;
  };
  EXPECT_EQ(get("Host: evil.example:" + std::to_string(port_) + "\r\n"), 403);
  EXPECT_EQ(get("Host: evil.example\r\n"), 403);
  EXPECT_EQ(get("Host: 127.0.0.1.evil.example\r\n"), 403);
  EXPECT_EQ(get("Host: [::1\r\n"), 403);
  EXPECT_EQ(get("Host: 127.0.0.1:" + std::to_string(port_) + "\r\n"), 200);
  EXPECT_EQ(get("Host: localhost\r\n"), 200);
  EXPECT_EQ(get("Host: [::1]:80\r\n"), 200);
  EXPECT_EQ(get("Host: ROBOT.lab:8080\r\n"), 200);  // configured, any case
  EXPECT_EQ(get("Host: localhost\r\nOrigin: http://evil.example\r\n"), 403);
  EXPECT_EQ(get("Host: localhost\r\nOrigin: null\r\n"), 403);
  EXPECT_EQ(get("Host: localhost\r\nOrigin: http://127.0.0.1:" + std::to_string(port_) + "\r\n"),
            200);
  // The page too: a rebound name gets nothing from this server.
  EXPECT_EQ(HttpRaw(port_, "GET / HTTP/1.0\r\nHost: evil.example\r\n\r\n").status, 403);
}

// Issue 17, finding 7: four clients that send half a request and wait held
// all four of civetweb's workers, and /api stopped answering; one did the
// same to /metrics; and with more workers, 16 half-sent connections,
// reopened as each was cut, still starved the port. Now the server is
// event-driven (libmicrohttpd): half-sent requests hold no thread, one
// address may hold at most 64 connections (metrics: 32), and each is closed
// after the idle timeout.
TEST_F(WebApiTest, SlowClientsNeitherStopTheApiNorStayForEver) {
  options_.web.http.idle_timeout_seconds = 2;
  options_.web.http.header_timeout_seconds = 2;
  options_.metrics_listen = "127.0.0.1:0";
  StartServer();
  Populate("q");
  const int metrics_port = server_->metrics_port();
  // A request fed a byte every 300 ms is never idle for 2 s, but its
  // headers are not in after 2 s: it is cut off (found by the outsider
  // review: a byte every 9 s kept one open for days).
  for (int port : {port_, metrics_port}) {
    const int fd = testing::ConnectLoopback(port);
    ASSERT_GE(fd, 0);
    const std::string request = "GET /api/tables HTTP/1.1\r\nHost: localhost\r\nX-Slow: ";
    bool cut = false;
    const absl::Time start = absl::Now();
    for (int i = 0; i < 40 && !cut; ++i) {  // 12 s at most
      cut =
          send(fd, i < static_cast<int>(request.size()) ? &request[i] : "x", 1, MSG_NOSIGNAL) != 1;
      absl::SleepFor(absl::Milliseconds(300));
    }
    const absl::Duration lived = absl::Now() - start;
    EXPECT_TRUE(cut) << "a drip-fed request still open after 12 s, port " << port;
    std::printf("a drip-fed request on port %d was cut after %s\n", port,
                absl::FormatDuration(lived).c_str());
    close(fd);
  }
  std::vector<int> slow;
  auto half_send = [&](int port, const char* from) {
    const int fd = testing::ConnectLoopback(port, from);
    if (fd < 0) return false;
    if (write(fd, "GET /api/tables HTTP/1.1\r\nHost: loc", 36) != 36) {
      close(fd);
      return false;
    }
    slow.push_back(fd);
    return true;
  };
  // 60 half-sent requests on the web view and 30 on the metrics port, far
  // more than either has threads, from one address: both still answer it.
  for (int i = 0; i < 60; ++i) ASSERT_TRUE(half_send(port_, "127.0.0.1")) << i;
  for (int i = 0; i < 30; ++i) ASSERT_TRUE(half_send(metrics_port, "127.0.0.1")) << i;
  EXPECT_EQ(Get("/api/tables", 200).size(), 1u);
  EXPECT_NE(testing::Scrape(metrics_port).find("ccbeta_tables"), std::string::npos);
  // (The per-address cap is tested on its own below: here the 2 s timeout
  // may already have cut some of these, and freed their slots, on a loaded
  // machine. It did in CI.)
  // Each slow client is disconnected after the 2 s idle timeout (a read
  // that waits 5 s fails the test instead).
  for (int fd : slow) {
    char buffer[512];
    ssize_t n;
    while ((n = read(fd, buffer, sizeof buffer)) > 0) {
    }
    // Closed (0), or reset by a server that dropped it unanswered.
    const int error = n < 0 ? errno : 0;
    EXPECT_TRUE(n == 0 || error == ECONNRESET) << "still open after 5 s: " << strerror(error);
    close(fd);
  }
  // With them gone, the first address is served again.
  EXPECT_EQ(HttpGet(port_, "/api/tables", "", "127.0.0.1").status, 200);
}

// One address may hold at most 64 connections to the web view (32 to the
// metrics); past that it is refused while another address is still served.
// The timeouts are long here so that no connection is cut, and no slot
// freed, while the test counts them.
TEST_F(WebApiTest, OneAddressIsCappedAndAnotherIsStillServed) {
  options_.web.http.idle_timeout_seconds = 120;
  options_.web.http.header_timeout_seconds = 120;
  options_.metrics_listen = "127.0.0.1:0";
  StartServer();
  const int metrics_port = server_->metrics_port();
  std::vector<int> slow;
  auto half_send = [&](int port) {
    const int fd = testing::ConnectLoopback(port, "127.0.0.1");
    if (fd < 0) return;
    if (write(fd, "GET /api/tables HTTP/1.1\r\nHost: loc", 36) != 36) {
      close(fd);
      return;
    }
    slow.push_back(fd);
  };
  for (int i = 0; i < 70; ++i) half_send(port_);
  EXPECT_EQ(HttpGet(port_, "/api/tables", "", "127.0.0.1").status, 0) << "over the cap";
  EXPECT_EQ(HttpGet(port_, "/api/tables", "", "127.0.0.2").status, 200);
  for (int i = 0; i < 40; ++i) half_send(metrics_port);
  EXPECT_EQ(HttpGet(metrics_port, "/metrics", "", "127.0.0.1").status, 0) << "over the cap";
  EXPECT_EQ(HttpGet(metrics_port, "/metrics", "", "127.0.0.2").status, 200);
  for (int fd : slow) close(fd);
}

// A path with an escaped NUL was cut at it (civetweb answered for the
// shorter path); bad escapes and a second Host or Origin header were taken
// as they came. Now each is 400, and a body is capped.
TEST_F(WebApiTest, PathsWithNulBadEscapesAndDoubledHeadersAreRefused) {
  StartServer();
  Populate("q");
  EXPECT_EQ(HttpGet(port_, "/api/tables/q").status, 200);
  EXPECT_EQ(HttpGet(port_, "/api/tables/%71").status, 200);  // %71 is q
  EXPECT_EQ(HttpGet(port_, "/api/tables/q%00x").status, 400);
  EXPECT_EQ(HttpGet(port_, "/api/tables/q%0").status, 400);
  EXPECT_EQ(HttpGet(port_, "/api/tables/q%zz").status, 400);
  EXPECT_EQ(HttpRaw(port_, "GET /api/tables HTTP/1.1\r\nHost: localhost\r\nHost: evil.example\r\n"
                           "Connection: close\r\n\r\n")
                .status,
            400);
  EXPECT_EQ(HttpRaw(port_, "GET /api/tables HTTP/1.1\r\nHost: localhost\r\nOrigin: "
                           "http://127.0.0.1\r\nOrigin: http://evil.example\r\n"
                           "Connection: close\r\n\r\n")
                .status,
            400);
  // A body over 16 KiB (of the 64 KiB announced) is answered 413 at once.
  const std::string body(20 << 10, 'x');
  EXPECT_EQ(HttpRaw(port_, "POST /api/tables HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n"
                           "Content-Length: 65536\r\n\r\n" + body)
                .status,
            413);
  // A header block over the buffer is refused by libmicrohttpd itself.
  const int long_header =
      HttpRaw(port_, "GET /api/tables HTTP/1.1\r\nHost: localhost\r\nX-Long: " +
                         std::string(100 << 10, 'y') + "\r\nConnection: close\r\n\r\n")
          .status;
  EXPECT_EQ(long_header, 431);
  // Found by the outsider review: HTTP/1.1 without Host, "Host :" (a space
  // in the name) and a Host with a control or white space got the data.
  for (const std::string request :
       {"GET /api/tables HTTP/1.1\r\nConnection: close\r\n\r\n",
        "GET /api/tables HTTP/1.1\r\nHost : evil.example\r\nConnection: close\r\n\r\n",
        "GET /api/tables HTTP/1.1\r\nHost: evil.example 127.0.0.1\r\nConnection: close\r\n\r\n",
        "GET /api/tables HTTP/1.1\r\nHost: 127.0.0.1\x01x\r\nConnection: close\r\n\r\n"}) {
    EXPECT_EQ(HttpRaw(port_, request).status, 400) << request;
  }
  EXPECT_EQ(HttpRaw(port_, "GET /api/tables HTTP/1.0\r\n\r\n").status, 200);  // 1.0 may omit it
  EXPECT_EQ(HttpGet(port_, "/api/tables").status, 200);  // and it still serves
}

// Found by the outsider review of issue 17: /metrics answered any Host, so
// a page reached through a rebound name could read every table's name.
TEST_F(WebApiTest, MetricsFollowTheHostAndOriginRuleToo) {
  options_.metrics_listen = "127.0.0.1:0";
  options_.web.allowed_hosts = {"prometheus.lab"};
  StartServer();
  const int port = server_->metrics_port();
  EXPECT_EQ(HttpGet(port, "/metrics").status, 200);  // Host: localhost
  EXPECT_EQ(HttpRaw(port, "GET /metrics HTTP/1.0\r\nHost: 127.0.0.1:9464\r\n\r\n").status, 200);
  EXPECT_EQ(HttpRaw(port, "GET /metrics HTTP/1.0\r\nHost: prometheus.lab:9464\r\n\r\n").status,
            200);
  EXPECT_EQ(HttpRaw(port, "GET /metrics HTTP/1.0\r\nHost: evil.example\r\n\r\n").status, 403);
  EXPECT_EQ(HttpGet(port, "/metrics", "Origin: http://evil.example\r\n").status, 403);
  EXPECT_EQ(HttpGet(port, "/other").status, 404);
}

// Issue 17, finding 12: with tokens, every address of a list must be
// loopback (127.0.0.1:A,0.0.0.0:B bound the public one); a bare port is
// 127.0.0.1 wherever it is in the list; junk is a configuration error.
TEST_F(WebApiTest, EveryListedAddressFollowsTheLoopbackRule) {
  std::ofstream(dir_ / "tokens") << "a-token-0123456789 read\n";
  fs::permissions(dir_ / "tokens", fs::perms::owner_read | fs::perms::owner_write);
  options_.tokens = (dir_ / "tokens").string();
  for (const std::string listen : {"127.0.0.1:0,0.0.0.0:0", "0,0.0.0.0:0", "0,[::]:0",
                                   "127.0.0.1:0,8080s", "127.0.0.1:x", "127.0.0.1:70000",
                                   "127.0.0.1:0,", "host.example:80", "[::1:0"}) {
    options_.http_listen = listen;
    absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(options_);
    EXPECT_EQ(server.status().code(), absl::StatusCode::kInvalidArgument) << listen;
    EXPECT_NE(server.status().message().find("--http_listen"), std::string::npos) << listen;
  }
  EXPECT_FALSE(fs::exists(options_.db));  // refused before the database
  options_.http_listen = "0,127.0.0.1:0";
  token_ = "a-token-0123456789";
  StartServer();
  EXPECT_EQ(server_->http_url(), "http://127.0.0.1:" + std::to_string(port_) + "/");
}

// Found by the outsider review of issue 17: a v4-mapped loopback address
// was taken for a public one.
TEST(ListenAddressTest, LoopbackIsTheMachinesOwnAddressInEverySpelling) {
  for (const std::string loopback : {"8080", "127.0.0.1:80", "127.3.4.5:80", "localhost:80",
                                     "[::1]:80", "[::ffff:127.0.0.1]:80", "[0:0:0:0:0:0:0:1]:80"}) {
    absl::StatusOr<std::vector<web::ListenAddress>> a = web::ParseListenList(loopback);
    ASSERT_TRUE(a.ok()) << loopback;
    EXPECT_TRUE(a->front().loopback()) << loopback;
  }
  for (const std::string open : {"0.0.0.0:80", "10.0.0.1:80", "[::]:80", "[::ffff:10.0.0.1]:80",
                                 "[fe80::1]:80", "128.0.0.1:80"}) {
    absl::StatusOr<std::vector<web::ListenAddress>> a = web::ParseListenList(open);
    ASSERT_TRUE(a.ok()) << open;
    EXPECT_FALSE(a->front().loopback()) << open;
  }
  // And the mapped address can be served: IPv4 clients of 127.0.0.1 reach it.
  absl::StatusOr<std::unique_ptr<web::HttpServer>> mapped = web::HttpServer::Start(
      *web::ParseListenList("[::ffff:127.0.0.1]:0"),
      [](const web::HttpRequest& r) { return web::HttpResponse{200, "text/plain", r.path}; }, {});
  ASSERT_TRUE(mapped.ok()) << mapped.status();
  const HttpResponse r = HttpGet((*mapped)->port(), "/mapped%20path");
  EXPECT_EQ(r.status, 200);
  EXPECT_EQ(r.body, "/mapped path");
}

}  // namespace
}  // namespace ccbeta
