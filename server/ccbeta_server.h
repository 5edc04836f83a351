// `CcbetaServer` is a whole ccbetad: the store opened and loaded into the
// registry, the group committer, the gRPC service with health, reflection
// and channelz, listening on one address. `ccbetad` is flags around it; tests
// run it in process on a unix socket or a loopback port.
//
// Thread-safe. `Shutdown` is the orderly stop: health NOT_SERVING, no new
// sessions, in-flight batches finished, a final commit whose durability
// replies reach the streams, streams closed with UNAVAILABLE (reconnect and
// resume), the database closed.

#ifndef CCBETA_SERVER_CCBETA_SERVER_H_
#define CCBETA_SERVER_CCBETA_SERVER_H_

#include <grpcpp/security/credentials.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/server.h>

#include <atomic>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "core/registry.h"
#include "server/metrics.h"
#include "server/service/estimators_service.h"
#include "server/service/health_service.h"
#include "server/store/estimator_store.h"
#include "server/store/group_committer.h"
#include "server/web/web_api.h"
#include "server/web/web_server.h"

namespace ccbeta {

struct ServerOptions {
  std::string listen = "127.0.0.1:50051";  // host:port, or unix:PATH
  std::string db = "./ccbeta.db";
  std::string backup_dir;  // empty: Backup disabled
  absl::Duration commit_interval = absl::Milliseconds(5);
  store::EstimatorStore::Synchronous synchronous = store::EstimatorStore::Synchronous::kFull;
  uint64_t min_log_records = store::kMinLogRecords;  // store::EstimatorStore::Options
  int page_size = 4096;                              // store::EstimatorStore::Options
  int max_message_bytes = 16 << 20;
  size_t max_streams = 1024;           // Update, Scan and Watch streams at once
  // HTTP/2 streams one connection may have open (SETTINGS_MAX_CONCURRENT_
  // STREAMS): bounds a flood of streams opened and never ended, from a
  // client that acknowledges the setting (docs/SECURITY.md).
  int max_concurrent_streams = 100;
  size_t max_batches_in_flight = 256;  // per Update stream, before it stops reading
  absl::Duration stalled_stream_timeout = absl::Seconds(60);
  // Keepalive pings to clients: a connection whose peer has vanished (no
  // reply within keepalive_timeout) is closed and its streams end.
  absl::Duration keepalive_time = absl::Seconds(30);
  absl::Duration keepalive_timeout = absl::Seconds(10);
  EstimatorRegistry::Limits limits;
  absl::Duration shutdown_grace = absl::Seconds(5);
  std::string metrics_listen;  // host:port for Prometheus; empty: no metrics
  // host:port (or a bare port, on 127.0.0.1) for the read-only web view and
  // its JSON API (server/web/); empty: none. With tokens, it needs a read
  // token, and a non-loopback address needs allow_insecure_tokens (the
  // view speaks plain HTTP).
  std::string http_listen;
  // The web view's Host/Origin names, workers and slow-client timeout.
  web::WebServer::Options web;

  // TLS: PEM files of the server's certificate (chain) and key. Both or
  // neither; neither serves plaintext.
  std::string tls_cert, tls_key;
  // Mutual TLS: PEM file of the CA that signs client certificates. Clients
  // without a certificate it verifies are refused in the handshake.
  std::string tls_client_ca;
  // A token file (server/access/access.h); empty: no tokens, every caller
  // may do everything.
  std::string tokens;
  // Tokens over plaintext TCP cross the network readable: refused unless
  // this is set (meant for loopback). Unix sockets need no TLS.
  bool allow_insecure_tokens = false;

  // Cluster mode, how this node reaches the others (LoadPeerDialing): the
  // PEM file of the CA their certificates are checked against (TLS; empty:
  // plaintext), and the file of the token it sends them (empty: none).
  std::string peer_tls_ca;
  std::string peer_token_file;

  // Cluster mode (issue 21): where each table is served (service/router.h);
  // it must outlive the server. Null: a server alone, serving all it holds.
  service::Router* router = nullptr;
  // And its replication (service/replication.h), with the router; the
  // server attaches it to its registry and committer, serves its replica
  // side, and stops it after the final commit.
  service::Replication* replication = nullptr;
};

// How a cluster node dials the other nodes' replica side, from `options`.
struct PeerDialing {
  // TLS with peer_tls_ca as the root and this node's tls_cert and tls_key
  // as its client certificate (for peers with tls_client_ca); null:
  // plaintext.
  std::shared_ptr<grpc::ChannelCredentials> credentials;
  std::string authorization;  // "Bearer TOKEN" of peer_token_file; empty: none
  std::string warning;        // worth a warning at start-up; empty if none
};
// InvalidArgument naming the flag for a file that is missing or bad, and
// for options with which the nodes could not replicate to each other (they
// serve each other on the port clients use, by the same rules): tls_cert
// without peer_tls_ca or the reverse, tokens without peer_token_file, and a
// peer token over plaintext without allow_insecure_tokens.
// `advertise` is this node's --advertise address: its certificate must
// name the host, and one on a unix socket may send its token without TLS.
absl::StatusOr<PeerDialing> LoadPeerDialing(const ServerOptions& options,
                                            const std::string& advertise);

class CcbetaServer {
 public:
  // Opens and loads the database and starts serving. FailedPrecondition or
  // DataLoss when the database is refused (the file is left untouched);
  // Unavailable when the address cannot be bound.
  static absl::StatusOr<std::unique_ptr<CcbetaServer>> Start(const ServerOptions& options);
  ~CcbetaServer();  // Shutdown() if not done

  // The bound TCP port (0 for a unix socket).
  int port() const { return port_; }
  // The metrics' port (0 without --metrics_listen).
  int metrics_port() const { return metrics_ ? metrics_->port() : 0; }
  // The web view's port (0 without --http_listen).
  int http_port() const { return web_ ? web_->port() : 0; }
  // Where to browse them: "http://127.0.0.1:8080/" (the first address with
  // the port bound), "http://.../metrics"; empty when not served.
  std::string http_url() const;
  std::string metrics_url() const;
  // Tables and entries loaded at start-up.
  const std::string& startup_summary() const { return startup_summary_; }

  // A channel to this server inside the process, past the transport's
  // security (the watchdog's end-to-end health check).
  std::shared_ptr<grpc::Channel> InProcessChannel();

  // Anything worth a warning at start-up (e.g. tokens over plaintext TCP to
  // a non-loopback address); empty if none.
  const std::string& warning() const { return warning_; }

  // The orderly stop described above; returns the final commit's status.
  absl::Status Shutdown();

 private:
  CcbetaServer() = default;

  // The steps of Start, in order, on options_. Opens the store and loads
  // the registry (the startup summary, warnings for damaged tables).
  absl::Status LoadDatabase();
  // In a cluster: the tables held and placed nowhere are placed here; those
  // placed elsewhere are named in the warning.
  absl::Status AdoptTables();
  // The metrics and the web view, if asked for.
  absl::Status StartHttp(const access::AccessPolicy& policy);
  // The committer and the Estimators service.
  void MakeService(access::AccessPolicy policy);
  // The health service and the gRPC server, bound; then health SERVING.
  absl::Status StartGrpc(std::shared_ptr<grpc::ServerCredentials> credentials);

  ServerOptions options_;
  std::unique_ptr<store::EstimatorStore> store_;
  std::unique_ptr<EstimatorRegistry> registry_;
  std::unique_ptr<ServerMetrics> metrics_;  // before the committer and service that feed it
  std::unique_ptr<store::GroupCommitter> committer_;
  std::unique_ptr<service::EstimatorsService> service_;
  // `service_` for the threads that may run while Start assigns it (a
  // metrics scrape, the committer's durability listener): null until then.
  std::atomic<service::EstimatorsService*> live_service_{nullptr};
  std::unique_ptr<service::HealthService> health_service_;  // grpc.health.v1
  std::unique_ptr<grpc::Server> server_;
  // The web view reads the registry under the same access policy as the
  // service; stopped before the service and the registry go.
  access::AccessPolicy web_access_;
  std::unique_ptr<web::WebApi> web_api_;
  std::unique_ptr<web::WebServer> web_;
  int port_ = 0;
  bool shut_down_ = false;
  std::string startup_summary_;
  std::string warning_;

  // Health is NOT_SERVING while the committer cannot persist (a full disk)
  // and once shutting down. The committer's thread reports the former;
  // `health_` is `health_service_` while serving, then null.
  void SetDiskHealthy(bool healthy) ABSL_LOCKS_EXCLUDED(health_mu_);
  absl::Mutex health_mu_;
  service::HealthService* health_ ABSL_GUARDED_BY(health_mu_) = nullptr;
  bool disk_healthy_ ABSL_GUARDED_BY(health_mu_) = true;
};

}  // namespace ccbeta

#endif  // CCBETA_SERVER_CCBETA_SERVER_H_
