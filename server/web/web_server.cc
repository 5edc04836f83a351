#include "server/web/web_server.h"

#include <vector>

#include "absl/strings/str_cat.h"
#include "server/web/assets.h"
#include "server/web/http_listen.h"

namespace ccbeta::web {
namespace {

HttpResponse Answer(const WebApi& api, absl::Span<const std::string> allowed_hosts,
                    const HttpRequest& http) {
  if (!HostAllowed(http.host, allowed_hosts) || !OriginAllowed(http.origin, allowed_hosts)) {
    // A page of another site, or one reached through a name rebound to this
    // address: neither may read the tables (docs/SECURITY.md).
    return {403, "application/json",
            R"json({"error":"this Host or Origin is not allowed (ccbetad --http_allowed_hosts)"})json"};
  }
  Request request;
  request.method = http.method;
  request.path = http.path;
  request.query = http.query;
  request.authorization = http.authorization;
  if (WebApi::Handles(request.path)) return api.Handle(request);
  if (const Asset* asset = FindAsset(request.path); asset != nullptr && request.method == "GET") {
    // The page holds no data: it is served without a token, and asks for one
    // when the API answers 401.
    return {200, asset->content_type,
            std::string(reinterpret_cast<const char*>(asset->data), asset->size)};
  }
  return {404, "application/json", R"({"error":"not found"})"};
}

}  // namespace

absl::StatusOr<std::unique_ptr<WebServer>> WebServer::Start(const std::string& listen,
                                                            const WebApi* api,
                                                            const Options& options) {
  absl::StatusOr<std::vector<ListenAddress>> addresses = ParseListenList(listen);
  if (!addresses.ok()) return addresses.status();
  absl::StatusOr<std::unique_ptr<HttpServer>> server = HttpServer::Start(
      *addresses,
      [api, allowed = options.allowed_hosts](const HttpRequest& r) {
        return Answer(*api, allowed, r);
      },
      options.http);
  if (!server.ok()) {
    return absl::UnavailableError(
        absl::StrCat("cannot serve the web view on ", listen, ": ", server.status().message()));
  }
  return std::unique_ptr<WebServer>(new WebServer(*std::move(server)));
}

WebServer::~WebServer() = default;

}  // namespace ccbeta::web
