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
#include <sys/types.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <memory>
#include <optional>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <tuple>
#include <vector>

#include "absl/strings/str_cat.h"
#include "ccbeta/replication/v1/replication.grpc.pb.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/cluster/etcd_client.h"
#include "server/cluster/placement.h"
#include "tests/support/etcd_process.h"
#include "tests/support/replicated_nodes.h"
#include "tests/support/scrape.h"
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
    // (No --allow_insecure_tokens: on unix sockets, tokens stay on the
    // machine.)
    return {"--tokens=" + tokens,
            "--peer_token_file=" + WriteFile("peer_token", peer_token + "\n")};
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
  client_options_.tls_ca_pem += ReadFile(Pki("other/ca.pem"));  // the client trusts both
  // node-p's certificate and peer CA are another CA's: node-r's
  // certificate fails its check (and node-p's would fail node-r's).
  std::vector<std::string> p_flags = {"--replicas=1", "--tls_cert=" + Pki("other/server.pem"),
                                      "--tls_key=" + Pki("other/server.key"),
                                      "--tls_client_ca=" + Pki("ca.pem"),
                                      "--peer_tls_ca=" + Pki("other/ca.pem")};
  std::vector<std::string> r_flags = {"--replicas=1"};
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
  std::vector<std::string> flags = TokenFlags();
  flags.push_back("--metrics_listen=127.0.0.1:0");
  StartTwo(flags);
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
  // The operator sees them: the replica counts what it refused.
  std::smatch port;
  const std::string log = ReadLog("r");
  ASSERT_TRUE(std::regex_search(log, port, std::regex("metrics on [^ ]+ \\(port ([0-9]+)\\)")))
      << log;
  const std::string metrics = testing::Scrape(std::stoi(port[1]));
  EXPECT_NE(metrics.find("ccbeta_replication_streams_refused_total 4"), std::string::npos)
      << metrics;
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
  // (Over TCP: a node on a unix socket is reached on its machine only.)
  ExpectRefused("e", cluster("e", {"--peer_token_file=" + peer, "--advertise=127.0.0.1:9"}),
                "would cross the network in plaintext");
  // Outside cluster mode.
  ExpectRefused("f", {"--listen=" + Address("f"), "--db=" + Db("f"), "--peer_token_file=" + peer},
                "are for cluster mode");
}

// The outsider's: a node whose certificate its peers would refuse
// started, and was given tables no client could reach; a FIFO for a PEM
// file blocked the start for ever, /dev/zero grew it without bound.
TEST_F(PeerSecurityTest, StartUpRefusesACertificateThePeersWouldRefuseAndPemFilesThatAreNotFiles) {
  const std::string certs = absl::StrCat("bash ", MAKE_CERTS, " ");
  // A certificate for another name (and CA); then, signed by the CA, one
  // for servers only, one expired and one not valid yet (openssl ca sets
  // the dates).
  ASSERT_EQ(std::system((certs + Pki("named") + " --name otherhost.example >/dev/null").c_str()),
            0);
  WriteFile("so.ext", "extendedKeyUsage=serverAuth\nsubjectAltName=DNS:localhost\n");
  WriteFile("both.ext", "extendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=DNS:localhost\n");
  WriteFile("ca.cnf",
            "[ca]\ndefault_ca = x\n[x]\ndatabase = index.txt\nnew_certs_dir = .\n"
            "serial = serial\ndefault_md = sha256\npolicy = p\nunique_subject = no\n"
            "[p]\ncommonName = supplied\n");
  const std::string sign = WriteFile("sign.sh", R"(set -e
cd "$1"; pki="$2"
touch index.txt; echo 01 > serial
for name in so expired early; do
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out $name.key 2>/dev/null
  openssl req -new -key $name.key -subj /CN=localhost -out $name.csr
done
ca() { openssl ca -batch -notext -config ca.cnf -cert "$pki/ca.pem" -keyfile "$pki/ca.key" "$@" 2>/dev/null; }
ca -in so.csr -out so.pem -days 30 -extfile so.ext
ca -in expired.csr -out expired.pem -startdate 20200101000000Z -enddate 20200102000000Z -extfile both.ext
ca -in early.csr -out early.pem -startdate 20990101000000Z -enddate 20990102000000Z -extfile both.ext
)");
  ASSERT_EQ(std::system(absl::StrCat("bash ", sign, " ", dir_, " ", pki_).c_str()), 0);
  ASSERT_EQ(mkfifo((dir_ + "/fifo").c_str(), 0600), 0);
  WriteFile("empty.pem", "");
  auto node = [&](const std::string& id, const std::string& dir, const std::string& cert,
                  std::vector<std::string> more = {}) {
    std::vector<std::string> flags = ClusterFlags(id, Address(id));
    flags.push_back("--tls_cert=" + Pki(dir + cert + ".pem"));
    flags.push_back("--tls_key=" + Pki(dir + cert + ".key"));
    flags.push_back("--peer_tls_ca=" + Pki(dir + "ca.pem"));
    flags.insert(flags.end(), more.begin(), more.end());
    return flags;
  };
  ExpectRefused("named", node("named", "named/", "server"),
                "--tls_cert: the certificate does not name localhost");
  ExpectRefused("expired", node("expired", "", "../expired"), "the certificate expired on");
  ExpectRefused("early", node("early", "", "../early"), "the certificate is not valid before");
  ExpectRefused("serveronly", node("serveronly", "", "../so"),
                "would refuse it as a client's certificate: unsuitable certificate purpose");
  ExpectRefused("otherca", node("otherca", "", "server", {"--peer_tls_ca=" + Pki("other/ca.pem")}),
                "would refuse it as a server's certificate");
  for (const auto& [name, file, why] :
       std::vector<std::tuple<std::string, std::string, std::string>>{
           {"fifo", dir_ + "/fifo", "is not a file"},
           {"zero", "/dev/zero", "is not a file"},
           {"empty", dir_ + "/empty.pem", "is empty"}}) {
    ExpectRefused(name + "-ca", node(name + "-ca", "", "server", {"--peer_tls_ca=" + file}), why);
    ExpectRefused(name + "-cert",
                  {"--listen=" + Address(name + "-cert"), "--db=" + Db(name + "-cert"),
                   "--tls_cert=" + file, "--tls_key=" + Pki("server.key")},
                  why);
  }
  // Outside cluster mode too, an expired certificate is refused.
  ExpectRefused("alone",
                {"--listen=" + Address("alone"), "--db=" + Db("alone"),
                 "--tls_cert=" + dir_ + "/expired.pem", "--tls_key=" + dir_ + "/expired.key"},
                "--tls_cert: the certificate expired on");
}

TEST_F(PeerSecurityTest, AKeyFileEveryUserCanReadIsWarnedOf) {
  UseTlsClient();
  const std::string key = WriteFile("open.key", ReadFile(Pki("server.key")), 0644);
  testing::DaemonProcess& node = Node("k", {"--listen=" + Address("k"), "--db=" + Db("k"),
                                            "--tls_cert=" + Pki("server.pem"), "--tls_key=" + key});
  ASSERT_TRUE(node.WaitServing(Address("k"), absl::Seconds(30), client_options_)) << ReadLog("k");
  EXPECT_NE(ReadLog("k").find("warning: --tls_key " + key + " can be read by every user"),
            std::string::npos)
      << ReadLog("k");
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
