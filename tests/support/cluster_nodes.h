// Real ccbetad nodes of one cluster for tests, beside a real etcd member
// (EtcdTest): each node on a unix socket in the test's folder, its database
// and log there too, named after it. Tests only; CCBETAD_PATH is the
// ccbetad binary (the test's CMake target sets it).
//
//   class MyTest : public testing::ClusterNodesTest {};
//   TEST_F(MyTest, ...) { DaemonProcess& a = ServingNode("a", "node-a"); }

#ifndef CCBETA_TESTS_SUPPORT_CLUSTER_NODES_H_
#define CCBETA_TESTS_SUPPORT_CLUSTER_NODES_H_

#include <chrono>
#include <fstream>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/str_join.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "gtest/gtest.h"
#include "server/cluster/etcd_client.h"
#include "tests/support/daemon_process.h"
#include "tests/support/etcd_process.h"

namespace ccbeta::testing {

class ClusterNodesTest : public EtcdTest {
 protected:
  // Every node still running stops cleanly (under ASan: with no report).
  void TearDown() override {
    for (size_t i = 0; i < nodes_.size(); ++i) {
      if (!nodes_[i]->Exited()) {
        EXPECT_EQ(nodes_[i]->Stop(), 0) << names_[i] << ":\n" << ReadLog(names_[i]);
      }
    }
    nodes_.clear();
    EtcdTest::TearDown();
  }

  std::string Socket(const std::string& name) const { return dir_ + "/" + name + ".sock"; }
  std::string Address(const std::string& name) const { return "unix:" + Socket(name); }
  std::string Log(const std::string& name) const { return dir_ + "/" + name + ".log"; }
  std::string ReadLog(const std::string& name) const {
    std::ifstream in(Log(name));
    std::stringstream text;
    text << in.rdbuf();
    return text.str();
  }

  // A ccbetad named `name` (its socket, database and log after it) with the
  // cluster flags `extra`.
  DaemonProcess& Node(const std::string& name, std::vector<std::string> extra) {
    std::vector<std::string> args = {"--listen=" + Address(name),
                                     "--db=" + dir_ + "/" + name + ".db"};
    args.insert(args.end(), extra.begin(), extra.end());
    nodes_.push_back(std::make_unique<DaemonProcess>(CCBETAD_PATH, std::move(args)));
    names_.push_back(name);
    nodes_.back()->set_output(Log(name));
    EXPECT_TRUE(nodes_.back()->Start());
    return *nodes_.back();
  }
  std::vector<std::string> ClusterFlags(const std::string& id, const std::string& advertise) {
    return {"--etcd=" + absl::StrJoin(EtcdEndpoints(), ","), "--node_id=" + id,
            "--advertise=" + advertise, "--node_lease=2s"};
  }
  // Starts a node (with `extra` flags besides the cluster's) and waits
  // until it serves and has registered (it registers once it serves).
  DaemonProcess& ServingNode(const std::string& name, const std::string& id,
                             std::vector<std::string> extra = {}) {
    std::vector<std::string> flags = ClusterFlags(id, Address(name));
    flags.insert(flags.end(), extra.begin(), extra.end());
    DaemonProcess& node = Node(name, std::move(flags));
    EXPECT_TRUE(node.WaitServing(Address(name), absl::Seconds(30), client_options_))
        << ReadLog(name);
    for (int i = 0; i < 300 && ReadLog(name).find("registered in etcd as") == std::string::npos;
         ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return node;
  }

  std::optional<cluster::EtcdClient::KeyValue> NodeKey(const std::string& id) {
    auto kv = client_->Get("/ccbeta/nodes/" + id);
    EXPECT_TRUE(kv.ok()) << kv.status();
    return kv.ok() ? *kv : std::nullopt;
  }
  // Waits, at most `limit`, until the node's key is there.
  std::optional<cluster::EtcdClient::KeyValue> WaitKey(const std::string& id,
                                                       absl::Duration limit) {
    std::optional<cluster::EtcdClient::KeyValue> kv;
    for (const absl::Time end = absl::Now() + limit; absl::Now() < end && !kv.has_value();) {
      kv = NodeKey(id);
      if (!kv.has_value()) std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return kv;
  }
  // Waits, at most `limit`, until the node's key is gone; how long it took,
  // or nullopt.
  std::optional<absl::Duration> WaitGone(const std::string& id, absl::Duration limit) {
    const absl::Time start = absl::Now();
    while (absl::Now() - start < limit) {
      if (!NodeKey(id).has_value()) return absl::Now() - start;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return std::nullopt;
  }
  // The exit code of `node` once it ends, at most 30 s.
  static int ExitCode(DaemonProcess& node) {
    for (int i = 0; i < 600 && !node.Exited(); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return node.Exited() ? node.last_exit_code() : -1;
  }

  // How the fixture's own clients reach the nodes (TLS, a token).
  Client::Options client_options_;
  std::vector<std::unique_ptr<DaemonProcess>> nodes_;
  std::vector<std::string> names_;  // of nodes_, alike
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_CLUSTER_NODES_H_
