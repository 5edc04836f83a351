// `QStore` is a learner's Q-table of `states` x `actions` estimates, read
// one at a time and updated in batches of (key, return) pairs, key =
// state * actions + action. Two back ends:
//  - `LocalQStore`: an in-process `EstimatorTable` (fast, for sweeps);
//  - `RemoteQStore`: a table in ccbetad, through `ccbeta::Client` and a
//    `LockstepStream` (the real path, exactly once). It mirrors the
//    estimates the server returns with each batch, so reads cost nothing;
//    `Update` returns once its batch's result is back, so learning sees
//    exactly what the in-process back end would: both give bit-identical
//    learning for the same seed.
// Not thread-safe.

#ifndef CCBETA_SIM_LEARNERS_Q_STORE_H_
#define CCBETA_SIM_LEARNERS_Q_STORE_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"
#include "client/client.h"
#include "core/estimator_table.h"

namespace ccbeta::learners {

class QStore {
 public:
  virtual ~QStore() = default;
  virtual int states() const = 0;
  virtual int actions() const = 0;
  virtual double Get(int state, int action) const = 0;
  // Applies the pairs in order.
  virtual absl::Status Update(absl::Span<const uint64_t> keys, absl::Span<const double> values) = 0;
  // Returns once every update so far is durable (in process: at once).
  virtual absl::Status Sync() { return absl::OkStatus(); }

  // max_a Q(state, a).
  double Max(int state) const;
};

class LocalQStore final : public QStore {
 public:
  static absl::StatusOr<std::unique_ptr<LocalQStore>> Create(int states, int actions,
                                                             const StepSizeRule& rule);
  int states() const override { return states_; }
  int actions() const override { return actions_; }
  double Get(int state, int action) const override;
  absl::Status Update(absl::Span<const uint64_t> keys, absl::Span<const double> values) override;

 private:
  LocalQStore(int states, int actions, EstimatorTable table)
      : states_(states), actions_(actions), table_(std::move(table)) {}
  const int states_, actions_;
  EstimatorTable table_;
};

class RemoteQStore final : public QStore {
 public:
  struct Options {
    // Reset the table to its initial estimates (a fresh run), or keep what
    // it has learned (a robot resuming) and start from it.
    bool fresh = true;
    // How long an update may wait for the server before UNAVAILABLE (the
    // batch is then kept and applied exactly once when it is back).
    absl::Duration timeout = absl::Seconds(60);
  };

  // Creates table `name` of shape [states, actions] with `rule` on the
  // server unless it exists (ALREADY_EXISTS if it exists with another
  // configuration), and streams under `producer_id`. `client` must outlive
  // the store.
  static absl::StatusOr<std::unique_ptr<RemoteQStore>> Create(Client* client,
                                                              const std::string& name,
                                                              int states, int actions,
                                                              const v1::Rule& rule,
                                                              const std::string& producer_id,
                                                              const Options& options);
  static absl::StatusOr<std::unique_ptr<RemoteQStore>> Create(Client* client,
                                                              const std::string& name,
                                                              int states, int actions,
                                                              const v1::Rule& rule,
                                                              const std::string& producer_id) {
    return Create(client, name, states, actions, rule, producer_id, Options());
  }
  int states() const override { return states_; }
  int actions() const override { return actions_; }
  double Get(int state, int action) const override {
    return mirror_[static_cast<size_t>(state) * actions_ + action];
  }
  absl::Status Update(absl::Span<const uint64_t> keys, absl::Span<const double> values) override;
  absl::Status Sync() override { return stream_->Sync(); }

  // Reads every estimate from the server again (after an outage, whose
  // kept batches' results never came back).
  absl::Status Refresh();
  // Pairs handed to the server: applied, or kept to be applied once it is
  // back.
  uint64_t pairs() const { return pairs_; }
  const LockstepStream& stream() const { return *stream_; }

 private:
  RemoteQStore(Client* client, int states, int actions, std::string table)
      : client_(client), states_(states), actions_(actions), table_(std::move(table)),
        mirror_(static_cast<size_t>(states) * actions, 0.0) {}
  Client* const client_;
  const int states_, actions_;
  const std::string table_;
  uint64_t pairs_ = 0;
  std::vector<double> mirror_;
  std::unique_ptr<LockstepStream> stream_;
};

}  // namespace ccbeta::learners

#endif  // CCBETA_SIM_LEARNERS_Q_STORE_H_
