// A real etcd member for tests (Debian's etcd-server, /usr/bin/etcd), in a
// folder of its own: its data there, its client and peer listeners on unix
// sockets there (etcd's unix://NAME listens on NAME in its working folder,
// so it is started through `env -C`), no TCP port to race for.
//
//   EtcdProcess etcd(dir);
//   ASSERT_TRUE(etcd.Start()) << etcd.log();
//   options.endpoints = {etcd.endpoint()};

#ifndef CCBETA_TESTS_SUPPORT_ETCD_PROCESS_H_
#define CCBETA_TESTS_SUPPORT_ETCD_PROCESS_H_

#include <chrono>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>

#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "base/child_process.h"
#include "server/cluster/etcd_client.h"

namespace ccbeta::testing {

inline constexpr char kEtcdBinary[] = "/usr/bin/etcd";

class EtcdProcess {
 public:
  // `dir` must exist; the member's data goes in dir/NAME.etcd.
  explicit EtcdProcess(std::string dir, std::string name = "m0")
      : dir_(std::move(dir)),
        name_(std::move(name)),
        process_("/usr/bin/env", {"-C",
                                  dir_,
                                  kEtcdBinary,
                                  "--name",
                                  name_,
                                  "--data-dir",
                                  name_ + ".etcd",
                                  "--listen-client-urls",
                                  "unix://" + name_ + "-client:0",
                                  "--advertise-client-urls",
                                  "unix://" + name_ + "-client:0",
                                  "--listen-peer-urls",
                                  "unix://" + name_ + "-peer:0",
                                  "--initial-advertise-peer-urls",
                                  "unix://" + name_ + "-peer:0",
                                  "--initial-cluster",
                                  name_ + "=unix://" + name_ + "-peer:0",
                                  "--logger",
                                  "zap",
                                  "--log-outputs",
                                  "stderr"}) {
    process_.set_output(log_path());
  }

  // Starts it (or starts it again, on the same data) and waits, at most
  // `timeout`, until it answers a read; false if it does not (see log()).
  bool Start(absl::Duration timeout = absl::Seconds(30)) {
    // A member killed leaves its sockets behind, and etcd does not bind
    // over them.
    for (const char* socket : {"-client:0", "-peer:0"}) {
      std::filesystem::remove(dir_ + "/" + name_ + socket);
    }
    if (!process_.Start()) return false;
    cluster::EtcdClient::Options options;
    options.endpoints = {endpoint()};
    options.timeout = absl::Seconds(1);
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
  const std::string dir_, name_;
  ChildProcess process_;
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_ETCD_PROCESS_H_
