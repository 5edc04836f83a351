// `GroupCommitter` is the one writer thread: every commit interval it takes
// a cut of the registry (everything changed since the last one, coalesced:
// an entry updated a hundred times is written once) and writes it to the
// store in one transaction. gRPC threads never touch the disk and never wait
// for it; they register callbacks instead. Each cut carries the store's
// fold slice (`EstimatorStore::fold_cursor`), which keeps its entry log
// bounded. A commit slower than the interval is followed by the next at
// once. After a light commit (few entries changed) the thread lowers its
// priority, so the replies to updates go first on a contended core; after a
// heavy one it takes the process's again (where it may: `ThreadNice`).
//
// Durability is published after COMMIT returns: `EstimatorRegistry::DurableSeq`
// rises, the listener hears which producers advanced, and `WhenDurable`
// callbacks whose ticket the commit covers run. A failed commit publishes
// nothing: its cut is put back into the registry (so the next commit carries
// it), waiting callbacks hear Unavailable, and the committer retries with
// backoff while `healthy()` is false. A failure that is not a full disk or a
// busy database (an I/O error, a failed fsync) is fatal: the process exits
// and recovers from its last commit on restart, as PostgreSQL does after a
// failed fsync. So is one of the store's checkpoints, which run on a thread
// of their own: the committer looks each interval, busy or idle.
//
// Thread-safe. Callbacks and the listener run on the committer thread and
// must not block.

#ifndef CCBETA_SERVER_STORE_GROUP_COMMITTER_H_
#define CCBETA_SERVER_STORE_GROUP_COMMITTER_H_

#include <cstdint>
#include <functional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "core/registry.h"
#include "server/store/estimator_store.h"

namespace ccbeta::store {

class GroupCommitter {
 public:
  // What one successful commit of a non-empty cut took (for the metrics).
  struct CommitStats {
    absl::Duration write;  // the transaction, fsync included
    // An upper bound on how long an update in this commit waited to become
    // durable: from the previous cut (it cannot be older) to now.
    absl::Duration lag_bound;
    EstimatorStore::LogStats log;  // the entry log as this commit left it
  };
  struct Options {
    absl::Duration interval = absl::Milliseconds(5);
    absl::Duration max_backoff = absl::Seconds(1);
    // Called on the committer thread after each such commit; must not block.
    std::function<void(const CommitStats&)> on_commit;
    // Called on the committer thread after each commit of a non-empty cut
    // succeeded, before its durability is published (cluster replication
    // ships it). Must not block.
    std::function<void(const EstimatorRegistry::Cut&)> on_committed;
    // Called on the committer thread when `healthy()` changes: false after
    // a commit fails for a full disk or a busy database, true after the next
    // one succeeds. Must not block.
    std::function<void(bool healthy)> on_health;
  };

  // After each successful commit: the producers whose durable seq it
  // advanced, with the new value.
  using Listener =
      std::function<void(const std::vector<std::pair<std::string, uint64_t>>& producers)>;

  // Starts the thread. `registry` and `store` must outlive this object.
  GroupCommitter(EstimatorRegistry* registry, EstimatorStore* store, const Options& options,
                 Listener listener);
  // Stops (with a final commit) if `Stop` was not called.
  ~GroupCommitter();

  // A ticket covering everything applied before this call.
  uint64_t Ticket() const;

  // Runs `done(OK)` once a commit covering `ticket` has completed, or
  // `done(Unavailable)` when a commit fails first. Runs it at once if the
  // ticket is already durable. Asks for a commit soon.
  void WhenDurable(uint64_t ticket, std::function<void(absl::Status)> done)
      ABSL_LOCKS_EXCLUDED(mu_);

  // False after a failed commit, until one succeeds.
  bool healthy() const ABSL_LOCKS_EXCLUDED(mu_);

  // Final commit, then the thread ends. Returns the final commit's status.
  absl::Status Stop() ABSL_LOCKS_EXCLUDED(mu_);

 private:
  struct Waiter {
    uint64_t ticket;
    std::function<void(absl::Status)> done;
  };

  void Run() ABSL_LOCKS_EXCLUDED(mu_);
  // One cut and write; returns the write's status.
  absl::Status CommitOnce() ABSL_LOCKS_EXCLUDED(mu_);

  EstimatorRegistry* const registry_;
  EstimatorStore* const store_;
  const Options options_;
  const Listener listener_;

  mutable absl::Mutex mu_;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  bool stopped_ ABSL_GUARDED_BY(mu_) = false;
  bool poked_ ABSL_GUARDED_BY(mu_) = false;
  bool healthy_ ABSL_GUARDED_BY(mu_) = true;
  uint64_t committed_ ABSL_GUARDED_BY(mu_) = 0;  // last cut number durable
  absl::Status final_status_ ABSL_GUARDED_BY(mu_);
  std::vector<Waiter> waiters_ ABSL_GUARDED_BY(mu_);

  EstimatorRegistry::Cut cut_;  // committer thread only; reused
  absl::Time last_cut_ = absl::Now();  // committer thread only
  // The last cut changed few entries and no table (committer thread only):
  // the next commit may wait for the CPU (kLightCommitEntries).
  bool light_ = false;
  std::thread thread_;
};

}  // namespace ccbeta::store

#endif  // CCBETA_SERVER_STORE_GROUP_COMMITTER_H_
