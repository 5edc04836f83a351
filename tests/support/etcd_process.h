// A real etcd member for tests (Debian's etcd-server, /usr/bin/etcd), in a
// folder of its own: its data there, its client and peer listeners on unix
// sockets there (etcd's unix://NAME listens on NAME in its working folder,
// so it is started through `env -C`), no TCP port to race for.
//
//   EtcdProcess etcd(dir);
//   ASSERT_TRUE(etcd.Start()) << etcd.log();
//   options.endpoints = {etcd.endpoint()};
//
// Or derive a test from EtcdTest (below): a member and a client of it.

#ifndef CCBETA_TESTS_SUPPORT_ETCD_PROCESS_H_
#define CCBETA_TESTS_SUPPORT_ETCD_PROCESS_H_

#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "base/child_process.h"
#include "gtest/gtest.h"
#include "server/cluster/etcd_client.h"

namespace ccbeta::testing {

inline constexpr char kEtcdBinary[] = "/usr/bin/etcd";

class EtcdProcess {
 public:
  // `dir` must exist; the member's data goes in dir/NAME.etcd. Alone, or a
  // member of `initial_cluster` (etcd's --initial-cluster, NAME=unix://NAME-peer:0
  // for each member). With `tls` (etcd's --cert-file, --key-file and the
  // like), its client listener serves TLS (unixs://), and `credentials`
  // reach it.
  explicit EtcdProcess(std::string dir, std::string name = "m0", std::string initial_cluster = "",
                       std::vector<std::string> tls = {},
                       std::shared_ptr<grpc::ChannelCredentials> credentials = nullptr)
      : dir_(std::move(dir)),
        name_(std::move(name)),
        credentials_(std::move(credentials)),
        process_("/usr/bin/env", Args(dir_, name_, initial_cluster, std::move(tls))) {
    process_.set_output(log_path());
  }

  // Starts it (or starts it again, on the same data) and waits, at most
  // `timeout`, until it answers a read; false if it does not (see log()).
  bool Start(absl::Duration timeout = absl::Seconds(30)) { return Launch() && WaitReady(timeout); }
  // Starts the process only (the members of a cluster answer once enough
  // of them run).
  bool Launch() {
    // A member killed leaves its sockets behind, and etcd does not bind
    // over them.
    for (const char* socket : {"-client:0", "-peer:0"}) {
      std::filesystem::remove(dir_ + "/" + name_ + socket);
    }
    return process_.Start();
  }
  // Waits, at most `timeout`, until it answers a read.
  bool WaitReady(absl::Duration timeout = absl::Seconds(30)) {
    cluster::EtcdClient::Options options;
    options.endpoints = {endpoint()};
    options.timeout = absl::Seconds(1);
    options.credentials = credentials_;
    for (const absl::Time end = absl::Now() + timeout; absl::Now() < end;) {
      if (process_.Exited()) return false;
      // A client of its own each time: a channel that failed to connect
      // waits out a backoff (1 s, then longer) before it tries again.
      auto client = cluster::EtcdClient::Connect(options);
      if (!client.ok()) return false;
      if ((*client)->Get("/probe").ok()) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return false;
  }

  std::string endpoint() const { return "unix:" + dir_ + "/" + name_ + "-client:0"; }
  std::string log_path() const { return dir_ + "/" + name_ + ".log"; }
  std::string log() const {
    std::ifstream in(log_path());
    std::stringstream text;
    text << in.rdbuf();
    return text.str();
  }
  ChildProcess& process() { return process_; }

 private:
  static std::vector<std::string> Args(const std::string& dir, const std::string& name,
                                       const std::string& initial_cluster,
                                       std::vector<std::string> tls) {
    const std::string client = (tls.empty() ? "unix://" : "unixs://") + name + "-client:0";
    const std::string peer = "unix://" + name + "-peer:0";
    std::vector<std::string> args = {"-C",
                                     dir,
                                     kEtcdBinary,
                                     "--name",
                                     name,
                                     "--data-dir",
                                     name + ".etcd",
                                     "--listen-client-urls",
                                     client,
                                     "--advertise-client-urls",
                                     client,
                                     "--listen-peer-urls",
                                     peer,
                                     "--initial-advertise-peer-urls",
                                     peer,
                                     "--initial-cluster",
                                     initial_cluster.empty() ? name + "=" + peer : initial_cluster,
                                     "--logger",
                                     "zap",
                                     "--log-outputs",
                                     "stderr"};
    args.insert(args.end(), tls.begin(), tls.end());
    return args;
  }

  const std::string dir_, name_;
  const std::shared_ptr<grpc::ChannelCredentials> credentials_;
  ChildProcess process_;
};

// A test with an etcd member of its own, in a fresh folder (dir_), and a
// client of it (client_).
class EtcdTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_EQ(access(kEtcdBinary, X_OK), 0)
        << kEtcdBinary << " is missing: deploy/install-deps.sh installs etcd-server";
    char dir[] = "/tmp/ccbeta-etcd-test-XXXXXX";
    ASSERT_NE(mkdtemp(dir), nullptr);
    dir_ = dir;
    const int n = EtcdMembers();
    std::string initial;
    for (int i = 0; i < n && n > 1; ++i) {
      initial +=
          (i > 0 ? ",m" : "m") + std::to_string(i) + "=unix://m" + std::to_string(i) + "-peer:0";
    }
    etcd_ = std::make_unique<EtcdProcess>(dir_, "m0", initial);
    for (int i = 1; i < n; ++i) {
      more_etcd_.push_back(std::make_unique<EtcdProcess>(dir_, "m" + std::to_string(i), initial));
    }
    ASSERT_TRUE(etcd_->Launch());
    for (auto& m : more_etcd_) ASSERT_TRUE(m->Launch());
    ASSERT_TRUE(etcd_->WaitReady()) << etcd_->log();
    for (auto& m : more_etcd_) ASSERT_TRUE(m->WaitReady()) << m->log();
    client_ = Connect(EtcdEndpoints());
    ASSERT_NE(client_, nullptr);
  }
  void TearDown() override {
    more_etcd_.clear();
    etcd_.reset();
    std::filesystem::remove_all(dir_);
  }
  // How many etcd members the test runs (one cluster): 1 unless overridden.
  virtual int EtcdMembers() const { return 1; }
  // Every member's client endpoint.
  std::vector<std::string> EtcdEndpoints() const {
    std::vector<std::string> out = {etcd_->endpoint()};
    for (const auto& m : more_etcd_) out.push_back(m->endpoint());
    return out;
  }

  static std::unique_ptr<cluster::EtcdClient> Connect(std::vector<std::string> endpoints,
                                                      absl::Duration timeout = absl::Seconds(5)) {
    cluster::EtcdClient::Options options;
    options.endpoints = std::move(endpoints);
    options.timeout = timeout;
    auto client = cluster::EtcdClient::Connect(options);
    EXPECT_TRUE(client.ok()) << client.status();
    return client.ok() ? std::move(*client) : nullptr;
  }

  std::string dir_;
  std::unique_ptr<EtcdProcess> etcd_;                    // m0
  std::vector<std::unique_ptr<EtcdProcess>> more_etcd_;  // m1... (EtcdMembers)
  std::unique_ptr<cluster::EtcdClient> client_;
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_ETCD_PROCESS_H_
