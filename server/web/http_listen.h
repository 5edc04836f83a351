// What ccbetad's two HTTP servers (the web view, `--http_listen`, and the
// Prometheus metrics, `--metrics_listen`, both `HttpServer`) share: how a
// listen flag is read, which addresses count as loopback, and the
// `Host`/`Origin` policy against DNS rebinding.
//
//   absl::StatusOr<std::vector<ListenAddress>> a = ParseListenList("8080,[::1]:8081");
//   // {127.0.0.1:8080, [::1]:8081}: a bare port means 127.0.0.1, never every
//   // interface.
//
// Plain functions; thread-safe.

#ifndef CCBETA_SERVER_WEB_HTTP_LISTEN_H_
#define CCBETA_SERVER_WEB_HTTP_LISTEN_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"

namespace ccbeta::web {

struct ListenAddress {
  std::string host;  // "127.0.0.1", "0.0.0.0", "[::1]", "localhost", ...
  int port = 0;      // 0: any free port
  bool loopback() const;
  std::string ToString() const;  // "host:port"
};

// A comma-separated list of `host:port` or bare `port` (meaning 127.0.0.1).
// InvalidArgument for an empty item, a port that is not a number in
// [0, 65535], or suffixes such as civetweb's ("8080s", "8080r"): this flag
// binds plain HTTP only.
absl::StatusOr<std::vector<ListenAddress>> ParseListenList(absl::string_view list);

// Whether a request's `Host` header (empty: absent) names this server in a
// way DNS rebinding cannot forge: an IP literal, `localhost`, or one of
// `allowed_hosts` (case-insensitive; "*" allows any). A rebinding page
// reaches the server under its own domain name, and so is refused.
bool HostAllowed(absl::string_view host_header, absl::Span<const std::string> allowed_hosts);

// Whether an `Origin` header (empty: absent, as for requests that are not
// cross-site fetches) names an allowed host by the same rule; "null" is
// refused.
bool OriginAllowed(absl::string_view origin, absl::Span<const std::string> allowed_hosts);

}  // namespace ccbeta::web

#endif  // CCBETA_SERVER_WEB_HTTP_LISTEN_H_
