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
  // 1 for a table's first placement; raised with every change of primary,
  // so that a deposed primary's writes for an older epoch can be refused.
  int64_t epoch = 1;

  bool operator==(const Placement& other) const {
    return primary == other.primary && replicas == other.replicas && epoch == other.epoch;
  }
};

// The placement of `table` over `nodes` (node ids, in any order, repeats
// ignored) with up to `replicas` replicas (fewer when there are not that
// many other nodes). InvalidArgument with no nodes or negative replicas.
absl::StatusOr<Placement> ChoosePlacement(absl::string_view table,
                                          const std::vector<std::string>& nodes, int replicas);

// The placement as stored in etcd: {"primary": ID, "replicas": [ID...],
// "epoch": N}.
std::string PlacementJson(const Placement& placement);
// What etcd holds, which anyone with access to it may have written:
// DataLoss, naming what is wrong, for anything but a placement as
// PlacementJson writes it (node ids as --node_id allows, an epoch of 1 or
// more, no replica twice or the primary's).
absl::StatusOr<Placement> ParsePlacement(absl::string_view json);

// PREFIX/tables/TABLE.
std::string TableKey(absl::string_view prefix, absl::string_view table);

// The table's placement: the one stored, or else `chosen`, stored now with
// an etcd transaction (written only if absent), so that of two creators the
// second gets the first's. DataLoss for a stored value ParsePlacement
// refuses; etcd's errors as EtcdClient returns them.
absl::StatusOr<Placement> PlaceTable(EtcdClient& etcd, absl::string_view prefix,
                                     absl::string_view table, const Placement& chosen);

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_PLACEMENT_H_
