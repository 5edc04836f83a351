// TLS and tokens between a cluster's nodes (issue 21), with real ccbetad
// nodes and a real etcd member on unix sockets, and certificates made by
// openssl at test time (deploy/make-certs.sh). Nodes that serve mutual TLS
// replicate to each other over it, and a node that does not trust a
// peer's certificate ships it nothing; with tokens, a replica admits only
// the streams of an admin token without a table prefix, and a forged
// commit of any other caller changes nothing; a configuration with which
// the nodes could not replicate to each other, or a bad peer token file,
// is refused at start-up (exit 2), with the token never in the message;
// and a node reaches an etcd member serving mutual TLS (over unixs://)
// with --etcd_ca and its client certificate, and is refused without.

#include <grpcpp/grpcpp.h>
#include <sys/stat.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "ccbeta/replication/v1/replication.grpc.pb.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/cluster/etcd_client.h"
#include "server/cluster/placement.h"
#include "tests/support/etcd_process.h"
#include "tests/support/replicated_nodes.h"
#include "tests/support/table_spec.h"

namespace ccbeta::cluster {
namespace {

namespace rv1 = ::ccbeta::replication::v1;
using ::ccbeta::testing::Load;
using ::ccbeta::testing::Loaded;
using ::ccbeta::testing::Spec;

constexpr char kPeerToken[] = "peer-token-0123456789abcdef";
constexpr char kWriterToken[] = "writer-token-0123456789abcdef";
constexpr char kRobotAdminToken[] = "robot-admin-token-0123456789";

std::string ReadFile(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

class PeerSecurityTest : public testing::ReplicatedNodesTest {
 protected:
  void SetUp() override {
    ReplicatedNodesTest::SetUp();
    pki_ = dir_ + "/pki";
    for (const std::string& args : {pki_ + " --client robot", pki_ + "/other --client intruder"}) {
      ASSERT_EQ(std::system(absl::StrCat("bash ", MAKE_CERTS, " ", args, " >/dev/null").c_str()),
                0);
    }
  }
  std::string Pki(const std::string& name) const { return pki_ + "/" + name; }
  // A node's TLS flags: its certificate, mutual TLS, and `peer_ca` for the
  // other nodes' certificates.
  std::vector<std::string> TlsFlags(const std::string& peer_ca) const {
    return {"--tls_cert=" + Pki("server.pem"), "--tls_key=" + Pki("server.key"),
            "--tls_client_ca=" + Pki("ca.pem"), "--peer_tls_ca=" + peer_ca};
  }
  void UseTlsClient() {
    client_options_.tls_ca_pem = ReadFile(Pki("ca.pem"));
    client_options_.tls_cert_pem = ReadFile(Pki("robot.pem"));
    client_options_.tls_key_pem = ReadFile(Pki("robot.key"));
  }
  // A file of `contents` in the test's folder, mode `mode`.
  std::string WriteFile(const std::string& name, const std::string& contents, mode_t mode = 0600) {
    const std::string path = dir_ + "/" + name;
    std::ofstream(path, std::ios::binary) << contents;
    EXPECT_EQ(chmod(path.c_str(), mode), 0);
    return path;
  }
  // The token flags: the peers' admin token, a writer, an admin of robot.*
  // tables; each node sends `peer_token`.
  std::vector<std::string> TokenFlags(const std::string& peer_token = kPeerToken) {
    const std::string tokens =
        WriteFile("tokens", absl::StrCat(kPeerToken, " admin\n", kWriterToken, " write\n",
                                         kRobotAdminToken, " admin robot.\n"));
    return {"--tokens=" + tokens, "--peer_token_file=" + WriteFile("peer_token", peer_token + "\n"),
            "--allow_insecure_tokens"};
  }
  // Nodes p and r with `flags`, one replica per table, and `table_`.
  void StartTwo(const std::vector<std::string>& flags) {
    std::vector<std::string> all = {"--replicas=1"};
    all.insert(all.end(), flags.begin(), flags.end());
    ServingNode("p", "node-p", all);
    ServingNode("r", "node-r", all);
    ASSERT_NO_FATAL_FAILURE(CreateTable());
  }
  // Creates `table_`, a table whose primary is node-p.
  void CreateTable() {
    ASSERT_TRUE(AllSee({"p", "r"}, 2));
    for (int i = 0; table_.empty(); ++i) {
      const std::string t = absl::StrCat("t", i);
      if (PlacementOver(t, {"node-p", "node-r"}, 1).primary == "node-p") table_ = t;
    }
    absl::StatusOr<v1::Table> created =
        Client::Connect(Address("p"), client_options_)->CreateTable(Spec(table_));
    ASSERT_TRUE(created.ok()) << created.status();
  }
  // Starts node `name` with `flags` and expects it to refuse to start:
  // exit 2, saying `why`.
  void ExpectRefused(const std::string& name, std::vector<std::string> flags,
                     const std::string& why) {
    testing::DaemonProcess& node = Node(name, std::move(flags));
    EXPECT_EQ(ExitCode(node), 2) << name << ":\n" << ReadLog(name);
    EXPECT_NE(ReadLog(name).find(why), std::string::npos) << name << ":\n" << ReadLog(name);
  }

  std::string pki_;
  std::string table_;
};

TEST_F(PeerSecurityTest, NodesServingMutualTlsReplicateToEachOtherOverIt) {
  UseTlsClient();
  StartTwo(TlsFlags(Pki("ca.pem")));
  Stream("p", table_, 300);
  ASSERT_TRUE(WaitPlacement(table_, [](const Placement& p) { return p.InSync("node-r"); }))
      << ReadLog("p");
  ExpectSameTable("p", "r", table_);
  // A plaintext client is refused: the nodes did serve TLS, with the
  // replication between them.
  EXPECT_EQ(Client::Connect(Address("p"))->Locate({}).status().code(),
            absl::StatusCode::kUnavailable);
}

TEST_F(PeerSecurityTest, ANodeShipsNothingToAPeerWhoseCertificateItsPeerCaDidNotSign) {
  UseTlsClient();
  // node-p trusts only another CA: node-r's certificate fails its check.
  std::vector<std::string> p_flags = {"--replicas=1"}, r_flags = {"--replicas=1"};
  for (const std::string& f : TlsFlags(Pki("other/ca.pem"))) p_flags.push_back(f);
  for (const std::string& f : TlsFlags(Pki("ca.pem"))) r_flags.push_back(f);
  ServingNode("p", "node-p", p_flags);
  ServingNode("r", "node-r", r_flags);
  ASSERT_NO_FATAL_FAILURE(CreateTable());
  // Durable once node-r is out of the in-sync set, after --replica_timeout.
  Stream("p", table_, 100);
  Loaded r = Load(Db("r"));
  ASSERT_TRUE(r.status.ok()) << r.status;
  EXPECT_FALSE(r.registry->GetTable(table_).ok()) << "node-r holds a copy";
  EXPECT_NE(ReadLog("p").find("replication to node node-r"), std::string::npos) << ReadLog("p");
}

TEST_F(PeerSecurityTest, AReplicaAdmitsOnlyTheStreamsOfAnAdminTokenWithoutAPrefix) {
  client_options_.token = kWriterToken;
  StartTwo(TokenFlags());
  Stream("p", table_, 200);
  ASSERT_TRUE(WaitPlacement(table_, [](const Placement& p) { return p.InSync("node-r"); }))
      << ReadLog("p");
  ExpectSameTable("p", "r", table_);

  // Forged streams to node-r, naming node-p: a commit that would delete
  // the copy.
  auto stub = rv1::Replication::NewStub(
      grpc::CreateChannel(Address("r"), grpc::InsecureChannelCredentials()));
  auto forge = [&](const std::string& token) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    if (!token.empty()) context.AddMetadata("authorization", "Bearer " + token);
    auto stream = stub->Replicate(&context);
    rv1::ReplicaFeed feed;
    feed.mutable_hello()->set_primary_node("node-p");
    stream->Write(feed);
    rv1::TableCommit* c = feed.mutable_commit();
    c->set_table(table_);
    c->set_epoch(1);
    c->set_commit(1u << 30);
    c->set_deleted(true);
    c->set_complete(true);
    stream->Write(feed);
    stream->WritesDone();
    rv1::ReplicaAck ack;
    EXPECT_FALSE(stream->Read(&ack)) << "acknowledged";
    return stream->Finish();
  };
  struct Case {
    std::string name, token;
    grpc::StatusCode code;
  };
  for (const Case& c : std::vector<Case>{
           {"no token", "", grpc::StatusCode::UNAUTHENTICATED},
           {"an unknown token", "not-a-known-token-at-all", grpc::StatusCode::UNAUTHENTICATED},
           {"a write token", kWriterToken, grpc::StatusCode::PERMISSION_DENIED},
           {"an admin token with a prefix", kRobotAdminToken, grpc::StatusCode::PERMISSION_DENIED},
       }) {
    grpc::Status status = forge(c.token);
    EXPECT_EQ(status.error_code(), c.code) << c.name << ": " << status.error_message();
  }
  Loaded r = Load(Db("r"));
  ASSERT_TRUE(r.status.ok()) << r.status;
  EXPECT_TRUE(r.registry->GetTable(table_).ok()) << "a forged commit deleted node-r's copy";
  ExpectSameTable("p", "r", table_);
}

TEST_F(PeerSecurityTest, ANodeWhosePeerTokenItsOwnTokensRefuseWarns) {
  client_options_.token = kWriterToken;
  testing::DaemonProcess& node = ServingNode("w", "node-w", TokenFlags(kWriterToken));
  EXPECT_FALSE(node.Exited());
  EXPECT_NE(ReadLog("w").find("the token of --peer_token_file is no admin token"),
            std::string::npos)
      << ReadLog("w");
  EXPECT_EQ(ReadLog("w").find(kWriterToken), std::string::npos) << "the token is in the log";
}

TEST_F(PeerSecurityTest, StartUpRefusesNodesThatCouldNotReplicateToEachOther) {
  auto cluster = [&](const std::string& id, std::vector<std::string> more) {
    std::vector<std::string> flags = ClusterFlags(id, Address(id));
    flags.insert(flags.end(), more.begin(), more.end());
    return flags;
  };
  const std::string tls_cert = "--tls_cert=" + Pki("server.pem");
  const std::string tls_key = "--tls_key=" + Pki("server.key");
  ExpectRefused("a", cluster("a", {tls_cert, tls_key}), "give --peer_tls_ca too");
  ExpectRefused("b", cluster("b", {"--peer_tls_ca=" + Pki("ca.pem")}),
                "--peer_tls_ca: needs --tls_cert and --tls_key");
  ExpectRefused("c", cluster("c", {tls_cert, tls_key, "--peer_tls_ca=" + Pki("server.key")}),
                "--peer_tls_ca: not a PEM certificate");
  const std::string tokens = WriteFile("tokens", absl::StrCat(kPeerToken, " admin\n"));
  ExpectRefused("d", cluster("d", {"--tokens=" + tokens, "--allow_insecure_tokens"}),
                "give --peer_token_file too");
  const std::string peer = WriteFile("peer", kPeerToken);
  ExpectRefused("e", cluster("e", {"--peer_token_file=" + peer}),
                "would cross the network in plaintext");
  // Outside cluster mode.
  ExpectRefused("f", {"--listen=" + Address("f"), "--db=" + Db("f"), "--peer_token_file=" + peer},
                "are for cluster mode");
}

TEST_F(PeerSecurityTest, StartUpRefusesABadPeerTokenFileWithoutShowingTheToken) {
  struct Case {
    std::string name, contents;
    mode_t mode;
    std::string why;
  };
  const std::vector<Case> cases = {
      {"readable", kPeerToken, 0644, "chmod 600"},
      {"empty", "\n\n", 0600, "its first line is empty"},
      {"hash", "sha256:" + std::string(64, 'a'), 0600, "holds a sha256: hash"},
      {"short", "short-token", 0600, "16 to 256 characters"},
      {"long", std::string(257, 'x'), 0600, "16 to 256 characters"},
      {"binary", std::string("\xff\xfe\x80\x01token-not-utf8-at-all", 25), 0600, "printable ASCII"},
      {"spaced", "a token with spaces in it", 0600, "printable ASCII"},
  };
  for (const Case& c : cases) {
    const std::string path = WriteFile("peer_" + c.name, c.contents, c.mode);
    ExpectRefused(
        c.name,
        [&] {
          std::vector<std::string> flags = ClusterFlags("node-" + c.name, Address(c.name));
          flags.push_back("--peer_token_file=" + path);
          flags.push_back("--allow_insecure_tokens");
          return flags;
        }(),
        c.why);
    if (c.contents.size() > 8) {
      EXPECT_EQ(ReadLog(c.name).find(c.contents), std::string::npos) << c.name;
    }
  }
  ExpectRefused(
      "missing",
      [&] {
        std::vector<std::string> flags = ClusterFlags("node-missing", Address("missing"));
        flags.push_back("--peer_token_file=" + dir_ + "/no-such-file");
        flags.push_back("--allow_insecure_tokens");
        return flags;
      }(),
      "no-such-file");
}

TEST_F(PeerSecurityTest, ANodeReachesAnEtcdServingMutualTlsWithItsClientCertificate) {
  grpc::SslCredentialsOptions ssl;
  ssl.pem_root_certs = ReadFile(Pki("ca.pem"));
  ssl.pem_cert_chain = ReadFile(Pki("robot.pem"));
  ssl.pem_private_key = ReadFile(Pki("robot.key"));
  testing::EtcdProcess etcd(dir_, "s0", "",
                            {"--cert-file", Pki("server.pem"), "--key-file", Pki("server.key"),
                             "--trusted-ca-file", Pki("ca.pem"), "--client-cert-auth"},
                            grpc::SslCredentials(ssl));
  ASSERT_TRUE(etcd.Start()) << etcd.log();
  auto flags = [&](const std::string& id, std::vector<std::string> more) {
    std::vector<std::string> f = {"--etcd=" + etcd.endpoint(), "--node_id=" + id,
                                  "--advertise=" + Address(id), "--node_lease=2s"};
    f.insert(f.end(), more.begin(), more.end());
    return f;
  };
  const std::string ca = "--etcd_ca=" + Pki("ca.pem");
  const std::string cert = "--etcd_cert=" + Pki("robot.pem");
  const std::string key = "--etcd_key=" + Pki("robot.key");
  Node("n", flags("n", {ca, cert, key}));
  ASSERT_TRUE(nodes_.back()->WaitServing(Address("n"), absl::Seconds(30))) << ReadLog("n");
  cluster::EtcdClient::Options options;
  options.endpoints = {etcd.endpoint()};
  options.credentials = grpc::SslCredentials(ssl);
  absl::StatusOr<std::unique_ptr<EtcdClient>> client = EtcdClient::Connect(options);
  ASSERT_TRUE(client.ok()) << client.status();
  absl::StatusOr<std::optional<EtcdClient::KeyValue>> registered =
      (*client)->Get("/ccbeta/nodes/n");
  for (int i = 0; i < 100 && registered.ok() && !registered->has_value(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    registered = (*client)->Get("/ccbeta/nodes/n");
  }
  ASSERT_TRUE(registered.ok()) << registered.status();
  EXPECT_TRUE(registered->has_value()) << ReadLog("n");

  // etcd refuses the handshake: no TLS, no client certificate, or it does
  // not trust the node's CA (exit 1: etcd does not answer).
  struct Case {
    std::string name;
    std::vector<std::string> flags;
    int code;
    std::string why;
  };
  const std::string plain_endpoint = "--etcd=" + etcd.endpoint();
  for (const Case& c : std::vector<Case>{
           {"plain", {}, 1, "cannot join the cluster"},
           {"nocert", {ca}, 1, "cannot join the cluster"},
           {"intruder",
            {ca, "--etcd_cert=" + Pki("other/intruder.pem"),
             "--etcd_key=" + Pki("other/intruder.key")},
            1,
            "cannot join the cluster"},
           {"wrongca",
            {"--etcd_ca=" + Pki("other/ca.pem"), cert, key},
            1,
            "cannot join the cluster"},
           {"noca", {cert, key}, 2, "--etcd_cert, --etcd_key: need --etcd_ca"},
           {"halfpair", {ca, cert}, 2, "--etcd_cert, --etcd_key: give both or neither"},
           {"badkey",
            {ca, cert, "--etcd_key=" + Pki("server.key")},
            2,
            "--etcd_key: the key does not belong to the --etcd_cert certificate"},
           {"notpem", {"--etcd_ca=" + Pki("server.key")}, 2, "--etcd_ca: not a PEM certificate"},
       }) {
    testing::DaemonProcess& node = Node(c.name, flags(c.name, c.flags));
    EXPECT_EQ(ExitCode(node), c.code) << c.name << ":\n" << ReadLog(c.name);
    EXPECT_NE(ReadLog(c.name).find(c.why), std::string::npos) << c.name << ":\n" << ReadLog(c.name);
  }
  // The scheme of an etcd URL must agree with the TLS.
  ExpectRefused("https",
                {"--etcd=https://127.0.0.1:2379", "--node_id=h", "--advertise=" + Address("h")},
                "https:// needs TLS (--etcd_ca)");
  ExpectRefused(
      "http", {"--etcd=http://127.0.0.1:2379", "--node_id=h2", "--advertise=" + Address("h2"), ca},
      "http:// is plaintext, but TLS is on");
}

}  // namespace
}  // namespace ccbeta::cluster
