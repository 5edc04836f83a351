// Where a table lives in a cluster (issue 21): its primary node, its
// replicas, and the epoch of that placement. Chosen by rendezvous hashing
// over the live nodes, and stored at PREFIX/tables/NAME by the first
// creator: concurrent creators of one table agree on the first's.
//
// Rendezvous (highest random weight) hashing: each node's weight for a
// table is a hash of the two names (SHA-256, so every node and every
// version computes the same); the heaviest is the primary, the next ones
// the replicas. Adding a node moves only the tables it now wins; removing
// one moves only the tables it held. Any node decides alone, from the list
// of live nodes, with no table counts to keep.

#ifndef CCBETA_SERVER_CLUSTER_PLACEMENT_H_
#define CCBETA_SERVER_CLUSTER_PLACEMENT_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "server/cluster/etcd_client.h"

namespace ccbeta::cluster {

struct Placement {
  std::string primary;                // a node id
  std::vector<std::string> replicas;  // node ids, none the primary's, no two alike
  // The replicas that hold every update the primary acknowledged durable,
  // in a consistent cut (none mid-snapshot): those a failover may elect.
  // A subset of `replicas`, in their order. Only the primary changes it
  // (docs/CLUSTER.md "Failover"): a replica leaves before it is sent a
  // snapshot or once it is slower than --replica_timeout, and joins again
  // once it has caught up.
  std::vector<std::string> in_sync;
  // 1 for a table's first placement; raised with every change of primary,
  // so that a deposed primary's writes for an older epoch can be refused.
  int64_t epoch = 1;
  // Not stored: the etcd revision that last wrote the placement, as read
  // (0: not read from etcd). Changes are transactions on it.
  int64_t mod_revision = 0;

  bool operator==(const Placement& other) const {
    return primary == other.primary && replicas == other.replicas && in_sync == other.in_sync &&
           epoch == other.epoch;
  }
  bool InSync(absl::string_view node) const;
};

// The placement of `table` over `nodes` (node ids, in any order, repeats
// ignored) with up to `replicas` replicas (fewer when there are not that
// many other nodes). InvalidArgument with no nodes or negative replicas.
absl::StatusOr<Placement> ChoosePlacement(absl::string_view table,
                                          const std::vector<std::string>& nodes, int replicas);

// The placement as stored in etcd: {"primary": ID, "replicas": [ID...],
// "in_sync": [ID...], "epoch": N}.
std::string PlacementJson(const Placement& placement);
// What etcd holds, which anyone with access to it may have written:
// DataLoss, naming what is wrong, for anything but a placement as
// PlacementJson writes it (node ids as --node_id allows, an epoch of 1 or
// more, no replica twice or the primary's, in_sync a subset of the
// replicas in their order). A placement stored before in_sync existed
// (three fields) has every replica in sync, as sync replication made them.
absl::StatusOr<Placement> ParsePlacement(absl::string_view json);

// The placement after `node`, one of `from`'s in-sync replicas, takes
// over from its dead primary: `node` the primary, the old primary a
// replica in its place (it gets a snapshot if it comes back), no replica in
// sync yet (each joins once it has caught up with the new primary), the
// epoch one higher.
Placement Succession(const Placement& from, absl::string_view node);

// PREFIX/tables/TABLE.
std::string TableKey(absl::string_view prefix, absl::string_view table);

// The table's placement: the one stored, or else `chosen`, stored now with
// an etcd transaction (written only if absent), so that of two creators the
// second gets the first's (with its mod_revision). DataLoss for a stored
// value ParsePlacement refuses; etcd's errors as EtcdClient returns them.
absl::StatusOr<Placement> PlaceTable(EtcdClient& etcd, absl::string_view prefix,
                                     absl::string_view table, const Placement& chosen);

// The placement of `table` as etcd holds it now, with its mod_revision;
// nullopt for none. DataLoss for a value ParsePlacement refuses.
absl::StatusOr<std::optional<Placement>> ReadPlacement(EtcdClient& etcd, absl::string_view prefix,
                                                       absl::string_view table);

// Replaces the stored placement `from` (read at its mod_revision) with
// `to`: whether it did (false: it changed since, or the conditions failed).
// `absent` names keys that must not exist (a dead primary's node key, for
// an election). `to`'s mod_revision is set to the write's revision.
absl::StatusOr<bool> ReplacePlacement(EtcdClient& etcd, absl::string_view prefix,
                                      absl::string_view table, const Placement& from, Placement* to,
                                      const std::vector<std::string>& absent = {});

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_PLACEMENT_H_
