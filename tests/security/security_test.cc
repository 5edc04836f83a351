// TLS, mutual TLS and bearer tokens against a real server (in process, on
// loopback TCP or a unix socket), with certificates made by openssl at test
// time (deploy/make-certs.sh): TLS works, a wrong CA or name is refused,
// mutual TLS refuses clients without a good certificate, and every rpc is
// checked for every kind of token.

#include <sys/stat.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/ccbeta_server.h"
#include "tests/support/server_fixture.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

// A CA with a server certificate (localhost, 127.0.0.1) and a client
// certificate "robot"; a second CA with a client "intruder" and a server
// certificate of its own.
class Pki {
 public:
  static const Pki& Get() {
    static const Pki* pki = new Pki();
    return *pki;
  }
  fs::path dir;
  std::string Path(const std::string& name) const { return (dir / name).string(); }
  std::string Read(const std::string& name) const {
    std::ifstream in(dir / name);
    return std::string(std::istreambuf_iterator<char>(in), {});
  }

 private:
  Pki() {
    dir = fs::path(::testing::TempDir()) / ("pki_" + std::to_string(::getpid()));
    fs::remove_all(dir);
    std::atexit([] {
      std::error_code ignored;
      fs::remove_all(Get().dir, ignored);
    });
    const std::string make = MAKE_CERTS;
    const std::string ours = absl::StrCat("bash ", make, " ", dir.string(), " --client robot");
    const std::string other =
        absl::StrCat("bash ", make, " ", (dir / "other").string(), " --client intruder");
    EXPECT_EQ(std::system((ours + " >/dev/null").c_str()), 0);
    EXPECT_EQ(std::system((other + " >/dev/null").c_str()), 0);
  }
};

class SecurityTest : public testing::ServerFixture {
 protected:
  SecurityTest() : ServerFixture("sec") {}
  void SetUp() override {
    ServerFixture::SetUp();
    options_.listen = "127.0.0.1:0";
  }
  void UseTls(bool mutual) {
    const Pki& pki = Pki::Get();
    options_.tls_cert = pki.Path("server.pem");
    options_.tls_key = pki.Path("server.key");
    if (mutual) options_.tls_client_ca = pki.Path("ca.pem");
  }
  void WriteTokens(const std::string& contents) {
    const fs::path path = dir_ / "tokens";
    std::ofstream(path) << contents;
    ASSERT_EQ(chmod(path.c_str(), 0600), 0);
    options_.tokens = path.string();
  }
  // The server alone: each test makes the clients it needs (Connect).
  void Start() {
    ASSERT_NO_FATAL_FAILURE(StartServer());
    client_.reset();
    channel_.reset();
  }
  // A client with the CA file, client certificate and token named (empty:
  // none), and a short deadline: a refused handshake fails fast.
  std::unique_ptr<Client> Connect(const std::string& ca, const std::string& cert,
                                  const std::string& token = "") {
    Client::Options options;
    options.timeout = absl::Seconds(3);
    const Pki& pki = Pki::Get();
    if (!ca.empty()) options.tls_ca_pem = pki.Read(ca);
    if (!cert.empty()) {
      options.tls_cert_pem = pki.Read(cert + ".pem");
      options.tls_key_pem = pki.Read(cert + ".key");
    }
    options.token = token;
    return Client::Connect(Target(), options);
  }
  static absl::StatusCode Code(const absl::StatusOr<std::vector<v1::Table>>& r) {
    return r.status().code();
  }

};

TEST_F(SecurityTest, TlsServesClientsThatTrustItsCa) {
  UseTls(/*mutual=*/false);
  Start();
  std::unique_ptr<Client> client = Connect("ca.pem", "");
  EXPECT_EQ(Code(client->ListTables()), absl::StatusCode::kOk);
  absl::StatusOr<std::string> health = client->Health();
  ASSERT_TRUE(health.ok()) << health.status();
  EXPECT_EQ(*health, "SERVING");
}

TEST_F(SecurityTest, TlsRefusesPlaintextClientsAWrongCaAndAWrongName) {
  UseTls(/*mutual=*/false);
  Start();
  EXPECT_EQ(Code(Connect("", "")->ListTables()), absl::StatusCode::kUnavailable);
  EXPECT_EQ(Code(Connect("other/ca.pem", "")->ListTables()), absl::StatusCode::kUnavailable);
  Client::Options named;
  named.timeout = absl::Seconds(3);
  named.tls_ca_pem = Pki::Get().Read("ca.pem");
  named.tls_server_name = "ccbeta.example.org";  // not in the certificate
  EXPECT_EQ(Code(Client::Connect(Target(), named)->ListTables()), absl::StatusCode::kUnavailable);
  named.tls_server_name = "localhost";  // in it
  EXPECT_EQ(Code(Client::Connect(Target(), named)->ListTables()), absl::StatusCode::kOk);
}

TEST_F(SecurityTest, PlaintextServerRefusesTlsClients) {
  Start();
  EXPECT_EQ(Code(Connect("ca.pem", "")->ListTables()), absl::StatusCode::kUnavailable);
  EXPECT_EQ(Code(Connect("", "")->ListTables()), absl::StatusCode::kOk);
}

TEST_F(SecurityTest, MutualTlsWantsAClientCertificateFromItsCa) {
  UseTls(/*mutual=*/true);
  Start();
  EXPECT_EQ(Code(Connect("ca.pem", "")->ListTables()), absl::StatusCode::kUnavailable);
  EXPECT_EQ(Code(Connect("ca.pem", "other/intruder")->ListTables()),
            absl::StatusCode::kUnavailable);
  EXPECT_EQ(Code(Connect("ca.pem", "robot")->ListTables()), absl::StatusCode::kOk);
}

TEST_F(SecurityTest, StartRefusesBadCertificatesBeforeTouchingTheDatabase) {
  const Pki& pki = Pki::Get();
  const fs::path not_pem = dir_ / "not.pem";
  std::ofstream(not_pem) << "hello\n";
  const struct {
    std::string cert, key, client_ca, expect;
  } cases[] = {
      {pki.Path("server.pem"), "", "", "--tls_cert, --tls_key: give both or neither"},
      {"", "", pki.Path("ca.pem"), "--tls_client_ca: needs --tls_cert"},
      {pki.Path("server.pem"), pki.Path("robot.key"), "", "does not belong to the --tls_cert"},
      {not_pem.string(), pki.Path("server.key"), "", "--tls_cert: not a PEM certificate"},
      {pki.Path("server.pem"), not_pem.string(), "", "--tls_key: not a PEM private key"},
      {pki.Path("missing.pem"), pki.Path("server.key"), "", "--tls_cert: cannot read"},
      {pki.Path("server.pem"), pki.Path("server.key"), not_pem.string(),
       "--tls_client_ca: not a PEM certificate"},
  };
  for (const auto& c : cases) {
    options_.tls_cert = c.cert;
    options_.tls_key = c.key;
    options_.tls_client_ca = c.client_ca;
    absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(options_);
    ASSERT_FALSE(server.ok()) << c.expect;
    EXPECT_EQ(server.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_NE(server.status().message().find(c.expect), std::string::npos) << server.status();
    EXPECT_FALSE(fs::exists(options_.db)) << c.expect;
  }
}

TEST_F(SecurityTest, TokensOverPlaintextTcpNeedTheFlag) {
  WriteTokens("admin-token-0123456789 admin\n");
  absl::StatusOr<std::unique_ptr<CcbetaServer>> refused = CcbetaServer::Start(options_);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(refused.status().message().find("--allow_insecure_tokens"), std::string::npos);

  options_.allow_insecure_tokens = true;  // loopback: allowed, no warning
  Start();
  EXPECT_EQ(server_->warning(), "");
  EXPECT_EQ(Code(Connect("", "", "admin-token-0123456789")->ListTables()), absl::StatusCode::kOk);
  server_.reset();

  options_.allow_insecure_tokens = false;
  options_.listen = "unix:" + (dir_ / "sock").string();  // a unix socket needs no TLS
  Start();
  EXPECT_EQ(Code(Connect("", "", "admin-token-0123456789")->ListTables()), absl::StatusCode::kOk);
  EXPECT_EQ(Code(Connect("", "")->ListTables()), absl::StatusCode::kUnauthenticated);
  server_.reset();

  options_.listen = "127.0.0.1:0";
  UseTls(/*mutual=*/false);  // TLS: fine
  Start();
  EXPECT_EQ(Code(Connect("ca.pem", "", "admin-token-0123456789")->ListTables()),
            absl::StatusCode::kOk);
}

TEST_F(SecurityTest, ABadTokenFileStopsTheStart) {
  options_.listen = "unix:" + (dir_ / "sock").string();
  WriteTokens("admin-token-0123456789 root\n");
  absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(options_);
  ASSERT_FALSE(server.ok());
  EXPECT_EQ(server.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(server.status().message().find("line 1: the second field (4 characters) is not a role"),
            std::string::npos)
      << server.status();
  EXPECT_EQ(server.status().message().find("admin-token"), std::string::npos);
}

// --- every rpc, every kind of token ---

constexpr char kAdmin[] = "admin-token-0123456789";
constexpr char kWrite[] = "write-token-0123456789";
constexpr char kRead[] = "read-token-0123456789";
constexpr char kRobotWrite[] = "robot-write-0123456789";
constexpr char kRobotAdmin[] = "robot-admin-0123456789";

// The contract (docs/SECURITY.md), written out here independently of the
// server's table: the role each rpc needs and whether it names a table.
enum class Needs { kRead, kWrite, kAdmin };
struct RpcCase {
  std::string name;
  Needs needs;
  bool one_table;       // checked against the prefix
  bool whole_database;  // only for tokens without a prefix
};

struct TokenCase {
  std::string label;
  std::string token;  // empty: none sent
  int role;           // -1: unknown/none, else 0 read, 1 write, 2 admin
  std::string prefix;
};

class RoleMatrixTest : public SecurityTest {
 protected:
  void SetUp() override {
    SecurityTest::SetUp();
    options_.listen = "unix:" + (dir_ / "sock").string();
    WriteTokens(absl::StrCat("# every role\n", kAdmin, " admin\n", kWrite, " write\n", kRead,
                             " read\n", kRobotWrite, " write robot.\n", kRobotAdmin,
                             " admin robot.\n"));
    Start();
    admin_ = Connect("", "", kAdmin);
    Ensure("robot.q");
    Ensure("other.q");
  }
  void Ensure(const std::string& name) {
    v1::Table spec;
    spec.set_name(name);
    spec.add_shape(8);
    ASSERT_TRUE(admin_->CreateTable(spec).ok());
  }

  // Runs `rpc` on `table` as `client` and returns the code it ended with.
  absl::StatusCode Call(const std::string& rpc, Client* client, const std::string& table) {
    static int calls = 0;
    ++calls;
    if (rpc == "CreateTable") {
      v1::Table spec;
      spec.set_name(table);
      spec.add_shape(8);
      return client->CreateTable(spec).status().code();
    }
    if (rpc == "GetTable") return client->GetTable(table).status().code();
    if (rpc == "ListTables") return client->ListTables().status().code();
    if (rpc == "DeleteTable") return client->DeleteTable(table).code();
    if (rpc == "ResetTable") return client->ResetTable(table).status().code();
    if (rpc == "Lookup") return client->Lookup(table, {1, 2}).status().code();
    if (rpc == "Scan") {
      return client->Scan(table, 0, 0, [](const v1::ScanResponse&) {}).code();
    }
    if (rpc == "Watch") {
      v1::WatchRequest request;
      request.set_table(table);
      return client
          ->Watch(request, absl::Seconds(2), [](const v1::WatchResponse&) { return false; })
          .code();
    }
    if (rpc == "Sync") return client->Sync("").status().code();
    if (rpc == "Backup") return client->Backup(absl::StrCat("b", calls, ".db")).status().code();
    if (rpc == "Restore") {  // an entry as it is: a valid one
      absl::StatusOr<std::vector<v1::Entry>> entries = admin_->Lookup(table, {3});
      EXPECT_TRUE(entries.ok()) << entries.status();
      return client->Restore(table, *entries).status().code();
    }
    if (rpc == "Update") return UpdateOnce(client, table, absl::StrCat("p", calls));
    if (rpc == "GetServerInfo") return client->GetServerInfo().status().code();
    if (rpc == "Locate") return client->Locate({table}).status().code();
    if (rpc == "MoveTable") {
      // A server alone refuses every move, once the caller may ask one.
      const absl::StatusCode code = client->MoveTable(table, "node-x").status().code();
      return code == absl::StatusCode::kFailedPrecondition ? absl::StatusCode::kOk : code;
    }
    if (rpc == "DrainNode") {
      // A server alone refuses it too, once the caller may ask.
      const absl::StatusCode code = client->DrainNode("node-x").status().code();
      return code == absl::StatusCode::kFailedPrecondition ? absl::StatusCode::kOk : code;
    }
    ADD_FAILURE() << "no call for " << rpc;
    return absl::StatusCode::kUnknown;
  }

  // One batch on a raw Update stream: the stream's status if it failed,
  // else the batch's error code.
  absl::StatusCode UpdateOnce(Client* client, const std::string& table,
                              const std::string& producer) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(5));
    auto stream = client->stub()->Update(&context);
    v1::UpdateRequest open;
    open.mutable_open()->set_producer_id(producer);
    v1::UpdateRequest batch;
    batch.mutable_batch()->set_seq(1);
    batch.mutable_batch()->set_table(table);
    batch.mutable_batch()->add_keys(1);
    batch.mutable_batch()->add_values(0.5);
    v1::UpdateResponse opened, result;
    absl::StatusCode code = absl::StatusCode::kOk;
    if (stream->Write(open) && stream->Read(&opened) && stream->Write(batch) &&
        stream->Read(&result)) {
      code = static_cast<absl::StatusCode>(result.result().error_code());
      stream->WritesDone();
      while (stream->Read(&result)) {
      }
    }
    const grpc::Status finished = stream->Finish();
    return finished.ok() ? code : static_cast<absl::StatusCode>(finished.error_code());
  }

  std::unique_ptr<Client> admin_;
};

TEST_F(RoleMatrixTest, EveryRpcForEveryKindOfToken) {
  const std::vector<RpcCase> rpcs = {
      {"CreateTable", Needs::kWrite, true, false},   {"GetTable", Needs::kRead, true, false},
      {"ListTables", Needs::kRead, false, false},    {"DeleteTable", Needs::kAdmin, true, false},
      {"ResetTable", Needs::kAdmin, true, false},    {"Update", Needs::kWrite, true, false},
      {"Lookup", Needs::kRead, true, false},         {"Scan", Needs::kRead, true, false},
      {"Watch", Needs::kRead, true, false},          {"Sync", Needs::kWrite, false, false},
      {"Backup", Needs::kAdmin, false, true},        {"Restore", Needs::kAdmin, true, false},
      {"GetServerInfo", Needs::kRead, false, false}, {"Locate", Needs::kRead, true, false},
      {"MoveTable", Needs::kAdmin, true, false},     {"DrainNode", Needs::kAdmin, false, true},
  };
  // Every rpc of the service, so that a new one cannot go unchecked.
  const google::protobuf::ServiceDescriptor* service =
      v1::Table::descriptor()->file()->FindServiceByName("Estimators");
  ASSERT_NE(service, nullptr);
  ASSERT_EQ(rpcs.size(), static_cast<size_t>(service->method_count()));
  const std::vector<TokenCase> tokens = {
      {"no token", "", -1, ""},
      {"unknown token", "unknown-token-0123456789", -1, ""},
      {"read", kRead, 0, ""},
      {"write", kWrite, 1, ""},
      {"admin", kAdmin, 2, ""},
      {"write robot.", kRobotWrite, 1, "robot."},
      {"admin robot.", kRobotAdmin, 2, "robot."},
  };
  int checked = 0;
  for (const TokenCase& t : tokens) {
    std::unique_ptr<Client> client = Connect("", "", t.token);
    for (const RpcCase& rpc : rpcs) {
      for (const std::string table : {"robot.q", "other.q"}) {
        absl::StatusCode want = absl::StatusCode::kOk;
        if (t.role < 0) {
          want = absl::StatusCode::kUnauthenticated;
        } else if (t.role < static_cast<int>(rpc.needs) ||
                   (rpc.one_table && !absl::StartsWith(table, t.prefix)) ||
                   (rpc.whole_database && !t.prefix.empty())) {
          want = absl::StatusCode::kPermissionDenied;
        }
        const absl::StatusCode got = Call(rpc.name, client.get(), table);
        EXPECT_EQ(got, want) << rpc.name << " on " << table << " with " << t.label;
        ++checked;
        // Put back what a successful DeleteTable removed.
        if (got == absl::StatusCode::kOk && rpc.name == "DeleteTable") Ensure(table);
      }
    }
  }
  EXPECT_EQ(checked, static_cast<int>(rpcs.size() * tokens.size() * 2));
}

TEST_F(RoleMatrixTest, APrefixedTokenListsOnlyItsTables) {
  absl::StatusOr<std::vector<v1::Table>> all = admin_->ListTables();
  ASSERT_TRUE(all.ok());
  EXPECT_EQ(all->size(), 2u);
  absl::StatusOr<std::vector<v1::Table>> mine = Connect("", "", kRobotWrite)->ListTables();
  ASSERT_TRUE(mine.ok());
  ASSERT_EQ(mine->size(), 1u);
  EXPECT_EQ((*mine)[0].name(), "robot.q");
}

TEST_F(RoleMatrixTest, RefusedCallsChangeNothing) {
  const absl::StatusOr<std::vector<v1::Entry>> before = admin_->Lookup("other.q", {1, 3});
  ASSERT_TRUE(before.ok());
  std::unique_ptr<Client> robot = Connect("", "", kRobotWrite);
  EXPECT_EQ(UpdateOnce(robot.get(), "other.q", "robot-1"), absl::StatusCode::kPermissionDenied);
  // The refused batch used no seq: the producer's first batch still applies.
  EXPECT_EQ(UpdateOnce(robot.get(), "robot.q", "robot-1"), absl::StatusCode::kOk);
  EXPECT_EQ(Connect("", "", kRead)->DeleteTable("other.q").code(),
            absl::StatusCode::kPermissionDenied);
  const absl::StatusOr<std::vector<v1::Entry>> after = admin_->Lookup("other.q", {1, 3});
  ASSERT_TRUE(after.ok());
  ASSERT_EQ(after->size(), 2u);
  EXPECT_EQ((*after)[0].count(), 0u);
  EXPECT_EQ((*after)[0].SerializeAsString(), (*before)[0].SerializeAsString());
  absl::StatusOr<v1::Table> robot_q = admin_->GetTable("robot.q");
  ASSERT_TRUE(robot_q.ok());
  EXPECT_EQ(robot_q->total_updates(), 1u);
}

TEST_F(RoleMatrixTest, AnUpdateStreamTheServerRefusesStopsAndSaysWhy) {
  // A learner started with the wrong token must hear why at once, not retry
  // until its Drain times out.
  const std::vector<std::pair<std::string, absl::StatusCode>> cases = {
      {kRead, absl::StatusCode::kPermissionDenied},
      {"unknown-token-0123456789", absl::StatusCode::kUnauthenticated},
  };
  for (const auto& [token, code] : cases) {
    std::unique_ptr<Client> client = Connect("", "", token);
    UpdateStream::Options options;
    options.producer_id = "refused";
    absl::StatusOr<std::unique_ptr<UpdateStream>> stream =
        UpdateStream::Open(client->stub(), options, [](const UpdateStream::Result&) {});
    ASSERT_TRUE(stream.ok()) << stream.status();
    ASSERT_TRUE((*stream)->Add("robot.q", 1, 0.5).ok());
    const absl::Status drained = (*stream)->Drain(absl::Seconds(60), /*durable=*/true);
    EXPECT_EQ(drained.code(), code) << drained;
    EXPECT_NE(drained.message().find("refused the update session"), std::string::npos)
        << drained;
    EXPECT_EQ((*stream)->failure().code(), code);
    EXPECT_EQ((*stream)->Add("robot.q", 2, 0.5).code(), code);
    EXPECT_EQ((*stream)->reconnects(), 0u);
  }
  // A token that may write this table still gets through after the refusals.
  std::unique_ptr<Client> robot = Connect("", "", kRobotWrite);
  UpdateStream::Options options;
  options.producer_id = "allowed";
  absl::StatusOr<std::unique_ptr<UpdateStream>> stream =
      UpdateStream::Open(robot->stub(), options, [](const UpdateStream::Result&) {});
  ASSERT_TRUE(stream.ok());
  ASSERT_TRUE((*stream)->Add("robot.q", 1, 0.5).ok());
  EXPECT_TRUE((*stream)->Drain(absl::Seconds(60), /*durable=*/true).ok());
  EXPECT_TRUE((*stream)->failure().ok());
}

}  // namespace
}  // namespace ccbeta
