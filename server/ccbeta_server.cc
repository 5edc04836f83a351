#include "server/ccbeta_server.h"

#include <grpcpp/ext/channelz_service_plugin.h>
#include <grpcpp/ext/proto_server_reflection_plugin.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/server_builder.h>
#include <openssl/bio.h>
#include <openssl/pem.h>
#include <openssl/x509.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <fstream>
#include <map>
#include <optional>
#include <set>
#include <sstream>

#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "base/status_macros.h"
#include "server/service/raw_call.h"
#include "server/tls_files.h"
#include "server/web/http_listen.h"

namespace ccbeta {
namespace {

// Configuration errors are InvalidArgument: ccbetad exits 1 for them, 2
// only for a refused database.
absl::Status ConfigError(absl::string_view flag, absl::string_view why) {
  return absl::InvalidArgumentError(absl::StrCat(flag, ": ", why));
}

absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> ListeningCredentials(
    const ServerOptions& options) {
  if (options.tls_cert.empty() != options.tls_key.empty()) {
    return ConfigError("--tls_cert, --tls_key", "give both or neither");
  }
  if (options.tls_cert.empty()) {
    if (!options.tls_client_ca.empty()) {
      return ConfigError("--tls_client_ca", "needs --tls_cert and --tls_key");
    }
    return grpc::InsecureServerCredentials();
  }
  grpc::SslServerCredentialsOptions ssl;
  grpc::SslServerCredentialsOptions::PemKeyCertPair pair;
  CCBETA_ASSIGN_OR_RETURN(pair.cert_chain, ReadPem("--tls_cert", options.tls_cert));
  CCBETA_ASSIGN_OR_RETURN(pair.private_key, ReadPem("--tls_key", options.tls_key));
  CCBETA_RETURN_IF_ERROR(CheckCertificatePem("--tls_cert", pair.cert_chain));
  CCBETA_RETURN_IF_ERROR(CheckKeyPem("--tls_key", pair.private_key, "--tls_cert", pair.cert_chain));
  ssl.pem_key_cert_pairs.push_back(std::move(pair));
  if (!options.tls_client_ca.empty()) {
    CCBETA_ASSIGN_OR_RETURN(ssl.pem_root_certs, ReadPem("--tls_client_ca", options.tls_client_ca));
    CCBETA_RETURN_IF_ERROR(CheckCertificatePem("--tls_client_ca", ssl.pem_root_certs));
    ssl.client_certificate_request = GRPC_SSL_REQUEST_AND_REQUIRE_CLIENT_CERTIFICATE_AND_VERIFY;
  }
  return grpc::SslServerCredentials(ssl);
}

// Whether a gRPC --listen address is one loopback address, by the web
// ports' rule (a host name other than localhost is not).
bool IsLoopback(const std::string& listen) {
  absl::StatusOr<std::vector<web::ListenAddress>> a = web::ParseListenList(listen);
  return a.ok() && a->size() == 1 && a->front().loopback();
}

// Unavailable when a server answers on the unix socket `path`; OK when
// nothing is there, or only a stale socket file a dead server left.
absl::Status CheckUnixSocketFree(const std::string& path) {
  sockaddr_un addr = {};
  addr.sun_family = AF_UNIX;
  if (path.empty() || path.size() >= sizeof addr.sun_path) {
    return ConfigError("--listen", absl::StrCat("a unix socket path needs 1 to ",
                                                sizeof addr.sun_path - 1, " bytes"));
  }
  std::memcpy(addr.sun_path, path.data(), path.size());
  const int fd = ::socket(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0);
  if (fd < 0) return absl::OkStatus();
  const bool live = ::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0;
  ::close(fd);
  if (live) {
    return absl::UnavailableError(
        absl::StrCat("cannot listen on unix:", path, ": another server is serving there"));
  }
  return absl::OkStatus();
}

// The host the other nodes dial at `advertise` (host:port, [v6]:port, or
// unix:PATH, whose TLS name is "localhost").
std::string AdvertisedHost(const std::string& advertise) {
  if (absl::StartsWith(advertise, "unix:")) return "localhost";
  const std::string host = advertise.substr(0, advertise.rfind(':'));
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']') {
    return host.substr(1, host.size() - 2);
  }
  return host;
}

}  // namespace

absl::StatusOr<PeerDialing> LoadPeerDialing(const ServerOptions& options,
                                            const std::string& advertise) {
  PeerDialing peers;
  if (options.tls_cert.empty() != options.peer_tls_ca.empty()) {
    return options.tls_cert.empty()
               ? ConfigError("--peer_tls_ca",
                             "needs --tls_cert and --tls_key: the nodes reach each other on the "
                             "port clients use, so they serve each other TLS only if they serve it")
               : ConfigError("--tls_cert",
                             "in cluster mode, give --peer_tls_ca too (the CA of "
                             "the other nodes' certificates): they serve TLS too");
  }
  if (!options.tokens.empty() && options.peer_token_file.empty()) {
    return ConfigError("--tokens",
                       "in cluster mode, give --peer_token_file too (an admin token without a "
                       "table prefix, which the other nodes accept): the other nodes need one to "
                       "replicate to this node");
  }
  if (!options.peer_tls_ca.empty()) {
    CCBETA_ASSIGN_OR_RETURN(const grpc::SslCredentialsOptions ssl,
                            ReadChannelTls({"--peer_tls_ca", options.peer_tls_ca, "--tls_cert",
                                            options.tls_cert, "--tls_key", options.tls_key}));
    // A node whose certificate its peers would refuse would still be given
    // tables, which no client could then reach (the outsider's).
    CCBETA_RETURN_IF_ERROR(CheckPeerCertificate("--tls_cert", ssl.pem_cert_chain, "--peer_tls_ca",
                                                ssl.pem_root_certs, AdvertisedHost(advertise)));
    peers.credentials = grpc::SslCredentials(ssl);
  }
  if (options.peer_token_file.empty()) return peers;
  absl::StatusOr<std::string> token = access::LoadToken(options.peer_token_file);
  if (!token.ok()) return ConfigError("--peer_token_file", token.status().message());
  // (A node on a unix socket is reached on this machine only.)
  if (options.peer_tls_ca.empty() && !absl::StartsWith(advertise, "unix:")) {
    if (!options.allow_insecure_tokens) {
      return ConfigError("--peer_token_file",
                         "the token would cross the network in plaintext to the other nodes: give "
                         "--tls_cert, --tls_key and --peer_tls_ca, or pass --allow_insecure_tokens "
                         "(loopback only)");
    }
    peers.warning =
        "the token of --peer_token_file crosses the network in plaintext to the other "
        "nodes (--allow_insecure_tokens without TLS)";
  }
  if (!options.tokens.empty()) {
    // What the other nodes do with it is theirs to say; with the same token
    // file as this node's, they would refuse it.
    absl::StatusOr<access::TokenTable> tokens = access::TokenTable::Load(options.tokens);
    const access::Grant* grant = tokens.ok() ? tokens->Find(*token) : nullptr;
    if (tokens.ok() &&
        (grant == nullptr ||
         !access::AccessPolicy::Authorize(*grant, access::Rpc::kReplicate, "").ok())) {
      absl::StrAppend(&peers.warning, peers.warning.empty() ? "" : "; ",
                      "the token of --peer_token_file is no admin token without a table prefix "
                      "in --tokens: nodes with this node's token file refuse its replication");
    }
  }
  peers.authorization = absl::StrCat("Bearer ", *token);
  return peers;
}

namespace {

// The access policy of --tokens (none: everyone may do everything), and
// why the server would warn about it.
absl::StatusOr<access::AccessPolicy> LoadAccess(const ServerOptions& options,
                                                 std::string* warning) {
  if (options.tokens.empty()) return access::AccessPolicy();
  absl::StatusOr<access::TokenTable> tokens = access::TokenTable::Load(options.tokens);
  if (!tokens.ok()) return ConfigError("--tokens", tokens.status().message());
  if (tokens->size() == 0) {
    return ConfigError("--tokens", absl::StrCat(options.tokens,
                                                " holds no token: every call would be refused"));
  }
  const bool unix_socket = absl::StartsWith(options.listen, "unix:");
  if (options.tls_cert.empty() && !unix_socket) {
    if (!options.allow_insecure_tokens) {
      return ConfigError("--tokens",
                         "tokens over plaintext TCP can be read on the network: "
                         "give --tls_cert and --tls_key, listen on a unix: socket, "
                         "or pass --allow_insecure_tokens (loopback only)");
    }
    if (!IsLoopback(options.listen)) {
      *warning = absl::StrCat("tokens cross the network in plaintext to ", options.listen,
                              " (--allow_insecure_tokens without TLS)");
    }
  }
  return access::AccessPolicy(*std::move(tokens));
}

// --http_listen and --metrics_listen: parsed, and refused (or warned
// about) where tokens would cross the network in plaintext.
absl::Status CheckListenLists(const ServerOptions& options, std::string* warning) {
  for (const auto& [flag, list] : {std::pair<const char*, const std::string&>{
                                       "--http_listen", options.http_listen},
                                   {"--metrics_listen", options.metrics_listen}}) {
    if (list.empty()) continue;
    absl::StatusOr<std::vector<web::ListenAddress>> addresses = web::ParseListenList(list);
    if (!addresses.ok()) return ConfigError(flag, addresses.status().message());
    if (flag == std::string("--http_listen") && !options.tokens.empty() &&
        options.allow_insecure_tokens) {
      for (const web::ListenAddress& a : *addresses) {
        if (a.loopback()) continue;
        absl::StrAppend(warning, warning->empty() ? "" : "; ",
                        "the web view's tokens cross the network in plaintext to ", a.ToString(),
                        " (--allow_insecure_tokens)");
      }
    }
    if (flag == std::string("--http_listen") && !options.tokens.empty() &&
        !options.allow_insecure_tokens) {
      for (const web::ListenAddress& a : *addresses) {
        if (a.loopback()) continue;
        return ConfigError(flag, absl::StrCat(
                                     "the web view speaks plain HTTP, so its tokens would cross "
                                     "the network readable on ",
                                     a.ToString(),
                                     ": listen on loopback addresses only, or pass "
                                     "--allow_insecure_tokens"));
      }
    }
  }
  return absl::OkStatus();
}

// --backup_dir, --listen and --db, checked before anything is opened.
// Returns whether the database is to be created.
absl::StatusOr<bool> CheckPaths(const ServerOptions& options) {
  // A backup folder that is not there fails every Backup: said at start.
  if (!options.backup_dir.empty()) {
    struct stat st;
    const int error = ::stat(options.backup_dir.c_str(), &st) != 0 ? errno
                      : S_ISDIR(st.st_mode)                         ? 0
                                                                    : ENOTDIR;
    if (error != 0) {
      return ConfigError("--backup_dir", absl::StrCat(options.backup_dir, ": ",
                                                      std::strerror(error)));
    }
  }
  // gRPC takes a port it cannot parse as "any": 99999 and 65536 served on
  // a random port, an empty one on 443.
  if (!absl::StartsWith(options.listen, "unix:")) {
    const size_t colon = options.listen.rfind(':');
    const std::string port = colon == std::string::npos ? "" : options.listen.substr(colon + 1);
    int value = -1;
    if (port.empty() || port.size() > 5 ||
        port.find_first_not_of("0123456789") != std::string::npos ||
        !absl::SimpleAtoi(port, &value) || value > 65535) {
      return ConfigError("--listen", absl::StrCat("\"", options.listen,
                                                  "\" is not host:port with a port in [0, 65535] "
                                                  "(or unix:PATH)"));
    }
  }
  // gRPC removes a unix socket file before binding its own: a live server's
  // socket would be taken over, not refused.
  if (absl::StartsWith(options.listen, "unix:")) {
    CCBETA_RETURN_IF_ERROR(CheckUnixSocketFree(options.listen.substr(5)));
  }
  if (options.db.empty()) {
    // SQLite takes "" as a temporary database: everything acknowledged
    // would be gone at the next start.
    return ConfigError("--db", "must name the database file (it is empty)");
  }
  struct stat db_stat;
  const bool fresh_db = ::stat(options.db.c_str(), &db_stat) != 0 && errno == ENOENT;
  if (!fresh_db && !S_ISREG(db_stat.st_mode)) {
    return ConfigError("--db", absl::StrCat(options.db, " is not a regular file"));
  }
  return fresh_db;
}

}  // namespace

absl::Status CcbetaServer::LoadDatabase() {
  const ServerOptions& options = options_;
  store::EstimatorStore::Options store_options;
  store_options.path = options.db;
  store_options.synchronous = options.synchronous;
  store_options.min_log_records = options.min_log_records;
  store_options.page_size = options.page_size;
  CCBETA_ASSIGN_OR_RETURN(store_, store::EstimatorStore::Open(store_options));
  registry_ = std::make_unique<EstimatorRegistry>(options.limits);
  if (absl::Status loaded = store_->LoadInto(*registry_); !loaded.ok()) {
    return absl::DataLossError(
        absl::StrCat("cannot load ", options.db, ": ", loaded.message()));
  }
  uint64_t entries = 0;
  const std::vector<TableInfo> tables = registry_->ListTables();
  for (const TableInfo& t : tables) entries += t.entries;
  // The synchronous mode as SQLite runs it, not as asked: what a crash or a
  // power cut may cost is in the first line an operator reads.
  CCBETA_ASSIGN_OR_RETURN(const std::string sync, store_->SynchronousMode());
  startup_summary_ =
      absl::StrCat(tables.size(), " tables, ", entries, " entries, synchronous=", sync);
  for (const TableInfo& t : tables) {
    if (t.damage.empty()) continue;
    // A stored name is whatever the file holds (one edited by hand can have
    // escapes): escaped for the operator's terminal.
    absl::StrAppend(&warning_, warning_.empty() ? "" : "; ", "table \"",
                    absl::CHexEscape(t.config.name), "\" is damaged (", absl::CHexEscape(t.damage),
                    t.unreadable ? "): it cannot be read; delete it"
                                 : "): it refuses updates until reset or deleted");
  }
  return absl::OkStatus();
}

absl::Status CcbetaServer::AdoptTables() {
  if (options_.router == nullptr) return absl::OkStatus();
  std::vector<std::string> held;
  for (const TableInfo& t : registry_->ListTables()) held.push_back(t.config.name);
  absl::StatusOr<std::vector<std::pair<std::string, std::string>>> elsewhere =
      options_.router->Adopt(held);
  if (!elsewhere.ok()) {
    return absl::UnavailableError(absl::StrCat("cannot place this node's tables in the cluster: ",
                                               elsewhere.status().message()));
  }
  for (const auto& [table, why] : *elsewhere) {
    absl::StrAppend(&warning_, warning_.empty() ? "" : "; ", "table \"", table, "\" ",
                    absl::CHexEscape(why), ": this node's copy is not served");
  }
  return absl::OkStatus();
}

namespace {

// Where each placed table is served, for the web view.
std::map<std::string, web::TablePlace> Places(const service::Router& router) {
  const std::string me = router.NodeId();
  std::map<std::string, web::TablePlace> places;
  const v1::LocateResponse all = router.Locate();
  for (const v1::TableLocation& l : all.locations()) {
    web::TablePlace& p = places[l.table()];
    p.primary_node = l.primary_node();
    p.primary_address = l.primary_address();
    p.replica_nodes.assign(l.replica_nodes().begin(), l.replica_nodes().end());
    p.epoch = l.epoch();
    absl::StatusOr<std::optional<v1::TableLocation>> route = router.Route(l.table());
    p.served_here = route.ok() && !route->has_value();
    p.replica_here = std::find(l.replica_nodes().begin(), l.replica_nodes().end(), me) !=
                     l.replica_nodes().end();
  }
  return places;
}

// This node's cluster figures, for the metrics.
ClusterFigures Figures(const service::Router& router, const EstimatorRegistry& registry,
                       const service::Replication* replication) {
  std::set<std::string> held;
  for (const TableInfo& t : registry.ListTables()) held.insert(t.config.name);
  ClusterFigures figures;
  const std::string me = router.NodeId();
  const v1::LocateResponse all = router.Locate();
  for (const v1::TableLocation& l : all.locations()) {
    absl::StatusOr<std::optional<v1::TableLocation>> route = router.Route(l.table());
    if (!route.ok() || route->has_value()) {
      // A copy this node keeps of a table it is no replica of (moved away,
      // drained) is none (the outsider's count of 14 for 1).
      if (held.count(l.table()) > 0 && std::find(l.replica_nodes().begin(), l.replica_nodes().end(),
                                                 me) != l.replica_nodes().end()) {
        ++figures.replica_tables;
      }
      continue;
    }
    ++figures.primary_tables;
    for (const v1::ReplicaLag& r : l.replica_lag()) {
      figures.lag.push_back({l.table(), r.node_id(), r.seconds()});
    }
  }
  if (replication != nullptr) {
    figures.refused_replication_streams = replication->RefusedStreams();
    figures.deleted_stray_copies = replication->DeletedStrayCopies();
  }
  return figures;
}

}  // namespace

absl::Status CcbetaServer::StartHttp(const access::AccessPolicy& policy) {
  const ServerOptions& options = options_;
  if (!options.metrics_listen.empty()) {
    absl::StatusOr<std::unique_ptr<ServerMetrics>> metrics = ServerMetrics::Start(
        options.metrics_listen, registry_.get(), options.db,
        [raw = this]() -> size_t {
          service::EstimatorsService* service = raw->live_service_.load();
          return service != nullptr ? service->open_sessions() : 0;
        },
        options.web.http.idle_timeout_seconds, options.web.allowed_hosts,
        options.router == nullptr ? std::function<ClusterFigures()>()
                                  : [router = options.router, replication = options.replication,
                                     this] { return Figures(*router, *registry_, replication); });
    if (!metrics.ok()) return metrics.status();
    metrics_ = *std::move(metrics);
  }
  web_access_ = policy;
  if (!options.http_listen.empty()) {
    web::Locator locator;
    if (options.router != nullptr) locator = [router = options.router] { return Places(*router); };
    web_api_ = std::make_unique<web::WebApi>(registry_.get(), &web_access_, std::move(locator));
    absl::StatusOr<std::unique_ptr<web::WebServer>> web =
        web::WebServer::Start(options.http_listen, web_api_.get(), options.web);
    if (!web.ok()) return web.status();
    web_ = *std::move(web);
  }

  return absl::OkStatus();
}

void CcbetaServer::MakeService(access::AccessPolicy policy) {
  const ServerOptions& options = options_;
  // The listener runs only after a commit that carried producers, that is
  // after updates, which need the service; it reads `live_service_` all the
  // same, as the metrics scrape does (issue 18: a scrape during Start read
  // `service_` while it was assigned).
  CcbetaServer* raw = this;
  store::GroupCommitter::Options committer_options;
  committer_options.interval = options.commit_interval;
  if (ServerMetrics* m = metrics_.get()) {
    committer_options.on_commit = [m](const store::GroupCommitter::CommitStats& c) {
      m->OnCommit(c);
    };
  }
  committer_options.on_health = [raw](bool healthy) { raw->SetDiskHealthy(healthy); };
  service::Replication* replication = options.replication;
  if (replication != nullptr) {
    committer_options.on_committed = [replication](const EstimatorRegistry::Cut& cut) {
      replication->Committed(cut);
    };
  }
  auto publish = [raw](const std::vector<std::pair<std::string, uint64_t>>& producers) {
    if (service::EstimatorsService* service = raw->live_service_.load()) {
      service->OnDurable(producers);
    }
  };
  committer_ = std::make_unique<store::GroupCommitter>(
      registry_.get(), store_.get(), committer_options,
      [publish, replication](const std::vector<std::pair<std::string, uint64_t>>& producers) {
        if (replication == nullptr) {
          publish(producers);
        } else if (auto now = replication->Durable(producers); !now.empty()) {
          publish(now);
        }
      });
  if (replication != nullptr) {
    store::GroupCommitter* committer = committer_.get();
    // Other nodes' streams need an admin token without a prefix (--tokens):
    // they may write any table.
    auto tokens = std::make_shared<const access::AccessPolicy>(policy);
    replication->Attach(
        registry_.get(),
        [committer](std::function<void(absl::Status)> done) {
          committer->WhenDurable(committer->Ticket(), std::move(done));
        },
        publish,
        [tokens](absl::string_view authorization) -> absl::Status {
          absl::StatusOr<const access::Grant*> grant = tokens->Authenticate(authorization);
          if (!grant.ok()) return grant.status();
          return access::AccessPolicy::Authorize(**grant, access::Rpc::kReplicate, "");
        });
  }

  service::EstimatorsService::Options service_options;
  service_options.db_path = options.db;
  service_options.backup_dir = options.backup_dir;
  service_options.policy = std::move(policy);
  service_options.router = options.router;
  service_options.replication = options.replication;
  service_options.max_streams = options.max_streams;
  service_options.max_message_bytes = static_cast<size_t>(options.max_message_bytes);
  service_options.max_queued_replies = options.max_batches_in_flight;
  service_options.stalled_stream_timeout = options.stalled_stream_timeout;
  if (ServerMetrics* m = metrics_.get()) {
    service_options.on_batch = [m](absl::Duration apply, int pairs,
                                   service::EstimatorsService::BatchOutcome outcome) {
      m->OnBatch(apply, pairs, outcome);
    };
  }
  service_ = std::make_unique<service::EstimatorsService>(registry_.get(), committer_.get(),
                                                         service_options);
  live_service_.store(service_.get());

}

absl::Status CcbetaServer::StartGrpc(std::shared_ptr<grpc::ServerCredentials> credentials) {
  const ServerOptions& options = options_;
  // Our own grpc.health.v1 service: gRPC's default one takes any number of
  // Watch streams, uncounted. Health Watches take reader slots, and at
  // most 1/16 of --max_streams of them run at once.
  grpc::EnableDefaultHealthCheckService(false);
  service::EstimatorsService* streams = service_.get();
  health_service_ = std::make_unique<service::HealthService>(
      service::HealthService::StreamSlots{
          [streams] { return streams->AcquireStream(/*reader=*/true); },
          [streams] { streams->ReleaseStream(/*reader=*/true); }},
      std::max<size_t>(1, options.max_streams / 16));
  // A request that is not its message names the field that is not UTF-8 in
  // its INVALID_ARGUMENT, instead of a protobuf log line per request.
  service::CaptureParseLogs();
  grpc::reflection::InitProtoReflectionServerBuilderPlugin();
  // Channelz shows every connection's peer and is outside the service's
  // access control: only on servers without tokens. (It is process-wide
  // once on.)
  if (options.tokens.empty()) grpc::channelz::experimental::InitChannelzService();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(options.listen, credentials, &port_);
  builder.RegisterService(service_.get());
  builder.RegisterService(health_service_.get());
  if (options.replication != nullptr) builder.RegisterService(options.replication->service());
  builder.SetMaxReceiveMessageSize(options.max_message_bytes);
  builder.SetMaxSendMessageSize(options.max_message_bytes);
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_TIME_MS,
                             static_cast<int>(absl::ToInt64Milliseconds(options.keepalive_time)));
  builder.AddChannelArgument(
      GRPC_ARG_KEEPALIVE_TIMEOUT_MS,
      static_cast<int>(absl::ToInt64Milliseconds(options.keepalive_timeout)));
  builder.AddChannelArgument(GRPC_ARG_KEEPALIVE_PERMIT_WITHOUT_CALLS, 1);
  // Clients' keepalive pings (Client::Options::keepalive_time) 1 s apart or
  // more are welcome; gRPC's default would close a connection pinged more
  // often than every 5 minutes while no data flows (a stream waiting for a
  // reply, or a silent server's client checking on it).
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MIN_RECV_PING_INTERVAL_WITHOUT_DATA_MS, 1000);
  builder.AddChannelArgument(GRPC_ARG_HTTP2_MAX_PING_STRIKES, 0);
  // gRPC sets SO_REUSEPORT by default, so a second server on a taken port
  // would start and share its clients at random: a taken port is an error.
  builder.AddChannelArgument(GRPC_ARG_ALLOW_REUSEPORT, 0);
  builder.AddChannelArgument(GRPC_ARG_MAX_CONCURRENT_STREAMS, options.max_concurrent_streams);
  server_ = builder.BuildAndStart();
  if (server_ == nullptr) {
    return absl::UnavailableError(
        absl::StrCat("cannot listen on ", options.listen, " (in use, or not allowed)"));
  }
  if (options.listen.rfind("unix:", 0) == 0) port_ = 0;  // gRPC reports 1 for sockets
  {
    absl::MutexLock lock(&health_mu_);
    health_ = health_service_.get();
    health_->SetServing(disk_healthy_);
  }
  return absl::OkStatus();
}

absl::StatusOr<std::unique_ptr<CcbetaServer>> CcbetaServer::Start(const ServerOptions& options) {
  std::unique_ptr<CcbetaServer> s(new CcbetaServer());
  s->options_ = options;
  // Every flag is checked before the database is touched.
  CCBETA_ASSIGN_OR_RETURN(std::shared_ptr<grpc::ServerCredentials> credentials,
                          ListeningCredentials(options));
  CCBETA_ASSIGN_OR_RETURN(access::AccessPolicy policy, LoadAccess(options, &s->warning_));
  CCBETA_RETURN_IF_ERROR(CheckListenLists(options, &s->warning_));
  if (std::string open = KeyFileWarning("--tls_key", options.tls_key); !open.empty()) {
    absl::StrAppend(&s->warning_, s->warning_.empty() ? "" : "; ", open);
  }
  CCBETA_ASSIGN_OR_RETURN(const bool fresh_db, CheckPaths(options));
  // A database this start creates is removed again if the start fails
  // after all (a taken port): nothing was served from it.
  auto fail = [&s, &options, fresh_db](absl::Status status) {
    if (s->committer_ != nullptr) s->committer_->Stop().IgnoreError();
    if (options.replication != nullptr) options.replication->Stop();
    s->web_.reset();
    s->metrics_.reset();
    s->store_.reset();  // closed before its files go
    if (fresh_db) store::EstimatorStore::RemoveFiles(options.db);
    return status;
  };
  // A database that cannot be opened or loaded is left as it is.
  CCBETA_RETURN_IF_ERROR(s->LoadDatabase());
  if (absl::Status adopted = s->AdoptTables(); !adopted.ok()) return fail(adopted);
  // The web view before the gRPC port: read-only, so a start that fails
  // past this point has served nothing that could be lost.
  if (absl::Status http = s->StartHttp(policy); !http.ok()) return fail(http);
  s->MakeService(std::move(policy));
  if (absl::Status grpc = s->StartGrpc(std::move(credentials)); !grpc.ok()) return fail(grpc);
  return s;
}

CcbetaServer::~CcbetaServer() { Shutdown().IgnoreError(); }

namespace {
std::string Url(const std::string& listen, int port, absl::string_view path) {
  absl::StatusOr<std::vector<web::ListenAddress>> addresses = web::ParseListenList(listen);
  if (listen.empty() || !addresses.ok() || addresses->empty() || port == 0) return "";
  web::ListenAddress first = addresses->front();
  first.port = port;
  return absl::StrCat("http://", first.ToString(), path);
}
}  // namespace

std::string CcbetaServer::http_url() const { return Url(options_.http_listen, http_port(), "/"); }
std::string CcbetaServer::metrics_url() const {
  return Url(options_.metrics_listen, metrics_port(), "/metrics");
}

void CcbetaServer::SetDiskHealthy(bool healthy) {
  absl::MutexLock lock(&health_mu_);
  disk_healthy_ = healthy;
  if (health_ != nullptr) health_->SetServing(healthy);
  if (metrics_ != nullptr) metrics_->SetDatabaseWritable(healthy);
}

std::shared_ptr<grpc::Channel> CcbetaServer::InProcessChannel() {
  return server_->InProcessChannel(grpc::ChannelArguments());
}

absl::Status CcbetaServer::Shutdown() {
  if (shut_down_ || server_ == nullptr) return absl::OkStatus();
  shut_down_ = true;
  {
    absl::MutexLock lock(&health_mu_);
    // NOT_SERVING, and every health Watch ends once told so.
    if (health_ != nullptr) health_->Shutdown();
    health_ = nullptr;  // the committer's reports change nothing any more
  }
  // No scrape may run into a service being torn down. The hooks stay valid:
  // the counters live until this object goes.
  if (metrics_ != nullptr) metrics_->StopServing();
  web_.reset();  // no page may read a registry being torn down
  service_->BeginShutdown();
  // Commit what the streams applied, so their last durability replies go out
  // before they close.
  auto durable = std::make_shared<absl::Notification>();
  committer_->WhenDurable(committer_->Ticket(), [durable](absl::Status) { durable->Notify(); });
  durable->WaitForNotificationWithTimeout(options_.shutdown_grace);
  service_->CloseSessions();
  const auto deadline = std::chrono::system_clock::now() +
                        std::chrono::milliseconds(absl::ToInt64Milliseconds(options_.shutdown_grace));
  if (options_.replication != nullptr) options_.replication->StopServing();
  server_->Shutdown(deadline);
  server_->Wait();
  const absl::Status final_commit = committer_->Stop();
  if (options_.replication != nullptr) options_.replication->Stop();
  live_service_.store(nullptr);
  service_.reset();
  committer_.reset();
  store_.reset();
  return final_commit;
}

}  // namespace ccbeta
