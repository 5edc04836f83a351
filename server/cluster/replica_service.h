// `ReplicaService`: the replica's side of replication.proto. Applies the
// commits a table's primary ships (the sender must be the table's primary
// in this node's view of etcd, for the placement's epoch, and this node
// one of its replicas) to this node's registry, whose own committer makes
// them durable, and acknowledges each commit once it is. A snapshot's
// pieces are applied as they come; a commit's pieces are gathered and
// applied in one step (`EstimatorRegistry::ApplyCopy`), so that the copy's
// own commits are consistent cuts of the primary's. What it refuses ends
// the stream: FAILED_PRECONDITION for a sender that is not the primary or
// an older epoch, UNAVAILABLE while the view does not show the placement
// yet, INVALID_ARGUMENT for a malformed commit, the registry's error for
// one it refuses. A stream the server's tokens do not admit (an admin
// token without a table prefix, with --tokens) is refused before it
// starts: UNAUTHENTICATED or PERMISSION_DENIED. Thread-safe.

#ifndef CCBETA_SERVER_CLUSTER_REPLICA_SERVICE_H_
#define CCBETA_SERVER_CLUSTER_REPLICA_SERVICE_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/container/flat_hash_set.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "ccbeta/replication/v1/replication.grpc.pb.h"
#include "core/registry.h"
#include "server/cluster/cluster_view.h"
#include "server/service/replication.h"

namespace ccbeta::cluster {

struct AckQueue;  // a stream's acks (replica_service.cc)

class ReplicaService final : public ::ccbeta::replication::v1::Replication::CallbackService {
 public:
  ReplicaService(ClusterView* view, std::string node_id)
      : view_(view), node_id_(std::move(node_id)) {}

  // Before serving.
  void Attach(EstimatorRegistry* registry, service::Replication::WhenDurable when_durable,
              service::Replication::Admit admit) {
    registry_ = registry;
    when_durable_ = std::move(when_durable);
    admit_ = std::move(admit);
  }

  grpc::ServerBidiReactor<::ccbeta::replication::v1::ReplicaFeed,
                          ::ccbeta::replication::v1::ReplicaAck>*
  Replicate(grpc::CallbackServerContext* context) override;

  // One stream per primary node is all a cluster needs; more are refused
  // (RESOURCE_EXHAUSTED), each holding memory.
  static constexpr size_t kMaxStreams = 256;

  // The streams `admit` refused, since the start.
  uint64_t refused() const { return refused_.load(std::memory_order_relaxed); }

  // Ends every stream with UNAVAILABLE, and refuses new ones.
  void Shutdown() ABSL_LOCKS_EXCLUDED(mu_);

  // Deletes this node's copy of `table` if no stream has fed it since
  // `since` and `stray()` still holds then (the view shows the table placed
  // on other nodes only); true if deleted. Atomic with what the streams
  // apply: a piece of `table` is applied either before (and the copy stays)
  // or after, to a table made anew.
  absl::StatusOr<bool> DeleteIfUnfed(const std::string& table, absl::Time since,
                                     const std::function<bool()>& stray)
      ABSL_LOCKS_EXCLUDED(apply_mu_, fed_mu_);

 private:
  friend class ReplicaReactor;
  // When a stream last applied a piece of each table (DeleteIfUnfed).
  void Fed(const std::string& table) ABSL_LOCKS_EXCLUDED(fed_mu_);

  absl::Mutex mu_;
  bool shutting_down_ ABSL_GUARDED_BY(mu_) = false;
  absl::flat_hash_set<std::shared_ptr<AckQueue>> streams_ ABSL_GUARDED_BY(mu_);
  ClusterView* const view_;
  const std::string node_id_;
  EstimatorRegistry* registry_ = nullptr;
  service::Replication::WhenDurable when_durable_;
  service::Replication::Admit admit_;  // none: every stream
  std::atomic<uint64_t> refused_{0};
  // Held shared while a stream checks and applies a piece, exclusively
  // while DeleteIfUnfed decides and deletes.
  absl::Mutex apply_mu_ ABSL_ACQUIRED_BEFORE(fed_mu_);
  absl::Mutex fed_mu_;
  absl::flat_hash_map<std::string, absl::Time> last_fed_ ABSL_GUARDED_BY(fed_mu_);
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_REPLICA_SERVICE_H_
