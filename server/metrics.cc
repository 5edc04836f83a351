#include "server/metrics.h"

#include <sys/stat.h>

#include <sstream>
#include <vector>

#include "absl/strings/str_cat.h"
#include "prometheus/collectable.h"
#include "prometheus/counter.h"
#include "prometheus/gauge.h"
#include "prometheus/histogram.h"
#include "prometheus/registry.h"
#include "prometheus/text_serializer.h"
#include "server/web/http_listen.h"
#include "server/web/http_server.h"

namespace ccbeta {
namespace {

// Tables, streams and the database's size, read when Prometheus scrapes.
class Snapshot final : public prometheus::Collectable {
 public:
  Snapshot(const EstimatorRegistry* registry, std::string db_path,
           std::function<size_t()> open_streams, std::function<ClusterFigures()> cluster)
      : registry_(registry),
        db_path_(std::move(db_path)),
        open_streams_(std::move(open_streams)),
        cluster_(std::move(cluster)) {}

  std::vector<prometheus::MetricFamily> Collect() const override {
    using prometheus::MetricType;
    const std::vector<TableInfo> tables = registry_->ListTables();
    prometheus::MetricFamily count{"ccbeta_tables", "Estimator tables", MetricType::Gauge, {}};
    count.metric.emplace_back().gauge.value = static_cast<double>(tables.size());
    prometheus::MetricFamily entries{"ccbeta_table_entries", "Entries of each table",
                                     MetricType::Gauge, {}};
    prometheus::MetricFamily updates{"ccbeta_table_updates_total",
                                     "Updates applied to each table since it was created or reset",
                                     MetricType::Counter, {}};
    for (const TableInfo& t : tables) {
      prometheus::ClientMetric& e = entries.metric.emplace_back();
      e.label = {{"table", t.config.name}};
      e.gauge.value = static_cast<double>(t.entries);
      prometheus::ClientMetric& u = updates.metric.emplace_back();
      u.label = {{"table", t.config.name}};
      u.counter.value = static_cast<double>(t.total_updates);
    }
    prometheus::MetricFamily streams{"ccbeta_update_streams", "Open Update streams",
                                     MetricType::Gauge, {}};
    streams.metric.emplace_back().gauge.value = static_cast<double>(open_streams_());
    prometheus::MetricFamily producers{"ccbeta_producers",
                                       "Producers the server remembers (for exactly once)",
                                       MetricType::Gauge, {}};
    producers.metric.emplace_back().gauge.value = static_cast<double>(registry_->producers());
    prometheus::MetricFamily expired{"ccbeta_producers_expired_total",
                                     "Producers forgotten after --producer_ttl idle",
                                     MetricType::Counter, {}};
    expired.metric.emplace_back().counter.value =
        static_cast<double>(registry_->producers_expired());
    prometheus::MetricFamily bytes{"ccbeta_database_bytes",
                                   "Size of the database file and its write-ahead log",
                                   MetricType::Gauge, {}};
    double size = 0;
    for (const std::string& f : {db_path_, db_path_ + "-wal"}) {
      struct stat st;
      if (::stat(f.c_str(), &st) == 0) size += static_cast<double>(st.st_size);
    }
    bytes.metric.emplace_back().gauge.value = size;
    std::vector<prometheus::MetricFamily> out = {count,     entries, updates, streams,
                                                 producers, expired, bytes};
    if (cluster_) Cluster(cluster_(), &out);
    return out;
  }

 private:
  static void Cluster(const ClusterFigures& figures, std::vector<prometheus::MetricFamily>* out) {
    using prometheus::MetricType;
    prometheus::MetricFamily& primary =
        out->emplace_back(prometheus::MetricFamily{"ccbeta_cluster_primary_tables",
                                                   "Tables this node serves, as their primary",
                                                   MetricType::Gauge,
                                                   {}});
    primary.metric.emplace_back().gauge.value = static_cast<double>(figures.primary_tables);
    prometheus::MetricFamily& replica = out->emplace_back(
        prometheus::MetricFamily{"ccbeta_cluster_replica_tables",
                                 "Tables served by other nodes that this node holds a copy of",
                                 MetricType::Gauge,
                                 {}});
    replica.metric.emplace_back().gauge.value = static_cast<double>(figures.replica_tables);
    prometheus::MetricFamily& lag = out->emplace_back(prometheus::MetricFamily{
        "ccbeta_replication_lag_seconds",
        "How long the oldest update a replica has not acknowledged has waited, per table this "
        "node serves and replica",
        MetricType::Gauge,
        {}});
    for (const ClusterFigures::Lag& l : figures.lag) {
      prometheus::ClientMetric& m = lag.metric.emplace_back();
      m.label = {{"table", l.table}, {"replica", l.replica}};
      m.gauge.value = l.seconds;
    }
    prometheus::MetricFamily& refused = out->emplace_back(prometheus::MetricFamily{
        "ccbeta_replication_streams_refused_total",
        "Replication streams this node refused for their token (none, unknown, or not an admin "
        "token without a table prefix): forged or misconfigured peers",
        MetricType::Counter,
        {}});
    refused.metric.emplace_back().counter.value =
        static_cast<double>(figures.refused_replication_streams);
    prometheus::MetricFamily& strays = out->emplace_back(prometheus::MetricFamily{
        "ccbeta_stray_copies_deleted_total",
        "Copies of tables placed on other nodes only (moved or drained away) that this node "
        "deleted after --stray_copy_grace",
        MetricType::Counter,
        {}});
    strays.metric.emplace_back().counter.value = static_cast<double>(figures.deleted_stray_copies);
  }

  const EstimatorRegistry* const registry_;
  const std::string db_path_;
  const std::function<size_t()> open_streams_;
  const std::function<ClusterFigures()> cluster_;
};

// 10 us to ~10 s, by factors of about 2.5.
prometheus::Histogram::BucketBoundaries Seconds() {
  return {1e-5, 2.5e-5, 1e-4, 2.5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 1, 2.5, 10};
}

}  // namespace

void ServerMetrics::RegisterLogGauges() {
  auto gauge = [this](const char* name, const char* help) {
    return &prometheus::BuildGauge().Name(name).Help(help).Register(*metrics_).Add({});
  };
  log_records_ = gauge("ccbeta_log_records",
                       "Records (72 bytes each) in the database's entry log after the last "
                       "commit: about 0.7 times the tables' entries at most, more after a burst "
                       "faster than folding");
  log_rows_ = gauge("ccbeta_log_rows", "Rows of the entry log after the last commit");
  log_sweeps_ = gauge("ccbeta_log_fold_sweeps",
                      "Fold sweeps round every table's chunks completed since the start");
  log_folded_ =
      gauge("ccbeta_log_folded_chunks", "Chunks rewritten whole by fold slices since the start");
}

absl::StatusOr<std::unique_ptr<ServerMetrics>> ServerMetrics::Start(
    const std::string& listen, const EstimatorRegistry* registry, const std::string& db_path,
    std::function<size_t()> open_streams, unsigned idle_timeout_seconds,
    std::vector<std::string> allowed_hosts, std::function<ClusterFigures()> cluster) {
  std::unique_ptr<ServerMetrics> m(new ServerMetrics());
  absl::StatusOr<std::vector<web::ListenAddress>> addresses = web::ParseListenList(listen);
  if (!addresses.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--metrics_listen: ", addresses.status().message()));
  }
  m->metrics_ = std::make_shared<prometheus::Registry>();
  auto& batches = prometheus::BuildCounter()
                      .Name("ccbeta_batches_total")
                      .Help("Update batches received, by outcome")
                      .Register(*m->metrics_);
  m->applied_ = &batches.Add({{"outcome", "applied"}});
  m->duplicate_ = &batches.Add({{"outcome", "duplicate"}});
  m->rejected_ = &batches.Add({{"outcome", "rejected"}});
  m->updates_ = &prometheus::BuildCounter()
                     .Name("ccbeta_updates_total")
                     .Help("Pairs in applied batches")
                     .Register(*m->metrics_)
                     .Add({});
  m->apply_seconds_ = &prometheus::BuildHistogram()
                           .Name("ccbeta_batch_apply_seconds")
                           .Help("Validating and applying one update batch")
                           .Register(*m->metrics_)
                           .Add({}, Seconds());
  m->commit_seconds_ = &prometheus::BuildHistogram()
                            .Name("ccbeta_commit_seconds")
                            .Help("One group commit's transaction, fsync included")
                            .Register(*m->metrics_)
                            .Add({}, Seconds());
  m->lag_seconds_ = &prometheus::BuildHistogram()
                         .Name("ccbeta_durable_lag_seconds")
                         .Help("Per commit, an upper bound on how long an update in it waited "
                               "to be durable")
                         .Register(*m->metrics_)
                         .Add({}, Seconds());
  m->RegisterLogGauges();
  m->writable_ = &prometheus::BuildGauge()
                      .Name("ccbeta_database_writable")
                      .Help("1 while commits succeed, 0 after one failed (a full disk) until "
                            "one succeeds again")
                      .Register(*m->metrics_)
                      .Add({});
  m->writable_->Set(1);
  m->snapshot_ =
      std::make_shared<Snapshot>(registry, db_path, std::move(open_streams), std::move(cluster));
  // One scrape at a time is plenty; idle or half-sent connections cost no
  // thread (http_server.h).
  web::HttpServer::Options http;
  http.threads = 1;
  http.connection_limit = 256;
  http.per_ip_limit = 32;
  http.idle_timeout_seconds = idle_timeout_seconds;
  http.header_timeout_seconds = idle_timeout_seconds;
  const ServerMetrics* raw = m.get();
  absl::StatusOr<std::unique_ptr<web::HttpServer>> server = web::HttpServer::Start(
      *addresses,
      [raw, allowed = std::move(allowed_hosts)](const web::HttpRequest& r) -> web::HttpResponse {
        if (!web::HostAllowed(r.host, allowed) || !web::OriginAllowed(r.origin, allowed)) {
          return {403, "text/plain", "this Host or Origin is not allowed (--http_allowed_hosts)\n"};
        }
        if (r.path != "/metrics") return {404, "text/plain", "try /metrics\n"};
        if (r.method != "GET" && r.method != "HEAD") return {405, "text/plain", "GET only\n"};
        return {200, "text/plain; version=0.0.4; charset=utf-8", raw->Scrape()};
      },
      http);
  if (!server.ok()) {
    return absl::UnavailableError(
        absl::StrCat("cannot serve metrics on ", listen, ": ", server.status().message()));
  }
  m->http_ = *std::move(server);
  return m;
}

std::string ServerMetrics::Scrape() const {
  std::vector<prometheus::MetricFamily> families = metrics_->Collect();
  std::vector<prometheus::MetricFamily> figures = snapshot_->Collect();
  families.insert(families.end(), figures.begin(), figures.end());
  std::ostringstream out;
  prometheus::TextSerializer().Serialize(out, families);
  return out.str();
}

ServerMetrics::~ServerMetrics() = default;

void ServerMetrics::StopServing() { http_.reset(); }

void ServerMetrics::SetDatabaseWritable(bool writable) { writable_->Set(writable ? 1 : 0); }

int ServerMetrics::port() const { return http_ == nullptr ? 0 : http_->port(); }

void ServerMetrics::OnBatch(absl::Duration apply, int pairs,
                            service::EstimatorsService::BatchOutcome outcome) {
  using Outcome = service::EstimatorsService::BatchOutcome;
  (outcome == Outcome::kApplied     ? applied_
   : outcome == Outcome::kDuplicate ? duplicate_
                                    : rejected_)
      ->Increment();
  if (outcome == Outcome::kApplied) updates_->Increment(pairs);
  apply_seconds_->Observe(absl::ToDoubleSeconds(apply));
}

void ServerMetrics::OnCommit(const store::GroupCommitter::CommitStats& stats) {
  commit_seconds_->Observe(absl::ToDoubleSeconds(stats.write));
  lag_seconds_->Observe(absl::ToDoubleSeconds(stats.lag_bound));
  log_records_->Set(static_cast<double>(stats.log.records));
  log_rows_->Set(static_cast<double>(stats.log.rows));
  log_sweeps_->Set(static_cast<double>(stats.log.sweeps));
  log_folded_->Set(static_cast<double>(stats.log.folded));
}

}  // namespace ccbeta
