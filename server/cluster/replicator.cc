#include "server/cluster/replicator.h"

#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <optional>
#include <type_traits>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/synchronization/notification.h"
#include "server/cluster/node_registration.h"
#include "server/cluster/placement.h"
#include "server/cluster/replica_service.h"
#include "server/service/proto_convert.h"

namespace ccbeta::cluster {

namespace {

constexpr size_t kRecordBytes = sizeof(uint64_t) + sizeof(EntryState);

// Whether `members` (sorted by table, then node) has a replica of `table`.
template <class Members>
bool AnyOf(const Members& members, const std::string& table) {
  auto it = members.lower_bound({table, {}});
  if (it == members.end()) return false;
  if constexpr (std::is_same_v<typename Members::value_type, typename Members::key_type>) {
    return it->first == table;
  } else {
    return it->first.first == table;
  }
}

void AppendRecord(std::string* out, uint64_t key, const EntryState& state) {
  const size_t at = out->size();
  out->resize(at + kRecordBytes);
  std::memcpy(out->data() + at, &key, sizeof key);
  std::memcpy(out->data() + at + sizeof key, &state, sizeof state);
}

}  // namespace

Replicator::Replicator(ClusterView* view, Options options)
    : view_(view),
      options_(std::move(options)),
      replica_(std::make_unique<ReplicaService>(view, options_.node_id)) {}

Replicator::~Replicator() { Stop(); }

void Replicator::Attach(EstimatorRegistry* registry, WhenDurable when_durable,
                        std::function<void(const Producers&)> release, Admit admit) {
  registry_ = registry;
  release_ = std::move(release);
  when_durable_ = when_durable;
  replica_->Attach(registry, std::move(when_durable), std::move(admit));
  ticker_ = std::thread([this] { Tick(); });
}

grpc::Service* Replicator::service() { return replica_.get(); }

uint64_t Replicator::RefusedStreams() const { return replica_->refused(); }

uint64_t Replicator::DeletedStrayCopies() const {
  return deleted_strays_.load(std::memory_order_relaxed);
}

void Replicator::StopServing() {
  replica_->Shutdown();
  // Calls waiting for replicas (Sync) are answered: the server's shutdown
  // waits for every call, and a replica that never answers would keep it
  // waiting for ever.
  std::vector<std::function<void(absl::Status)>> waiting;
  {
    absl::MutexLock lock(&mu_);
    not_serving_ = true;
    for (auto& [table, waiters] : waiters_) {
      for (Waiter& w : waiters) waiting.push_back(std::move(w.done));
    }
    waiters_.clear();
  }
  for (auto& done : waiting) done(absl::UnavailableError("the server is shutting down"));
}

std::vector<Replicator::Item> Replicator::Split(const EstimatorRegistry::Cut& cut) {
  std::vector<Item> items;
  absl::flat_hash_map<uint64_t, size_t> by_id;
  auto item = [&](uint64_t id) -> Item& {
    auto [it, added] = by_id.try_emplace(id, items.size());
    if (added) {
      auto name = names_.find(id);
      if (name == names_.end()) name = names_.emplace(id, registry_->TableNameOf(id)).first;
      items.emplace_back();
      items.back().table = name->second;
      items.back().commit = cut.number;
    }
    return items[it->second];
  };
  for (const EstimatorRegistry::TableOp& op : cut.ops) {
    if (op.kind == EstimatorRegistry::TableOp::Kind::kCreate) names_[op.table_id] = op.config.name;
    Item& i = item(op.table_id);
    switch (op.kind) {
      case EstimatorRegistry::TableOp::Kind::kCreate:
        i.created = true;
        i.config = op.config;
        break;
      case EstimatorRegistry::TableOp::Kind::kReset:
        i.reset = true;
        break;
      case EstimatorRegistry::TableOp::Kind::kDelete:
        i.deleted = true;
        break;
    }
  }
  // Entries only of tables with replicas (a table of none has nothing to
  // ship: its producers are still gated, and released at once).
  absl::flat_hash_map<uint64_t, bool> shipped;
  auto ships = [&](uint64_t id) {
    auto [it, added] = shipped.try_emplace(id, true);
    if (added) {
      std::optional<Placement> p = view_->PlacementOf(item(id).table);
      it->second = !p.has_value() || !p->replicas.empty();
    }
    return it->second;
  };
  for (const EstimatorRegistry::Cut::Chunk& c : cut.chunks) {
    if (!ships(c.table_id)) {
      item(c.table_id);
      continue;
    }
    Item& i = item(c.table_id);
    const uint64_t first = uint64_t{c.chunk} << kChunkShift;
    c.ForEachCopied(
        [&](uint32_t k, const EntryState& state) { AppendRecord(&i.entries, first + k, state); });
  }
  for (const auto& [id, total] : cut.table_totals) {
    Item& i = item(id);
    i.has_total = true;
    i.total = total;
  }
  // Each producer to its table's item (the live one, of a name deleted
  // and created again in this commit).
  absl::flat_hash_map<absl::string_view, size_t> by_name;
  for (size_t k = 0; k < items.size(); ++k) {
    if (!items[k].deleted) by_name.try_emplace(items[k].table, k);
  }
  for (const auto& [key, seq] : cut.producers) {
    auto it = by_name.find(TableOfProducerKey(key));
    if (it != by_name.end()) items[it->second].producers.emplace_back(key, seq);
  }
  for (const EstimatorRegistry::TableOp& op : cut.ops) {
    if (op.kind == EstimatorRegistry::TableOp::Kind::kDelete) names_.erase(op.table_id);
  }
  items.erase(
      std::remove_if(items.begin(), items.end(), [](const Item& i) { return i.table.empty(); }),
      items.end());
  return items;
}

Replicator::Link* Replicator::LinkTo(const std::string& node) {
  std::unique_ptr<Link>& link = links_[node];
  if (link == nullptr) {
    link = std::make_unique<Link>();
    link->thread = std::thread([this, node] { RunLink(node); });
  }
  return link.get();
}

void Replicator::Enqueue(Link* link, std::shared_ptr<const Item> item) {
  if (link->restart) return;  // the stream starts over: it will have snapshots
  link->queued[item->table] = item->commit;
  if (item->deleted) {
    link->queued.erase(item->table);  // (created too: and deleted again)
    link->unacked.erase(item->table);
  } else if (!item->snapshot) {
    // (A snapshot's marker is no update: a replica caught up whose stream
    // started over does not lag; the outsider's idle tables at 5 s.)
    link->unacked[item->table].emplace_back(item->commit, absl::Now());
  }
  link->queued_bytes += item->entries.size();
  link->queue.push_back(std::move(item));
  if (link->queued_bytes > options_.max_queued_bytes && !link->restart) {
    // A replica slower than its primary: the stream starts over, with
    // snapshots, rather than hold the primary's memory for ever.
    link->restart = true;
    if (link->context != nullptr) static_cast<grpc::ClientContext*>(link->context)->TryCancel();
  }
}

void Replicator::ResetLink(Link* link) {
  // What the stream had, the next one sends again, from snapshots.
  link->queue.clear();
  link->queued_bytes = 0;
  link->queued.clear();
  link->acked.clear();
  link->epoch_of.clear();
  link->restart = false;
  // The lag goes on from the oldest update not acknowledged: it is
  // acknowledged with the snapshot that comes next (numbered after it).
  for (auto& [table, unacked] : link->unacked) {
    if (unacked.empty()) continue;
    const absl::Time oldest = unacked.front().second;
    unacked.clear();
    unacked.emplace_back(last_committed_, oldest);
  }
}

void Replicator::Refresh(Link* link, const std::string& table, int64_t epoch) {
  auto [it, added] = link->epoch_of.try_emplace(table, epoch);
  if (added || it->second == epoch) return;
  it->second = epoch;
  ForgetTable(link, table);
}

void Replicator::ForgetTable(Link* link, const std::string& table) {
  link->queued.erase(table);
  link->acked.erase(table);
  link->unacked.erase(table);
  std::deque<std::shared_ptr<const Item>>& queue = link->queue;
  for (auto i = queue.begin(); i != queue.end();) {
    if ((*i)->table != table) {
      ++i;
      continue;
    }
    link->queued_bytes -= (*i)->entries.size();
    i = queue.erase(i);
  }
}

void Replicator::EnsureSnapshot(Link* link, const std::string& table, int64_t epoch, bool update) {
  Refresh(link, table, epoch);
  if (link->restart || link->queued.contains(table)) return;
  auto marker = std::make_shared<Item>();
  marker->table = table;
  marker->commit = last_committed_;
  marker->snapshot = true;
  Enqueue(link, marker);
  // The commit it stands for: the replica lags from it until the
  // snapshot (which holds it) is acknowledged.
  if (update) link->unacked[table].emplace_back(marker->commit, absl::Now());
}

void Replicator::Committed(const EstimatorRegistry::Cut& cut) {
  std::vector<Item> items = Split(cut);
  Producers released;
  std::vector<std::function<void(absl::Status)>> run;
  {
    absl::MutexLock lock(&mu_);
    last_committed_ = cut.number;
    if (stop_) return;
    for (Item& i : items) {
      std::optional<Placement> placement = view_->PlacementOf(i.table);
      if (placement.has_value() && placement->primary != options_.node_id) continue;  // a copy
      if (placement.has_value()) {
        replicas_of_[i.table] = *placement;
      } else if (auto r = replicas_of_.find(i.table); i.deleted && r != replicas_of_.end()) {
        placement = r->second;  // unplaced already
      }
      // The epoch it is committed in: a deposed primary's commits are
      // refused for it, and a delete goes with the placement's last epoch.
      if (placement.has_value()) i.epoch = placement->epoch;
      if (i.deleted) replicas_of_.erase(i.table);  // (created too: and deleted again)
      if (options_.mode == Mode::kSync && !i.producers.empty()) {
        gates_[i.table].push_back(Gate{i.commit, i.producers, absl::Now()});
      }
      if (placement.has_value()) {
        auto shared = std::make_shared<const Item>(std::move(i));
        for (const std::string& replica : placement->replicas) {
          Link* link = LinkTo(replica);
          Refresh(link, shared->table, placement->epoch);
          if (shared->created && !shared->deleted) {
            // The commit that created the table holds all of it: a copy
            // made from it is whole, with no snapshot.
            Enqueue(link, shared);
            catching_up_[Member(shared->table, replica)] = CatchUp{shared->commit, absl::Now()};
          } else if (link->queued.contains(shared->table)) {
            Enqueue(link, shared);
          } else if (!shared->deleted) {
            EnsureSnapshot(link, shared->table, placement->epoch, /*update=*/true);
          }
        }
        CheckGates(shared->table, &released, &run);
      }
    }
  }
  Publish(std::move(released), std::move(run));
}

Replicator::Producers Replicator::Durable(const Producers& producers) {
  if (options_.mode == Mode::kAsync) return producers;
  Producers now;
  for (const auto& p : producers) {
    if (TableOfProducerKey(p.first).empty()) now.push_back(p);  // not a table's: not held
  }
  return now;
}

uint64_t Replicator::DurableSeq(absl::string_view key) const {
  if (options_.mode == Mode::kAsync || TableOfProducerKey(key).empty()) {
    return registry_->DurableSeq(key);
  }
  absl::MutexLock lock(&mu_);
  auto it = replicated_.find(key);
  return it == replicated_.end() ? 0 : it->second;
}

void Replicator::WhenReplicated(std::string table, std::string key,
                                std::function<void(absl::Status)> done) {
  if (options_.mode == Mode::kAsync) {
    done(absl::OkStatus());
    return;
  }
  // Durable here as of the call (the caller waited for the commit).
  const uint64_t seq = registry_->DurableSeq(key);
  Producers released;
  std::vector<std::function<void(absl::Status)>> run;
  {
    absl::MutexLock lock(&mu_);
    if (stop_ || not_serving_) {
      run.push_back([done = std::move(done)](absl::Status) {
        done(absl::UnavailableError("the server is shutting down"));
      });
    } else {
      waiters_[table].push_back(
          Waiter{last_committed_, std::move(key), seq, std::move(done), absl::Now()});
      CheckGates(table, &released, &run);
    }
  }
  Publish(std::move(released), std::move(run));
}

bool Replicator::Has(const std::string& node, const std::string& table, uint64_t commit) const {
  auto link = links_.find(node);
  if (link == links_.end()) return false;
  auto queued = link->second->queued.find(table);
  if (queued == link->second->queued.end()) return false;
  auto acked = link->second->acked.find(table);
  return acked != link->second->acked.end() && acked->second >= std::min(commit, queued->second);
}

bool Replicator::Replicated(const std::string& table, uint64_t commit,
                            const Placement& placement) const {
  for (const std::string& replica : placement.in_sync) {
    if (!Has(replica, table, commit)) return false;
  }
  for (auto it = joining_.lower_bound(Member(table, ""));
       it != joining_.end() && it->first == table; ++it) {
    if (!Has(it->second, table, commit)) return false;
  }
  for (auto it = catching_up_.lower_bound(Member(table, ""));
       it != catching_up_.end() && it->first.first == table; ++it) {
    if (!Has(it->first.second, table, commit)) return false;
  }
  return true;
}

void Replicator::CheckGates(const std::string& table, Producers* released,
                            std::vector<std::function<void(absl::Status)>>* run) {
  std::optional<Placement> placement = view_->PlacementOf(table);
  if (!placement.has_value()) return;  // not visible yet (or gone: its gates wait)
  const bool ours = placement->primary == options_.node_id;
  if (auto g = gates_.find(table); g != gates_.end()) {
    std::deque<Gate>& gates = g->second;
    while (!gates.empty() && (!ours || Replicated(table, gates.front().commit, *placement))) {
      for (auto& [key, seq] : gates.front().producers) {
        if (ours) {
          uint64_t& r = replicated_[key];
          r = std::max(r, seq);
          released->emplace_back(key, seq);
        }
      }
      gates.pop_front();
    }
    if (gates.empty()) gates_.erase(g);
  }
  if (auto w = waiters_.find(table); w != waiters_.end()) {
    std::deque<Waiter>& waiters = w->second;
    while (!waiters.empty() && (!ours || Replicated(table, waiters.front().commit, *placement))) {
      Waiter& front = waiters.front();
      if (ours) {
        uint64_t& r = replicated_[front.key];
        r = std::max(r, front.seq);
        run->push_back(std::move(front.done));
      } else {
        run->push_back([done = std::move(front.done), table](absl::Status) {
          done(absl::UnavailableError(absl::StrCat("table ", table, " moved to another node")));
        });
      }
      waiters.pop_front();
    }
    if (waiters.empty()) waiters_.erase(w);
  }
}

void Replicator::Publish(Producers released, std::vector<std::function<void(absl::Status)>> run) {
  if (!released.empty() && release_) release_(released);
  for (auto& done : run) done(absl::OkStatus());
}

void Replicator::OnAck(const std::string& node, const std::string& table, uint64_t commit) {
  Producers released;
  std::vector<std::function<void(absl::Status)>> run;
  {
    absl::MutexLock lock(&mu_);
    auto link = links_.find(node);
    if (link == links_.end() || !link->second->queued.contains(table)) return;
    uint64_t& acked = link->second->acked[table];
    acked = std::max(acked, commit);
    if (auto u = link->second->unacked.find(table); u != link->second->unacked.end()) {
      while (!u->second.empty() && u->second.front().first <= commit) u->second.pop_front();
      if (u->second.empty()) link->second->unacked.erase(u);
    }
    CheckGates(table, &released, &run);
  }
  Publish(std::move(released), std::move(run));
}

void Replicator::Tick() {
  bool again = false;  // changes were made: look again at once
  while (true) {
    if (!again) {
      absl::MutexLock lock(&mu_);
      auto woken = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stop_ || wake_; };
      mu_.AwaitWithTimeout(absl::Condition(&woken), options_.tick);
    }
    std::vector<TableInfo> held = registry_->ListTables();
    std::map<std::string, Placement, std::less<>> placed = view_->tables();
    const std::map<std::string, std::string> nodes = view_->nodes();
    Producers released;
    std::vector<std::function<void(absl::Status)>> run;
    Changes changes;
    std::vector<std::string> newly_ours;
    {
      absl::MutexLock lock(&mu_);
      if (stop_) return;
      wake_ = false;
      absl::flat_hash_set<std::string> ours;
      for (const TableInfo& t : held) {
        auto p = placed.find(t.config.name);
        if (p == placed.end() || p->second.primary != options_.node_id) continue;
        ours.insert(t.config.name);
        // Primary now with no replica to wait for (taken over, or placed so
        // by hand): its durable seqs count (the outsider's durable_seq of
        // 0). Not a new table's: its replicas are waited for (the CI's
        // finding: a batch durable before the replica had it).
        if (!ours_.contains(t.config.name) && p->second.in_sync.empty() &&
            !AnyOf(catching_up_, t.config.name) && !AnyOf(joining_, t.config.name)) {
          newly_ours.push_back(t.config.name);
        }
        for (const std::string& replica : p->second.replicas) {
          EnsureSnapshot(LinkTo(replica), t.config.name, p->second.epoch);
        }
      }
      ours_ = std::move(ours);
      Prune(placed);
      Decide(placed, nodes, &changes);
      std::vector<std::string> tables;
      for (const auto& [table, gates] : gates_) tables.push_back(table);
      for (const auto& [table, waiters] : waiters_) tables.push_back(table);
      for (const std::string& table : tables) CheckGates(table, &released, &run);
    }
    Publish(std::move(released), std::move(run));
    for (const std::string& table : newly_ours) CountDurableAsReplicated(table);
    DeleteStrays(held, placed);
    again = !changes.join.empty() || !changes.leave.empty() || !changes.undo.empty() ||
            !changes.elect.empty();
    Apply(changes);
  }
}

void Replicator::Decide(const std::map<std::string, Placement, std::less<>>& placed,
                        const std::map<std::string, std::string>& nodes, Changes* changes) {
  if (options_.etcd == nullptr) return;
  std::set<Member> leave(leave_asked_.begin(), leave_asked_.end());
  for (const auto& [table, p] : placed) {
    if (p.primary != options_.node_id) continue;
    for (const std::string& r : p.replicas) DecideJoin(Member(table, r), p, leave, changes);
  }
  const absl::Time late = absl::Now() - options_.replica_timeout;
  for (auto it = catching_up_.begin(); it != catching_up_.end();) {
    // (A table the view does not show yet is a new one of ours: the CI's
    // finding, a replica not waited for right after the creation.)
    auto p = placed.find(it->first.first);
    const bool theirs = p != placed.end() && p->second.primary != options_.node_id;
    it = theirs || it->second.since < late ? catching_up_.erase(it) : std::next(it);
  }
  if (options_.mode == Mode::kSync) {
    // Replicas in sync that held back durability for too long.
    auto check = [&](const std::string& table, uint64_t commit,
                     absl::Time since) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      auto p = placed.find(table);
      if (since > late || p == placed.end() || p->second.primary != options_.node_id) return;
      for (const std::string& r : p->second.in_sync) {
        if (!Has(r, table, commit)) leave.insert(Member(table, r));
      }
      for (auto it = joining_.lower_bound(Member(table, ""));
           it != joining_.end() && it->first == table; ++it) {
        if (!Has(it->second, table, commit)) leave.insert(*it);
      }
    };
    for (const auto& [table, gates] : gates_) {
      if (!gates.empty()) check(table, gates.front().commit, gates.front().since);
    }
    for (const auto& [table, waiters] : waiters_) {
      if (!waiters.empty()) check(table, waiters.front().commit, waiters.front().since);
    }
  }
  for (const Member& m : undo_) leave.insert(m);
  changes->leave.assign(leave.begin(), leave.end());
  DecideFailovers(placed, nodes, changes);
}

void Replicator::DecideJoin(const Member& m, const Placement& p, const std::set<Member>& leave,
                            Changes* changes) {
  const auto& [table, r] = m;
  if (joining_.count(m) > 0) {
    if (p.InSync(r) && undo_.count(m) == 0) joining_.erase(m);  // the view has it now
    return;
  }
  auto link = links_.find(r);
  if (p.InSync(r) || link == links_.end() || link->second->context == nullptr ||
      link->second->restart || !link->second->queued.contains(table) || leave.count(m) > 0) {
    return;
  }
  Link& l = *link->second;
  const uint64_t queued = l.queued.at(table);
  auto a = l.acked.find(table);
  const uint64_t acked = a == l.acked.end() ? 0 : a->second;
  // It joins once it has every commit up to a point from which on it was
  // required (durability waited for it): then every acknowledged commit
  // is in it. Under a steady producer "everything queued" is never
  // reached (there is always a commit in flight: the CI's hang, a replica
  // out of the set for as long as the stream ran), so a replica close
  // behind the primary is required from now, and joins once it has what
  // is queued now. Close: its replication lag (the oldest commit it has
  // not acknowledged has waited that long) is within a quarter of
  // --replica_timeout, which bounds what requiring it costs durability.
  // (It was "it has what was queued at the last tick", with a mark not
  // kept while the replica was in sync: a stopped replica, taken out,
  // had the stale mark and was required again at once, and durability
  // waited another --replica_timeout for it.)
  auto c = catching_up_.find(m);
  if (acked >= queued || (c != catching_up_.end() && acked >= c->second.target)) {
    joining_.insert(m);  // required from now on
    if (c != catching_up_.end()) catching_up_.erase(c);
    changes->join.push_back(m);
  } else if (c == catching_up_.end() &&
             LagOf(l, table) <= std::max(options_.tick, options_.replica_timeout / 4)) {
    catching_up_[m] = CatchUp{queued, absl::Now()};
  }
}

absl::Duration Replicator::LagOf(const Link& link, const std::string& table) {
  auto unacked = link.unacked.find(table);
  if (unacked == link.unacked.end() || unacked->second.empty()) return absl::ZeroDuration();
  return std::max(absl::ZeroDuration(), absl::Now() - unacked->second.front().second);
}

void Replicator::DecideFailovers(const std::map<std::string, Placement, std::less<>>& placed,
                                 const std::map<std::string, std::string>& nodes,
                                 Changes* changes) {
  const absl::Time now = absl::Now();
  absl::flat_hash_map<std::string, absl::Time> dead;
  for (const auto& [table, p] : placed) {
    if (p.primary == options_.node_id || nodes.count(p.primary) > 0 ||
        !p.InSync(options_.node_id)) {
      continue;
    }
    // The first live in-sync replica tries at once; each next one a
    // second later (if those before it could not).
    int rank = 0;
    for (const std::string& r : p.in_sync) {
      if (r == options_.node_id) break;
      if (nodes.count(r) > 0) ++rank;
    }
    auto seen = dead_since_.find(table);
    const absl::Time since = seen == dead_since_.end() ? now : seen->second;
    dead[table] = since;
    if (now - since >= absl::Seconds(rank)) changes->elect.emplace_back(table, p);
  }
  dead_since_ = std::move(dead);
}

void Replicator::Apply(const Changes& changes) {
  for (const Member& m : changes.join) {
    const Changed c = ChangeInSync(m.first, m.second, /*join=*/true);
    absl::MutexLock lock(&mu_);
    if (c == Changed::kRefused) joining_.erase(m);
    if (c == Changed::kUnknown) undo_.insert(m);  // made or not: taken out to be sure
  }
  for (const Member& m : changes.leave) {
    const Changed c = ChangeInSync(m.first, m.second, /*join=*/false);
    absl::MutexLock lock(&mu_);
    if (c != Changed::kUnknown) {
      joining_.erase(m);
      undo_.erase(m);
    }
    if (leave_asked_.erase(m) > 0) left_[m] = c == Changed::kDone;
  }
  for (const auto& [table, from] : changes.elect) TakeOver(table, from);
}

Replicator::Changed Replicator::ChangeInSync(const std::string& table, const std::string& node,
                                             bool join) {
  for (int attempt = 0; attempt < 3; ++attempt) {
    // As etcd holds it (the view may be behind).
    absl::StatusOr<std::optional<Placement>> stored =
        ReadPlacement(*options_.etcd, options_.prefix, table);
    if (!stored.ok() && !absl::IsDataLoss(stored.status())) return Changed::kUnknown;
    if (!stored.ok() || !stored->has_value()) return Changed::kRefused;
    std::optional<Placement>& from = *stored;
    if (from->primary != options_.node_id) return Changed::kRefused;
    if (join &&
        std::find(from->replicas.begin(), from->replicas.end(), node) == from->replicas.end()) {
      return Changed::kRefused;
    }
    if (from->InSync(node) == join) {
      view_->WaitFor(from->mod_revision, absl::Seconds(2));
      return Changed::kDone;
    }
    Placement to = *from;
    to.in_sync.clear();
    for (const std::string& r : from->replicas) {
      if (r == node ? join : from->InSync(r)) to.in_sync.push_back(r);
    }
    absl::StatusOr<bool> done =
        ReplacePlacement(*options_.etcd, options_.prefix, table, *from, &to);
    if (!done.ok()) return Changed::kUnknown;
    if (*done) {
      if (!join) {
        std::fprintf(stderr, "ccbetad: table %s: replica %s is out of the in-sync set\n",
                     table.c_str(), node.c_str());
      }
      view_->WaitFor(to.mod_revision, absl::Seconds(2));
      return Changed::kDone;
    }
  }
  return Changed::kUnknown;  // changed under each try: the next round tries again
}

bool Replicator::TakeOver(const std::string& table, const Placement& from) {
  if (options_.may_serve && !options_.may_serve()) return false;
  // A copy this node holds whole (in sync: no snapshot under way).
  absl::StatusOr<TableInfo> held = registry_->GetTable(table);
  if (!held.ok() || !held->damage.empty()) return false;
  Placement to = Succession(from, options_.node_id);
  absl::StatusOr<bool> done = ReplacePlacement(*options_.etcd, options_.prefix, table, from, &to,
                                               {NodeKey(options_.prefix, from.primary)});
  if (!done.ok() || !*done) return false;
  std::fprintf(stderr, "ccbetad: took table %s over from node %s, which is gone (epoch %lld)\n",
               table.c_str(), from.primary.c_str(), static_cast<long long>(to.epoch));
  view_->WaitFor(to.mod_revision, absl::Seconds(2));
  CountDurableAsReplicated(table);
  return true;
}

void Replicator::CountDurableAsReplicated(const std::string& table) {
  Producers released;
  for (const auto& [key, seq] : registry_->ProducersOf(table)) {
    released.emplace_back(key, registry_->DurableSeq(key));
  }
  {
    absl::MutexLock lock(&mu_);
    for (auto& [key, seq] : released) {
      uint64_t& r = replicated_[key];
      r = std::max(r, seq);
      seq = r;
    }
  }
  Publish(std::move(released), {});
}

bool Replicator::LeaveBeforeSnapshot(const std::string& node, const std::string& table) {
  const Member m(table, node);
  absl::MutexLock lock(&mu_);
  std::optional<Placement> placement = view_->PlacementOf(table);
  if (options_.etcd == nullptr ||
      (joining_.count(m) == 0 && (!placement.has_value() || !placement->InSync(node)))) {
    return true;  // not in sync: nothing to change
  }
  leave_asked_.insert(m);
  left_.erase(m);
  wake_ = true;
  Link* link = links_[node].get();
  auto answered = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) -> bool {
    return stop_ || link->ended || link->restart || left_.count(m) > 0;
  };
  mu_.Await(absl::Condition(&answered));
  auto it = left_.find(m);
  if (it == left_.end()) {
    leave_asked_.erase(m);
    return false;
  }
  const bool out = it->second;
  left_.erase(it);
  return out;
}

int64_t Replicator::EpochOf(const std::string& table) const {
  std::optional<Placement> placement = view_->PlacementOf(table);
  return placement.has_value() ? placement->epoch : 0;
}

bool Replicator::Send(Stream* stream, const Item& item) {
  const int64_t epoch = item.epoch;
  size_t at = 0;
  do {
    rv1::ReplicaFeed feed;
    rv1::TableCommit* c = feed.mutable_commit();
    c->set_table(item.table);
    c->set_epoch(static_cast<uint64_t>(epoch));
    c->set_commit(item.commit);
    if (at == 0) {
      c->set_created(item.created);
      c->set_reset(item.reset);
      c->set_deleted(item.deleted);
      if (item.created) {
        TableInfo info;
        info.config = item.config;
        service::TableToProto(info, c->mutable_config());
      }
    }
    const size_t n = std::min(options_.max_piece_bytes, item.entries.size() - at);
    c->set_entries(item.entries.substr(at, n));
    at += n;
    if (at == item.entries.size()) {
      c->set_complete(true);
      c->set_total_updates(item.has_total ? item.total : 0);
      if (!item.has_total) {
        absl::StatusOr<TableInfo> info = registry_->GetTable(item.table);
        c->set_total_updates(info.ok() ? info->total_updates : 0);
      }
      for (const auto& [key, seq] : item.producers) {
        rv1::ProducerSeq* p = c->add_producers();
        p->set_key(key);
        p->set_last_seq(seq);
      }
    }
    if (!stream->Write(feed)) return false;
  } while (at < item.entries.size());
  return true;
}

bool Replicator::SendSnapshot(Stream* stream, const Item& item) {
  absl::StatusOr<TableInfo> info = registry_->GetTable(item.table);
  if (!info.ok()) return true;  // deleted since: the delete follows
  const int64_t epoch = EpochOf(item.table);
  const uint64_t page = options_.max_piece_bytes / kRecordBytes;
  for (uint64_t first = 0;; first += page) {
    rv1::ReplicaFeed feed;
    rv1::TableCommit* c = feed.mutable_commit();
    c->set_table(item.table);
    c->set_epoch(static_cast<uint64_t>(epoch));
    c->set_commit(item.commit);
    c->set_snapshot(true);
    if (first == 0) service::TableToProto(*info, c->mutable_config());
    absl::StatusOr<std::vector<EntryState>> states = registry_->Read(item.table, first, page);
    if (!states.ok()) return true;  // deleted meanwhile
    std::string* entries = c->mutable_entries();
    entries->reserve(states->size() * kRecordBytes);
    for (size_t k = 0; k < states->size(); ++k) AppendRecord(entries, first + k, (*states)[k]);
    if (first + page >= info->entries) {
      // Read last, after every entry: no producer is behind what the
      // entries hold (a consistent cut once the commits that follow are
      // applied).
      for (const auto& [key, seq] : registry_->ProducersOf(item.table)) {
        rv1::ProducerSeq* p = c->add_producers();
        p->set_key(key);
        p->set_last_seq(seq);
      }
      absl::StatusOr<TableInfo> now = registry_->GetTable(item.table);
      c->set_total_updates(now.ok() ? now->total_updates : info->total_updates);
      c->set_complete(true);
      return stream->Write(feed);
    }
    if (!stream->Write(feed)) return false;
  }
}

absl::Status Replicator::Serve(const std::string& node, const std::string& address) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(-1);
  args.SetMaxSendMessageSize(-1);
  auto stub = rv1::Replication::NewStub(grpc::CreateCustomChannel(
      address,
      options_.peer_credentials ? options_.peer_credentials : grpc::InsecureChannelCredentials(),
      args));
  grpc::ClientContext context;
  if (!options_.peer_authorization.empty()) {
    context.AddMetadata("authorization", options_.peer_authorization);
  }
  {
    absl::MutexLock lock(&mu_);
    if (stop_) return absl::CancelledError("stopping");
    Link* link = links_[node].get();
    link->context = &context;
    link->ended = false;
    // Overflowed while no stream ran: what it dropped is gone, so what is
    // queued is not whole either (the outsider's stalled durability).
    if (link->restart) ResetLink(link);
  }
  auto stream = std::make_unique<Stream>(&context, [&stub](grpc::ClientContext* c, auto* reactor) {
    stub->async()->Replicate(c, reactor);
  });
  rv1::ReplicaFeed hello;
  hello.mutable_hello()->set_primary_node(options_.node_id);
  std::thread reader;
  if (stream->Write(hello)) {
    reader = std::thread([&] {
      rv1::ReplicaAck ack;
      while (stream->Read(&ack)) OnAck(node, ack.table(), ack.commit());
      // The call is over (the replica died, say): the writer stops too,
      // even while it waits for something to send (the outsider's stalled
      // durability: it waited for a commit that waited for it).
      context.TryCancel();
      absl::MutexLock lock(&mu_);
      links_[node]->ended = true;
    });
    while (true) {
      std::shared_ptr<const Item> item;
      {
        absl::MutexLock lock(&mu_);
        Link* link = links_[node].get();
        auto ready = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
          return stop_ || link->restart || link->ended || !link->queue.empty();
        };
        mu_.Await(absl::Condition(&ready));
        if (stop_ || link->restart || link->ended) break;
        item = link->queue.front();
        link->queue.pop_front();
        link->queued_bytes -= item->entries.size();
      }
      // A replica in sync leaves the set before its copy is mid-snapshot.
      if (item->snapshot && !LeaveBeforeSnapshot(node, item->table)) break;
      if (!(item->snapshot ? SendSnapshot(stream.get(), *item) : Send(stream.get(), *item))) break;
    }
  }
  context.TryCancel();
  if (reader.joinable()) reader.join();
  grpc::Status status = stream->Finish();
  absl::MutexLock lock(&mu_);
  Link* link = links_[node].get();
  link->context = nullptr;
  ResetLink(link);
  return absl::Status(static_cast<absl::StatusCode>(status.error_code()), status.error_message());
}

void Replicator::RunLink(const std::string& node) {
  absl::Duration backoff = absl::Milliseconds(50);
  while (true) {
    const std::map<std::string, std::string> nodes = view_->nodes();
    auto it = nodes.find(node);
    absl::Status ended = it == nodes.end()
                             ? absl::UnavailableError(absl::StrCat("node ", node, " is not live"))
                             : Serve(node, it->second);
    absl::MutexLock lock(&mu_);
    if (stop_) return;
    Link* link = links_[node].get();
    ResetLink(link);  // (a node not live: nothing queues up for it meanwhile)
    const std::string error(ended.message());
    if (error != link->last_error) {
      std::fprintf(stderr, "ccbetad: replication to node %s: %s\n", node.c_str(),
                   ended.ok() ? "ended" : error.c_str());
      link->last_error = error;
    }
    auto stopping = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stop_; };
    mu_.AwaitWithTimeout(absl::Condition(&stopping), backoff);
    backoff = std::min(backoff * 2, options_.max_backoff);
  }
}

absl::Status Replicator::AwaitCaughtUp(const std::string& table, const std::string& node,
                                       absl::Time deadline) {
  // Everything applied so far is committed, and so queued to the link.
  auto committed = std::make_shared<absl::Notification>();
  when_durable_([committed](absl::Status) { committed->Notify(); });
  if (!committed->WaitForNotificationWithDeadline(deadline)) {
    return absl::DeadlineExceededError(
        absl::StrCat("this node's commit of table ", table, " did not end in time"));
  }
  absl::MutexLock lock(&mu_);
  auto link = links_.find(node);
  auto queued = link == links_.end() ? nullptr : &link->second->queued;
  if (queued == nullptr || !queued->contains(table)) {
    return absl::UnavailableError(
        absl::StrCat("table ", table, " is not being replicated to node ", node));
  }
  const uint64_t target = queued->at(table);
  const Link* l = link->second.get();
  auto caught_up = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    auto acked = l->acked.find(table);
    return stop_ || (acked != l->acked.end() && acked->second >= target);
  };
  if (!mu_.AwaitWithDeadline(absl::Condition(&caught_up), deadline)) {
    return absl::DeadlineExceededError(absl::StrCat("node ", node, " did not acknowledge table ",
                                                    table, "'s last commit in time"));
  }
  if (stop_) return absl::UnavailableError("the node is shutting down");
  return absl::OkStatus();
}

absl::Status Replicator::DropCopy(const std::string& table) {
  absl::Status deleted = registry_->DeleteTable(table);
  return absl::IsNotFound(deleted) ? absl::OkStatus() : deleted;
}

namespace {

// Whether `p` leaves `node` out: neither its primary nor a replica.
bool LeavesOut(const Placement& p, const std::string& node) {
  return p.primary != node &&
         std::find(p.replicas.begin(), p.replicas.end(), node) == p.replicas.end();
}

}  // namespace

void Replicator::DeleteStrays(const std::vector<TableInfo>& held,
                              const std::map<std::string, Placement, std::less<>>& placed) {
  if (options_.stray_grace == absl::ZeroDuration()) return;
  const absl::Time now = absl::Now();
  std::map<std::string, absl::Time> seen;
  std::set<std::string> placed_here;
  for (const TableInfo& t : held) {
    const std::string& table = t.config.name;
    auto p = placed.find(table);
    if (p == placed.end()) continue;  // (and forgotten: placed again elsewhere, not a stray)
    if (!LeavesOut(p->second, options_.node_id)) {
      placed_here.insert(table);
      continue;
    }
    // Only a copy the cluster placed here: one this node held as it
    // started (its own from before it joined, say, which --adopt_tables
    // found placed elsewhere) is kept.
    if (placed_here_.count(table) == 0) continue;
    placed_here.insert(table);
    auto since = stray_since_.find(table);
    seen[table] = since == stray_since_.end() ? now : since->second;
    if (now - seen[table] < options_.stray_grace) continue;
    // Decided again under the replica side's lock, on the view as it is then.
    absl::StatusOr<bool> deleted = replica_->DeleteIfUnfed(table, now - options_.stray_grace, [&] {
      std::optional<Placement> q = view_->PlacementOf(table);
      return q.has_value() && LeavesOut(*q, options_.node_id);
    });
    if (!deleted.ok()) {
      std::fprintf(stderr, "ccbetad: this node's stray copy of table %s was not deleted: %s\n",
                   table.c_str(), std::string(deleted.status().message()).c_str());
      continue;
    }
    if (!*deleted) continue;
    seen.erase(table);
    placed_here.erase(table);
    deleted_strays_.fetch_add(1, std::memory_order_relaxed);
    std::fprintf(
        stderr,
        "ccbetad: deleted this node's copy of table %s: placed on %s (replicas %s, "
        "epoch %lld) without this node for %s (--stray_copy_grace)\n",
        table.c_str(), p->second.primary.c_str(),
        p->second.replicas.empty() ? "none" : absl::StrJoin(p->second.replicas, ",").c_str(),
        static_cast<long long>(p->second.epoch),
        absl::FormatDuration(options_.stray_grace).c_str());
  }
  stray_since_ = std::move(seen);
  placed_here_ = std::move(placed_here);
}

std::string Replicator::LinkDown(const std::string& node) const {
  absl::MutexLock lock(&mu_);
  auto link = links_.find(node);
  if (link == links_.end() || link->second->context != nullptr) return "";
  return link->second->last_error;
}

bool Replicator::Holds(const std::string& table) const { return registry_->GetTable(table).ok(); }

void Replicator::Prune(const std::map<std::string, Placement, std::less<>>& placed) {
  for (auto& [node, link] : links_) {
    std::vector<std::string> gone;
    for (const auto& [table, epoch] : link->epoch_of) {
      auto p = placed.find(table);
      if (p == placed.end()) continue;  // new, not in the view yet (or deleted: shipped)
      const std::vector<std::string>& replicas = p->second.replicas;
      if (p->second.primary != options_.node_id ||
          std::find(replicas.begin(), replicas.end(), node) == replicas.end()) {
        gone.push_back(table);
      }
    }
    for (const std::string& table : gone) {
      ForgetTable(link.get(), table);
      link->epoch_of.erase(table);
    }
  }
}

void Replicator::Forget(const std::string& table, const std::string& node) {
  absl::MutexLock lock(&mu_);
  auto link = links_.find(node);
  if (link == links_.end()) return;
  ForgetTable(link->second.get(), table);
  link->second->epoch_of.erase(table);
}

std::map<std::string, absl::Duration> Replicator::Lag(const std::string& table) const {
  std::map<std::string, absl::Duration> out;
  std::optional<Placement> p = view_->PlacementOf(table);
  if (!p.has_value() || p->primary != options_.node_id) return out;
  absl::MutexLock lock(&mu_);
  for (const std::string& replica : p->replicas) {
    auto link = links_.find(replica);
    if (link == links_.end()) continue;
    if (link->second->unacked.contains(table) || link->second->acked.contains(table)) {
      out[replica] = LagOf(*link->second, table);
    }
  }
  return out;
}

std::map<std::string, uint64_t> Replicator::Acked(const std::string& table) const {
  absl::MutexLock lock(&mu_);
  std::map<std::string, uint64_t> out;
  for (const auto& [node, link] : links_) {
    auto it = link->acked.find(table);
    out[node] = it == link->acked.end() ? 0 : it->second;
  }
  return out;
}

void Replicator::Stop() {
  std::vector<std::thread> threads;
  std::vector<std::function<void(absl::Status)>> waiting;
  {
    absl::MutexLock lock(&mu_);
    if (stop_) return;
    // What the last commits queued goes out, if the replicas take it soon.
    auto sent = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
      for (const auto& [node, link] : links_) {
        if (!link->queue.empty() && link->context != nullptr) return false;
      }
      return true;
    };
    mu_.AwaitWithTimeout(absl::Condition(&sent), absl::Seconds(1));
    stop_ = true;
    for (auto& [node, link] : links_) {
      if (link->context != nullptr) static_cast<grpc::ClientContext*>(link->context)->TryCancel();
      threads.push_back(std::move(link->thread));
    }
    for (auto& [table, waiters] : waiters_) {
      for (Waiter& w : waiters) waiting.push_back(std::move(w.done));
    }
    waiters_.clear();
  }
  if (ticker_.joinable()) ticker_.join();
  for (std::thread& t : threads) t.join();
  for (auto& done : waiting) done(absl::UnavailableError("the server is shutting down"));
}

}  // namespace ccbeta::cluster
