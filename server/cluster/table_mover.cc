#include "server/cluster/table_mover.h"

#include <algorithm>
#include <cstdio>
#include <map>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "server/cluster/node_registration.h"

namespace ccbeta::cluster {
namespace {

// How often a move looks again at what it waits for, and so how soon it
// notices the mover stopping.
constexpr absl::Duration kPoll = absl::Milliseconds(50);

absl::Status Late(const std::string& table, const std::string& node, absl::string_view what) {
  return absl::DeadlineExceededError(absl::StrCat("table ", table, " was not moved to node ", node,
                                                  " in time: ", what,
                                                  "; it is served where it was"));
}

// etcd's own deadline is no DEADLINE_EXCEEDED of the move's (the
// outsider's: etcd stopped, a move failed "DEADLINE_EXCEEDED: etcd at ...").
absl::Status Etcd(const absl::Status& s) {
  if (!absl::IsDeadlineExceeded(s) && !absl::IsUnavailable(s)) return s;
  return absl::UnavailableError(absl::StrCat("etcd did not answer: ", s.message()));
}

absl::Status Changed(const std::string& table) {
  return absl::AbortedError(absl::StrCat("the placement of table ", table,
                                         " changed during the move (another move, or a "
                                         "failover): it was not moved; ask again"));
}

}  // namespace

TableMover::TableMover(EtcdClient* etcd, ClusterView* view, TableRouter* router,
                       Replicator* replicator, Options options)
    : etcd_(etcd),
      view_(view),
      router_(router),
      replicator_(replicator),
      options_(std::move(options)) {}

TableMover::~TableMover() { Stop(); }

void TableMover::Stop() {
  std::thread last;
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
    last = std::move(thread_);
  }
  if (last.joinable()) last.join();
  if (drainer_.joinable()) drainer_.join();
}

bool TableMover::Stopping() const {
  absl::MutexLock lock(&mu_);
  return stopping_;
}

void TableMover::Move(std::string table, std::string node, absl::Time deadline,
                      std::function<void(absl::StatusOr<Placement>)> done) {
  if (!IsNodeId(node)) {
    done(absl::InvalidArgumentError(
        "a node id is 1 to 64 of [A-Za-z0-9_.-], starting with a letter or digit"));
    return;
  }
  if (view_->drained().count(node) > 0) {
    done(absl::FailedPreconditionError(absl::StrCat(
        "node ", node, " is drained: tables move away from it, not to it (ccbeta drain --undo)")));
    return;
  }
  // Already there (as the view shows it): nothing to do, even while
  // another move is under way.
  if (std::optional<Placement> now = view_->PlacementOf(table);
      now.has_value() && now->primary == node) {
    done(*now);
    return;
  }
  std::thread previous;
  {
    absl::MutexLock lock(&mu_);
    if (stopping_ || busy_) {
      done(absl::UnavailableError(
          stopping_ ? "the node is shutting down"
                    : "another move of this node's tables is under way: ask again after it"));
      return;
    }
    busy_ = true;
    previous = std::move(thread_);  // done with its move: busy_ was false
  }
  if (previous.joinable()) previous.join();
  absl::MutexLock lock(&mu_);
  if (stopping_) {  // (stopped while the last thread was joined)
    busy_ = false;
    done(absl::UnavailableError("the node is shutting down"));
    return;
  }
  thread_ = std::thread(
      [this, table = std::move(table), node = std::move(node), deadline, done = std::move(done)] {
        absl::StatusOr<Placement> moved = DoMove(table, node, deadline);
        done(std::move(moved));
        absl::MutexLock lock(&mu_);
        busy_ = false;
      });
}

int TableMover::HandOver(absl::Time deadline) {
  {
    absl::MutexLock lock(&mu_);
    auto idle = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return !busy_ || stopping_; };
    if (!mu_.AwaitWithDeadline(absl::Condition(&idle), deadline) || stopping_) return 0;
    busy_ = true;  // for good: Stop() follows
  }
  const std::map<std::string, std::string> live = view_->nodes();
  const std::set<std::string> drained = view_->drained();
  int moved = 0;
  for (const auto& [table, p] : view_->tables()) {
    if (p.primary != options_.node_id) continue;
    auto taker = std::find_if(p.in_sync.begin(), p.in_sync.end(), [&](const std::string& r) {
      return live.count(r) > 0 && drained.count(r) == 0;
    });
    if (taker == p.in_sync.end()) {
      std::fprintf(stderr,
                   "ccbetad: stopping: table %s has no live in-sync replica to take it: it fails "
                   "over once this node's lease goes\n",
                   table.c_str());
      continue;
    }
    if (absl::Now() >= deadline) {
      std::fprintf(stderr,
                   "ccbetad: stopping: no time left to hand table %s over (--handover_timeout): "
                   "it fails over once this node's lease goes\n",
                   table.c_str());
      continue;
    }
    absl::StatusOr<Placement> to = DoMove(table, *taker, deadline);
    if (to.ok()) {
      ++moved;
    } else {
      std::fprintf(stderr, "ccbetad: stopping: table %s was not handed to node %s: %s\n",
                   table.c_str(), taker->c_str(), std::string(to.status().message()).c_str());
    }
  }
  absl::MutexLock lock(&mu_);
  stopping_ = true;
  return moved;
}

absl::StatusOr<Placement> TableMover::Read(const std::string& table) const {
  absl::StatusOr<std::optional<Placement>> stored = ReadPlacement(*etcd_, options_.prefix, table);
  if (!stored.ok()) return Etcd(stored.status());
  if (!stored->has_value()) {
    return absl::NotFoundError(
        absl::StrCat("no table named \"", table, "\" is placed in the cluster"));
  }
  return **stored;
}

absl::StatusOr<Placement> TableMover::DoMove(const std::string& table, const std::string& node,
                                             absl::Time deadline) {
  absl::StatusOr<Placement> from = Read(table);
  if (!from.ok()) return from.status();
  if (from->primary != options_.node_id) return Changed(table);
  if (node == from->primary) return from;
  if (!replicator_->Holds(table)) {  // being deleted
    return absl::NotFoundError(absl::StrCat("no table named \"", table, "\""));
  }
  if (view_->nodes().count(node) == 0) {
    return absl::FailedPreconditionError(
        absl::StrCat("node ", node, " is not live: a table moves only to a live node"));
  }
  const bool added =
      std::find(from->replicas.begin(), from->replicas.end(), node) == from->replicas.end();
  if (added) {
    if (absl::Status made = AddReplica(table, node); !made.ok()) return made;
  }
  absl::StatusOr<Placement> moved = Switch(table, node, added, deadline);
  if (!moved.ok() && added) TakeOut(table, node);
  return moved;
}

absl::Status TableMover::AddReplica(const std::string& table, const std::string& node) {
  for (int attempt = 0; attempt < 3; ++attempt) {
    absl::StatusOr<Placement> from = Read(table);
    if (!from.ok()) return from.status();
    if (from->primary != options_.node_id) return Changed(table);
    Placement to = *from;
    to.replicas.push_back(node);
    absl::StatusOr<bool> done = ReplacePlacement(*etcd_, options_.prefix, table, *from, &to);
    if (!done.ok()) return Etcd(done.status());
    if (*done) {
      std::fprintf(stderr, "ccbetad: moving table %s to node %s: it is a replica now\n",
                   table.c_str(), node.c_str());
      return absl::OkStatus();
    }
  }
  return Changed(table);  // (the in-sync set changing under it each time)
}

absl::Status TableMover::AwaitInSync(const std::string& table, const std::string& node,
                                     absl::Time deadline) {
  while (true) {
    absl::StatusOr<Placement> p = Read(table);
    if (!p.ok()) return p.status();
    if (p->primary != options_.node_id) return Changed(table);
    if (std::find(p->replicas.begin(), p->replicas.end(), node) == p->replicas.end()) {
      return Changed(table);
    }
    if (p->InSync(node)) return absl::OkStatus();
    if (Stopping()) return absl::UnavailableError("the node is shutting down");
    if (!replicator_->Holds(table)) {  // deleted meanwhile
      return absl::NotFoundError(absl::StrCat("table ", table, " was deleted during the move"));
    }
    // (The outsider's: a node killed while it copied cost the move its
    // whole deadline, 29.5 s, and a vague message.)
    if (view_->nodes().count(node) == 0) {
      return absl::UnavailableError(
          absl::StrCat("node ", node, " is no longer live: table ", table, " was not moved"));
    }
    if (absl::Now() + kPoll > deadline) {
      const std::string down = replicator_->LinkDown(node);
      return Late(table, node,
                  down.empty()
                      ? "it did not catch up"
                      : absl::StrCat("it did not catch up (replication to it: ", down, ")"));
    }
    absl::SleepFor(kPoll);
  }
}

absl::StatusOr<Placement> TableMover::Switch(const std::string& table, const std::string& node,
                                             bool added, absl::Time deadline) {
  if (absl::Status in_sync = AwaitInSync(table, node, deadline); !in_sync.ok()) return in_sync;
  router_->Fence(table, node);
  if (absl::Status caught_up = CatchUp(table, node, deadline); !caught_up.ok()) {
    router_->Unfence(table);
    return caught_up;
  }
  // The ticker may change the in-sync set of the other replicas under the
  // transaction: then it is tried again, on the placement read again.
  absl::StatusOr<std::optional<Placement>> handed = std::nullopt;
  for (int attempt = 0; attempt < 3 && handed.ok() && !handed->has_value(); ++attempt) {
    handed = Hand(table, node, added);
  }
  if (!handed.ok() || !handed->has_value()) {
    // (Made or not, when etcd did not answer: if made, the view shows it
    // soon, and the epoch fences what this node commits meanwhile.)
    router_->Unfence(table);
    return handed.ok() ? Changed(table) : handed.status();
  }
  const Placement& to = **handed;
  view_->WaitFor(to.mod_revision, absl::Seconds(2));
  router_->Unfence(table);  // now refused with the new primary's address
  std::fprintf(stderr, "ccbetad: moved table %s to node %s (epoch %lld)\n", table.c_str(),
               node.c_str(), static_cast<long long>(to.epoch));
  if (added) {
    if (absl::Status dropped = replicator_->DropCopy(table); !dropped.ok()) {
      std::fprintf(stderr, "ccbetad: table %s moved, but this node's copy was not deleted: %s\n",
                   table.c_str(), std::string(dropped.message()).c_str());
    }
  }
  return to;
}

absl::Status TableMover::CatchUp(const std::string& table, const std::string& node,
                                 absl::Time deadline) {
  const absl::Time until = std::min(deadline, absl::Now() + options_.fence_timeout);
  absl::Status caught_up;
  do {
    if (view_->nodes().count(node) == 0) {
      return absl::UnavailableError(
          absl::StrCat("node ", node, " is no longer live: table ", table, " was not moved"));
    }
    caught_up = replicator_->AwaitCaughtUp(table, node, std::min(until, absl::Now() + kPoll));
  } while (absl::IsDeadlineExceeded(caught_up) && absl::Now() < until && !Stopping());
  if (caught_up.ok()) return caught_up;
  if (Stopping()) return absl::UnavailableError("the node is shutting down");
  if (!absl::IsDeadlineExceeded(caught_up)) return caught_up;
  if (until < deadline) {
    return absl::UnavailableError(
        absl::StrCat("node ", node, " did not acknowledge what this node applied of table ", table,
                     " within ", absl::FormatDuration(options_.fence_timeout),
                     " (--replica_timeout): the table was not moved, and is served where it was"));
  }
  return Late(table, node, "it did not acknowledge all this node applied");
}

absl::StatusOr<std::optional<Placement>> TableMover::Hand(const std::string& table,
                                                          const std::string& node, bool added) {
  absl::StatusOr<Placement> from = Read(table);
  if (!from.ok()) return from.status();
  if (from->primary != options_.node_id || !from->InSync(node)) return Changed(table);
  Placement to = Succession(*from, node);
  if (added) {
    // It was no replica: this node leaves the placement, which keeps its
    // number of replicas.
    to.replicas.erase(std::remove(to.replicas.begin(), to.replicas.end(), options_.node_id),
                      to.replicas.end());
  }
  absl::StatusOr<bool> done = ReplacePlacement(*etcd_, options_.prefix, table, *from, &to);
  if (!done.ok()) return Etcd(done.status());
  if (!*done) return std::optional<Placement>();
  return std::optional<Placement>(std::move(to));
}

absl::Status TableMover::RemoveReplica(const std::string& table, const std::string& node) {
  absl::Status last = absl::OkStatus();
  for (int attempt = 0; attempt < 3; ++attempt) {
    absl::StatusOr<Placement> p = Read(table);
    if (!p.ok()) {
      last = p.status();
      continue;
    }
    if (p->primary != options_.node_id) return Changed(table);  // not ours to change now
    Placement to = *p;
    to.replicas.erase(std::remove(to.replicas.begin(), to.replicas.end(), node), to.replicas.end());
    to.in_sync.erase(std::remove(to.in_sync.begin(), to.in_sync.end(), node), to.in_sync.end());
    if (to.replicas.size() == p->replicas.size()) return absl::OkStatus();
    absl::StatusOr<bool> done = ReplacePlacement(*etcd_, options_.prefix, table, *p, &to);
    if (!done.ok()) last = Etcd(done.status());
    if (done.ok() && *done) {
      // Its copy misses what comes next: made a replica again (within this
      // epoch), it gets a snapshot, not only the commits after it (the
      // ghost copy of an abandoned move, found by review).
      view_->WaitFor(to.mod_revision, absl::Seconds(2));
      replicator_->Forget(table, node);
      return absl::OkStatus();
    }
    if (done.ok()) last = Changed(table);
  }
  return last;
}

void TableMover::TakeOut(const std::string& table, const std::string& node) {
  absl::Status out = RemoveReplica(table, node);
  if (out.ok() || absl::IsAborted(out)) return;  // (aborted: not ours to change now)
  std::fprintf(stderr,
               "ccbetad: table %s: node %s, added as a replica for a move that was abandoned, "
               "could not be taken out again (%s): it stays a replica\n",
               table.c_str(), node.c_str(), std::string(out.message()).c_str());
}

// ---------------------------------------------------------------------------
// Draining.

void TableMover::StartDraining(absl::Duration period) {
  drainer_ = std::thread([this, period] { Drain(period); });
}

void TableMover::Drain(absl::Duration period) {
  while (true) {
    const bool stepped = DrainStep();
    absl::MutexLock lock(&mu_);
    auto stopping = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stopping_; };
    // (After a step, the next at once: a node's tables drain one by one.)
    if (mu_.AwaitWithTimeout(absl::Condition(&stopping), stepped ? absl::ZeroDuration() : period)) {
      return;
    }
  }
}

bool TableMover::Claim() {
  absl::MutexLock lock(&mu_);
  if (stopping_ || busy_) return false;
  busy_ = true;
  return true;
}

void TableMover::Release() {
  absl::MutexLock lock(&mu_);
  busy_ = false;
}

void TableMover::Say(const std::string& table, const std::string& what) {
  {
    absl::MutexLock lock(&mu_);
    std::string& said = said_[table];
    if (said == what) return;
    said = what;
  }
  std::fprintf(stderr, "ccbetad: draining: table %s: %s\n", table.c_str(), what.c_str());
}

namespace {

// The live node, neither drained nor in `p`, that rendezvous hashing puts
// first for `table`; empty if there is none.
std::string Taker(const std::string& table, const Placement& p,
                  const std::map<std::string, std::string>& live,
                  const std::set<std::string>& drained) {
  std::vector<std::string> free;
  for (const auto& [id, address] : live) {
    if (drained.count(id) > 0 || id == p.primary ||
        std::find(p.replicas.begin(), p.replicas.end(), id) != p.replicas.end()) {
      continue;
    }
    free.push_back(id);
  }
  if (free.empty()) return "";
  absl::StatusOr<Placement> chosen = ChoosePlacement(table, free, 0);
  return chosen.ok() ? chosen->primary : "";
}

}  // namespace

bool TableMover::DrainStep() {
  const std::set<std::string> drained = view_->drained();
  if (drained.empty()) return false;
  const std::map<std::string, std::string> live = view_->nodes();
  const absl::Time deadline = absl::Now() + absl::Minutes(10);
  for (const auto& [table, p] : view_->tables()) {
    if (p.primary != options_.node_id) continue;
    if (drained.count(p.primary) > 0) {
      std::string to;
      for (const std::string& r : p.in_sync) {
        if (drained.count(r) == 0 && live.count(r) > 0) {
          to = r;
          break;
        }
      }
      if (to.empty()) to = Taker(table, p, live, drained);
      if (to.empty()) {
        Say(table, "no live node that is not drained to move it to: it stays");
        continue;
      }
      if (!Claim()) return false;
      absl::StatusOr<Placement> moved = DoMove(table, to, deadline);
      Release();
      Say(table, moved.ok() ? absl::StrCat("moved to node ", to)
                            : absl::StrCat("not moved to node ", to,
                                           " (tried again): ", moved.status().message()));
      return true;
    }
    for (const std::string& r : p.replicas) {
      if (drained.count(r) == 0) continue;
      // One replica too many (an abandoned move's, etcd not answering
      // then: the outsider's): the drained one just leaves, if another is
      // in sync or it is not.
      const bool others_in_sync = std::any_of(p.in_sync.begin(), p.in_sync.end(),
                                              [&](const std::string& n) { return n != r; });
      if (static_cast<int>(p.replicas.size()) > options_.replicas &&
          (others_in_sync || !p.InSync(r))) {
        if (!Claim()) return false;
        absl::Status out = RemoveReplica(table, r);
        Release();
        Say(table, out.ok() ? absl::StrCat("drained node ", r,
                                           " left the placement (a replica more than --replicas)")
                            : absl::StrCat("drained node ", r,
                                           " did not leave (tried again): ", out.message()));
        return true;
      }
      const std::string with = Taker(table, p, live, drained);
      if (with.empty()) {
        Say(table, absl::StrCat("every live node that is not drained holds a copy already: "
                                "drained node ",
                                r, "'s copy stays"));
        break;
      }
      if (!Claim()) return false;
      absl::Status replaced = Replace(table, r, with, deadline);
      Release();
      Say(table, replaced.ok() ? absl::StrCat("node ", with, " took drained node ", r,
                                              "'s place as a replica")
                               : absl::StrCat("node ", with, " did not take drained node ", r,
                                              "'s place (tried again): ", replaced.message()));
      return true;
    }
  }
  return false;
}

absl::Status TableMover::Replace(const std::string& table, const std::string& drained,
                                 const std::string& with, absl::Time deadline) {
  if (absl::Status added = AddReplica(table, with); !added.ok()) return added;
  absl::Status replaced = AwaitInSync(table, with, deadline);
  if (replaced.ok()) replaced = RemoveReplica(table, drained);
  if (!replaced.ok()) TakeOut(table, with);
  return replaced;
}

}  // namespace ccbeta::cluster
