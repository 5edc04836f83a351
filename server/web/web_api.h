// The web view's read-only JSON API over the estimator registry, as plain
// request-in, response-out functions: `WebServer` (web_server.h) puts them
// on HTTP, and tests can call them directly.
//
//   GET /api/tables                     every table the token may see
//   GET /api/tables/NAME                its configuration and a summary
//   GET /api/tables/NAME/entries?from=K&count=N
//                                       entries K..K+N-1, column by column
//   GET /api/tables/NAME/changes?since=V
//                                       entries changed since version V
//
// In a cluster (issue 21) each table, in the list and alone, also says
// where it is served: "placement" {primary_node, primary_address,
// replica_nodes, epoch, served_here, replica_here}, or null for a copy
// placed nowhere. A copy neither served nor a replica's is stale: kept
// from before the table moved away, not updated.
// A node shows what it holds: on a replica, its copy of the table, which
// may lag the primary's.
//
// Every body is JSON. Errors are {"error": "..."} with 400 (a bad
// parameter), 401 (no or an unknown token, when tokens are configured), 403
// (a table outside the token's prefix), 404 (no such table or path) or 405
// (not GET). A read token is enough for all of it.

#ifndef CCBETA_SERVER_WEB_WEB_API_H_
#define CCBETA_SERVER_WEB_WEB_API_H_

#include <cstdint>
#include <functional>
#include <map>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/string_view.h"
#include "core/registry.h"
#include "nlohmann/json.hpp"
#include "server/access/access.h"
#include "server/web/http_server.h"

namespace ccbeta::web {

struct Request {
  std::string method = "GET";
  std::string path;           // percent-decoded, e.g. "/api/tables/q"
  std::string query;          // raw, e.g. "from=0&count=64"
  std::string authorization;  // the Authorization header, empty if absent
};

using Response = HttpResponse;  // status, content type, body

// Where a table is served, in a cluster (docs/CLUSTER.md).
struct TablePlace {
  std::string primary_node;     // the one node that serves it
  std::string primary_address;  // its --advertise; empty while it is not live
  std::vector<std::string> replica_nodes;
  uint64_t epoch = 0;
  bool served_here = false;   // this node is its primary
  bool replica_here = false;  // this node is one of its replicas (else its copy is stale)
};
// Every placed table's place, by name; asked once per request.
using Locator = std::function<std::map<std::string, TablePlace>()>;

class WebApi {
 public:
  // At most this many entries per `entries` request, and per `changes`
  // answer (a larger change set says so and the page reloads the table).
  static constexpr uint64_t kMaxEntries = 1 << 18;

  // `registry` and `access` must outlive the API. A `locator` (cluster
  // mode) adds each table's placement.
  WebApi(const EstimatorRegistry* registry, const access::AccessPolicy* access,
         Locator locator = nullptr)
      : registry_(registry), access_(access), locator_(std::move(locator)) {}

  // True for the paths this API answers (those under /api/).
  static bool Handles(absl::string_view path);

  // Never throws: any failure is an error response.
  Response Handle(const Request& request) const;

 private:
  Response Route(const Request& request) const;
  Response Tables(const access::Grant& grant) const;
  Response Table(const access::Grant& grant, const std::string& name) const;
  Response Entries(const access::Grant& grant, const std::string& name,
                   const std::string& query) const;
  Response Changes(const access::Grant& grant, const std::string& name,
                   const std::string& query) const;

  // The table's JSON, with its placement from `places` when there is a
  // locator.
  nlohmann::ordered_json Describe(const TableInfo& info,
                                  const std::map<std::string, TablePlace>& places) const;
  std::map<std::string, TablePlace> Places() const;

  const EstimatorRegistry* registry_;
  const access::AccessPolicy* access_;
  const Locator locator_;
};

}  // namespace ccbeta::web

#endif  // CCBETA_SERVER_WEB_WEB_API_H_
