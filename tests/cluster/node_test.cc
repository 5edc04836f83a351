// Cluster mode's membership, with real ccbetad processes and a real etcd
// member: a node registers under a lease, leaves when it stops, vanishes
// when it dies, keeps its id to itself, and comes back after its lease
// lapsed while etcd could not hear it. And the flags that are refused.

#include <signal.h>
#include <stdlib.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"
#include "server/cluster/etcd_client.h"
#include "tests/support/cluster_nodes.h"
#include "tests/support/daemon_process.h"

namespace ccbeta::cluster {
namespace {

namespace fs = std::filesystem;
using ::ccbeta::testing::DaemonProcess;

class NodeTest : public testing::ClusterNodesTest {};

TEST_F(NodeTest, ANodeRegistersWhereItServesAndLeavesAtOnceWhenItStops) {
  DaemonProcess& a = ServingNode("a", "node-a");
  std::optional<EtcdClient::KeyValue> key = NodeKey("node-a");
  ASSERT_TRUE(key.has_value()) << ReadLog("a");
  EXPECT_NE(key->lease, 0);
  const nlohmann::json value = nlohmann::json::parse(key->value, nullptr, false);
  ASSERT_TRUE(value.is_object()) << key->value;
  EXPECT_EQ(value.value("node_id", ""), "node-a");
  EXPECT_EQ(value.value("advertise", ""), "unix:" + Socket("a"));
  EXPECT_EQ(value.value("pid", 0), a.pid());
  EXPECT_NE(ReadLog("a").find("registered in etcd as /ccbeta/nodes/node-a"), std::string::npos);

  // Renewed: still there after three TTLs.
  std::this_thread::sleep_for(std::chrono::seconds(6));
  ASSERT_TRUE(NodeKey("node-a").has_value()) << ReadLog("a");
  EXPECT_EQ(a.Stop(), 0) << ReadLog("a");
  EXPECT_FALSE(NodeKey("node-a").has_value()) << "a clean stop revokes the lease";
}

TEST_F(NodeTest, ANodeThatDiesIsGoneWhenItsLeaseLapses) {
  DaemonProcess& a = ServingNode("a", "node-a");
  ASSERT_TRUE(NodeKey("node-a").has_value());
  a.Kill();
  const absl::Time killed = absl::Now();
  std::optional<absl::Duration> gone = WaitGone("node-a", absl::Seconds(15));
  ASSERT_TRUE(gone.has_value()) << "still registered 15 s after SIGKILL";
  EXPECT_GE(absl::Now() - killed, absl::Milliseconds(500)) << "gone before its lease lapsed";
}

TEST_F(NodeTest, AnIdALiveNodeHoldsIsRefusedAndFreeAgainOnceItsLeaseLapsed) {
  DaemonProcess& a = ServingNode("a", "node-x");
  const std::optional<EtcdClient::KeyValue> before = NodeKey("node-x");
  ASSERT_TRUE(before.has_value());
  DaemonProcess& b = Node("b", ClusterFlags("node-x", "unix:" + Socket("b")));
  EXPECT_EQ(ExitCode(b), 2) << ReadLog("b");
  const std::string said = ReadLog("b");
  EXPECT_NE(said.find("node id \"node-x\" is registered"), std::string::npos) << said;
  EXPECT_NE(said.find(Socket("a")), std::string::npos) << "names where the holder serves";
  const std::optional<EtcdClient::KeyValue> after = NodeKey("node-x");
  ASSERT_TRUE(after.has_value());
  EXPECT_EQ(after->value, before->value);
  EXPECT_EQ(after->mod_revision, before->mod_revision);
  EXPECT_FALSE(fs::exists(Socket("b"))) << "the refused node served";
  EXPECT_FALSE(fs::exists(dir_ + "/b.db")) << "the refused node made a database";

  a.Kill();
  ASSERT_TRUE(WaitGone("node-x", absl::Seconds(15)).has_value());
  ServingNode("c", "node-x");
  const std::optional<EtcdClient::KeyValue> c = NodeKey("node-x");
  ASSERT_TRUE(c.has_value());
  EXPECT_NE(c->value.find(Socket("c")), std::string::npos);
}

TEST_F(NodeTest, ANodeWhoseIdAnotherTookWhileItWasStoppedStopsWithTwo) {
  // SIGSTOPped past its lease (a partition, as etcd sees it): the id is
  // free, and a second node takes it. The first, woken, must not serve as
  // that id too (the outsider saw it serve and create tables).
  DaemonProcess& a = ServingNode("a", "node-x");
  a.Signal(SIGSTOP);
  ASSERT_TRUE(WaitGone("node-x", absl::Seconds(15)).has_value());
  ServingNode("b", "node-x");
  ASSERT_NE(NodeKey("node-x")->value.find(Socket("b")), std::string::npos);
  a.Signal(SIGCONT);
  EXPECT_EQ(ExitCode(a), 2) << ReadLog("a");
  EXPECT_NE(ReadLog("a").find("another node registered this node's id"), std::string::npos)
      << ReadLog("a");
  // The new holder is untouched.
  std::this_thread::sleep_for(std::chrono::seconds(1));
  ASSERT_TRUE(NodeKey("node-x").has_value());
  EXPECT_NE(NodeKey("node-x")->value.find(Socket("b")), std::string::npos);
}

TEST_F(NodeTest, ANodeWhoseLeaseEndedBehindItsBackRegistersAgain) {
  DaemonProcess& a = ServingNode("a", "node-a");
  const std::optional<EtcdClient::KeyValue> first = NodeKey("node-a");
  ASSERT_TRUE(first.has_value());
  // As etcd ends a lease that lapsed: its key goes with it.
  ASSERT_TRUE(client_->RevokeLease(first->lease).ok());
  ASSERT_FALSE(NodeKey("node-a").has_value());
  const std::optional<EtcdClient::KeyValue> again = WaitKey("node-a", absl::Seconds(15));
  ASSERT_TRUE(again.has_value()) << ReadLog("a");
  EXPECT_NE(again->lease, first->lease);
  // The line follows the write that put the key back.
  std::string said = ReadLog("a");
  for (int i = 0; i < 100 && said.find("registered in etcd again") == std::string::npos; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    said = ReadLog("a");
  }
  EXPECT_NE(said.find("lease in etcd lapsed"), std::string::npos) << said;
  EXPECT_NE(said.find("registered in etcd again"), std::string::npos) << said;
  EXPECT_EQ(a.Stop(), 0);
  EXPECT_FALSE(NodeKey("node-a").has_value()) << "the new lease is revoked at the stop";
}

TEST_F(NodeTest, ANodeOutOfTouchWithEtcdSaysSoAndIsRegisteredOnceEtcdIsBack) {
  DaemonProcess& a = ServingNode("a", "node-a");
  ASSERT_TRUE(NodeKey("node-a").has_value());
  // Longer than the TTL: renewals time out; then, whether the lease outlived
  // the pause or not, the node is registered again soon after.
  etcd_->process().Signal(SIGSTOP);
  std::this_thread::sleep_for(std::chrono::seconds(3));
  etcd_->process().Signal(SIGCONT);
  const std::optional<EtcdClient::KeyValue> back = WaitKey("node-a", absl::Seconds(15));
  ASSERT_TRUE(back.has_value()) << ReadLog("a");
  // And it stays: renewed (or registered anew) past another TTL.
  std::this_thread::sleep_for(std::chrono::seconds(3));
  EXPECT_TRUE(NodeKey("node-a").has_value()) << ReadLog("a");
  EXPECT_NE(ReadLog("a").find("cannot renew the node's lease"), std::string::npos) << ReadLog("a");
  EXPECT_EQ(a.Stop(), 0);
}

TEST_F(NodeTest, AnEtcdThatDoesNotAnswerFailsTheStartWithOne) {
  DaemonProcess& a = Node("a", {"--etcd=unix:" + dir_ + "/nobody-listens", "--node_id=node-a",
                                "--advertise=unix:" + Socket("a")});
  EXPECT_EQ(ExitCode(a), 1) << ReadLog("a");
  EXPECT_NE(ReadLog("a").find("nobody-listens"), std::string::npos) << ReadLog("a");
  EXPECT_FALSE(fs::exists(dir_ + "/a.db")) << "made a database without a cluster to join";
}

TEST_F(NodeTest, ClusterFlagsThatAreBadOrAloneAreRefusedWithTwo) {
  const std::string etcd = "--etcd=" + etcd_->endpoint();
  const std::string advertise = "--advertise=unix:" + Socket("x");
  std::vector<std::vector<std::string>> bad = {
      {"--node_id=node-a"},  // no --etcd
      {advertise},
      {"--node_lease=5s"},
      {etcd, advertise},           // no --node_id
      {etcd, "--node_id=node-a"},  // no --advertise
      {etcd, "--node_id=a/b", advertise},
      {etcd, "--node_id=" + std::string(65, 'n'), advertise},
      {etcd, "--node_id=caf\xc3\xa9", advertise},
      {etcd, "--node_id=\xff", advertise},
      {etcd, "--node_id=node-a", "--advertise=0.0.0.0:50051"},
      {etcd, "--node_id=node-a", "--advertise=host:0"},
      {etcd, "--node_id=node-a", "--advertise=host"},
      {etcd, "--node_id=node-a", advertise, "--node_lease=1s"},
      {etcd, "--node_id=node-a", advertise, "--node_lease=2h"},
      {etcd, "--node_id=node-a", advertise, "--etcd_prefix=ccbeta"},
      {etcd, "--node_id=node-a", advertise, "--etcd_prefix=/ccbeta/"},
      {etcd, "--node_id=node-a", advertise, "--etcd_prefix=/a b"},
      {"--etcd=host:99999", "--node_id=node-a", advertise},
      {"--etcd=https://127.0.0.1:2379", "--node_id=node-a", advertise},
      {etcd, "--node_id=node-a", advertise, "--node_lease=2.5s"},
      {etcd, "--node_id=.", advertise},
      {etcd, "--node_id=-a", advertise},
      {etcd, "--node_id=node-a", advertise, "--etcd_prefix=/ccbeta/nodes/x"},
      {etcd, "--node_id=node-a", advertise, "--etcd_prefix=/a//b"},
      {etcd, "--node_id=node-a", advertise, "--etcd_prefix=/" + std::string(300, 'p')},
      {"--replicas=1"},  // no --etcd
      {"--replication=async"},
      {etcd, "--node_id=node-a", advertise, "--replicas=9"},
      {etcd, "--node_id=node-a", advertise, "--replicas=-1"},
      {etcd, "--node_id=node-a", advertise, "--replicas=two"},
      {etcd, "--node_id=node-a", advertise, "--replication=SYNC"},
      {etcd, "--node_id=node-a", advertise, "--replication="},
      {etcd, "--node_id=node-a", advertise, "--replication=sync\x1b[2J"},
      {etcd, "--node_id=node-a", advertise, "--advertise=unix:/" + std::string(107, 's')},
      {etcd, "--node_id=node-a", "--advertise=unix:" + Socket("x") + "\n"},
      {"--replica_timeout=5s"},  // no --etcd
      {etcd, "--node_id=node-a", advertise, "--replica_timeout=99ms"},
      {etcd, "--node_id=node-a", advertise, "--replica_timeout=0"},
      {etcd, "--node_id=node-a", advertise, "--replica_timeout=-1s"},
      {etcd, "--node_id=node-a", advertise, "--replica_timeout=1h1ms"},
      {etcd, "--node_id=node-a", advertise, "--replica_timeout=inf"},
      {etcd, "--node_id=node-a", advertise, "--replica_timeout=2"},
      {"--stray_copy_grace=0"},  // no --etcd
      {etcd, "--node_id=node-a", advertise, "--stray_copy_grace=999ms"},
      {etcd, "--node_id=node-a", advertise, "--stray_copy_grace=-1s"},
      {etcd, "--node_id=node-a", advertise, "--stray_copy_grace=720h1s"},
      {etcd, "--node_id=node-a", advertise, "--stray_copy_grace=inf"},
      {"--handover_timeout=1s"},  // no --etcd
      {etcd, "--node_id=node-a", advertise, "--handover_timeout=-1s"},
      {etcd, "--node_id=node-a", advertise, "--handover_timeout=1h1ms"},
  };
  // Addresses that are no place a client can reach.
  for (const char* address :
       {"[::]:5", "[0::0]:5", "[::ffff:0.0.0.0]:5", "0:5", "0000.0.0.0:5", "h:5,i:6", "::1:5",
        "[::1:5", "\"q\":1", "0.0.0.0.0:5", "1.2.3.256:5", "unix:rel.sock", "unix:@abstract",
        "a..b:5", "-a.b:5", "127.0.0.1:5\r", "127.0.0.1:5\n", "h: 5", "grpc://h:5"}) {
    bad.push_back({etcd, "--node_id=node-a", std::string("--advertise=") + address});
  }
  bad.push_back({etcd, "--node_id=node-a", "--advertise=" + std::string(300, 'h') + ":5"});
  int i = 0;
  for (const std::vector<std::string>& flags : bad) {
    const std::string name = absl::StrCat("bad", i++);
    DaemonProcess& node = Node(name, flags);
    EXPECT_EQ(ExitCode(node), 2) << name << ": " << ReadLog(name);
    EXPECT_FALSE(fs::exists(dir_ + "/" + name + ".db")) << name << " touched its database";
  }
  auto nodes = client_->GetPrefix("/ccbeta/");
  ASSERT_TRUE(nodes.ok());
  EXPECT_TRUE(nodes->kvs.empty()) << "a refused node registered";
}

// --replica_timeout at its bounds is taken (just past them is refused, above).
// (And the other durations of a cluster, at theirs.)
TEST_F(NodeTest, AReplicaTimeoutAtItsBoundsIsTaken) {
  DaemonProcess& a = ServingNode(
      "a", "node-a", {"--replica_timeout=100ms", "--stray_copy_grace=1s", "--handover_timeout=0"});
  DaemonProcess& b = ServingNode(
      "b", "node-b", {"--replica_timeout=1h", "--stray_copy_grace=720h", "--handover_timeout=1h"});
  EXPECT_TRUE(NodeKey("node-a").has_value()) << ReadLog("a");
  EXPECT_TRUE(NodeKey("node-b").has_value()) << ReadLog("b");
  EXPECT_EQ(a.Stop(), 0) << ReadLog("a");
  EXPECT_EQ(b.Stop(), 0) << ReadLog("b");
}

TEST_F(NodeTest, ANodeWhoseKeyIsDeletedOrTakenByHandSaysSoAndRegistersWhenItCan) {
  DaemonProcess& a = ServingNode("a", "node-a");
  const std::optional<EtcdClient::KeyValue> first = NodeKey("node-a");
  ASSERT_TRUE(first.has_value());
  // Deleted (an operator cleaning up): written again under the same lease.
  ASSERT_TRUE(client_->Delete("/ccbeta/nodes/node-a").ok());
  std::optional<EtcdClient::KeyValue> back = WaitKey("node-a", absl::Seconds(10));
  ASSERT_TRUE(back.has_value()) << ReadLog("a");
  EXPECT_EQ(back->lease, first->lease);
  EXPECT_EQ(back->value, first->value);
  // (Said just after the key is written: the CI once read the log between.)
  bool rewritten = false;
  for (int i = 0; i < 100 && !rewritten; ++i) {
    rewritten = ReadLog("a").find("was deleted from etcd: written again") != std::string::npos;
    if (!rewritten) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_TRUE(rewritten) << ReadLog("a");
  // Overwritten by hand under no lease: the node says it is not registered,
  // and a second node with the id is refused, told the key never lapses.
  ASSERT_TRUE(client_->Put("/ccbeta/nodes/node-a", R"({"advertise":"unix:/elsewhere"})").ok());
  bool said = false;
  for (int i = 0; i < 200 && !said; ++i) {
    said = ReadLog("a").find("held by a key under no lease") != std::string::npos;
    if (!said) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_TRUE(said) << ReadLog("a");
  DaemonProcess& b = Node("b", ClusterFlags("node-a", "unix:" + Socket("b")));
  EXPECT_EQ(ExitCode(b), 2);
  EXPECT_NE(ReadLog("b").find("under no lease"), std::string::npos) << ReadLog("b");
  // Freed: the first node registers again, under a lease of its own.
  ASSERT_TRUE(client_->Delete("/ccbeta/nodes/node-a").ok());
  std::optional<EtcdClient::KeyValue> again = WaitKey("node-a", absl::Seconds(10));
  ASSERT_TRUE(again.has_value()) << ReadLog("a");
  EXPECT_NE(again->lease, 0);
  EXPECT_EQ(again->value, first->value);
  EXPECT_EQ(a.Stop(), 0);
  EXPECT_FALSE(NodeKey("node-a").has_value());
}

TEST_F(NodeTest, AfterALongEtcdOutageTheNodeIsRegisteredSoonAfterEtcdIsBack) {
  DaemonProcess& a = ServingNode("a", "node-a");
  ASSERT_TRUE(NodeKey("node-a").has_value());
  etcd_->process().Kill();
  // gRPC's own reconnect backoff would have grown to about 10 s by now.
  std::this_thread::sleep_for(std::chrono::seconds(15));
  ASSERT_TRUE(etcd_->Start()) << etcd_->log();
  // etcd restores the old lease for about a TTL; a node that reaches it
  // again within its renewal period keeps it, and the key never goes. One
  // left in gRPC's reconnect backoff let it lapse: the key was gone for
  // 5 to 30 s (the outsider's runs).
  absl::Duration longest_gap, gap;
  absl::Time last = absl::Now();
  for (const absl::Time end = absl::Now() + absl::Seconds(8); absl::Now() < end;) {
    const bool there = NodeKey("node-a").has_value();
    const absl::Time now = absl::Now();
    gap = there ? absl::ZeroDuration() : gap + (now - last);
    longest_gap = std::max(longest_gap, gap);
    last = now;
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_LT(longest_gap, absl::Milliseconds(1500)) << ReadLog("a");
  EXPECT_TRUE(NodeKey("node-a").has_value()) << ReadLog("a");
  EXPECT_EQ(a.Stop(), 0);
}

TEST_F(NodeTest, TwoSignalsAtOnceStillStopInOrderAndLeaveTheCluster) {
  DaemonProcess& a = ServingNode("a", "node-a");
  ASSERT_TRUE(NodeKey("node-a").has_value());
  // As `timeout` or a terminal's Ctrl-C send them: to the process and to
  // its group, a moment apart.
  a.Signal(SIGTERM);
  a.Signal(SIGTERM);
  EXPECT_EQ(ExitCode(a), 0) << ReadLog("a");
  EXPECT_FALSE(NodeKey("node-a").has_value()) << ReadLog("a");
  EXPECT_NE(ReadLog("a").find("stopped cleanly"), std::string::npos) << ReadLog("a");
}

}  // namespace
}  // namespace ccbeta::cluster
