// A datagram socket standing in for systemd's NOTIFY_SOCKET in tests.

#ifndef CCBETA_TESTS_SUPPORT_NOTIFY_SOCKET_H_
#define CCBETA_TESTS_SUPPORT_NOTIFY_SOCKET_H_

#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>

#include "absl/time/clock.h"

namespace ccbeta::testing {

class NotifySocket {
 public:
  explicit NotifySocket(const std::filesystem::path& path) : path_(path) {
    fd_ = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    sockaddr_un addr = {};
    addr.sun_family = AF_UNIX;
    std::snprintf(addr.sun_path, sizeof addr.sun_path, "%s", path.c_str());
    bound_ = bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
    timeval tv{0, 200000};
    setsockopt(fd_, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  }
  ~NotifySocket() {
    close(fd_);
    std::filesystem::remove(path_);
  }
  bool bound() const { return bound_; }
  // Every message received within `timeout`, joined by '|'; or, given
  // `until`, those up to the `times`-th that contains it (waited for, at
  // most `timeout`).
  std::string Collect(absl::Duration timeout, const std::string& until = "", int times = 1) {
    std::string all;
    const absl::Time end = absl::Now() + timeout;
    char buffer[512];
    while (absl::Now() < end) {
      const ssize_t n = recv(fd_, buffer, sizeof buffer, 0);
      if (n > 0) all += std::string(buffer, static_cast<size_t>(n)) + "|";
      if (!until.empty() && Count(all, until) >= times) break;
    }
    return all;
  }
  // How often `what` occurs in `text`.
  static int Count(const std::string& text, const std::string& what) {
    int n = 0;
    for (size_t at = 0; (at = text.find(what, at)) != std::string::npos; at += what.size()) ++n;
    return n;
  }

 private:
  std::filesystem::path path_;
  int fd_ = -1;
  bool bound_ = false;
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_NOTIFY_SOCKET_H_
