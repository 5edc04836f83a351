// HTTP GETs in tests (Prometheus metrics, the web view's API), over real
// sockets on loopback.

#ifndef CCBETA_TESTS_SUPPORT_SCRAPE_H_
#define CCBETA_TESTS_SUPPORT_SCRAPE_H_

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cstdlib>
#include <regex>
#include <string>

namespace ccbeta::testing {

// One HTTP/1.0 response: its status (0 when the request failed) and body.
struct HttpResponse {
  int status = 0;
  std::string body;
};

// A TCP connection to 127.0.0.1:port with a 5 s receive timeout, made from
// the loopback address `from` (all of 127/8 is this machine: another peer
// address, for per-address limits); -1 when refused.
inline int ConnectLoopback(int port, const char* from = "127.0.0.1") {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in source = {};
  source.sin_family = AF_INET;
  inet_pton(AF_INET, from, &source.sin_addr);
  sockaddr_in addr = {};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  timeval tv{5, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  if (bind(fd, reinterpret_cast<sockaddr*>(&source), sizeof source) != 0 ||
      connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    close(fd);
    return -1;
  }
  return fd;
}

// Sends `request` as it is (any bytes) and reads the response to the end.
inline HttpResponse HttpRaw(int port, const std::string& request,
                            const char* from = "127.0.0.1") {
  HttpResponse out;
  const int fd = ConnectLoopback(port, from);
  if (fd < 0) return out;
  if (write(fd, request.data(), request.size()) != static_cast<ssize_t>(request.size())) {
    close(fd);
    return out;
  }
  std::string response;
  char buffer[4096];
  for (ssize_t n; (n = read(fd, buffer, sizeof buffer)) > 0;) response.append(buffer, n);
  close(fd);
  const size_t body = response.find("\r\n\r\n");
  if (response.rfind("HTTP/1.", 0) != 0 || body == std::string::npos || response.size() < 12) {
    return out;
  }
  out.status = std::atoi(response.c_str() + 9);
  out.body = response.substr(body + 4);
  return out;
}

// GET `path` from 127.0.0.1:port, with `headers` ("Name: value\r\n" lines).
inline HttpResponse HttpGet(int port, const std::string& path, const std::string& headers = "",
                            const char* from = "127.0.0.1") {
  return HttpRaw(port, "GET " + path + " HTTP/1.0\r\nHost: localhost\r\n" + headers + "\r\n",
                 from);
}

// GET /metrics from 127.0.0.1:port; the body, or "" on failure.
inline std::string Scrape(int port) {
  HttpResponse r = HttpGet(port, "/metrics");
  return r.status == 200 ? r.body : "";
}

// The value of one series ("name{label=\"v\"}"), or -1 if absent.
inline double Value(const std::string& text, const std::string& series) {
  std::smatch m;
  const std::regex line("(^|\n)" + std::regex_replace(series, std::regex(R"([{}\[\]().+*?^$|\\])"),
                                                      R"(\$&)") +
                        " ([-0-9.e+]+)");
  return std::regex_search(text, m, line) ? std::stod(m[2]) : -1;
}

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_SCRAPE_H_
