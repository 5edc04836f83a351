#include "server/web/web_server.h"

#include <CivetServer.h>

#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/web/assets.h"
#include "server/web/http_listen.h"

namespace ccbeta::web {

class WebServer::Handler : public CivetHandler {
 public:
  Handler(const WebApi* api, std::vector<std::string> allowed_hosts)
      : api_(api), allowed_hosts_(std::move(allowed_hosts)) {}

  bool handleGet(CivetServer*, mg_connection* conn) override { return Serve(conn); }
  bool handlePost(CivetServer*, mg_connection* conn) override { return Serve(conn); }
  bool handlePut(CivetServer*, mg_connection* conn) override { return Serve(conn); }
  bool handleDelete(CivetServer*, mg_connection* conn) override { return Serve(conn); }

 private:
  bool Serve(mg_connection* conn) {
    Response response;
    try {
      response = Answer(conn);
    } catch (...) {  // civetweb's threads must never see an exception
      response = {500, "application/json", R"({"error":"internal error"})"};
    }
    mg_printf(conn,
              "HTTP/1.1 %d %s\r\nContent-Type: %s\r\nContent-Length: %zu\r\n"
              "Cache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\n"
              "Content-Security-Policy: default-src 'self'; img-src 'self' data:\r\n"
              "X-Frame-Options: DENY\r\n\r\n",
              response.status, mg_get_response_code_text(conn, response.status),
              response.content_type.c_str(), response.body.size());
    mg_write(conn, response.body.data(), response.body.size());
    return true;
  }

  Response Answer(mg_connection* conn) const {
    const mg_request_info* info = mg_get_request_info(conn);
    const char* host = mg_get_header(conn, "Host");
    const char* origin = mg_get_header(conn, "Origin");
    if (!HostAllowed(host != nullptr ? host : "", allowed_hosts_) ||
        !OriginAllowed(origin != nullptr ? origin : "", allowed_hosts_)) {
      // A page of another site, or one reached through a name rebound to
      // this address: neither may read the tables (docs/SECURITY.md).
      return {403, "application/json",
              R"json({"error":"this Host or Origin is not allowed (ccbetad --http_allowed_hosts)"})json"};
    }
    Request request;
    request.method = info->request_method != nullptr ? info->request_method : "";
    request.path = info->local_uri != nullptr ? info->local_uri : "";
    request.query = info->query_string != nullptr ? info->query_string : "";
    if (const char* auth = mg_get_header(conn, "Authorization")) request.authorization = auth;
    if (WebApi::Handles(request.path)) return api_->Handle(request);
    if (const Asset* asset = FindAsset(request.path);
        asset != nullptr && request.method == "GET") {
      // The page holds no data: it is served without a token, and asks for
      // one when the API answers 401.
      return {200, asset->content_type,
              std::string(reinterpret_cast<const char*>(asset->data), asset->size)};
    }
    return {404, "application/json", R"({"error":"not found"})"};
  }

  const WebApi* api_;
  const std::vector<std::string> allowed_hosts_;
};

absl::StatusOr<std::unique_ptr<WebServer>> WebServer::Start(const std::string& listen,
                                                            const WebApi* api,
                                                            const Options& options) {
  absl::StatusOr<std::vector<ListenAddress>> addresses = ParseListenList(listen);
  if (!addresses.ok()) return addresses.status();
  std::unique_ptr<WebServer> s(new WebServer());
  s->handler_ = std::make_unique<Handler>(api, options.allowed_hosts);
  try {
    s->server_ = std::make_unique<CivetServer>(
        CivetOptions(*addresses, options.threads, options.request_timeout_ms));
  } catch (const CivetException& e) {
    return absl::UnavailableError(
        absl::StrCat("cannot serve the web view on ", listen, ": ", e.what()));
  }
  s->server_->addHandler("/", s->handler_.get());
  const std::vector<int> bound = s->server_->getListeningPorts();
  s->port_ = bound.empty() ? 0 : bound[0];
  return s;
}

WebServer::~WebServer() {
  if (server_ != nullptr) server_->close();
}

}  // namespace ccbeta::web
