// `ClusterView`: what a node knows of its cluster (issue 21), kept current
// from etcd: the live nodes (PREFIX/nodes/ID: where each serves) and the
// tables' placements (PREFIX/tables/NAME). Read once, then watched from the
// revision read at; a watch that ends (its revisions compacted, its member
// gone) is followed by a fresh read and a new watch, retried with backoff
// while etcd does not answer. Between, the view is as of its `revision()`.
//
// What etcd holds there may have been written by anyone with access to it:
// an entry that is not what a node or a placement writes (a key whose id is
// not a node id, a value that does not parse) is left out of the view and
// listed in `damaged()`; the others are unaffected.
//
// Thread-safe.

#ifndef CCBETA_SERVER_CLUSTER_CLUSTER_VIEW_H_
#define CCBETA_SERVER_CLUSTER_CLUSTER_VIEW_H_

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "server/cluster/etcd_client.h"
#include "server/cluster/placement.h"

namespace ccbeta::cluster {

class ClusterView {
 public:
  // Reads the cluster under `prefix` (as NodeOptions::prefix) and starts
  // watching it. etcd's error if the first read fails. `etcd` must outlive
  // the view.
  static absl::StatusOr<std::unique_ptr<ClusterView>> Start(EtcdClient* etcd, std::string prefix);
  ~ClusterView();

  // Live node ids and where each serves, in id order.
  std::map<std::string, std::string> nodes() const ABSL_LOCKS_EXCLUDED(mu_);
  // Every table's placement, in name order.
  std::map<std::string, Placement, std::less<>> tables() const ABSL_LOCKS_EXCLUDED(mu_);
  // The node ids marked drained (PREFIX/drain/ID, DrainNode): live or not.
  std::set<std::string> drained() const ABSL_LOCKS_EXCLUDED(mu_);
  // Whose `table` is, as far as `node` is concerned: the update path's
  // question, answered without a copy.
  enum class Owner { kNode, kOther, kNobody };
  Owner OwnerOf(absl::string_view table, absl::string_view node) const ABSL_LOCKS_EXCLUDED(mu_);
  // The table's placement, if it has one.
  std::optional<Placement> PlacementOf(const std::string& table) const ABSL_LOCKS_EXCLUDED(mu_);
  // The keys left out, and why, in key order.
  std::map<std::string, std::string> damaged() const ABSL_LOCKS_EXCLUDED(mu_);
  // The etcd revision the view is as of.
  int64_t revision() const ABSL_LOCKS_EXCLUDED(mu_);
  // Waits, at most `timeout`, until the view is as of `revision` or later
  // (after a write of one's own: to see it); whether it got there.
  bool WaitFor(int64_t revision, absl::Duration timeout) const ABSL_LOCKS_EXCLUDED(mu_);

 private:
  ClusterView(EtcdClient* etcd, std::string prefix) : etcd_(etcd), prefix_(std::move(prefix)) {}
  // A fresh read of everything, replacing the view; then a watch from it.
  absl::Status Reload() ABSL_LOCKS_EXCLUDED(mu_);
  // The key as written (`kv`), or deleted (null).
  void Apply(const std::string& key, const EtcdClient::KeyValue* kv)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void ApplyEntry(const std::string& key, const EtcdClient::KeyValue* kv)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);    // Apply, but for the log
  void Maintain() ABSL_LOCKS_EXCLUDED(mu_);  // the thread: reloads after a watch ended

  EtcdClient* const etcd_;
  const std::string prefix_;
  mutable absl::Mutex mu_;
  std::map<std::string, std::string> nodes_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, Placement, std::less<>> tables_ ABSL_GUARDED_BY(mu_);
  std::set<std::string> drained_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, std::string> damaged_ ABSL_GUARDED_BY(mu_);
  int64_t revision_ ABSL_GUARDED_BY(mu_) = 0;
  bool watch_ended_ ABSL_GUARDED_BY(mu_) = false;
  bool stopping_ ABSL_GUARDED_BY(mu_) = false;
  std::unique_ptr<EtcdClient::Watch> watch_;  // Maintain's, and Start's before it runs
  std::thread maintainer_;
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_CLUSTER_VIEW_H_
