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
// Limits (docs/CLUSTER.md): a replica that is down or behind holds back the
// durability of its tables' producers in sync mode (the in-sync set a
// failover needs is not built yet); a stream that breaks, or a queue that
// passes its bound (a replica slower than its primary), starts over with a
// snapshot of every table; the Replication service has no authentication
// beyond that view check.
//
// Thread-safe.

#ifndef CCBETA_SERVER_CLUSTER_REPLICATOR_H_
#define CCBETA_SERVER_CLUSTER_REPLICATOR_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "ccbeta/replication/v1/replication.grpc.pb.h"
#include "core/registry.h"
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
  };

  // `view` must outlive this object.
  Replicator(ClusterView* view, Options options);
  ~Replicator() override;

  // service::Replication
  void Attach(EstimatorRegistry* registry, WhenDurable when_durable,
              std::function<void(const Producers&)> release) override;
  grpc::Service* service() override;
  void Committed(const EstimatorRegistry::Cut& cut) override ABSL_LOCKS_EXCLUDED(mu_);
  Producers Durable(const Producers& producers) override;
  uint64_t DurableSeq(absl::string_view key) const override ABSL_LOCKS_EXCLUDED(mu_);
  void WhenReplicated(std::string table, std::string key,
                      std::function<void(absl::Status)> done) override ABSL_LOCKS_EXCLUDED(mu_);
  void StopServing() override;
  void Stop() override ABSL_LOCKS_EXCLUDED(mu_);

  // For tests and metrics: the commit each replica node has acknowledged
  // for `table` (0: none yet).
  std::map<std::string, uint64_t> Acked(const std::string& table) const ABSL_LOCKS_EXCLUDED(mu_);

 private:
  // One commit of one table, or a snapshot's marker (read when sent).
  struct Item {
    std::string table;
    uint64_t commit = 0;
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
    bool restart = false;     // overflowed: the stream starts over
    bool ended = false;       // the live call is over (its reader saw the end)
    void* context = nullptr;  // the live call's grpc::ClientContext
    std::string last_error;   // printed once per change
    std::thread thread;
  };
  struct Gate {  // producers of a commit, held until it is replicated
    uint64_t commit;
    Producers producers;
  };
  struct Waiter {
    uint64_t commit;
    std::string key;
    uint64_t seq;
    std::function<void(absl::Status)> done;
  };

  // The commit's part for each table it touched, in the order of its ops.
  std::vector<Item> Split(const EstimatorRegistry::Cut& cut);
  Link* LinkTo(const std::string& node) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Enqueue(Link* link, std::shared_ptr<const Item> item) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void ResetLink(Link* link) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Queues a snapshot of `table` on `link` unless the stream has it.
  void EnsureSnapshot(Link* link, const std::string& table) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  bool Replicated(const std::string& table, uint64_t commit, const Placement& placement) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Releases what is replicated now of `table`: the producers to publish,
  // and the waiters to run (outside the lock).
  void CheckGates(const std::string& table, Producers* released,
                  std::vector<std::function<void(absl::Status)>>* run)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Publish(Producers released, std::vector<std::function<void(absl::Status)>> run);
  void OnAck(const std::string& node, const std::string& table, uint64_t commit)
      ABSL_LOCKS_EXCLUDED(mu_);
  void Tick() ABSL_LOCKS_EXCLUDED(mu_);                            // the ticker thread
  void RunLink(const std::string& node) ABSL_LOCKS_EXCLUDED(mu_);  // a link's thread
  // One stream's life: returns why it ended.
  absl::Status Serve(const std::string& node, const std::string& address) ABSL_LOCKS_EXCLUDED(mu_);
  // Sends `item`'s messages; false once the stream is broken.
  using Stream = grpc::ClientReaderWriterInterface<rv1::ReplicaFeed, rv1::ReplicaAck>;
  bool Send(Stream* stream, const Item& item);
  bool SendSnapshot(Stream* stream, const Item& item);
  int64_t EpochOf(const std::string& table) const;

  ClusterView* const view_;
  const Options options_;
  std::unique_ptr<ReplicaService> replica_;
  EstimatorRegistry* registry_ = nullptr;  // set by Attach, before serving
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
  // Committer thread only: table names by id (a deleted table's included).
  absl::flat_hash_map<uint64_t, std::string> names_;
  std::thread ticker_;
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_REPLICATOR_H_
