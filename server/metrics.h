// ccbetad's metrics for operators, in Prometheus' text format over HTTP
// (`--metrics_listen`), through Debian's prometheus-cpp:
//   ccbeta_tables, ccbeta_table_entries{table}, ccbeta_table_updates_total{table}
//   ccbeta_update_streams                    open Update streams
//   ccbeta_producers                         producers remembered
//   ccbeta_producers_expired_total           forgotten after --producer_ttl
//   ccbeta_database_bytes                    the database file and its WAL
//   ccbeta_batches_total{outcome}            applied, duplicate, rejected
//   ccbeta_updates_total                     pairs in applied batches
//   ccbeta_batch_apply_seconds               validating and applying one batch
//   ccbeta_commit_seconds                    one group commit's transaction
//   ccbeta_durable_lag_seconds               an upper bound on how long an update
//                                            waited to be durable, per commit
// In cluster mode (issue 21), read at each scrape:
//   ccbeta_cluster_primary_tables            tables this node serves
//   ccbeta_cluster_replica_tables            copies it holds of tables served elsewhere
//   ccbeta_replication_lag_seconds{table,replica}
//                                            of the tables it serves (Locate's replica_lag)
// Table figures are read from the registry when scraped; the rest are
// counted as they happen. Served by `web::HttpServer` (the web view's
// event-driven server): GET /metrics, anything else 404.

#ifndef CCBETA_SERVER_METRICS_H_
#define CCBETA_SERVER_METRICS_H_

#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "core/registry.h"
#include "server/service/estimators_service.h"
#include "server/store/group_committer.h"

namespace prometheus {
class Collectable;
class Counter;
class Gauge;
class Histogram;
class Registry;
}  // namespace prometheus

namespace ccbeta::web {
class HttpServer;
}  // namespace ccbeta::web

namespace ccbeta {

// A cluster node's figures, read at each scrape.
struct ClusterFigures {
  size_t primary_tables = 0;
  size_t replica_tables = 0;
  struct Lag {
    std::string table, replica;
    double seconds = 0;
  };
  std::vector<Lag> lag;
  // Replication streams refused for their token (service::Replication).
  uint64_t refused_replication_streams = 0;
  // Stray copies deleted (service::Replication).
  uint64_t deleted_stray_copies = 0;
};

class ServerMetrics {
 public:
  // Serves on `listen` ("127.0.0.1:9464"). `registry` must outlive this;
  // `open_streams` is asked at each scrape; a connection idle for
  // `idle_timeout_seconds`, or whose request's headers take longer, is
  // closed; `Host` and `Origin` must pass the web
  // view's rule with `allowed_hosts` (http_listen.h: a page reached through
  // a rebound name reads no table names); `cluster` (cluster mode) is asked
  // at each scrape. Unavailable if it cannot bind.
  static absl::StatusOr<std::unique_ptr<ServerMetrics>> Start(
      const std::string& listen, const EstimatorRegistry* registry, const std::string& db_path,
      std::function<size_t()> open_streams, unsigned idle_timeout_seconds = 10,
      std::vector<std::string> allowed_hosts = {},
      std::function<ClusterFigures()> cluster = nullptr);
  ~ServerMetrics();

  // The hooks for the service and the committer.
  void OnBatch(absl::Duration apply, int pairs, service::EstimatorsService::BatchOutcome outcome);
  void OnCommit(const store::GroupCommitter::CommitStats& stats);
  void SetDatabaseWritable(bool writable);

  // The bound port (for --metrics_listen=...:0); 0 once stopped.
  int port() const;
  // Stops serving scrapes (the hooks keep counting).
  void StopServing();

 private:
  // The entry log's gauges (ccbeta_log_*), set by OnCommit.
  void RegisterLogGauges();
  ServerMetrics() = default;
  // The text of every metric now.
  std::string Scrape() const;

  std::shared_ptr<prometheus::Registry> metrics_;
  std::shared_ptr<prometheus::Collectable> snapshot_;  // the scrape-time figures
  std::unique_ptr<web::HttpServer> http_;
  prometheus::Counter* applied_ = nullptr;
  prometheus::Counter* duplicate_ = nullptr;
  prometheus::Counter* rejected_ = nullptr;
  prometheus::Counter* updates_ = nullptr;
  prometheus::Gauge* writable_ = nullptr;
  prometheus::Histogram* apply_seconds_ = nullptr;
  prometheus::Histogram* commit_seconds_ = nullptr;
  prometheus::Histogram* lag_seconds_ = nullptr;
  prometheus::Gauge* log_records_ = nullptr;
  prometheus::Gauge* log_rows_ = nullptr;
  prometheus::Gauge* log_sweeps_ = nullptr;
  prometheus::Gauge* log_folded_ = nullptr;
};

}  // namespace ccbeta

#endif  // CCBETA_SERVER_METRICS_H_
