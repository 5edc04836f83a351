// `NodeRegistration`: a ccbetad's membership of a cluster (issue 21). The
// node's key, PREFIX/nodes/NODE_ID, holds where clients reach it, under a
// lease of its own that a thread keeps alive until `Stop`, which revokes
// it: the key goes at once. A node that dies without stopping is gone from
// etcd when its lease lapses (its TTL after the last renewal).
//
// The key's value is JSON: {"node_id": ..., "advertise": "host:port",
// "pid": ..., "registered_unix_ms": ...}.
//
// The lease is the node's right to serve its tables (docs/CLUSTER.md
// "Failover"): `LeaseHeld()` is true only while etcd cannot have let it
// lapse, by the node's own clock (a fifth of the TTL to spare, counted from
// before each renewal was asked). A node cut off from etcd, or stopped,
// stops serving before another node may take its tables over.
//
// One live node per id: `Start` refuses an id another live node holds. A
// node whose lease lapsed anyway (etcd unreachable, or this process stopped,
// for longer than the TTL) registers again under a new lease when it can,
// unless another node took the id meanwhile; `registered()` says which.
//
// Thread-safe.

#ifndef CCBETA_SERVER_CLUSTER_NODE_REGISTRATION_H_
#define CCBETA_SERVER_CLUSTER_NODE_REGISTRATION_H_

#include <atomic>
#include <chrono>
#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <thread>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/notification.h"
#include "absl/time/time.h"
#include "server/cluster/etcd_client.h"

namespace ccbeta::cluster {

struct NodeOptions {
  // The cluster's keys live under it: "/" and then printable ASCII without
  // white space, not ending in "/" (several clusters can share one etcd).
  std::string prefix = "/ccbeta";
  // The node's name in the cluster: 1 to 64 of A-Z a-z 0-9 . _ -
  std::string node_id;
  // Where clients reach this node's API: host:port (not a wildcard
  // address), or unix:PATH for a cluster on one machine.
  std::string advertise;
  // The lease's TTL: how long after its death a node stays registered.
  // Renewed every third of it. 2 s to 1 h (etcd raises shorter leases to
  // its own minimum, 2 s with its default election timeout).
  absl::Duration lease_ttl = absl::Seconds(3);
};

// Whether `id` is a node id as NodeOptions::node_id says.
bool IsNodeId(absl::string_view id);

// InvalidArgument naming the first option that is not as NodeOptions says.
absl::Status CheckNodeOptions(const NodeOptions& options);

// PREFIX/nodes/NODE_ID.
std::string NodeKey(const NodeOptions& options);
std::string NodeKey(absl::string_view prefix, absl::string_view node_id);
// PREFIX/drain/: a key PREFIX/drain/NODE_ID (no lease, any value) marks
// the node drained (DrainNode).
std::string DrainPrefix(absl::string_view prefix);

class NodeRegistration {
 public:
  // Whether the id is free now: AlreadyExists (as `Start`) when a live node
  // holds it, Unavailable or DeadlineExceeded when etcd does not answer. For
  // a start that checks before it touches anything; `Start` still decides
  // (two nodes that start at once with one id: one of them is refused).
  static absl::Status CheckFree(EtcdClient& etcd, const NodeOptions& options);

  // Registers the node. InvalidArgument for bad options, AlreadyExists when
  // a live node holds the id (naming where it serves), Unavailable or
  // DeadlineExceeded when etcd does not answer. `etcd` must outlive this.
  //
  // A node whose id another node registered (under a lease of its own)
  // while this one was out of touch is displaced: `on_displaced` runs once,
  // on the renewer's thread, with why, and the renewals end. The node must
  // then stop serving: one id is never served by two processes.
  static absl::StatusOr<std::unique_ptr<NodeRegistration>> Start(
      EtcdClient* etcd, const NodeOptions& options,
      std::function<void(const absl::Status& why)> on_displaced = nullptr);
  ~NodeRegistration();  // Stop()

  // Ends the renewals and revokes the lease (its key goes); idempotent.
  // The revocation's error, if etcd did not answer (the lease then lapses
  // by itself).
  absl::Status Stop();

  // Whether the node's key is its own now: false after its lease lapsed
  // until it registered again.
  bool registered() const { return registered_.load(); }
  // The lease it holds now (0 while not registered).
  int64_t lease() const { return lease_.load(); }
  // Whether the lease surely holds now: registered, and renewed recently
  // enough that etcd cannot have let it lapse.
  bool LeaseHeld() const;
  // The etcd revision of the node key's latest registration: a view of etcd
  // as of it or later knows every change made while this node was away.
  int64_t registered_revision() const { return registered_revision_.load(); }

 private:
  struct Registered {
    int64_t lease = 0;
    int64_t revision = 0;                         // of the key's write
    std::chrono::steady_clock::time_point asked;  // before the lease was granted
  };
  NodeRegistration(EtcdClient* etcd, NodeOptions options, std::string value,
                   const Registered& registered,
                   std::function<void(const absl::Status&)> on_displaced);
  // Grants a lease and writes the key under it if no one holds it.
  static absl::StatusOr<Registered> Register(EtcdClient& etcd, const NodeOptions& options,
                                             const std::string& value);
  // The lease was granted or renewed with `ttl` by a request sent at `asked`.
  void HeldFrom(std::chrono::steady_clock::time_point asked, absl::Duration ttl);
  void Renew();  // the thread
  // After a renewal: whether the key is still this node's. Deleted, it is
  // written again; overwritten under this node's lease, its value is put
  // back; held under no lease (by hand), the node is not registered (its
  // lease revoked) until it can register again; held under another lease,
  // the node is displaced. False once displaced.
  bool CheckOwnKey();
  // Another node's lease holds the key now: says so, and on_displaced_.
  void Displaced(const absl::Status& why);

  EtcdClient* const etcd_;
  const NodeOptions options_;
  const std::string key_, value_;
  std::atomic<int64_t> lease_;
  std::atomic<bool> registered_{true};
  std::atomic<int64_t> registered_revision_{0};
  std::atomic<int64_t> held_until_ns_{0};  // steady_clock, since its epoch
  absl::Notification stop_;
  std::atomic<bool> stopped_{false};
  const std::function<void(const absl::Status&)> on_displaced_;
  std::thread renewer_;
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_NODE_REGISTRATION_H_
