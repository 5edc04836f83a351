// `TableRouter`: a cluster node's answer to where each table is served
// (service::Router, issue 21), from its `ClusterView` of etcd, and the
// placement of the tables it creates and holds.
//
// A table is served by its placement's primary, and only there: a table
// with no placement is served by no node (NOT_FOUND), whatever copies of it
// nodes hold. At start a node places every table it holds that nobody has
// placed, on itself (`Adopt`). A node that holds a table placed on another
// node does not serve its copy (a node that came back after its tables
// moved, or one that joined with a table of a name already taken), and a
// CreateTable that places the table here replaces that copy.
//
// A node serves only while it holds its etcd lease (NodeRegistration::
// LeaseHeld) and its view is as new as its latest registration: before
// `SetRegistration`, and while the lease may have lapsed, `Route` refuses
// every table, UNAVAILABLE (docs/CLUSTER.md "Failover": a node cut off
// from etcd stops serving before its tables can be taken over).
//
// Thread-safe. `Place` and `Unplace` run one at a time on the router's own
// thread, in the order they were asked. `Stop` (and the destructor) waits for
// those already asked; later ones are refused at once, Unavailable.

#ifndef CCBETA_SERVER_CLUSTER_TABLE_ROUTER_H_
#define CCBETA_SERVER_CLUSTER_TABLE_ROUTER_H_

#include <atomic>
#include <deque>
#include <functional>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/container/flat_hash_set.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "server/cluster/cluster_view.h"
#include "server/cluster/etcd_client.h"
#include "server/cluster/node_registration.h"
#include "server/service/router.h"

namespace ccbeta::cluster {

class TableMover;

class TableRouter final : public service::Router {
 public:
  struct Options {
    std::string node_id;  // this node's
    std::string prefix;   // as NodeOptions::prefix
    int replicas = 2;     // per table, when there are enough other nodes
    // At start, place the tables this node holds that no one has placed
    // here (a server joining a cluster with its tables); else they are not
    // served (a replica's copy of a table deleted while it was down would
    // come back with its old data: the outsider's finding).
    bool adopt = false;
  };

  // `etcd` and `view` must outlive the router.
  TableRouter(EtcdClient* etcd, const ClusterView* view, Options options);
  ~TableRouter() override;  // Stop()

  // Finishes what was asked (a move under way ends, Unavailable); what is
  // asked later is refused.
  void Stop() ABSL_LOCKS_EXCLUDED(mu_);

  // The node's registration, once it has one; it must outlive the router's
  // serving (or be replaced by nullptr first).
  void SetRegistration(const NodeRegistration* registration) { registration_.store(registration); }
  absl::Status MayServe() const override;

  // Adopt places a held table with no placement here, its replicas hashed
  // from the other live nodes.
  absl::StatusOr<std::vector<std::pair<std::string, std::string>>> Adopt(
      const std::vector<std::string>& held) override;

  absl::StatusOr<std::optional<v1::TableLocation>> Route(absl::string_view table) const override;
  bool TakeStale(absl::string_view table) override ABSL_LOCKS_EXCLUDED(tables_mu_);
  void Place(std::string table, Placed done) override;
  void Unplace(std::string table, std::function<void(absl::Status)> done) override;
  v1::LocateResponse Locate() const override;
  std::string NodeId() const override { return options_.node_id; }
  void Move(std::string table, std::string node, absl::Time deadline, Moved done) override;
  void Drain(std::string node, bool undo, std::function<void(absl::StatusOr<bool>)> done) override;

  // The mover that Move asks (none: replication is off, and Move is
  // FailedPrecondition); it must outlive the router's serving.
  void SetMover(TableMover* mover) { mover_.store(mover); }
  // While a table is fenced (its primary moving to `node`), Route answers
  // its location with no primary address (the service's UNAVAILABLE with
  // the moved trailer: served nowhere now): nothing more is applied to it
  // here.
  void Fence(const std::string& table, const std::string& node) ABSL_LOCKS_EXCLUDED(tables_mu_);
  void Unfence(const std::string& table) ABSL_LOCKS_EXCLUDED(tables_mu_);
  v1::TableLocation LocationOf(absl::string_view table, const Placement& placement) const;

 private:
  // The placement of `table` with this node first, or by rendezvous
  // hashing over the live nodes (this one counted live: it serves).
  absl::StatusOr<Placement> Choose(absl::string_view table, bool here) const;
  v1::TableLocation LocationOf(absl::string_view table, const Placement& placement,
                               const std::map<std::string, std::string>& nodes) const;
  // OK, or Unavailable while `table` is fenced.
  absl::Status Moving(absl::string_view table) const ABSL_LOCKS_EXCLUDED(tables_mu_);
  // Placing and unplacing, on the worker.
  void DoPlace(const std::string& table, const Placed& done);
  absl::Status DoUnplace(const std::string& table);
  absl::StatusOr<bool> DoDrain(const std::string& node, bool undo);
  void Run() ABSL_LOCKS_EXCLUDED(mu_);
  // False once stopping (nothing queued).
  bool Enqueue(std::function<void()> work) ABSL_LOCKS_EXCLUDED(mu_);

  EtcdClient* const etcd_;
  const ClusterView* const view_;
  const Options options_;
  std::atomic<const NodeRegistration*> registration_{nullptr};

  // Tables this router placed here, with the revision of their placement:
  // served before the view has them, not after (a placement deleted since
  // is not served: the outsider's finding); and the copies held here that
  // are not to be served.
  mutable absl::Mutex tables_mu_;
  absl::flat_hash_map<std::string, int64_t> placed_here_ ABSL_GUARDED_BY(tables_mu_);
  absl::flat_hash_set<std::string> stale_ ABSL_GUARDED_BY(tables_mu_);
  absl::flat_hash_map<std::string, std::string> fenced_ ABSL_GUARDED_BY(tables_mu_);  // to node
  std::atomic<TableMover*> mover_{nullptr};

  absl::Mutex mu_;
  std::deque<std::function<void()>> work_ ABSL_GUARDED_BY(mu_);
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::thread worker_;
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_TABLE_ROUTER_H_
