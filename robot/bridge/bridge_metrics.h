// ccbeta-bridge's metrics for operators, in Prometheus' text format
// (`--metrics_listen`):
//   ccbeta_bridge_periods_total, ccbeta_bridge_walking_periods_total
//   ccbeta_bridge_deadline_misses_total
//   ccbeta_bridge_faults_total{kind}        ccbetad, board, port, mouse
//   ccbeta_bridge_returns_total             handed to ccbetad (applied or kept)
//   ccbeta_bridge_forward_cm_total          as the mouse measured it
//   ccbeta_bridge_board_retries_total, ccbeta_bridge_board_bad_frames_total
//   ccbeta_bridge_period_work_seconds       one period's work (the loop's own time)
//   ccbeta_bridge_period_seconds            the configured period
//   ccbeta_bridge_undurable_batches         applied, not yet reported durable
//   ccbeta_bridge_retained_bytes            returns kept to resend until durable

#ifndef CCBETA_ROBOT_BRIDGE_BRIDGE_METRICS_H_
#define CCBETA_ROBOT_BRIDGE_BRIDGE_METRICS_H_

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "robot/bridge/bridge.h"

namespace ccbeta::bridge {

class BridgeMetrics {
 public:
  static absl::StatusOr<std::unique_ptr<BridgeMetrics>> Start(const std::string& listen,
                                                              absl::Duration period);
  ~BridgeMetrics();
  // After each period (from Bridge's on_period), on the loop's thread.
  void Update(const BridgeStats& stats, absl::Duration work);
  int port() const;

 private:
  struct Impl;
  explicit BridgeMetrics(std::unique_ptr<Impl> impl);
  std::unique_ptr<Impl> impl_;
  BridgeStats last_;  // what the counters already hold
};

}  // namespace ccbeta::bridge

#endif  // CCBETA_ROBOT_BRIDGE_BRIDGE_METRICS_H_
