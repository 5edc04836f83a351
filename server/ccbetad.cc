// ccbetad: the ccbeta estimator server.
//
//   ccbetad --listen=127.0.0.1:50051 --db=./ccbeta.db [--flagfile=FILE]
//           [--tls_cert=F --tls_key=F [--tls_client_ca=F]] [--tokens=F]
//           [--etcd=HOST:PORT,... --node_id=NAME --advertise=HOST:PORT
//            [--peer_tls_ca=F] [--peer_token_file=F]]
//
// Exit codes: 0 after an orderly shutdown (SIGTERM or SIGINT); 2 when it
// refuses to start: bad configuration (an unknown flag, a bad value, a bad
// certificate or token file, an address in use) or a refused database (in
// use by another ccbetad, not SQLite, corrupt, not a ccbeta database, newer
// schema, tables altered: the file is left untouched), which no restart can
// mend, or in cluster mode a node id another live node holds; 1 for an
// unexpected failure at start-up, or an etcd that does not answer; 3 when a
// commit (or a checkpoint of its log) fails in a way that leaves the disk in
// doubt.
//
// Cluster mode (--etcd=ENDPOINTS --node_id=NAME --advertise=HOST:PORT,
// issue 21, being built): the node registers in etcd under a lease it keeps
// alive, and leaves (revokes it) first when it stops.

#include <grpc/support/log.h>
#include <malloc.h>
#include <signal.h>
#include <time.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/marshalling.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "base/mutex_checks.h"
#include "base/service_flags.h"
#include "base/systemd_notify.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "server/ccbeta_server.h"
#include "server/cluster/cluster_view.h"
#include "server/cluster/etcd_client.h"
#include "server/cluster/node_registration.h"
#include "server/cluster/replicator.h"
#include "server/cluster/table_mover.h"
#include "server/cluster/table_router.h"
#include "server/tls_files.h"

ABSL_FLAG(std::string, listen, "127.0.0.1:50051", "address to serve on: host:port or unix:PATH");
ABSL_FLAG(std::string, db, "./ccbeta.db", "the SQLite database file (created if missing)");
ABSL_FLAG(std::string, backup_dir, "",
          "folder Backup writes into (file names relative to it); empty disables Backup");
ABSL_FLAG(absl::Duration, commit_interval, absl::Milliseconds(5),
          "how often the group committer writes what changed, from one commit's start to the "
          "next's (100us to 10s)");
ABSL_FLAG(std::string, synchronous, "full",
          "SQLite synchronous mode: full (every commit survives power loss), normal (WAL: "
          "survives a crash of ccbetad, may lose the last commits on power loss), off");
ABSL_FLAG(uint64_t, min_log_records, ccbeta::store::kMinLogRecords,
          "the database's log of changed entries holds about max(this, 0.7 times the "
          "tables' entries) records of 72 bytes; smaller: more folding per update, a smaller file "
          "(1 to 2^32)");
ABSL_FLAG(int, page_size, 4096,
          "SQLite page size of a database ccbetad creates (an existing one keeps its own): a "
          "power of two from 512 to 65536. 4096 writes the least per small commit; 65536 makes "
          "durable updates to tables of millions of entries faster");
ABSL_FLAG(int, max_message_bytes, 16 << 20, "largest request or response, in bytes");
ABSL_FLAG(uint64_t, max_entries_per_table, uint64_t{1} << 26,
          "largest table, in entries (64 bytes of memory each)");
ABSL_FLAG(uint64_t, max_tables, 4096, "most tables");
ABSL_FLAG(uint64_t, max_table_bytes, 0,
          "memory all tables together may take (64 bytes an entry); CreateTable past it is "
          "RESOURCE_EXHAUSTED. 0: half of this machine's memory");
ABSL_FLAG(uint64_t, max_producers, 100'000,
          "producers (producer_id) the server knows at once, 0.7-1 KB of memory each; a new "
          "one's first batch past it is RESOURCE_EXHAUSTED");
ABSL_FLAG(absl::Duration, producer_ttl, absl::Hours(24 * 7),
          "a producer with no open session whose last batch was committed this long ago is "
          "forgotten (the exactly-once window); 0: never");
ABSL_FLAG(uint64_t, max_streams, 1024,
          "most Update, Scan and Watch streams open at once (RESOURCE_EXHAUSTED beyond)");
ABSL_FLAG(int, max_concurrent_streams, 100,
          "HTTP/2 streams one client connection may have open at once");
ABSL_FLAG(uint64_t, max_batches_in_flight, 256,
          "batches an Update stream may have unanswered before the server stops reading it");
ABSL_FLAG(absl::Duration, stalled_stream_timeout, absl::Seconds(60),
          "an Update stream whose client takes no reply for this long, or that sends no "
          "open for this long, is cancelled");
ABSL_FLAG(absl::Duration, keepalive_time, absl::Seconds(30),
          "ping an idle client connection this often; close it if no answer in 10 s");
ABSL_FLAG(std::string, http_listen, "",
          "host:port (a bare port: on 127.0.0.1) to serve the read-only web view and its JSON "
          "API on, e.g. 127.0.0.1:8080; empty: none");
ABSL_FLAG(std::vector<std::string>, http_allowed_hosts, {},
          "host names the web view and the metrics answer to in Host and Origin, beside IP "
          "addresses and localhost (against DNS rebinding); * for any");
ABSL_FLAG(std::string, metrics_listen, "",
          "host:port to serve Prometheus metrics on (e.g. 127.0.0.1:9464); empty: none");
ABSL_FLAG(absl::Duration, trim_memory_every, absl::Seconds(30),
          "hand freed heap memory back to the system this often (glibc keeps what a burst, "
          "an HTTP/2 flood say, freed); 0: never");
ABSL_FLAG(absl::Duration, shutdown_grace, absl::Seconds(5),
          "how long shutdown waits for streams to flush before cancelling them");
ABSL_FLAG(std::string, tls_cert, "", "PEM file of the server's certificate chain: serve TLS");
ABSL_FLAG(std::string, tls_key, "", "PEM file of the server's private key (with --tls_cert)");
ABSL_FLAG(std::string, tls_client_ca, "",
          "PEM file of the CA that signs client certificates: mutual TLS, every client must "
          "present a certificate it verifies");
ABSL_FLAG(std::string, tokens, "",
          "token file: one 'TOKEN ROLE [TABLE-PREFIX]' per line, role read, write or admin "
          "(docs/SECURITY.md); every call must then carry a token");
ABSL_FLAG(bool, allow_insecure_tokens, false,
          "allow --tokens over plaintext TCP (for loopback; unix sockets need no flag)");

// Cluster mode (issue 21, being built; docs/CLUSTER.md): without --etcd
// nothing of it runs.
ABSL_FLAG(std::vector<std::string>, etcd, {},
          "cluster mode: the etcd members' client endpoints, host:port or unix:PATH, "
          "comma-separated; none: a node of its own");
ABSL_FLAG(std::string, node_id, "",
          "cluster mode: this node's name in the cluster (1 to 64 of A-Z a-z 0-9 . _ -)");
ABSL_FLAG(std::string, advertise, "",
          "cluster mode: where clients reach this node's API, host:port (not a wildcard) or "
          "unix:PATH");
ABSL_FLAG(std::string, etcd_prefix, "/ccbeta",
          "cluster mode: the cluster's keys in etcd live under it (several clusters may share "
          "one etcd)");
ABSL_FLAG(absl::Duration, node_lease, absl::Seconds(3),
          "cluster mode: TTL of the node's lease in etcd, renewed every third of it (2s to 1h): "
          "how long a node that died stays registered");
ABSL_FLAG(int32_t, replicas, 2,
          "cluster mode: replicas of each table this node places, when there are that many other "
          "nodes (0 to 8); recorded in the placement");
ABSL_FLAG(bool, adopt_tables, false,
          "cluster mode: at start, place on this node the tables its database holds that no "
          "node has placed (a server joining a cluster with its tables); without it they are "
          "not served (a copy of a table deleted while this node was down stays dead)");
ABSL_FLAG(std::string, replication, "sync",
          "cluster mode: sync (a batch is durable once the table's replicas have it durable "
          "too), async (once this node has it: a primary's death can lose what its replicas had "
          "not received), or off (tables are placed with no replicas)");
ABSL_FLAG(std::string, etcd_ca, "",
          "cluster mode: PEM file of the CA of etcd's server certificates (its --cert-file): "
          "the node reaches etcd with TLS");
ABSL_FLAG(std::string, etcd_cert, "",
          "cluster mode, with --etcd_ca: PEM file of the node's client certificate for etcd "
          "(its --client-cert-auth; with etcd's auth on, the certificate's CN is the user)");
ABSL_FLAG(std::string, etcd_key, "", "cluster mode: PEM file of --etcd_cert's private key");
ABSL_FLAG(std::string, peer_tls_ca, "",
          "cluster mode: PEM file of the CA of the other nodes' certificates, which must name "
          "their --advertise hosts; the node reaches them with TLS, showing its own --tls_cert "
          "(needed with --tls_cert; docs/CLUSTER.md)");
ABSL_FLAG(std::string, peer_token_file, "",
          "cluster mode: file (mode 600) holding the token this node sends the other nodes, "
          "an admin token without a table prefix of theirs (needed with --tokens)");
ABSL_FLAG(absl::Duration, handover_timeout, absl::Seconds(10),
          "cluster mode: on SIGTERM, how long the node may take to hand its tables to in-sync "
          "replicas (as ccbeta move) before it leaves; those left fail over once it is gone; 0: "
          "none, else up to 1h");
ABSL_FLAG(absl::Duration, stray_copy_grace, absl::Seconds(30),
          "cluster mode: how long this node keeps a copy of a table placed on other nodes only "
          "(moved or drained away, an abandoned move's) before it deletes it; 0: for ever, else "
          "1s to 720h");
ABSL_FLAG(absl::Duration, replica_timeout, absl::Seconds(2),
          "cluster mode, sync replication: how long a replica may hold back a batch's "
          "durability before it is taken out of its table's in-sync set (and cannot take the "
          "table over until it has caught up); 100ms to 1h");

namespace {

std::atomic<int> g_signals{0};
int g_wake_pipe[2] = {-1, -1};

// Set when another node took this node's id: the node stops (exit 2).
std::atomic<bool> g_displaced{false};

// When the first signal came (CLOCK_MONOTONIC, ns).
std::atomic<int64_t> g_first_signal_ns{0};

// Only async-signal-safe work: count, and wake the main thread. A second
// signal while shutting down exits at once (the database is consistent:
// WAL), if it comes at least a second after the first: `timeout` and a
// terminal's Ctrl-C both send one to the process group and one to the
// process, and that pair must not cut the orderly stop short (a cluster
// node would not revoke its lease).
void OnSignal(int) {
  struct timespec now;
  clock_gettime(CLOCK_MONOTONIC, &now);
  const int64_t ns = int64_t{now.tv_sec} * 1'000'000'000 + now.tv_nsec;
  if (g_signals.fetch_add(1) > 0) {
    const int64_t first = g_first_signal_ns.load();  // 0: the first's still being handled
    if (first != 0 && ns - first >= 1'000'000'000) _exit(130);
    return;
  }
  g_first_signal_ns.store(ns);
  const char byte = 1;
  ssize_t ignored = write(g_wake_pipe[1], &byte, 1);
  (void)ignored;
}

// gRPC core's own log lines, which it writes for requests it refuses before
// any handler sees them (a bad content-type, te or grpc-timeout: one line a
// request, with the client's bytes in it, before any token is checked).
// Here every byte outside printable ASCII is written as \xNN, so a client
// cannot forge a line or send escapes to an operator's terminal, and at most
// kGrpcLogBurst lines go out a second, then one line counting the rest.
constexpr int kGrpcLogBurst = 20;

void LogGrpc(gpr_log_func_args* args) {
  static absl::Mutex mu(absl::kConstInit);
  static int64_t second ABSL_GUARDED_BY(mu) = 0;
  static int lines ABSL_GUARDED_BY(mu) = 0;
  static int64_t suppressed ABSL_GUARDED_BY(mu) = 0;
  const int64_t now = absl::ToUnixSeconds(absl::Now());
  absl::MutexLock lock(&mu);
  if (now != second) {
    if (suppressed > 0) {
      std::fprintf(stderr, "ccbetad: grpc: %lld more log lines in the last seconds not shown\n",
                   static_cast<long long>(suppressed));
    }
    second = now;
    lines = 0;
    suppressed = 0;
  }
  if (++lines > kGrpcLogBurst) {
    ++suppressed;
    return;
  }
  std::string text;
  for (const char* c = args->message; *c != '\0'; ++c) {
    const unsigned char b = static_cast<unsigned char>(*c);
    if (b >= 0x20 && b < 0x7f) {
      text += *c;
    } else {
      absl::StrAppendFormat(&text, "\\x%02x", b);
    }
  }
  std::fprintf(stderr, "ccbetad: grpc %s %s:%d] %s\n", gpr_log_severity_string(args->severity),
               args->file, args->line, text.c_str());
}

// glibc keeps the pages of freed memory for reuse: after a burst (an HTTP/2
// flood took 418 MB, all freed once the connection closed) RSS stays high
// until something asks for them back. Cheap when there is nothing to give.
void TrimMemory(absl::Duration interval, absl::Notification* done) {
  while (!done->WaitForNotificationWithTimeout(interval)) malloc_trim(0);
}

// systemd's watchdog (WatchdogSec=): WATCHDOG=1 only while the server
// answers its own health check through gRPC, a third of the interval apart,
// so a server that hangs is restarted. In process, so that it needs neither
// the TLS client certificate nor a token.
void WatchSelf(std::shared_ptr<grpc::Channel> channel, absl::Duration interval,
               absl::Notification* done) {
  auto self = grpc::health::v1::Health::NewStub(std::move(channel));
  while (!done->WaitForNotificationWithTimeout(interval / 3)) {
    grpc::ClientContext context;
    context.set_deadline(absl::ToChronoTime(absl::Now() + interval / 3));
    grpc::health::v1::HealthCheckResponse response;
    // Any answer will do: NOT_SERVING while the disk is full is a server
    // that is alive and waiting for space, which a restart would not help.
    if (self->Check(&context, grpc::health::v1::HealthCheckRequest(), &response).ok()) {
      ccbeta::systemd::NotifyWatchdog();
    }
  }
}

// The committer's flags, each within its bounds (said on stderr if not).
bool CommitFlagsInBounds(const ccbeta::ServerOptions& options) {
  if (options.min_log_records == 0 || options.min_log_records > (uint64_t{1} << 32)) {
    std::fprintf(stderr, "ccbetad: --min_log_records must be 1 to 2^32, got %llu\n",
                 static_cast<unsigned long long>(options.min_log_records));
    return false;
  }
  // Shorter, an idle committer keeps a core busy looking (1us: a quarter
  // of one, the session 17 outsider); longer, what streams send waits that
  // long to be durable unless something forces a commit.
  if (options.commit_interval < absl::Microseconds(100) ||
      options.commit_interval > absl::Seconds(10)) {
    std::fprintf(stderr, "ccbetad: --commit_interval must be 100us to 10s, got %s\n",
                 absl::FormatDuration(options.commit_interval).c_str());
    return false;
  }
  return true;
}

// ServerOptions from the flags; nullopt (having said why) when they are bad.
std::optional<ccbeta::ServerOptions> OptionsFromFlags() {
  ccbeta::ServerOptions options;
  options.listen = absl::GetFlag(FLAGS_listen);
  options.db = absl::GetFlag(FLAGS_db);
  options.backup_dir = absl::GetFlag(FLAGS_backup_dir);
  options.commit_interval = absl::GetFlag(FLAGS_commit_interval);
  options.max_message_bytes = absl::GetFlag(FLAGS_max_message_bytes);
  options.limits.max_entries_per_table = absl::GetFlag(FLAGS_max_entries_per_table);
  options.limits.max_tables = absl::GetFlag(FLAGS_max_tables);
  uint64_t table_bytes = absl::GetFlag(FLAGS_max_table_bytes);
  if (table_bytes == 0) {
    table_bytes = static_cast<uint64_t>(sysconf(_SC_PHYS_PAGES)) *
                  static_cast<uint64_t>(sysconf(_SC_PAGE_SIZE)) / 2;
  }
  options.limits.max_total_entries = table_bytes / 64;
  options.limits.max_producers = absl::GetFlag(FLAGS_max_producers);
  const absl::Duration ttl = absl::GetFlag(FLAGS_producer_ttl);
  options.limits.producer_ttl = ttl == absl::ZeroDuration() ? absl::InfiniteDuration() : ttl;
  options.shutdown_grace = absl::GetFlag(FLAGS_shutdown_grace);
  options.max_streams = absl::GetFlag(FLAGS_max_streams);
  options.max_batches_in_flight = absl::GetFlag(FLAGS_max_batches_in_flight);
  options.max_concurrent_streams = absl::GetFlag(FLAGS_max_concurrent_streams);
  options.stalled_stream_timeout = absl::GetFlag(FLAGS_stalled_stream_timeout);
  options.keepalive_time = absl::GetFlag(FLAGS_keepalive_time);
  options.metrics_listen = absl::GetFlag(FLAGS_metrics_listen);
  options.http_listen = absl::GetFlag(FLAGS_http_listen);
  options.web.allowed_hosts = absl::GetFlag(FLAGS_http_allowed_hosts);
  options.tls_cert = absl::GetFlag(FLAGS_tls_cert);
  options.tls_key = absl::GetFlag(FLAGS_tls_key);
  options.tls_client_ca = absl::GetFlag(FLAGS_tls_client_ca);
  options.tokens = absl::GetFlag(FLAGS_tokens);
  options.allow_insecure_tokens = absl::GetFlag(FLAGS_allow_insecure_tokens);
  options.peer_tls_ca = absl::GetFlag(FLAGS_peer_tls_ca);
  options.peer_token_file = absl::GetFlag(FLAGS_peer_token_file);
  absl::StatusOr<ccbeta::store::EstimatorStore::Synchronous> sync =
      ccbeta::store::EstimatorStore::ParseSynchronous(absl::GetFlag(FLAGS_synchronous));
  if (!sync.ok()) {
    std::fprintf(stderr, "ccbetad: --synchronous: %s\n", std::string(sync.status().message()).c_str());
    return std::nullopt;
  }
  options.synchronous = *sync;
  options.min_log_records = absl::GetFlag(FLAGS_min_log_records);
  options.page_size = absl::GetFlag(FLAGS_page_size);
  if (options.page_size < 512 || options.page_size > 65536 ||
      (options.page_size & (options.page_size - 1)) != 0) {
    std::fprintf(stderr, "ccbetad: --page_size must be a power of two from 512 to 65536, got %d\n",
                 options.page_size);
    return std::nullopt;
  }
  if (!CommitFlagsInBounds(options)) return std::nullopt;
  if (options.max_message_bytes <= 0 ||
      options.max_streams == 0 || options.max_batches_in_flight == 0 ||
      options.limits.max_tables == 0 || options.limits.max_entries_per_table == 0 ||
      options.limits.max_producers == 0 || options.limits.producer_ttl < absl::ZeroDuration() ||
      options.shutdown_grace < absl::ZeroDuration() ||
      options.max_concurrent_streams <= 0 ||
      options.stalled_stream_timeout <= absl::ZeroDuration() ||
      options.keepalive_time <= absl::ZeroDuration()) {
    std::fprintf(stderr,
                 "ccbetad: --max_message_bytes, --max_streams, "
                 "--max_concurrent_streams, --max_batches_in_flight, --stalled_stream_timeout, "
                 "--keepalive_time, --max_tables, --max_entries_per_table and --max_producers "
                 "must be positive, --producer_ttl and --shutdown_grace not negative\n");
    return std::nullopt;
  }

  // A reply's fixed parts and the Lookup and Restore bounds, which subtract
  // them from the limit, need at least this much.
  if (options.max_message_bytes < 4096) {
    std::fprintf(stderr, "ccbetad: --max_message_bytes must be at least 4096\n");
    return std::nullopt;
  }
  if (absl::GetFlag(FLAGS_trim_memory_every) < absl::ZeroDuration()) {
    std::fprintf(stderr, "ccbetad: --trim_memory_every must not be negative\n");
    return std::nullopt;
  }
  return options;
}

// Cluster mode's pieces (issue 21), from the flags.
struct Cluster {
  std::unique_ptr<ccbeta::cluster::EtcdClient> etcd;
  ccbeta::cluster::NodeOptions node;
  int replicas = 2;
  std::optional<ccbeta::cluster::Replicator::Mode> replication;  // none: off
  // Started once the node's id is known to be free.
  std::unique_ptr<ccbeta::cluster::ClusterView> view;
  std::unique_ptr<ccbeta::cluster::TableRouter> router;
  std::unique_ptr<ccbeta::cluster::Replicator> replicator;
  std::unique_ptr<ccbeta::cluster::TableMover> mover;  // with replication only
};

// Whether a flag of cluster mode (besides --etcd) is given.
bool AnyClusterFlag() {
  const ccbeta::cluster::NodeOptions defaults;
  for (const std::string& file :
       {absl::GetFlag(FLAGS_node_id), absl::GetFlag(FLAGS_advertise), absl::GetFlag(FLAGS_etcd_ca),
        absl::GetFlag(FLAGS_etcd_cert), absl::GetFlag(FLAGS_etcd_key),
        absl::GetFlag(FLAGS_peer_tls_ca), absl::GetFlag(FLAGS_peer_token_file)}) {
    if (!file.empty()) return true;
  }
  return absl::GetFlag(FLAGS_etcd_prefix) != defaults.prefix ||
         absl::GetFlag(FLAGS_node_lease) != defaults.lease_ttl ||
         absl::GetFlag(FLAGS_replicas) != 2 || absl::GetFlag(FLAGS_replication) != "sync" ||
         absl::GetFlag(FLAGS_adopt_tables) ||
         absl::GetFlag(FLAGS_replica_timeout) != absl::Seconds(2) ||
         absl::GetFlag(FLAGS_stray_copy_grace) != absl::Seconds(30) ||
         absl::GetFlag(FLAGS_handover_timeout) != absl::Seconds(10);
}

// The cluster's durations are within their bounds; false, having said
// which is not.
bool ClusterDurationsOk() {
  const absl::Duration replica_timeout = absl::GetFlag(FLAGS_replica_timeout);
  if (replica_timeout < absl::Milliseconds(100) || replica_timeout > absl::Hours(1)) {
    std::fprintf(stderr, "ccbetad: --replica_timeout must be 100ms to 1h, not %s\n",
                 absl::FormatDuration(replica_timeout).c_str());
    return false;
  }
  const absl::Duration grace = absl::GetFlag(FLAGS_stray_copy_grace);
  if (grace != absl::ZeroDuration() && (grace < absl::Seconds(1) || grace > absl::Hours(720))) {
    std::fprintf(stderr, "ccbetad: --stray_copy_grace must be 0, or 1s to 720h, not %s\n",
                 absl::FormatDuration(grace).c_str());
    return false;
  }
  const absl::Duration handover = absl::GetFlag(FLAGS_handover_timeout);
  if (handover < absl::ZeroDuration() || handover > absl::Hours(1)) {
    std::fprintf(stderr, "ccbetad: --handover_timeout must be 0 to 1h, not %s\n",
                 absl::FormatDuration(handover).c_str());
    return false;
  }
  return true;
}

// Cluster mode from the flags into `cluster` (left empty without --etcd);
// false, having said why, when they are bad.
bool ClusterFromFlags(std::optional<Cluster>* cluster) {
  const std::vector<std::string> endpoints = absl::GetFlag(FLAGS_etcd);
  ccbeta::cluster::NodeOptions node;
  node.node_id = absl::GetFlag(FLAGS_node_id);
  node.advertise = absl::GetFlag(FLAGS_advertise);
  node.prefix = absl::GetFlag(FLAGS_etcd_prefix);
  node.lease_ttl = absl::GetFlag(FLAGS_node_lease);
  if (endpoints.empty()) {
    if (AnyClusterFlag()) {
      std::fprintf(stderr,
                   "ccbetad: --node_id, --advertise, --etcd_prefix, --etcd_ca, --etcd_cert, "
                   "--etcd_key, --node_lease, --replicas, --replication, --replica_timeout, "
                   "--stray_copy_grace, --handover_timeout, --peer_tls_ca, --peer_token_file and "
                   "--adopt_tables are "
                   "for cluster mode: "
                   "give --etcd too\n");
      return false;
    }
    return true;
  }
  if (absl::Status s = ccbeta::cluster::CheckNodeOptions(node); !s.ok()) {
    std::fprintf(stderr, "ccbetad: %s\n", std::string(s.message()).c_str());
    return false;
  }
  const int32_t replicas = absl::GetFlag(FLAGS_replicas);
  if (replicas < 0 || replicas > 8) {
    std::fprintf(stderr, "ccbetad: --replicas must be 0 to 8, not %d\n", replicas);
    return false;
  }
  const std::string mode = absl::GetFlag(FLAGS_replication);
  std::optional<ccbeta::cluster::Replicator::Mode> replication;
  if (mode == "sync") {
    replication = ccbeta::cluster::Replicator::Mode::kSync;
  } else if (mode == "async") {
    replication = ccbeta::cluster::Replicator::Mode::kAsync;
  } else if (mode != "off") {
    std::fprintf(stderr, "ccbetad: --replication must be sync, async or off, not \"%s\"\n",
                 absl::CEscape(mode).c_str());
    return false;
  }
  if (!ClusterDurationsOk()) return false;
  ccbeta::cluster::EtcdClient::Options options;
  options.endpoints = endpoints;
  const ccbeta::TlsFiles etcd_tls = {"--etcd_ca",   absl::GetFlag(FLAGS_etcd_ca),
                                     "--etcd_cert", absl::GetFlag(FLAGS_etcd_cert),
                                     "--etcd_key",  absl::GetFlag(FLAGS_etcd_key)};
  if (!etcd_tls.ca.empty() || !etcd_tls.cert.empty() || !etcd_tls.key.empty()) {
    absl::StatusOr<std::shared_ptr<grpc::ChannelCredentials>> tls =
        ccbeta::LoadChannelTls(etcd_tls);
    if (!tls.ok()) {
      std::fprintf(stderr, "ccbetad: %s\n", std::string(tls.status().message()).c_str());
      return false;
    }
    options.credentials = *std::move(tls);
  }
  // A renewal must be answered within its period.
  options.timeout = std::min(absl::Seconds(5), node.lease_ttl / 3);
  absl::StatusOr<std::unique_ptr<ccbeta::cluster::EtcdClient>> etcd =
      ccbeta::cluster::EtcdClient::Connect(options);
  if (!etcd.ok()) {
    std::fprintf(stderr, "ccbetad: --etcd: %s\n", std::string(etcd.status().message()).c_str());
    return false;
  }
  *cluster = Cluster{std::move(*etcd), std::move(node), replication ? replicas : 0,
                     replication,      nullptr,         nullptr,
                     nullptr,          nullptr};
  return true;
}

// The node's view of the cluster and its router, which the service asks
// where each table is served.
absl::Status StartRouting(Cluster* cluster, const ccbeta::PeerDialing& peers) {
  absl::StatusOr<std::unique_ptr<ccbeta::cluster::ClusterView>> view =
      ccbeta::cluster::ClusterView::Start(cluster->etcd.get(), cluster->node.prefix);
  if (!view.ok()) return view.status();
  cluster->view = std::move(*view);
  cluster->router = std::make_unique<ccbeta::cluster::TableRouter>(
      cluster->etcd.get(), cluster->view.get(),
      ccbeta::cluster::TableRouter::Options{cluster->node.node_id, cluster->node.prefix,
                                            cluster->replicas, absl::GetFlag(FLAGS_adopt_tables)});
  if (cluster->replication.has_value()) {
    ccbeta::cluster::Replicator::Options options;
    options.node_id = cluster->node.node_id;
    options.mode = *cluster->replication;
    options.replica_timeout = absl::GetFlag(FLAGS_replica_timeout);
    options.stray_grace = absl::GetFlag(FLAGS_stray_copy_grace);
    options.etcd = cluster->etcd.get();
    options.prefix = cluster->node.prefix;
    options.may_serve = [router = cluster->router.get()] { return router->MayServe().ok(); };
    options.peer_credentials = peers.credentials;
    options.peer_authorization = peers.authorization;
    cluster->replicator =
        std::make_unique<ccbeta::cluster::Replicator>(cluster->view.get(), options);
    cluster->mover = std::make_unique<ccbeta::cluster::TableMover>(
        cluster->etcd.get(), cluster->view.get(), cluster->router.get(), cluster->replicator.get(),
        ccbeta::cluster::TableMover::Options{cluster->node.node_id, cluster->node.prefix,
                                             absl::GetFlag(FLAGS_replica_timeout),
                                             cluster->replicas});
    cluster->router->SetMover(cluster->mover.get());
  }
  return absl::OkStatus();
}

// Another node holding the id is configuration (2); etcd not answering may
// pass (1: the unit starts it again).
int JoinExitCode(const absl::Status& status) {
  return absl::IsAlreadyExists(status) || absl::IsInvalidArgument(status) ? 2 : 1;
}

// Before the database is touched: how to reach the other nodes, an id a
// live node holds, or an etcd that does not answer; then the routing, into
// `options`. The exit code if the node cannot join, 0 if it can.
int PrepareCluster(Cluster* cluster, ccbeta::ServerOptions* options) {
  absl::StatusOr<ccbeta::PeerDialing> peers =
      ccbeta::LoadPeerDialing(*options, cluster->node.advertise);
  if (!peers.ok()) {
    std::fprintf(stderr, "ccbetad: %s\n", std::string(peers.status().message()).c_str());
    return 2;
  }
  if (!peers->warning.empty()) {
    std::fprintf(stderr, "ccbetad: warning: %s\n", peers->warning.c_str());
  }
  if (absl::Status free =
          ccbeta::cluster::NodeRegistration::CheckFree(*cluster->etcd, cluster->node);
      !free.ok()) {
    std::fprintf(stderr, "ccbetad: cannot join the cluster: %s\n",
                 std::string(free.message()).c_str());
    return JoinExitCode(free);
  }
  if (absl::Status routing = StartRouting(cluster, *peers); !routing.ok()) {
    std::fprintf(stderr, "ccbetad: cannot join the cluster: %s\n",
                 std::string(routing.message()).c_str());
    return 1;
  }
  options->router = cluster->router.get();
  options->replication = cluster->replicator.get();
  return 0;
}

// What the operator reads at start, on stderr and in systemctl status.
void Announce(const ccbeta::CcbetaServer& server, const ccbeta::ServerOptions& options) {
  const std::string where = server.port() != 0 && options.listen.rfind("unix:", 0) != 0
                              ? absl::StrCat(options.listen, " (port ", server.port(), ")")
                              : options.listen;
  std::fprintf(stderr, "ccbetad: serving on %s%s, database %s: %s\n", where.c_str(),
               options.tls_cert.empty()        ? ""
               : options.tls_client_ca.empty() ? " (TLS)"
                                               : " (mutual TLS)",
               options.db.c_str(), server.startup_summary().c_str());
  if (!server.warning().empty()) {
    std::fprintf(stderr, "ccbetad: warning: %s\n", server.warning().c_str());
  }
  if (!options.metrics_listen.empty()) {
    std::fprintf(stderr, "ccbetad: metrics on %s (port %d)\n",
                 server.metrics_url().c_str(), server.metrics_port());
  }
  if (!options.http_listen.empty()) {
    std::fprintf(stderr, "ccbetad: web view on %s (port %d)\n", server.http_url().c_str(),
                 server.http_port());
  }
  std::fflush(stderr);
  ccbeta::systemd::NotifyReady(absl::StrCat("serving on ", where, ", ",
                                            server.startup_summary()));
}

// Serves until SIGTERM or SIGINT, with the memory trimmer and the
// watchdog's self-check beside it; then the orderly stop. The exit code.
int ServeUntilSignalled(ccbeta::CcbetaServer& server,
                        ccbeta::cluster::NodeRegistration* registration,
                        ccbeta::cluster::TableRouter* router, ccbeta::cluster::TableMover* mover) {
  absl::Notification stop_watching;
  std::thread trimmer;
  if (const absl::Duration every = absl::GetFlag(FLAGS_trim_memory_every);
      every > absl::ZeroDuration()) {
    trimmer = std::thread(TrimMemory, every, &stop_watching);
  }
  std::thread watchdog;
  if (const absl::Duration interval = ccbeta::systemd::WatchdogInterval();
      interval > absl::ZeroDuration()) {
    watchdog = std::thread(WatchSelf, server.InProcessChannel(), interval, &stop_watching);
  }

  char byte;
  while (read(g_wake_pipe[0], &byte, 1) < 0 && errno == EINTR) {
  }
  ccbeta::systemd::NotifyStopping();
  // Its tables to in-sync replicas first, while it still holds its lease
  // (the watchdog fed meanwhile): a switchover each, not an election.
  if (mover != nullptr && !g_displaced.load() &&
      absl::GetFlag(FLAGS_handover_timeout) > absl::ZeroDuration()) {
    std::fprintf(stderr, "ccbetad: stopping: handing this node's tables over\n");
    const int moved = mover->HandOver(absl::Now() + absl::GetFlag(FLAGS_handover_timeout));
    std::fprintf(stderr, "ccbetad: stopping: %d tables handed over\n", moved);
  }
  stop_watching.Notify();
  if (watchdog.joinable()) watchdog.join();
  if (trimmer.joinable()) trimmer.join();
  std::fprintf(stderr, "ccbetad: shutting down\n");
  // Out of the cluster first: clients stop being sent here.
  if (registration != nullptr) {
    if (absl::Status left = registration->Stop(); !left.ok()) {
      std::fprintf(stderr,
                   "ccbetad: could not revoke the node's lease (it lapses by itself): %s\n",
                   left.ToString().c_str());
    }
  }
  // Placements asked for finish; later ones are refused (the server stops
  // before the router goes).
  if (router != nullptr) router->Stop();
  const absl::Status final_commit = server.Shutdown();
  if (!final_commit.ok()) {
    std::fprintf(stderr, "ccbetad: final commit failed: %s\n", final_commit.ToString().c_str());
    return 3;
  }
  if (g_displaced.load()) {
    std::fprintf(stderr, "ccbetad: stopped: another node has this node's id\n");
    return 2;
  }
  std::fprintf(stderr, "ccbetad: stopped cleanly\n");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  ccbeta::SkipMutexDeadlockChecks();
  absl::SetProgramUsageMessage("ccbeta estimator server: ccbetad --listen=ADDR --db=FILE");
  ccbeta::ParseServiceFlags(argc, argv);  // bad configuration: exit 2
  gpr_set_log_function(LogGrpc);
  std::optional<ccbeta::ServerOptions> options = OptionsFromFlags();
  if (!options.has_value()) return 2;
  std::optional<Cluster> cluster;
  if (!ClusterFromFlags(&cluster)) return 2;
  if (cluster.has_value()) {
    if (int refused = PrepareCluster(&*cluster, &*options); refused != 0) return refused;
  }

  if (pipe(g_wake_pipe) != 0) {
    std::perror("ccbetad: pipe");
    return 1;
  }
  struct sigaction action = {};
  action.sa_handler = OnSignal;
  sigemptyset(&action.sa_mask);
  sigaction(SIGTERM, &action, nullptr);
  sigaction(SIGINT, &action, nullptr);
  signal(SIGPIPE, SIG_IGN);

  absl::StatusOr<std::unique_ptr<ccbeta::CcbetaServer>> server =
      ccbeta::CcbetaServer::Start(*options);
  if (!server.ok()) {
    std::fprintf(stderr, "ccbetad: %s\n", std::string(server.status().message()).c_str());
    const bool unexpected =
        absl::IsInternal(server.status()) || absl::IsUnknown(server.status());
    return unexpected ? 1 : 2;
  }
  // Registered once it serves: a client that finds the node reaches it.
  std::unique_ptr<ccbeta::cluster::NodeRegistration> registration;
  if (cluster.has_value()) {
    absl::StatusOr<std::unique_ptr<ccbeta::cluster::NodeRegistration>> joined =
        ccbeta::cluster::NodeRegistration::Start(
            cluster->etcd.get(), cluster->node, [](const absl::Status&) {
              // Stopped as by a signal (the stop is the same), exit 2.
              g_displaced.store(true);
              const char byte = 1;
              ssize_t ignored = write(g_wake_pipe[1], &byte, 1);
              (void)ignored;
            });
    if (!joined.ok()) {
      std::fprintf(stderr, "ccbetad: cannot join the cluster: %s\n",
                   std::string(joined.status().message()).c_str());
      cluster->router->Stop();
      (*server)->Shutdown().IgnoreError();
      return JoinExitCode(joined.status());
    }
    registration = std::move(*joined);
    cluster->router->SetRegistration(registration.get());
    // (Serving, registered: a drained node's tables may move now.)
    if (cluster->mover != nullptr) cluster->mover->StartDraining();
    std::fprintf(stderr, "ccbetad: cluster node %s, registered in etcd as %s (lease %lld, %s)\n",
                 cluster->node.node_id.c_str(), ccbeta::cluster::NodeKey(cluster->node).c_str(),
                 static_cast<long long>(registration->lease()),
                 absl::FormatDuration(cluster->node.lease_ttl).c_str());
  }
  Announce(**server, *options);
  return ServeUntilSignalled(**server, registration.get(),
                             cluster.has_value() ? cluster->router.get() : nullptr,
                             cluster.has_value() ? cluster->mover.get() : nullptr);
}
