#include "robot/bridge/bridge_metrics.h"

#include <exception>

#include "absl/strings/str_cat.h"
#include "prometheus/counter.h"
#include "prometheus/exposer.h"
#include "prometheus/gauge.h"
#include "prometheus/histogram.h"
#include "prometheus/registry.h"

namespace ccbeta::bridge {

struct BridgeMetrics::Impl {
  std::unique_ptr<prometheus::Exposer> exposer;
  std::shared_ptr<prometheus::Registry> registry = std::make_shared<prometheus::Registry>();
  prometheus::Counter* periods = nullptr;
  prometheus::Counter* walking = nullptr;
  prometheus::Counter* misses = nullptr;
  prometheus::Counter* faults[4] = {};
  prometheus::Counter* returns = nullptr;
  prometheus::Counter* forward = nullptr;
  prometheus::Counter* retries = nullptr;
  prometheus::Counter* bad_frames = nullptr;
  prometheus::Histogram* work = nullptr;
  prometheus::Gauge* undurable = nullptr;
  prometheus::Gauge* retained_bytes = nullptr;
};

namespace {

prometheus::Counter* Counter(prometheus::Registry& r, const std::string& name,
                             const std::string& help) {
  return &prometheus::BuildCounter().Name(name).Help(help).Register(r).Add({});
}

void Add(prometheus::Counter* c, double now, double before) {
  if (now > before) c->Increment(now - before);
}

}  // namespace

BridgeMetrics::BridgeMetrics(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
BridgeMetrics::~BridgeMetrics() = default;

absl::StatusOr<std::unique_ptr<BridgeMetrics>> BridgeMetrics::Start(const std::string& listen,
                                                                    absl::Duration period) {
  auto impl = std::make_unique<Impl>();
  try {
    impl->exposer = std::make_unique<prometheus::Exposer>(listen, 1);
  } catch (const std::exception& e) {
    return absl::UnavailableError(absl::StrCat("cannot serve metrics on ", listen, ": ", e.what()));
  }
  prometheus::Registry& r = *impl->registry;
  impl->periods = Counter(r, "ccbeta_bridge_periods_total", "Control periods run");
  impl->walking = Counter(r, "ccbeta_bridge_walking_periods_total",
                          "Control periods spent learning (not in the safe state)");
  impl->misses = Counter(r, "ccbeta_bridge_deadline_misses_total",
                         "Periods whose work overran the next period's start");
  auto& faults = prometheus::BuildCounter()
                     .Name("ccbeta_bridge_faults_total")
                     .Help("Faults that put the robot in its safe state, by kind")
                     .Register(r);
  const char* kinds[] = {"ccbetad", "board", "port", "mouse"};
  for (int i = 0; i < 4; ++i) impl->faults[i] = &faults.Add({{"kind", kinds[i]}});
  impl->returns = Counter(r, "ccbeta_bridge_returns_total",
                          "Returns handed to ccbetad (applied, or kept until it is back)");
  impl->forward = Counter(r, "ccbeta_bridge_forward_cm_total",
                          "Forward travel while walking, as the mouse measured it");
  impl->retries = Counter(r, "ccbeta_bridge_board_retries_total",
                          "Board requests sent again after silence or a garbled reply");
  impl->bad_frames = Counter(r, "ccbeta_bridge_board_bad_frames_total",
                             "Board replies that failed their checksum");
  impl->work = &prometheus::BuildHistogram()
                    .Name("ccbeta_bridge_period_work_seconds")
                    .Help("One control period's work")
                    .Register(r)
                    .Add({}, prometheus::Histogram::BucketBoundaries{
                                 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1,
                                 0.25, 0.5, 1});
  impl->undurable = &prometheus::BuildGauge()
                         .Name("ccbeta_bridge_undurable_batches")
                         .Help("Batches ccbetad has applied and not yet reported durable")
                         .Register(r)
                         .Add({});
  impl->retained_bytes = &prometheus::BuildGauge()
                              .Name("ccbeta_bridge_retained_bytes")
                              .Help("Returns kept to resend until ccbetad reports them "
                                    "durable, in bytes (bounded: the stream waits at "
                                    "its bound)")
                              .Register(r)
                              .Add({});
  prometheus::BuildGauge()
      .Name("ccbeta_bridge_period_seconds")
      .Help("The configured control period")
      .Register(r)
      .Add({})
      .Set(absl::ToDoubleSeconds(period));
  impl->exposer->RegisterCollectable(impl->registry);
  return std::unique_ptr<BridgeMetrics>(new BridgeMetrics(std::move(impl)));
}

int BridgeMetrics::port() const {
  const std::vector<int> ports = impl_->exposer->GetListeningPorts();
  return ports.empty() ? 0 : ports.front();
}

void BridgeMetrics::Update(const BridgeStats& s, absl::Duration work) {
  Impl& m = *impl_;
  Add(m.periods, static_cast<double>(s.periods), static_cast<double>(last_.periods));
  Add(m.walking, static_cast<double>(s.walking), static_cast<double>(last_.walking));
  Add(m.misses, static_cast<double>(s.deadline_misses), static_cast<double>(last_.deadline_misses));
  const int64_t now[4] = {s.server_faults, s.board_faults, s.port_faults, s.mouse_faults};
  const int64_t before[4] = {last_.server_faults, last_.board_faults, last_.port_faults,
                             last_.mouse_faults};
  for (int i = 0; i < 4; ++i) {
    Add(m.faults[i], static_cast<double>(now[i]), static_cast<double>(before[i]));
  }
  Add(m.returns, static_cast<double>(s.pairs), static_cast<double>(last_.pairs));
  Add(m.forward, s.forward_cm, last_.forward_cm);
  Add(m.retries, static_cast<double>(s.board_retries), static_cast<double>(last_.board_retries));
  Add(m.bad_frames, static_cast<double>(s.board_bad_frames),
      static_cast<double>(last_.board_bad_frames));  // backward travel is not counted back
  m.work->Observe(absl::ToDoubleSeconds(work));
  m.undurable->Set(static_cast<double>(s.undurable_batches));
  m.retained_bytes->Set(static_cast<double>(s.retained_bytes));
  last_ = s;
}

}  // namespace ccbeta::bridge
