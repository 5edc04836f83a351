// The client library against a real ccbetad process: what it sends, how it
// maps the server's statuses, its deadlines, and its connection attempts
// over a slow link (a loopback proxy that holds the server's first bytes
// back). The update stream's behaviour is in tests/service.

#include "client/client.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "tests/support/daemon_process.h"
#include "tests/support/table_spec.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

// A TCP listener on 127.0.0.1 that forwards each connection to a unix
// socket, and holds back what the server sends first by `delay`: the
// handshake of a slow link. One thread polls every socket; Stop (or the
// destructor) ends it.
class DelayingProxy {
 public:
  DelayingProxy(std::string upstream_path, std::chrono::milliseconds delay)
      : upstream_path_(std::move(upstream_path)), delay_(delay) {
    listener_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t length = sizeof(address);
    if (bind(listener_, reinterpret_cast<sockaddr*>(&address), length) != 0 ||
        listen(listener_, 16) != 0 ||
        getsockname(listener_, reinterpret_cast<sockaddr*>(&address), &length) != 0) {
      ADD_FAILURE() << "proxy: cannot listen on loopback";
      return;
    }
    port_ = ntohs(address.sin_port);
    thread_ = std::thread([this] { Run(); });
  }
  ~DelayingProxy() {
    stop_ = true;
    if (thread_.joinable()) thread_.join();
    for (const Pair& p : pairs_) {
      close(p.client);
      close(p.server);
    }
    close(listener_);
  }
  std::string target() const { return absl::StrCat("127.0.0.1:", port_); }
  int connections() const { return accepted_.load(); }

 private:
  struct Pair {
    int client, server;
    std::chrono::steady_clock::time_point release;  // server bytes wait until then
    bool open = true;
  };

  int ConnectUpstream() const {
    const int fd = socket(AF_UNIX, SOCK_STREAM, 0);
    sockaddr_un address{};
    address.sun_family = AF_UNIX;
    upstream_path_.copy(address.sun_path, sizeof(address.sun_path) - 1);
    if (connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address)) != 0) {
      close(fd);
      return -1;
    }
    return fd;
  }

  // Copies what `from` has to `to`; false when `from` closed or failed.
  static bool Forward(int from, int to) {
    char buffer[65536];
    const ssize_t n = read(from, buffer, sizeof(buffer));
    if (n <= 0) return false;
    for (ssize_t sent = 0; sent < n;) {
      const ssize_t w = write(to, buffer + sent, n - sent);
      if (w <= 0) return false;
      sent += w;
    }
    return true;
  }

  void Run() {
    while (!stop_) {
      std::vector<pollfd> fds = {{listener_, POLLIN, 0}};
      const auto now = std::chrono::steady_clock::now();
      for (const Pair& p : pairs_) {
        if (!p.open) continue;
        fds.push_back({p.client, POLLIN, 0});
        // The server's side is read only once its bytes may go.
        fds.push_back({p.server, static_cast<short>(now >= p.release ? POLLIN : 0), 0});
      }
      poll(fds.data(), fds.size(), 10);
      const size_t polled = pairs_.size();  // those with entries in fds
      if (fds[0].revents & POLLIN) {
        const int client = accept(listener_, nullptr, nullptr);
        const int server = client >= 0 ? ConnectUpstream() : -1;
        if (server < 0) {
          if (client >= 0) close(client);
        } else {
          pairs_.push_back({client, server, std::chrono::steady_clock::now() + delay_});
          ++accepted_;
        }
      }
      size_t i = 1;
      for (size_t n = 0; n < polled; ++n) {
        Pair& p = pairs_[n];
        if (!p.open) continue;
        const short from_client = fds[i++].revents, from_server = fds[i++].revents;
        if ((from_client & (POLLIN | POLLHUP | POLLERR)) && !Forward(p.client, p.server)) {
          p.open = false;
        }
        if (p.open && (from_server & (POLLIN | POLLHUP | POLLERR)) &&
            !Forward(p.server, p.client)) {
          p.open = false;
        }
        if (!p.open) {
          shutdown(p.client, SHUT_RDWR);
          shutdown(p.server, SHUT_RDWR);
        }
      }
    }
  }

  const std::string upstream_path_;
  const std::chrono::milliseconds delay_;
  int listener_ = -1;
  int port_ = 0;
  std::vector<Pair> pairs_;  // the proxy thread's only
  std::atomic<bool> stop_{false};
  std::atomic<int> accepted_{0};
  std::thread thread_;
};

class ClientTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) / ("client_test_" + std::to_string(getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    socket_ = (dir_ / "sock").string();
    target_ = "unix:" + socket_;
    daemon_ = std::make_unique<testing::DaemonProcess>(
        CCBETAD_PATH,
        std::vector<std::string>{"--listen=" + target_, "--db=" + (dir_ / "db").string()});
    daemon_->set_output((dir_ / "ccbetad.log").string());
    ASSERT_TRUE(daemon_->Start());
    ASSERT_TRUE(daemon_->WaitServing(target_, absl::Seconds(60)));
  }
  void TearDown() override {
    if (daemon_ != nullptr) {
      EXPECT_EQ(daemon_->Stop(), 0);
    }
    fs::remove_all(dir_);
  }

  static v1::Table Spec(const std::string& name, uint32_t entries) {
    return testing::Spec(name, {entries});
  }

  fs::path dir_;
  std::string socket_, target_;
  std::unique_ptr<testing::DaemonProcess> daemon_;
};

TEST_F(ClientTest, PassesRequestsAndResponsesThrough) {
  auto client = Client::Connect(target_);
  v1::Table spec = Spec("q", 8);
  spec.set_description("eight");
  absl::StatusOr<v1::Table> created = client->CreateTable(spec);
  ASSERT_TRUE(created.ok()) << created.status();
  EXPECT_EQ(created->name(), "q");
  EXPECT_EQ(created->entries(), 8u);
  EXPECT_EQ(created->description(), "eight");

  absl::StatusOr<v1::Table> got = client->GetTable("q");
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(got->entries(), 8u);
  absl::StatusOr<std::vector<v1::Table>> listed = client->ListTables();
  ASSERT_TRUE(listed.ok()) << listed.status();
  ASSERT_EQ(listed->size(), 1u);
  EXPECT_EQ((*listed)[0].name(), "q");

  absl::StatusOr<std::vector<v1::Entry>> e = client->Lookup("q", std::vector<uint64_t>{4, 7, 4});
  ASSERT_TRUE(e.ok()) << e.status();
  ASSERT_EQ(e->size(), 3u);
  EXPECT_EQ((*e)[0].key(), 4u);
  EXPECT_EQ((*e)[1].key(), 7u);
  EXPECT_EQ((*e)[2].key(), 4u);

  ASSERT_TRUE(client->DeleteTable("q").ok());
  EXPECT_TRUE(client->ListTables()->empty());
  absl::StatusOr<std::string> health = client->Health();
  ASSERT_TRUE(health.ok()) << health.status();
  EXPECT_EQ(*health, "SERVING");
}

TEST_F(ClientTest, MapsTheServersCodesToTheSameAbslCodes) {
  auto client = Client::Connect(target_);
  ASSERT_TRUE(client->CreateTable(Spec("q", 8)).ok());
  const absl::Status missing = client->GetTable("missing").status();
  EXPECT_EQ(missing.code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(absl::StrContains(missing.message(), "missing")) << missing;
  // The same spec again is answered with the table; another is refused.
  EXPECT_TRUE(client->CreateTable(Spec("q", 8)).ok());
  EXPECT_EQ(client->CreateTable(Spec("q", 9)).status().code(), absl::StatusCode::kAlreadyExists);
  EXPECT_EQ(client->CreateTable(Spec("", 8)).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client->Lookup("q", std::vector<uint64_t>{8}).status().code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(client->DeleteTable("missing").code(), absl::StatusCode::kNotFound);
  // No server at all.
  auto nobody = Client::Connect("unix:" + (dir_ / "nobody").string());
  EXPECT_EQ(nobody->ListTables().status().code(), absl::StatusCode::kUnavailable);
}

TEST_F(ClientTest, EveryCallCarriesTheDeadlineOfItsOptions) {
  // Through a link that takes 300 ms to answer: a call given 50 ms ends
  // DEADLINE_EXCEEDED, one given the default 30 s is answered.
  DelayingProxy proxy(socket_, std::chrono::milliseconds(300));
  Client::Options hurried;
  hurried.timeout = absl::Milliseconds(50);
  EXPECT_EQ(Client::Connect(proxy.target(), hurried)->ListTables().status().code(),
            absl::StatusCode::kDeadlineExceeded);
  EXPECT_TRUE(Client::Connect(proxy.target())->ListTables().ok());
}

TEST_F(ClientTest, AConnectionWhoseHandshakeIsSlowIsWaitedFor) {
  // gRPC gives one connection attempt GRPC_ARG_MIN_RECONNECT_BACKOFF_MS;
  // it once got the 100 ms minimum backoff, and a handshake slower than
  // that failed UNAVAILABLE at once (seen in CI under ASan). The proxy
  // holds the server's first SETTINGS frame back 500 ms.
  DelayingProxy proxy(socket_, std::chrono::milliseconds(500));
  const absl::StatusOr<std::vector<v1::Table>> slow = Client::Connect(proxy.target())->ListTables();
  EXPECT_TRUE(slow.ok()) << slow.status();
  EXPECT_EQ(proxy.connections(), 1);  // one attempt, waited for

  // The same link with a 100 ms connection attempt: the failure it was.
  Client::Options impatient;
  impatient.connect_timeout = absl::Milliseconds(100);
  const absl::Status failed = Client::Connect(proxy.target(), impatient)->ListTables().status();
  EXPECT_EQ(failed.code(), absl::StatusCode::kUnavailable) << failed;
}

TEST(UpdateStreamTest, RejectsOptionsThatCannotWork) {
  // Refused before anything is sent: no server is needed behind the stub.
  auto stub = v1::Estimators::NewStub(
      grpc::CreateChannel("unix:/nonexistent/ccbeta.sock", grpc::InsecureChannelCredentials()));
  UpdateStream::Options options;
  EXPECT_EQ(
      UpdateStream::Open(stub.get(), options, [](const UpdateStream::Result&) {}).status().code(),
      absl::StatusCode::kInvalidArgument);  // no producer_id
  options.producer_id = "p";
  options.max_batch_updates = 0;
  EXPECT_EQ(
      UpdateStream::Open(stub.get(), options, [](const UpdateStream::Result&) {}).status().code(),
      absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ccbeta
