#include "server/web/web_server.h"

#include <CivetServer.h>

#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "server/web/assets.h"

namespace ccbeta::web {

class WebServer::Handler : public CivetHandler {
 public:
  explicit Handler(const WebApi* api) : api_(api) {}

  bool handleGet(CivetServer*, mg_connection* conn) override { return Serve(conn); }
  bool handlePost(CivetServer*, mg_connection* conn) override { return Serve(conn); }
  bool handlePut(CivetServer*, mg_connection* conn) override { return Serve(conn); }
  bool handleDelete(CivetServer*, mg_connection* conn) override { return Serve(conn); }

 private:
  bool Serve(mg_connection* conn) {
    const mg_request_info* info = mg_get_request_info(conn);
    Request request;
    request.method = info->request_method != nullptr ? info->request_method : "";
    request.path = info->local_uri != nullptr ? info->local_uri : "";
    request.query = info->query_string != nullptr ? info->query_string : "";
    if (const char* auth = mg_get_header(conn, "Authorization")) request.authorization = auth;
    Response response;
    if (WebApi::Handles(request.path)) {
      response = api_->Handle(request);
    } else if (const Asset* asset = FindAsset(request.path);
               asset != nullptr && request.method == "GET") {
      // The page holds no data: it is served without a token, and asks for
      // one when the API answers 401.
      response = {200, asset->content_type,
                  std::string(reinterpret_cast<const char*>(asset->data), asset->size)};
    } else {
      response = {404, "application/json", R"({"error":"not found"})"};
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

  const WebApi* api_;
};

absl::StatusOr<std::unique_ptr<WebServer>> WebServer::Start(const std::string& listen,
                                                            const WebApi* api) {
  const std::string ports =
      listen.find(':') == std::string::npos ? absl::StrCat("127.0.0.1:", listen) : listen;
  std::unique_ptr<WebServer> s(new WebServer());
  const std::vector<std::string> options = {"listening_ports",   ports, "num_threads", "4",
                                            "enable_keep_alive", "yes"};
  try {
    s->server_ = std::make_unique<CivetServer>(options);
  } catch (const CivetException& e) {
    return absl::UnavailableError(
        absl::StrCat("cannot serve the web view on ", listen, ": ", e.what()));
  }
  s->handler_ = std::make_unique<Handler>(api);
  s->server_->addHandler("/", s->handler_.get());
  const std::vector<int> bound = s->server_->getListeningPorts();
  s->port_ = bound.empty() ? 0 : bound[0];
  return s;
}

WebServer::~WebServer() {
  if (server_ != nullptr) server_->close();
}

}  // namespace ccbeta::web
