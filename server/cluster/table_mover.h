// `TableMover`: moves a table's primary from this node to another live
// node (the MoveTable rpc, `ccbeta move TABLE NODE`; docs/CLUSTER.md
// "Moving a table"), losing nothing acknowledged, with producers resuming
// on the new primary exactly once:
//
//   1. the new node becomes a replica if it is not one (an etcd
//      transaction on the placement), and is waited for until it is in the
//      in-sync set (it catches up from a snapshot, as any replica);
//   2. this node fences the table (TableRouter::Fence: nothing more is
//      applied to it here), commits what it applied, and waits until the
//      new node has acknowledged all of it (Replicator::AwaitCaughtUp);
//   3. one transaction, valid only while the placement is as read in step
//      2 with the new node in sync: the new node primary, the epoch one
//      higher (so this node's later commits are refused), this node a
//      replica in its place (or, if the new node was no replica, out of
//      the placement, its copy deleted); no replica in sync until each
//      caught up with the new primary (Succession, as after a failover).
//
// Past the deadline, or when the placement changed meanwhile, the move is
// abandoned: the table is unfenced, and a replica added in step 1 is taken
// out again. One move at a time per node.
//
// It also drains (StartDraining; docs/CLUSTER.md "Draining a node"): one
// step at a time for a table this node is primary of that has a drained
// node in its placement. Drained itself, this node moves the table to its
// first in-sync replica that is not drained (else to a live node that is
// not, chosen by rendezvous hashing); with a drained replica, a live node
// that is neither drained nor in the placement becomes a replica, and once
// it is in the in-sync set the drained node leaves the placement. A step
// is one move (moves and steps exclude each other); one that fails is
// tried again later. Thread-safe.

#ifndef CCBETA_SERVER_CLUSTER_TABLE_MOVER_H_
#define CCBETA_SERVER_CLUSTER_TABLE_MOVER_H_

#include <functional>
#include <map>
#include <optional>
#include <string>
#include <thread>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "server/cluster/cluster_view.h"
#include "server/cluster/etcd_client.h"
#include "server/cluster/placement.h"
#include "server/cluster/replicator.h"
#include "server/cluster/table_router.h"

namespace ccbeta::cluster {

class TableMover {
 public:
  struct Options {
    std::string node_id;  // this node's
    std::string prefix;   // as NodeOptions::prefix
    // How long the table may stay fenced waiting for the new node's
    // acknowledgement (the outsider's: a new node stopped kept the table
    // unavailable until the call's deadline): --replica_timeout, the time
    // an in-sync replica may hold back durability.
    absl::Duration fence_timeout = absl::Seconds(2);
    // --replicas: a drained replica of a table with more than this many
    // (an abandoned move's extra one) just leaves, with no replacement.
    int replicas = 2;
  };

  // Every pointer must outlive the mover.
  TableMover(EtcdClient* etcd, ClusterView* view, TableRouter* router, Replicator* replicator,
             Options options);
  ~TableMover();  // Stop()

  // Moves `table`'s primary to `node`; `done` gets the new placement (or
  // the current one, when `node` is its primary already) on the mover's
  // thread, or why not (the codes of the MoveTable rpc). At once, on the
  // caller's thread: InvalidArgument for a node id that cannot be one, and
  // Unavailable while another move is under way or the mover stops.
  void Move(std::string table, std::string node, absl::Time deadline,
            std::function<void(absl::StatusOr<Placement>)> done) ABSL_LOCKS_EXCLUDED(mu_);

  // A move under way ends (Unavailable) within about 100 ms; later ones
  // are refused.
  void Stop() ABSL_LOCKS_EXCLUDED(mu_);

  // Starts the drainer's thread: a step every `period` while there is one
  // to take. Stop() ends it.
  void StartDraining(absl::Duration period = absl::Milliseconds(500)) ABSL_LOCKS_EXCLUDED(mu_);

  // Before a clean stop (SIGTERM; docs/CLUSTER.md "Failover"): each table
  // this node is primary of moves, as by Move, to its first in-sync replica
  // that is live and not drained, one after another, until `deadline`. A
  // table with no such replica, or not moved by then, fails over once this
  // node's lease goes, as before. Waits for a move or a drainer's step
  // under way (within `deadline`), and takes no other after: later moves
  // are refused as by Stop. How many tables it moved.
  int HandOver(absl::Time deadline) ABSL_LOCKS_EXCLUDED(mu_);

  // The replication lag of each replica of `table`, a table this node is
  // primary of (Replicator::Lag); empty for any other.
  std::map<std::string, absl::Duration> Lag(const std::string& table) const {
    return replicator_->Lag(table);
  }

 private:
  absl::StatusOr<Placement> DoMove(const std::string& table, const std::string& node,
                                   absl::Time deadline);
  // Steps 1 (after the replica is added) to 3.
  absl::StatusOr<Placement> Switch(const std::string& table, const std::string& node, bool added,
                                   absl::Time deadline);
  // Step 3's transaction: the placement after it, or nullopt if the
  // placement changed since it was read (try again).
  absl::StatusOr<std::optional<Placement>> Hand(const std::string& table, const std::string& node,
                                                bool added);
  // The placement as etcd holds it, NotFound for none.
  absl::StatusOr<Placement> Read(const std::string& table) const;
  // Step 1's transaction: `node` a replica of `table` (read again when the
  // placement changed under it, a few times).
  absl::Status AddReplica(const std::string& table, const std::string& node);
  // Step 2: fenced, until `node` has all this node applied of `table`.
  absl::Status CatchUp(const std::string& table, const std::string& node, absl::Time deadline);
  // Polls etcd until `node` is in `table`'s in-sync set.
  absl::Status AwaitInSync(const std::string& table, const std::string& node, absl::Time deadline);
  // A move abandoned after step 1: `node` out of the placement again.
  void TakeOut(const std::string& table, const std::string& node);
  // `node` out of `table`'s placement (replicas and in-sync set), and
  // forgotten by this node's stream to it.
  absl::Status RemoveReplica(const std::string& table, const std::string& node);
  // The drainer: its thread, one step (whether it took one), a drained
  // replica's replacement, and what it logs (once per table and outcome).
  void Drain(absl::Duration period) ABSL_LOCKS_EXCLUDED(mu_);
  bool DrainStep() ABSL_LOCKS_EXCLUDED(mu_);
  absl::Status Replace(const std::string& table, const std::string& drained,
                       const std::string& with, absl::Time deadline);
  void Say(const std::string& table, const std::string& what) ABSL_LOCKS_EXCLUDED(mu_);
  // busy_ for a step of the drainer's (false while a move runs, or
  // stopping), and back.
  bool Claim() ABSL_LOCKS_EXCLUDED(mu_);
  void Release() ABSL_LOCKS_EXCLUDED(mu_);
  bool Stopping() const ABSL_LOCKS_EXCLUDED(mu_);

  EtcdClient* const etcd_;
  ClusterView* const view_;
  TableRouter* const router_;
  Replicator* const replicator_;
  const Options options_;

  mutable absl::Mutex mu_;
  bool busy_ ABSL_GUARDED_BY(mu_) = false;
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::thread thread_ ABSL_GUARDED_BY(mu_);  // the last move's
  std::thread drainer_;                      // StartDraining's, ended by Stop
  std::map<std::string, std::string> said_ ABSL_GUARDED_BY(mu_);  // table: last logged
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_TABLE_MOVER_H_
