// The web view's HTTP server (civetweb, Debian's libcivetweb): the JSON API
// of web_api.h under /api/. Read-only; loopback unless told otherwise.
//
//   absl::StatusOr<std::unique_ptr<WebServer>> web =
//       WebServer::Start("127.0.0.1:0", &api, {});
//   (*web)->port();  // the port chosen

#ifndef CCBETA_SERVER_WEB_WEB_SERVER_H_
#define CCBETA_SERVER_WEB_WEB_SERVER_H_

#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/web/web_api.h"

class CivetServer;

namespace ccbeta::web {

class WebServer {
 public:
  struct Options {
    // Host names (beside IP literals and localhost) that requests may name
    // in `Host` and `Origin`; "*" allows any (http_listen.h).
    std::vector<std::string> allowed_hosts;
    // Workers: each serves one connection at a time; a slow client holds
    // one for at most `request_timeout_ms`.
    int threads = 16;
    int request_timeout_ms = 10000;
  };

  // Serves `api` on `listen` (a list for `ParseListenList`, port 0 for
  // any). InvalidArgument for a malformed list; Unavailable when it cannot
  // listen there. `api` must outlive the server.
  static absl::StatusOr<std::unique_ptr<WebServer>> Start(const std::string& listen,
                                                          const WebApi* api,
                                                          const Options& options);
  ~WebServer();  // stops serving; waits for requests in progress

  int port() const { return port_; }

 private:
  class Handler;
  WebServer() = default;
  std::unique_ptr<Handler> handler_;
  std::unique_ptr<CivetServer> server_;
  int port_ = 0;
};

}  // namespace ccbeta::web

#endif  // CCBETA_SERVER_WEB_WEB_SERVER_H_
