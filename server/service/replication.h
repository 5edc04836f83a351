// `Replication`: what the server and its service ask of a cluster's
// replication (issue 21, docs/CLUSTER.md "Replication"), implemented by
// server/cluster/replicator.h, so that neither knows of the cluster.
//
// A server alone has none: a producer's seq counts as durable once its
// commit completes. With sync replication, a seq of a replicated table's
// producer counts once the table's replicas have it durable too; the
// replication holds it back from the committer's listener and releases it
// later. Thread-safe.

#ifndef CCBETA_SERVER_SERVICE_REPLICATION_H_
#define CCBETA_SERVER_SERVICE_REPLICATION_H_

#include <cstdint>
#include <functional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "core/registry.h"

namespace grpc {
class Service;
}

namespace ccbeta::service {

class Replication {
 public:
  using Producers = std::vector<std::pair<std::string, uint64_t>>;
  // Runs `done` once everything applied before the call is committed
  // (the group committer's WhenDurable).
  using WhenDurable = std::function<void(std::function<void(absl::Status)> done)>;
  // Whether a replication stream whose `authorization` metadata is the
  // argument (empty if absent) may run: the server's token check
  // (Unauthenticated, PermissionDenied), OK without tokens.
  using Admit = std::function<absl::Status(absl::string_view authorization)>;

  virtual ~Replication() = default;

  // Before the server serves: its registry and committer. `release` gets
  // the producers whose seqs replication held back, once they count as
  // durable (from the replication's threads; must not block). `admit`
  // decides which streams of other nodes the replica side accepts.
  virtual void Attach(EstimatorRegistry* registry, WhenDurable when_durable,
                      std::function<void(const Producers&)> release, Admit admit) = 0;
  // The replica side's gRPC service, registered by the server.
  virtual grpc::Service* service() = 0;
  // Streams of other nodes (or anyone) the replica side refused because
  // `admit` did (no token, or not an admin one), since the start.
  virtual uint64_t RefusedStreams() const = 0;
  // Copies of tables placed on other nodes only that this node deleted
  // (docs/CLUSTER.md "Stray copies"), since the start.
  virtual uint64_t DeletedStrayCopies() const = 0;

  // Committer thread, after each commit that succeeded, before its
  // durability is published: ships it.
  virtual void Committed(const EstimatorRegistry::Cut& cut) = 0;
  // Committer thread, right after `Committed`: of the producers the commit
  // made durable here, those that count as durable now.
  virtual Producers Durable(const Producers& producers) = 0;
  // The durable seq to report for a producer's registry key.
  virtual uint64_t DurableSeq(absl::string_view key) const = 0;
  // Runs `done` (OK, or why not) once everything of `table` committed so
  // far is durable on its replicas too, with `key`'s seq as of the call
  // then counting as durable; at once without replicas or in async mode.
  virtual void WhenReplicated(std::string table, std::string key,
                              std::function<void(absl::Status)> done) = 0;

  // The server is shutting down: the replica side ends the streams of
  // other nodes' primaries (UNAVAILABLE) rather than keep the server's
  // shutdown waiting for them.
  virtual void StopServing() = 0;
  // Ships nothing more and ends the threads (after the server's final
  // commit, which is shipped if a replica takes it within a second).
  virtual void Stop() = 0;
};

}  // namespace ccbeta::service

#endif  // CCBETA_SERVER_SERVICE_REPLICATION_H_
