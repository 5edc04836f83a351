// The web view's HTTP server (`HttpServer`, libmicrohttpd): the JSON API of
// web_api.h under /api/ and the page's assets. Read-only; loopback unless
// told otherwise; `Host` and `Origin` checked against DNS rebinding.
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
#include "server/web/http_server.h"
#include "server/web/web_api.h"

namespace ccbeta::web {

class WebServer {
 public:
  struct Options {
    // Host names (beside IP literals and localhost) that requests may name
    // in `Host` and `Origin`; "*" allows any (http_listen.h).
    std::vector<std::string> allowed_hosts;
    // Threads, connection caps and timeouts (http_server.h).
    HttpServer::Options http;
  };

  // Serves `api` on `listen` (a list for `ParseListenList`, port 0 for
  // any). InvalidArgument for a malformed list; Unavailable when it cannot
  // listen there. `api` must outlive the server.
  static absl::StatusOr<std::unique_ptr<WebServer>> Start(const std::string& listen,
                                                          const WebApi* api,
                                                          const Options& options);
  ~WebServer();  // stops serving; waits for requests in progress

  int port() const { return server_->port(); }

 private:
  explicit WebServer(std::unique_ptr<HttpServer> server) : server_(std::move(server)) {}
  std::unique_ptr<HttpServer> server_;
};

}  // namespace ccbeta::web

#endif  // CCBETA_SERVER_WEB_WEB_SERVER_H_
