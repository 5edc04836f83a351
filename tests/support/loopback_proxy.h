// A loopback network for tests: a TCP proxy to a unix socket that can be
// slowed or made a black hole.

#ifndef CCBETA_TESTS_SUPPORT_LOOPBACK_PROXY_H_
#define CCBETA_TESTS_SUPPORT_LOOPBACK_PROXY_H_

#include <arpa/inet.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"

namespace ccbeta::testing {

// A TCP listener on 127.0.0.1 that forwards each connection to a unix
// socket: a network between a client and a server, for the tests of what
// one does to the other. It holds back what the server sends first by
// `delay` (the handshake of a slow link), and `Freeze` makes it a black hole
// (a peer whose machine vanished: nothing passes either way, no socket
// closes). One thread polls every socket; the destructor ends it.
class LoopbackProxy {
 public:
  explicit LoopbackProxy(std::string upstream_path,
                         std::chrono::milliseconds delay = std::chrono::milliseconds(0))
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
  ~LoopbackProxy() {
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
  // From now on nothing is forwarded and nothing closed.
  void Freeze() { frozen_ = true; }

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
      const bool frozen = frozen_.load();
      if (frozen) fds.resize(1);  // the connections are neither read nor closed
      poll(fds.data(), fds.size(), 10);
      const size_t polled = frozen ? 0 : pairs_.size();  // those with entries in fds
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
  std::atomic<bool> frozen_{false};
  std::atomic<int> accepted_{0};
  std::thread thread_;
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_LOOPBACK_PROXY_H_
