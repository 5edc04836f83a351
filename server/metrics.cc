#include "server/metrics.h"

#include <sys/stat.h>

#include <exception>

#include "absl/strings/str_cat.h"
#include "prometheus/collectable.h"
#include "prometheus/counter.h"
#include "prometheus/exposer.h"
#include "prometheus/histogram.h"
#include "prometheus/registry.h"
#include "server/web/http_listen.h"

namespace ccbeta {
namespace {

// Tables, streams and the database's size, read when Prometheus scrapes.
class Snapshot final : public prometheus::Collectable {
 public:
  Snapshot(const EstimatorRegistry* registry, std::string db_path,
           std::function<size_t()> open_streams)
      : registry_(registry), db_path_(std::move(db_path)), open_streams_(std::move(open_streams)) {}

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
    prometheus::MetricFamily bytes{"ccbeta_database_bytes",
                                   "Size of the database file and its write-ahead log",
                                   MetricType::Gauge, {}};
    double size = 0;
    for (const std::string& f : {db_path_, db_path_ + "-wal"}) {
      struct stat st;
      if (::stat(f.c_str(), &st) == 0) size += static_cast<double>(st.st_size);
    }
    bytes.metric.emplace_back().gauge.value = size;
    return {count, entries, updates, streams, bytes};
  }

 private:
  const EstimatorRegistry* const registry_;
  const std::string db_path_;
  const std::function<size_t()> open_streams_;
};

// 10 us to ~10 s, by factors of about 2.5.
prometheus::Histogram::BucketBoundaries Seconds() {
  return {1e-5, 2.5e-5, 1e-4, 2.5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 1, 2.5, 10};
}

}  // namespace

absl::StatusOr<std::unique_ptr<ServerMetrics>> ServerMetrics::Start(
    const std::string& listen, const EstimatorRegistry* registry, const std::string& db_path,
    std::function<size_t()> open_streams) {
  std::unique_ptr<ServerMetrics> m(new ServerMetrics());
  absl::StatusOr<std::vector<web::ListenAddress>> addresses = web::ParseListenList(listen);
  if (!addresses.ok()) {
    return absl::InvalidArgumentError(
        absl::StrCat("--metrics_listen: ", addresses.status().message()));
  }
  try {
    // Four workers, each held by a slow client for at most 10 s: a scrape
    // gets through unless four clients stall it at once (docs/SECURITY.md).
    m->exposer_ = std::make_unique<prometheus::Exposer>(
        web::CivetOptions(*addresses, /*threads=*/4, /*request_timeout_ms=*/10000));
  } catch (const std::exception& e) {
    return absl::UnavailableError(
        absl::StrCat("cannot serve metrics on ", listen, ": ", e.what()));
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
  auto snapshot = std::make_shared<Snapshot>(registry, db_path, std::move(open_streams));
  m->exposer_->RegisterCollectable(m->metrics_);
  m->exposer_->RegisterCollectable(snapshot);
  m->snapshot_ = snapshot;
  return m;
}

ServerMetrics::~ServerMetrics() = default;

void ServerMetrics::StopServing() { exposer_.reset(); }

int ServerMetrics::port() const {
  if (exposer_ == nullptr) return 0;
  const std::vector<int> ports = exposer_->GetListeningPorts();
  return ports.empty() ? 0 : ports.front();
}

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
}

}  // namespace ccbeta
