// `Replicator`: a cluster node's replication (issue 21, docs/CLUSTER.md
// "Replication"), both sides.
//
// As a primary it ships each commit's part for each table it serves to
// that table's replicas (ccbeta/replication/v1/replication.proto): one stream,
// one queue and one thread per replica node. A replica a stream has not
// yet brought the table to gets a snapshot first (at the stream's start,
// and for a table newly placed or created); then the commits that changed
// the table. With sync replication a producer's seq of a replicated table
// counts as durable (`durable_seq`) only once every replica of the table
// has acknowledged, durable on its own disk, the commit that recorded it.
// A commit numbered k is on replica r once r has acknowledged k, or, if
// the table had no commit in between, the last one queued for it before k.
//
// As a replica (`service()`) it applies the commits of tables whose
// primary, in its view of etcd, is the sending node, for the placement's
// epoch, and acknowledges each once its own commit holds it.
//
// The in-sync set (Placement::in_sync, docs/CLUSTER.md "Failover"): with
// sync replication a seq counts as durable once the table's in-sync
// replicas have it, and a replica joining the set (caught up) counts from
// the moment the primary decides it joins, so every in-sync replica holds
// every update acknowledged durable; a new table's replicas count from its
// creation (for at most `replica_timeout`, until they join). The primary
// (this object's ticker,
// one change at a time, each an etcd transaction on the placement) takes a
// replica out of the set before it sends it a snapshot (a copy mid-snapshot
// is no consistent cut) and once it has held back durability for
// `replica_timeout`, and puts it back once it has acknowledged everything
// queued for the table.
//
// Failover: a replica in the in-sync set of a table whose primary is no
// longer registered (its lease lapsed) takes the table over, with an etcd
// transaction that holds only while the placement is as it read it and
// the primary's key is absent (Succession); the first live in-sync replica
// tries at once, the next a second later, and so on. Only while this node
// may serve (Options::may_serve: it holds its own lease).
//
// Limits (docs/CLUSTER.md): a stream that breaks, or a queue that passes
// its bound (a replica slower than its primary), starts over with a
// snapshot of every table; the Replication service has no authentication
// beyond that view check.
//
// Thread-safe.

#ifndef CCBETA_SERVER_CLUSTER_REPLICATOR_H_
#define CCBETA_SERVER_CLUSTER_REPLICATOR_H_

#include <grpcpp/security/credentials.h>

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/container/flat_hash_set.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "ccbeta/replication/v1/replication.grpc.pb.h"
#include "core/registry.h"
#include "server/cluster/blocking_stream.h"
#include "server/cluster/cluster_view.h"
#include "server/service/replication.h"

namespace ccbeta::cluster {

namespace rv1 = ::ccbeta::replication::v1;

class ReplicaService;

class Replicator final : public service::Replication {
 public:
  enum class Mode { kSync, kAsync };
  struct Options {
    std::string node_id;
    Mode mode = Mode::kSync;
    // What may wait for one replica node, in bytes of entries, before its
    // stream starts over (with snapshots).
    size_t max_queued_bytes = size_t{256} << 20;
    // The most entry bytes one message carries (a multiple of 72).
    size_t max_piece_bytes = size_t{72} << 16;
    // How often tables newly placed here are looked for, and links opened.
    absl::Duration tick = absl::Milliseconds(100);
    absl::Duration max_backoff = absl::Seconds(1);
    // How long a replica in sync may hold back durability before it is
    // taken out of the in-sync set.
    absl::Duration replica_timeout = absl::Seconds(2);
    // Where placements are changed (in-sync sets, failovers): the cluster's
    // etcd and prefix. Without one, nothing is changed.
    EtcdClient* etcd = nullptr;
    std::string prefix;
    // Whether this node may serve now (it holds its lease); none: always.
    std::function<bool()> may_serve;
    // How this node reaches the other nodes' replica side: its channels'
    // credentials (TLS: --peer_tls_ca; none: plaintext) and each stream's
    // `authorization` metadata ("Bearer TOKEN": --peer_token_file; empty:
    // none).
    std::shared_ptr<grpc::ChannelCredentials> peer_credentials;
    std::string peer_authorization;
    // How long a stray copy (docs/CLUSTER.md "Stray copies": one this node
    // holds of a table the view places on other nodes only, as a move or a
    // drain leaves) is kept, unfed, before it is deleted; zero: for ever.
    absl::Duration stray_grace = absl::Seconds(30);
  };

  // `view` (and `options.etcd`) must outlive this object.
  Replicator(ClusterView* view, Options options);
  ~Replicator() override;

  // service::Replication
  void Attach(EstimatorRegistry* registry, WhenDurable when_durable,
              std::function<void(const Producers&)> release, Admit admit) override;
  grpc::Service* service() override;
  uint64_t RefusedStreams() const override;
  uint64_t DeletedStrayCopies() const override;
  void Committed(const EstimatorRegistry::Cut& cut) override ABSL_LOCKS_EXCLUDED(mu_);
  Producers Durable(const Producers& producers) override;
  uint64_t DurableSeq(absl::string_view key) const override ABSL_LOCKS_EXCLUDED(mu_);
  void WhenReplicated(std::string table, std::string key,
                      std::function<void(absl::Status)> done) override ABSL_LOCKS_EXCLUDED(mu_);
  void StopServing() override;
  void Stop() override ABSL_LOCKS_EXCLUDED(mu_);

  // For a move (TableMover): commits what this node applied of `table`,
  // then waits until replica `node` has acknowledged it all; DeadlineExceeded
  // past `deadline`, Unavailable if `node` is not fed `table` now or this
  // object stops.
  absl::Status AwaitCaughtUp(const std::string& table, const std::string& node, absl::Time deadline)
      ABSL_LOCKS_EXCLUDED(mu_);
  // Deletes this node's copy of `table` (moved to a node that was not its
  // replica: this one is out of its placement). Not shipped: not ours.
  absl::Status DropCopy(const std::string& table);
  // Why this node's stream to `node` is down now (its last error); empty
  // while it is up, or before the first.
  std::string LinkDown(const std::string& node) const ABSL_LOCKS_EXCLUDED(mu_);
  // Whether this node holds `table` (a move of a table deleted meanwhile
  // ends).
  bool Holds(const std::string& table) const;

  // For tests and metrics: the commit each replica node has acknowledged
  // for `table` (0: none yet).
  std::map<std::string, uint64_t> Acked(const std::string& table) const ABSL_LOCKS_EXCLUDED(mu_);
  // The replication lag of each replica of `table` that this node, its
  // primary, has sent something: how long the oldest update it has not
  // acknowledged has waited (zero: it holds everything committed here).
  // Empty for a table this node is not primary of.
  std::map<std::string, absl::Duration> Lag(const std::string& table) const
      ABSL_LOCKS_EXCLUDED(mu_);
  // A replica taken out of `table`'s placement by this node, its primary,
  // within an epoch (an abandoned move's, TableMover::TakeOut): what its
  // stream had of the table is forgotten, so that if it is made a replica
  // again it gets a snapshot, not the commits after a copy that missed
  // some. Call once the view shows it out.
  void Forget(const std::string& table, const std::string& node) ABSL_LOCKS_EXCLUDED(mu_);

 private:
  // One commit of one table, or a snapshot's marker (read when sent).
  struct Item {
    std::string table;
    uint64_t commit = 0;
    int64_t epoch = 0;  // the placement's when committed (a snapshot: when sent)
    bool snapshot = false;
    bool created = false, reset = false, deleted = false;
    TableConfig config;   // created
    std::string entries;  // 72-byte records
    bool has_total = false;
    uint64_t total = 0;
    Producers producers;
  };
  struct Link {
    std::deque<std::shared_ptr<const Item>> queue;
    size_t queued_bytes = 0;
    // Per table: the number of the last item queued (the stream has it,
    // or will), and the commit acknowledged.
    absl::flat_hash_map<std::string, uint64_t> queued;
    absl::flat_hash_map<std::string, uint64_t> acked;
    // The epoch (of this node's primaryship) the three above are of: a
    // table this node was primary of, then not, then again, starts over
    // with a snapshot (the outsider's: moved away and back, a replica that
    // had dropped its copy was counted as having it).
    absl::flat_hash_map<std::string, int64_t> epoch_of;
    // Per table: the items queued and not yet acknowledged, oldest first,
    // each with when it was queued (the replication lag). Across a stream
    // that starts over, the oldest one's time is kept.
    absl::flat_hash_map<std::string, std::deque<std::pair<uint64_t, absl::Time>>> unacked;
    bool restart = false;     // overflowed: the stream starts over
    bool ended = false;       // the live call is over (its reader saw the end)
    void* context = nullptr;  // the live call's grpc::ClientContext
    std::string last_error;   // printed once per change
    std::thread thread;
  };
  struct Gate {  // producers of a commit, held until it is replicated
    uint64_t commit;
    Producers producers;
    absl::Time since;
  };
  struct Waiter {
    uint64_t commit;
    std::string key;
    uint64_t seq;
    std::function<void(absl::Status)> done;
    absl::Time since;
  };
  // A replica of a table: the unit of in-sync changes.
  using Member = std::pair<std::string, std::string>;  // table, node
  // What the ticker changes in etcd this round.
  struct Changes {
    std::vector<Member> join, leave, undo;
    std::vector<std::pair<std::string, Placement>> elect;  // table, as read
  };
  // The outcome of a change of the in-sync set.
  enum class Changed { kDone, kRefused, kUnknown };

  // The commit's part for each table it touched, in the order of its ops.
  std::vector<Item> Split(const EstimatorRegistry::Cut& cut);
  Link* LinkTo(const std::string& node) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Enqueue(Link* link, std::shared_ptr<const Item> item) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void ResetLink(Link* link) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Forgets what `link` had of `table`: its queued items, queued, acked
  // and unacked.
  void ForgetTable(Link* link, const std::string& table) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Forgets what `link` had of `table` if it was of another epoch than
  // `epoch`.
  void Refresh(Link* link, const std::string& table, int64_t epoch)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Queues a snapshot of `table` on `link` unless the stream has it (in
  // this epoch); in place of a commit (`update`), which counts as not yet
  // acknowledged for the lag.
  void EnsureSnapshot(Link* link, const std::string& table, int64_t epoch, bool update = false)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool Replicated(const std::string& table, uint64_t commit, const Placement& placement) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Whether `node` has acknowledged everything of `table` up to `commit`
  // (or the last commit queued for it, if older).
  bool Has(const std::string& node, const std::string& table, uint64_t commit) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The ticker's decisions: in-sync replicas to take out or put back, and
  // tables to take over.
  void Decide(const std::map<std::string, Placement, std::less<>>& placed,
              const std::map<std::string, std::string>& nodes, Changes* changes)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Whether replica `m` of one of this node's tables joins its in-sync set
  // now, or starts to catch up.
  void DecideJoin(const Member& m, const Placement& p, const std::set<Member>& leave,
                  Changes* changes) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // How long the oldest commit of `table` that `link`'s node has not
  // acknowledged has waited (zero: none).
  static absl::Duration LagOf(const Link& link, const std::string& table);
  void DecideFailovers(const std::map<std::string, Placement, std::less<>>& placed,
                       const std::map<std::string, std::string>& nodes, Changes* changes)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Apply(const Changes& changes) ABSL_LOCKS_EXCLUDED(mu_);
  // Puts `node` in `table`'s in-sync set, or takes it out (etcd).
  Changed ChangeInSync(const std::string& table, const std::string& node, bool join);
  // Takes `table` over from its dead primary (etcd); whether it did.
  bool TakeOver(const std::string& table, const Placement& from);
  // A table this node became primary of with no replica in sync: what it
  // holds durable counts as replicated (nothing else to wait for).
  void CountDurableAsReplicated(const std::string& table) ABSL_LOCKS_EXCLUDED(mu_);
  // Before a snapshot of `table` goes to `node`: out of the in-sync set
  // (asked of the ticker); false if it could not be done.
  bool LeaveBeforeSnapshot(const std::string& node, const std::string& table)
      ABSL_LOCKS_EXCLUDED(mu_);
  // Releases what is replicated now of `table`: the producers to publish,
  // and the waiters to run (outside the lock).
  void CheckGates(const std::string& table, Producers* released,
                  std::vector<std::function<void(absl::Status)>>* run)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Publish(Producers released, std::vector<std::function<void(absl::Status)>> run);
  void OnAck(const std::string& node, const std::string& table, uint64_t commit)
      ABSL_LOCKS_EXCLUDED(mu_);
  void Tick() ABSL_LOCKS_EXCLUDED(mu_);                            // the ticker thread
  // Ticker: deletes the copies of `held` that the view placed on this
  // node and then on other nodes only, for `stray_grace`, and that no
  // stream has fed as long. A table the view does not place, or that it
  // never placed here while this process ran, is never touched.
  void DeleteStrays(const std::vector<TableInfo>& held,
                    const std::map<std::string, Placement, std::less<>>& placed);
  // What links have of tables this node is primary of and the link's node
  // is no replica of, or that have another primary now: forgotten.
  void Prune(const std::map<std::string, Placement, std::less<>>& placed)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void RunLink(const std::string& node) ABSL_LOCKS_EXCLUDED(mu_);  // a link's thread
  // One stream's life: returns why it ended.
  absl::Status Serve(const std::string& node, const std::string& address) ABSL_LOCKS_EXCLUDED(mu_);
  // Sends `item`'s messages; false once the stream is broken.
  using Stream = BlockingStream<rv1::ReplicaFeed, rv1::ReplicaAck>;
  bool Send(Stream* stream, const Item& item);
  bool SendSnapshot(Stream* stream, const Item& item);
  int64_t EpochOf(const std::string& table) const;

  ClusterView* const view_;
  const Options options_;
  std::unique_ptr<ReplicaService> replica_;
  EstimatorRegistry* registry_ = nullptr;  // set by Attach, before serving
  WhenDurable when_durable_;               // likewise
  std::function<void(const Producers&)> release_;

  mutable absl::Mutex mu_;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  bool not_serving_ ABSL_GUARDED_BY(mu_) = false;  // StopServing: no new waiters
  uint64_t last_committed_ ABSL_GUARDED_BY(mu_) = 0;
  std::map<std::string, std::unique_ptr<Link>> links_ ABSL_GUARDED_BY(mu_);
  absl::flat_hash_map<std::string, std::deque<Gate>> gates_ ABSL_GUARDED_BY(mu_);
  absl::flat_hash_map<std::string, std::deque<Waiter>> waiters_ ABSL_GUARDED_BY(mu_);
  // Sync mode: each held producer's seq that counts as durable.
  absl::flat_hash_map<std::string, uint64_t> replicated_ ABSL_GUARDED_BY(mu_);
  // Replicas the ticker decided to put in the in-sync set: required as if
  // they were in it, until the view shows they are (or the change failed:
  // then taken out again, `undo_`, in case it was made after all).
  std::set<Member> joining_ ABSL_GUARDED_BY(mu_);
  // Replicas on their way into the in-sync set, required from `since`
  // until they have `target` (then they join) or `replica_timeout` passes:
  // a new table's, from its creation, and one that came within a tick of
  // its primary.
  struct CatchUp {
    uint64_t target;
    absl::Time since;
  };
  std::map<Member, CatchUp> catching_up_ ABSL_GUARDED_BY(mu_);
  std::set<Member> undo_ ABSL_GUARDED_BY(mu_);
  // Links waiting to send a snapshot, for the ticker to take their replica
  // out of the in-sync set; and the answers (true: out).
  std::set<Member> leave_asked_ ABSL_GUARDED_BY(mu_);
  std::map<Member, bool> left_ ABSL_GUARDED_BY(mu_);
  bool wake_ ABSL_GUARDED_BY(mu_) = false;  // the ticker has something to do now
  // The placement of each table this node is primary of, as last seen: a
  // delete is shipped to its replicas, at its epoch, even when the view no
  // longer has it (it goes from etcd as the table is deleted, often before
  // the commit: the outsider's finding).
  absl::flat_hash_map<std::string, Placement> replicas_of_ ABSL_GUARDED_BY(mu_);
  // Tables whose primary this node is, as the ticker last saw.
  absl::flat_hash_set<std::string> ours_ ABSL_GUARDED_BY(mu_);
  // Tables whose primary this node saw dead, and since when.
  absl::flat_hash_map<std::string, absl::Time> dead_since_ ABSL_GUARDED_BY(mu_);
  // Committer thread only: table names by id (a deleted table's included).
  absl::flat_hash_map<uint64_t, std::string> names_;
  // Ticker thread only: the stray copies seen, and since when; the tables
  // held that the view has placed on this node since (as primary or
  // replica), and not elsewhere only before.
  std::map<std::string, absl::Time> stray_since_;
  std::set<std::string> placed_here_;
  std::atomic<uint64_t> deleted_strays_{0};
  std::thread ticker_;
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_REPLICATOR_H_
