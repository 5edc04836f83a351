// `Router`: where a cluster serves each table (issue 21, docs/CLUSTER.md),
// as the service asks it. A server alone has none and serves every table it
// holds; a cluster node's router (server/cluster/table_router.h) answers
// from its view of etcd and places new tables there.
//
// Implementations are thread-safe: `Route` runs on gRPC's threads and on
// the update path, so it must not block; `Place` and `Unplace` talk to etcd
// and answer on a thread of their own.

#ifndef CCBETA_SERVER_SERVICE_ROUTER_H_
#define CCBETA_SERVER_SERVICE_ROUTER_H_

#include <functional>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/time/time.h"
#include "ccbeta/v1/ccbeta.pb.h"

namespace ccbeta::service {

class Router {
 public:
  virtual ~Router() = default;

  // Where `table` is served: nullopt for here (its primary is this node);
  // else its location, with `primary_address` empty while the primary is
  // not live; NotFound when it is placed nowhere (a copy this node may hold
  // of it is not served). Must not block.
  virtual absl::StatusOr<std::optional<v1::TableLocation>> Route(absl::string_view table) const = 0;

  // Whether this node holds a copy of `table` it must not serve (placed on
  // another node when this one started), forgetting it: CreateTable that
  // places the table here replaces that copy.
  virtual bool TakeStale(absl::string_view table) = 0;

  // A table about to be created: its placement, the one stored or else one
  // chosen and stored now. `done` gets nullopt when this node is to create
  // it (with `placed_now` whether this call stored the placement), else
  // where it is to be created; or etcd's error (DataLoss for a stored
  // placement that cannot be read). Runs `done` on another thread.
  using Placed =
      std::function<void(absl::StatusOr<std::optional<v1::TableLocation>> where, bool placed_now)>;
  virtual void Place(std::string table, Placed done) = 0;

  // The placement of a table this node served goes (it was deleted, or
  // its creation failed). `done` on another thread.
  virtual void Unplace(std::string table, std::function<void(absl::Status)> done) = 0;

  // At start, before serving: the tables this node holds (`held`) that no
  // one has placed are placed here. Returns those of them it does not
  // serve, each with why ("is placed on node node-b"); or etcd's error.
  virtual absl::StatusOr<std::vector<std::pair<std::string, std::string>>> Adopt(
      const std::vector<std::string>& held) = 0;

  // Every placed table's location, in name order, and the live nodes.
  virtual v1::LocateResponse Locate() const = 0;
  // OK while this node holds its lease in etcd, and so may serve its tables
  // and vouch for its view (Locate answers only then); else UNAVAILABLE,
  // saying why. Must not block.
  virtual absl::Status MayServe() const = 0;
  // This node's id (--node_id).
  virtual std::string NodeId() const = 0;

  // Moves the primary of `table` (served here) to node `node`, as the
  // MoveTable rpc says (ccbeta.proto): `done` gets its new location, or
  // why not, on another thread; `deadline` bounds the wait for `node`.
  using Moved = std::function<void(absl::StatusOr<v1::TableLocation> where)>;
  virtual void Move(std::string table, std::string node, absl::Time deadline, Moved done) = 0;

  // Marks `node` drained, or not (`undo`), as the DrainNode rpc says:
  // `done` gets whether it was marked before, once etcd has it (and this
  // node's view shows it), or why not, on another thread.
  virtual void Drain(std::string node, bool undo,
                     std::function<void(absl::StatusOr<bool>)> done) = 0;
};

}  // namespace ccbeta::service

#endif  // CCBETA_SERVER_SERVICE_ROUTER_H_
