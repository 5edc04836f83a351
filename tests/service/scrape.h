// Scraping Prometheus metrics over real HTTP in tests.

#ifndef CCBETA_TESTS_SERVICE_SCRAPE_H_
#define CCBETA_TESTS_SERVICE_SCRAPE_H_

#include <arpa/inet.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <regex>
#include <string>

namespace ccbeta::testing {

// GET /metrics from 127.0.0.1:port; the body, or "" on failure.
inline std::string Scrape(int port) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in addr = {};
  addr.sin_family = AF_INET;
  addr.sin_port = htons(static_cast<uint16_t>(port));
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  timeval tv{5, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  if (connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) {
    close(fd);
    return "";
  }
  const std::string request = "GET /metrics HTTP/1.0\r\nHost: localhost\r\n\r\n";
  if (write(fd, request.data(), request.size()) != static_cast<ssize_t>(request.size())) {
    close(fd);
    return "";
  }
  std::string response;
  char buffer[4096];
  for (ssize_t n; (n = read(fd, buffer, sizeof buffer)) > 0;) response.append(buffer, n);
  close(fd);
  const size_t body = response.find("\r\n\r\n");
  return response.rfind("HTTP/1.", 0) == 0 && response.find(" 200 ") < 16 && body != std::string::npos
             ? response.substr(body + 4)
             : "";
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

#endif  // CCBETA_TESTS_SERVICE_SCRAPE_H_
