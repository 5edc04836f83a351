#include "server/web/http_server.h"

#include <arpa/inet.h>
#include <microhttpd.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <algorithm>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace ccbeta::web {
namespace {

// A bound, listening socket for `a` (never SO_REUSEPORT: a taken port is an
// error, not a second server sharing it), or the reason it cannot be had.
absl::StatusOr<int> Listen(const ListenAddress& a) {
  sockaddr_storage storage = {};
  socklen_t length = 0;
  int family = AF_INET;
  if (absl::StartsWith(a.host, "[")) {
    family = AF_INET6;
    auto* in6 = reinterpret_cast<sockaddr_in6*>(&storage);
    in6->sin6_family = AF_INET6;
    in6->sin6_port = htons(static_cast<uint16_t>(a.port));
    const std::string bare = a.host.substr(1, a.host.size() - 2);
    if (inet_pton(AF_INET6, bare.c_str(), &in6->sin6_addr) != 1) {
      return absl::InvalidArgumentError(absl::StrCat(a.host, " is not an IPv6 address"));
    }
    length = sizeof *in6;
  } else {
    auto* in = reinterpret_cast<sockaddr_in*>(&storage);
    in->sin_family = AF_INET;
    in->sin_port = htons(static_cast<uint16_t>(a.port));
    if (inet_pton(AF_INET, a.host.c_str(), &in->sin_addr) != 1) {
      return absl::InvalidArgumentError(absl::StrCat(a.host, " is not an IPv4 address"));
    }
    length = sizeof *in;
  }
  const int fd = socket(family, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return absl::UnavailableError(absl::StrCat("socket: ", std::strerror(errno)));
  const int one = 1;
  setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);  // restart past TIME_WAIT
  if (family == AF_INET6) {
    // IPv6 only, but for a v4-mapped address (::ffff:127.0.0.1), which
    // cannot be bound otherwise.
    const auto* in6 = reinterpret_cast<const sockaddr_in6*>(&storage);
    const int v6only = IN6_IS_ADDR_V4MAPPED(&in6->sin6_addr) ? 0 : 1;
    setsockopt(fd, IPPROTO_IPV6, IPV6_V6ONLY, &v6only, sizeof v6only);
  }
  if (bind(fd, reinterpret_cast<sockaddr*>(&storage), length) != 0 || listen(fd, 128) != 0) {
    const int error = errno;
    close(fd);
    return absl::UnavailableError(
        absl::StrCat("cannot listen on ", a.ToString(), ": ", std::strerror(error)));
  }
  return fd;
}

int BoundPort(int fd) {
  sockaddr_storage storage = {};
  socklen_t length = sizeof storage;
  if (getsockname(fd, reinterpret_cast<sockaddr*>(&storage), &length) != 0) return 0;
  if (storage.ss_family == AF_INET6) {
    return ntohs(reinterpret_cast<sockaddr_in6*>(&storage)->sin6_port);
  }
  return ntohs(reinterpret_cast<sockaddr_in*>(&storage)->sin_port);
}

// libmicrohttpd decodes nothing (see IdentityUnescape): the path is
// decoded here. False for a bad escape or a NUL, which no path of ours
// holds and C strings would cut short.
bool PercentDecode(absl::string_view in, std::string* out) {
  out->clear();
  for (size_t i = 0; i < in.size(); ++i) {
    if (in[i] != '%') {
      out->push_back(in[i]);
      continue;
    }
    if (i + 2 >= in.size()) return false;
    const char hi = in[i + 1], lo = in[i + 2];
    if (!absl::ascii_isxdigit(hi) || !absl::ascii_isxdigit(lo)) return false;
    auto nibble = [](char c) {
      return absl::ascii_isdigit(c) ? c - '0' : absl::ascii_tolower(c) - 'a' + 10;
    };
    const char byte = static_cast<char>(nibble(hi) << 4 | nibble(lo));
    if (byte == '\0') return false;
    out->push_back(byte);
    i += 2;
  }
  return true;
}

// Keeps escapes as they came, so that the path is decoded once, here, and
// the query handed on raw.
size_t IdentityUnescape(void*, struct MHD_Connection*, char* s) { return std::strlen(s); }

struct Headers {
  std::string host, origin, authorization;
  int hosts = 0, origins = 0;
  bool malformed = false;  // a name with white space, a Host with a control
  std::string query;
};

MHD_Result CollectHeader(void* cls, MHD_ValueKind, const char* key, const char* value) {
  auto* h = static_cast<Headers*>(cls);
  const char* v = value != nullptr ? value : "";
  // "Host : x" (a name with a space) must not slip past the Host check.
  for (const char* c = key; *c != '\0'; ++c) {
    if (*c == ' ' || *c == '\t') h->malformed = true;
  }
  if (absl::EqualsIgnoreCase(key, "Host")) {
    for (const char* c = v; *c != '\0'; ++c) {
      if (static_cast<unsigned char>(*c) <= ' ' || *c == 0x7f) h->malformed = true;
    }
    ++h->hosts;
    h->host = v;
  } else if (absl::EqualsIgnoreCase(key, "Origin")) {
    ++h->origins;
    h->origin = v;
  } else if (absl::EqualsIgnoreCase(key, "Authorization")) {
    h->authorization = v;
  }
  return MHD_YES;
}

MHD_Result CollectArgument(void* cls, MHD_ValueKind, const char* key, const char* value) {
  auto* h = static_cast<Headers*>(cls);
  if (!h->query.empty()) h->query += '&';
  h->query += key;
  if (value != nullptr) absl::StrAppend(&h->query, "=", value);
  return MHD_YES;
}

// One request's state between the access handler's calls.
struct Pending {
  size_t body = 0;
};

}  // namespace

struct HttpServer::Access {
  static Tracked* TrackedOf(MHD_Connection* connection) {
    const MHD_ConnectionInfo* info =
        MHD_get_connection_info(connection, MHD_CONNECTION_INFO_SOCKET_CONTEXT);
    return info != nullptr ? static_cast<Tracked*>(info->socket_context) : nullptr;
  }

  static void Connection(void* cls, MHD_Connection* connection, void** socket_context,
                         MHD_ConnectionNotificationCode code) {
    auto* server = static_cast<HttpServer*>(cls);
    absl::MutexLock lock(&server->mu_);
    if (code == MHD_CONNECTION_NOTIFY_STARTED) {
      const MHD_ConnectionInfo* info =
          MHD_get_connection_info(connection, MHD_CONNECTION_INFO_CONNECTION_FD);
      if (info == nullptr) return;
      auto* t = new Tracked{info->connect_fd,
                            absl::Now() + absl::Seconds(server->options_.header_timeout_seconds)};
      server->tracked_.insert(t);
      *socket_context = t;
    } else if (auto* t = static_cast<Tracked*>(*socket_context)) {
      // Before libmicrohttpd closes the socket: the sweeper never touches
      // a number that another connection may reuse.
      server->tracked_.erase(t);
      delete t;
      *socket_context = nullptr;
    }
  }

  static MHD_Result Handle(void* cls, MHD_Connection* connection, const char* url,
                           const char* method, const char* version, const char*,
                           size_t* upload_data_size, void** req_cls) {
    auto* server = static_cast<HttpServer*>(cls);
    if (*req_cls == nullptr) {  // headers in: wait for the body, if any
      *req_cls = new Pending();
      if (Tracked* t = TrackedOf(connection)) {
        absl::MutexLock lock(&server->mu_);
        t->in_request = true;
      }
      // An announced body over the cap is refused before it is read (the
      // only moment libmicrohttpd sends an early answer).
      const char* length =
          MHD_lookup_connection_value(connection, MHD_HEADER_KIND, "Content-Length");
      uint64_t announced = 0;
      if (length != nullptr && absl::SimpleAtoi(length, &announced) &&
          announced > server->options_.max_request_bytes) {
        return Send(connection, {413, "application/json", R"({"error":"request too large"})"});
      }
      return MHD_YES;
    }
    auto* pending = static_cast<Pending*>(*req_cls);
    if (*upload_data_size != 0) {  // read-only: a body is counted and dropped
      pending->body += *upload_data_size;
      *upload_data_size = 0;
      // A chunked body past the cap: the connection is closed.
      return pending->body <= server->options_.max_request_bytes ? MHD_YES : MHD_NO;
    }
    HttpResponse response;
    try {
      response = Answer(*server, connection, url, method, version);
    } catch (...) {  // no exception may reach libmicrohttpd's threads
      response = {500, "application/json", R"({"error":"internal error"})"};
    }
    return Send(connection, response);
  }

  static HttpResponse Answer(const HttpServer& server, MHD_Connection* connection,
                             const char* url, const char* method, const char* version) {
    Headers headers;
    MHD_get_connection_values(connection, MHD_HEADER_KIND, &CollectHeader, &headers);
    MHD_get_connection_values(connection, MHD_GET_ARGUMENT_KIND, &CollectArgument, &headers);
    if (headers.hosts > 1 || headers.origins > 1) {
      return {400, "application/json", R"({"error":"more than one Host or Origin header"})"};
    }
    if (headers.malformed) {
      return {400, "application/json", R"({"error":"a malformed header"})"};
    }
    // HTTP/1.1 requires Host (RFC 9112); only HTTP/1.0 may leave it out.
    if (headers.hosts == 0 && version != nullptr &&
        std::strcmp(version, MHD_HTTP_VERSION_1_0) != 0) {
      return {400, "application/json", R"({"error":"an HTTP/1.1 request needs a Host header"})"};
    }
    HttpRequest request;
    if (!PercentDecode(url != nullptr ? url : "", &request.path)) {
      return {400, "application/json", R"({"error":"a bad escape or a NUL in the path"})"};
    }
    request.method = method != nullptr ? method : "";
    request.query = std::move(headers.query);
    request.host = std::move(headers.host);
    request.origin = std::move(headers.origin);
    request.authorization = std::move(headers.authorization);
    return server.handler_(request);
  }

  static MHD_Result Send(MHD_Connection* connection, const HttpResponse& r) {
    MHD_Response* response = MHD_create_response_from_buffer(
        r.body.size(), const_cast<char*>(r.body.data()), MHD_RESPMEM_MUST_COPY);
    if (response == nullptr) return MHD_NO;
    MHD_add_response_header(response, "Content-Type", r.content_type.c_str());
    MHD_add_response_header(response, "Cache-Control", "no-store");
    MHD_add_response_header(response, "X-Content-Type-Options", "nosniff");
    MHD_add_response_header(response, "Content-Security-Policy",
                            "default-src 'self'; img-src 'self' data:");
    MHD_add_response_header(response, "X-Frame-Options", "DENY");
    const MHD_Result queued =
        MHD_queue_response(connection, static_cast<unsigned>(r.status), response);
    MHD_destroy_response(response);
    return queued;
  }

  static void Completed(void* cls, MHD_Connection* connection, void** req_cls,
                        MHD_RequestTerminationCode) {
    delete static_cast<Pending*>(*req_cls);
    *req_cls = nullptr;
    auto* server = static_cast<HttpServer*>(cls);
    if (Tracked* t = TrackedOf(connection)) {  // the next request's headers
      absl::MutexLock lock(&server->mu_);
      t->in_request = false;
      t->deadline = absl::Now() + absl::Seconds(server->options_.header_timeout_seconds);
    }
  }
};

absl::StatusOr<std::unique_ptr<HttpServer>> HttpServer::Start(
    absl::Span<const ListenAddress> addresses, Handler handler, const Options& options) {
  std::unique_ptr<HttpServer> s(new HttpServer(std::move(handler), options));
  for (const ListenAddress& a : addresses) {
    absl::StatusOr<int> fd = Listen(a);
    if (!fd.ok()) return fd.status();  // the daemons started so far stop with `s`
    const int port = BoundPort(*fd);
    MHD_Daemon* daemon = MHD_start_daemon(
        MHD_USE_EPOLL_INTERNAL_THREAD | MHD_USE_ITC, 0, nullptr, nullptr, &Access::Handle, s.get(),
        MHD_OPTION_LISTEN_SOCKET, static_cast<MHD_socket>(*fd),
        MHD_OPTION_THREAD_POOL_SIZE, static_cast<unsigned>(std::max(1, options.threads)),
        MHD_OPTION_CONNECTION_LIMIT, options.connection_limit,
        MHD_OPTION_PER_IP_CONNECTION_LIMIT, options.per_ip_limit,
        MHD_OPTION_CONNECTION_TIMEOUT, options.idle_timeout_seconds,
        // Headers must fit in half of a connection's buffer.
        MHD_OPTION_CONNECTION_MEMORY_LIMIT, std::max<size_t>(4096, 2 * options.max_request_bytes),
        MHD_OPTION_UNESCAPE_CALLBACK, &IdentityUnescape, nullptr,
        MHD_OPTION_NOTIFY_COMPLETED, &Access::Completed, s.get(),
        MHD_OPTION_NOTIFY_CONNECTION, &Access::Connection, s.get(),
        MHD_OPTION_END);
    if (daemon == nullptr) {
      close(*fd);
      return absl::UnavailableError(absl::StrCat("cannot serve HTTP on ", a.ToString()));
    }
    s->daemons_.push_back(daemon);
    s->ports_.push_back(port);
  }
  s->sweeper_ = std::thread([raw = s.get()] { raw->Sweep(); });
  return s;
}

void HttpServer::Sweep() {
  while (!stop_.WaitForNotificationWithTimeout(absl::Milliseconds(250))) {
    const absl::Time now = absl::Now();
    absl::MutexLock lock(&mu_);
    for (Tracked* t : tracked_) {
      if (!t->in_request && now > t->deadline) {
        ::shutdown(t->fd, SHUT_RDWR);
        t->deadline = absl::InfiniteFuture();  // once
      }
    }
  }
}

HttpServer::~HttpServer() {
  stop_.Notify();
  if (sweeper_.joinable()) sweeper_.join();
  for (MHD_Daemon* d : daemons_) {
    // Quiesced first, the listening socket is ours to close, after the stop.
    const MHD_socket fd = MHD_quiesce_daemon(d);
    MHD_stop_daemon(d);
    if (fd != MHD_INVALID_SOCKET) close(fd);
  }
}

}  // namespace ccbeta::web
