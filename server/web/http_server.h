// `HttpServer`: the small read-only HTTP/1.1 server under ccbetad's web view
// (`--http_listen`) and its Prometheus metrics (`--metrics_listen`), on GNU
// libmicrohttpd (Debian's libmicrohttpd12).
//
// Event-driven (epoll): a slow or idle client costs a socket and at most
// `max_request_bytes` of buffer, never a thread, so half-sent requests do
// not stop other clients however many there are. Bounded: at most
// `connection_limit` connections, `per_ip_limit` of them from one address
// (more are closed at once), each closed after `idle_timeout_seconds`
// without a byte, or when a request's headers have not all arrived
// `header_timeout_seconds` after the connection opened or its last answer
// went (a request fed a byte at a time cannot keep it); headers over the
// buffer get 431, bodies announced over `max_request_bytes` 413. (civetweb, before, gave each connection a
// worker thread: 16 half-sent requests stopped the web view.)
//
//   absl::StatusOr<std::unique_ptr<HttpServer>> s = HttpServer::Start(
//       addresses, [](const HttpRequest& r) { return HttpResponse{200, "text/plain", "hi"}; },
//       {});
//   (*s)->port();  // the first address's port (the one chosen for port 0)
//
// The handler runs on the server's threads, several at once; an exception
// it throws is answered 500. Thread-safe.

#ifndef CCBETA_SERVER_WEB_HTTP_SERVER_H_
#define CCBETA_SERVER_WEB_HTTP_SERVER_H_

#include <cstddef>
#include <functional>
#include <memory>
#include <string>
#include <thread>
#include <unordered_set>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "absl/types/span.h"
#include "server/web/http_listen.h"

struct MHD_Daemon;

namespace ccbeta::web {

struct HttpRequest {
  std::string method;         // "GET", ...
  std::string path;           // percent-decoded, e.g. "/api/tables/q"
  std::string query;          // raw, e.g. "from=0&count=64" (without "?")
  std::string host;           // the Host header, empty if absent
  std::string origin;         // the Origin header, empty if absent
  std::string authorization;  // the Authorization header, empty if absent
};

struct HttpResponse {
  int status = 200;
  std::string content_type = "application/json";
  std::string body;
};

class HttpServer {
 public:
  using Handler = std::function<HttpResponse(const HttpRequest&)>;

  struct Options {
    int threads = 2;  // each serves any number of connections
    unsigned connection_limit = 1024;
    unsigned per_ip_limit = 64;
    unsigned idle_timeout_seconds = 10;
    unsigned header_timeout_seconds = 10;
    size_t max_request_bytes = 16 << 10;  // headers (about) and body each
  };

  // Serves `handler` on every address. Unavailable when one cannot be
  // bound (in use, not allowed), naming it.
  static absl::StatusOr<std::unique_ptr<HttpServer>> Start(absl::Span<const ListenAddress> addresses,
                                                           Handler handler,
                                                           const Options& options);
  ~HttpServer();  // stops serving; waits for requests in progress

  HttpServer(const HttpServer&) = delete;
  HttpServer& operator=(const HttpServer&) = delete;

  int port() const { return ports_.empty() ? 0 : ports_.front(); }
  const std::vector<int>& ports() const { return ports_; }

 private:
  HttpServer(Handler handler, const Options& options)
      : handler_(std::move(handler)), options_(options) {}
  struct Access;  // libmicrohttpd's callbacks

  // One open connection, for the header deadline.
  struct Tracked {
    int fd;
    absl::Time deadline;      // its request's headers must be in by then
    bool in_request = false;  // headers in, answer not sent: no deadline
  };
  // The sweeper thread: shuts down connections past their deadline
  // (libmicrohttpd then closes them as it would a dropped one).
  void Sweep() ABSL_LOCKS_EXCLUDED(mu_);

  const Handler handler_;
  const Options options_;
  std::vector<MHD_Daemon*> daemons_;
  std::vector<int> ports_;
  absl::Mutex mu_;
  std::unordered_set<Tracked*> tracked_ ABSL_GUARDED_BY(mu_);
  absl::Notification stop_;
  std::thread sweeper_;
};

}  // namespace ccbeta::web

#endif  // CCBETA_SERVER_WEB_HTTP_SERVER_H_
