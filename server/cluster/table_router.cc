#include "server/cluster/table_router.h"

#include <algorithm>
#include <map>
#include <set>
#include <string>
#include <utility>

#include "absl/strings/str_cat.h"
#include "core/table_config.h"
#include "server/cluster/node_registration.h"
#include "server/cluster/placement.h"
#include "server/cluster/table_mover.h"

namespace ccbeta::cluster {

TableRouter::TableRouter(EtcdClient* etcd, const ClusterView* view, Options options)
    : etcd_(etcd), view_(view), options_(std::move(options)) {
  worker_ = std::thread([this] { Run(); });
}

TableRouter::~TableRouter() { Stop(); }

void TableRouter::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
  }
  if (TableMover* mover = mover_.exchange(nullptr)) mover->Stop();  // a move under way ends
  if (worker_.joinable()) worker_.join();
}

bool TableRouter::Enqueue(std::function<void()> work) {
  absl::MutexLock lock(&mu_);
  if (stopping_) return false;
  work_.push_back(std::move(work));
  return true;
}

namespace {
absl::Status Stopping() { return absl::UnavailableError("the node is shutting down"); }
}  // namespace

void TableRouter::Run() {
  while (true) {
    std::function<void()> work;
    {
      absl::MutexLock lock(&mu_);
      auto ready = [this]()
                       ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stopping_ || !work_.empty(); };
      mu_.Await(absl::Condition(&ready));
      if (work_.empty()) return;  // stopping, and all asked is done
      work = std::move(work_.front());
      work_.pop_front();
    }
    work();
  }
}

namespace {

// Up to `n` of `nodes`, in rendezvous hashing's order for `table`.
absl::StatusOr<std::vector<std::string>> Ranked(absl::string_view table,
                                                const std::vector<std::string>& nodes, int n) {
  if (n <= 0 || nodes.empty()) return std::vector<std::string>();
  absl::StatusOr<Placement> p = ChoosePlacement(table, nodes, n - 1);
  if (!p.ok()) return p.status();
  std::vector<std::string> ranked = {p->primary};
  ranked.insert(ranked.end(), p->replicas.begin(), p->replicas.end());
  return ranked;
}

}  // namespace

absl::StatusOr<Placement> TableRouter::Choose(absl::string_view table, bool here) const {
  std::vector<std::string> nodes;
  for (const auto& [id, address] : view_->nodes()) {
    if (id != options_.node_id) nodes.push_back(id);
  }
  if (!here) nodes.push_back(options_.node_id);  // it serves, registered or not yet
  // Drained nodes take no new table, unless there are too few others:
  // then they hold what is left over, after the others (better a replica
  // there than none: the outsider's table with no replica).
  const std::set<std::string> drained = view_->drained();
  std::vector<std::string> undrained, spare;
  for (const std::string& id : nodes) (drained.count(id) == 0 ? undrained : spare).push_back(id);
  // This node first (here), then the replicas; or the primary first.
  const int wanted = here ? options_.replicas : options_.replicas + 1;
  absl::StatusOr<std::vector<std::string>> order = Ranked(table, undrained, wanted);
  if (!order.ok()) return order.status();
  absl::StatusOr<std::vector<std::string>> more =
      Ranked(table, spare, wanted - static_cast<int>(order->size()));
  if (!more.ok()) return more.status();
  order->insert(order->end(), more->begin(), more->end());
  Placement p;
  if (here) {
    p.primary = options_.node_id;
    p.replicas = *std::move(order);
  } else {
    if (order->empty()) return absl::InvalidArgumentError("no node to place the table on");
    p.primary = order->front();
    p.replicas.assign(order->begin() + 1, order->end());
  }
  return p;
}

absl::StatusOr<std::vector<std::pair<std::string, std::string>>> TableRouter::Adopt(
    const std::vector<std::string>& held) {
  std::vector<std::pair<std::string, std::string>> not_served;
  for (const std::string& table : held) {
    std::optional<Placement> placed = view_->PlacementOf(table);
    if (!placed.has_value() && !options_.adopt) {
      absl::MutexLock lock(&tables_mu_);
      stale_.insert(table);
      not_served.emplace_back(
          table,
          "is placed nowhere (deleted while this node was away, or held from before "
          "it joined: start it once with --adopt_tables to place such tables here)");
      continue;
    }
    if (!placed.has_value()) {
      absl::StatusOr<Placement> chosen = Choose(table, /*here=*/true);
      if (!chosen.ok()) return chosen.status();
      absl::StatusOr<Placement> stored = PlaceTable(*etcd_, options_.prefix, table, *chosen);
      if (absl::IsDataLoss(stored.status())) {
        // One bad value in etcd keeps this table from being served, not
        // the node from starting (the outsider's finding).
        absl::MutexLock lock(&tables_mu_);
        stale_.insert(table);
        not_served.emplace_back(
            table, absl::StrCat("has a placement in etcd that cannot be read (",
                                stored.status().message(), "): delete the key ",
                                TableKey(options_.prefix, table), " to let this node place it"));
        continue;
      }
      if (!stored.ok()) return stored.status();
      placed = *std::move(stored);
    }
    absl::MutexLock lock(&tables_mu_);
    if (placed->primary == options_.node_id) {
      placed_here_[table] = placed->mod_revision;
    } else {
      stale_.insert(table);
      not_served.emplace_back(table, absl::StrCat("is placed on node ", placed->primary));
    }
  }
  return not_served;
}

v1::TableLocation TableRouter::LocationOf(absl::string_view table, const Placement& placement,
                                          const std::map<std::string, std::string>& nodes) const {
  v1::TableLocation where;
  where.set_table(std::string(table));
  where.set_primary_node(placement.primary);
  if (auto it = nodes.find(placement.primary); it != nodes.end()) {
    where.set_primary_address(it->second);
  }
  for (const std::string& r : placement.replicas) where.add_replica_nodes(r);
  for (const std::string& r : placement.in_sync) where.add_in_sync_nodes(r);
  where.set_epoch(static_cast<uint64_t>(placement.epoch));
  return where;
}

absl::Status TableRouter::MayServe() const {
  const NodeRegistration* registration = registration_.load();
  if (registration == nullptr) {
    return absl::UnavailableError(
        absl::StrCat("node ", options_.node_id, " is not registered in etcd yet"));
  }
  if (!registration->LeaseHeld()) {
    return absl::UnavailableError(absl::StrCat(
        "node ", options_.node_id,
        " cannot renew its lease in etcd now (etcd unreachable, or this process was stopped): it "
        "serves no table until it does, since another node may take its tables over"));
  }
  if (view_->revision() < registration->registered_revision()) {
    return absl::UnavailableError(absl::StrCat(
        "node ", options_.node_id, " registered again and is reading what changed meanwhile"));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::optional<v1::TableLocation>> TableRouter::Route(absl::string_view table) const {
  switch (view_->OwnerOf(table, options_.node_id)) {
    case ClusterView::Owner::kNode:
      if (absl::Status may = MayServe(); !may.ok()) return may;
      if (absl::Status moving = Moving(table); !moving.ok()) {
        // Served nowhere while it is handed over: the location with no
        // primary address says so (UNAVAILABLE, and the clients ask again).
        std::optional<Placement> placed = view_->PlacementOf(std::string(table));
        if (!placed.has_value()) return moving;
        v1::TableLocation where = LocationOf(table, *placed, view_->nodes());
        where.clear_primary_address();
        return std::optional<v1::TableLocation>(std::move(where));
      }
      return std::nullopt;
    case ClusterView::Owner::kNobody: {
      // Placed here a moment ago (the view may not have it yet), or nowhere.
      absl::MutexLock lock(&tables_mu_);
      if (auto placed = placed_here_.find(table);
          placed != placed_here_.end() && view_->revision() < placed->second) {
        if (absl::Status may = MayServe(); !may.ok()) return may;
        return std::nullopt;
      }
      const std::map<std::string, std::string> damaged = view_->damaged();
      if (auto d = damaged.find(TableKey(options_.prefix, table)); d != damaged.end()) {
        return absl::NotFoundError(absl::StrCat("table \"", table,
                                                "\"'s placement in etcd is damaged (", d->second,
                                                "): it is served nowhere until it is mended"));
      }
      return absl::NotFoundError(
          absl::StrCat("no table named \"", table, "\" is placed in the cluster"));
    }
    case ClusterView::Owner::kOther:
      break;
  }
  std::optional<Placement> placed = view_->PlacementOf(std::string(table));
  if (!placed.has_value() || placed->primary == options_.node_id) return Route(table);
  return std::optional<v1::TableLocation>(LocationOf(table, *placed, view_->nodes()));
}

absl::Status TableRouter::Moving(absl::string_view table) const {
  absl::MutexLock lock(&tables_mu_);
  auto fenced = fenced_.find(table);
  if (fenced == fenced_.end()) return absl::OkStatus();
  return absl::UnavailableError(absl::StrCat("table ", table, " is moving to node ", fenced->second,
                                             ": ask Locate again shortly"));
}

void TableRouter::Fence(const std::string& table, const std::string& node) {
  absl::MutexLock lock(&tables_mu_);
  fenced_[table] = node;
}

void TableRouter::Unfence(const std::string& table) {
  absl::MutexLock lock(&tables_mu_);
  fenced_.erase(table);
}

void TableRouter::Move(std::string table, std::string node, absl::Time deadline, Moved done) {
  TableMover* mover = mover_.load();
  if (mover == nullptr) {
    done(absl::FailedPreconditionError(
        "moving a table needs replication: this node runs with --replication=off"));
    return;
  }
  const std::string name = table;
  mover->Move(std::move(table), std::move(node), deadline,
              [this, name, done = std::move(done)](absl::StatusOr<Placement> moved) {
                if (!moved.ok()) {
                  done(moved.status());
                } else {
                  done(LocationOf(name, *moved));
                }
              });
}

void TableRouter::Drain(std::string node, bool undo,
                        std::function<void(absl::StatusOr<bool>)> done) {
  if (!IsNodeId(node)) {
    done(absl::InvalidArgumentError(
        "a node id is 1 to 64 of [A-Za-z0-9_.-], starting with a letter or digit"));
    return;
  }
  if (mover_.load() == nullptr) {
    done(absl::FailedPreconditionError(
        "draining a node moves its tables, which needs replication: this node runs with "
        "--replication=off"));
    return;
  }
  if (!Enqueue([this, node, undo, done] { done(DoDrain(node, undo)); })) done(Stopping());
}

absl::StatusOr<bool> TableRouter::DoDrain(const std::string& node, bool undo) {
  const std::string key = DrainPrefix(options_.prefix) + node;
  if (undo) {
    int64_t revision = 0;
    absl::StatusOr<bool> deleted = etcd_->Delete(key, &revision);
    if (!deleted.ok())
      return absl::UnavailableError(
          absl::StrCat("etcd did not answer: ", deleted.status().message()));
    // (Read your writes: a Locate through this node after the undo shows
    // it; seen in a local run: the mark still shown right after.)
    view_->WaitFor(revision, absl::Seconds(2));
    return *deleted;  // (etcd's answer: whether the mark was there)
  }
  const bool was = view_->drained().count(node) > 0;  // (as the view shows)
  bool known = view_->nodes().count(node) > 0;
  for (const auto& [table, p] : view_->tables()) {
    if (known) break;
    known = p.primary == node ||
            std::find(p.replicas.begin(), p.replicas.end(), node) != p.replicas.end();
  }
  if (!known) {
    return absl::FailedPreconditionError(
        absl::StrCat("node ", node, " is not live and holds no table: nothing to drain"));
  }
  absl::StatusOr<int64_t> put = etcd_->Put(key, "");
  if (!put.ok())
    return absl::UnavailableError(absl::StrCat("etcd did not answer: ", put.status().message()));
  view_->WaitFor(*put, absl::Seconds(2));
  return was;
}

v1::TableLocation TableRouter::LocationOf(absl::string_view table,
                                          const Placement& placement) const {
  return LocationOf(table, placement, view_->nodes());
}

bool TableRouter::TakeStale(absl::string_view table) {
  absl::MutexLock lock(&tables_mu_);
  return stale_.erase(table) > 0;
}

void TableRouter::Place(std::string table, Placed done) {
  if (!Enqueue([this, table, done] { DoPlace(table, done); })) done(Stopping(), false);
}

void TableRouter::DoPlace(const std::string& table, const Placed& done) {
  if (absl::Status valid = ValidateTableName(table); !valid.ok()) {
    done(valid, false);
    return;
  }
  bool placed_now = false;
  std::optional<Placement> placed = view_->PlacementOf(table);
  if (!placed.has_value()) {
    absl::StatusOr<Placement> chosen = Choose(table, /*here=*/false);
    if (!chosen.ok()) {
      done(chosen.status(), false);
      return;
    }
    absl::StatusOr<Placement> stored = PlaceTable(*etcd_, options_.prefix, table, *chosen);
    if (!stored.ok()) {
      done(stored.status(), false);
      return;
    }
    placed_now = *stored == *chosen;
    placed = *std::move(stored);
  }
  if (placed->primary == options_.node_id) {
    {
      absl::MutexLock lock(&tables_mu_);
      placed_here_[table] = placed->mod_revision;
    }
    done(std::optional<v1::TableLocation>(), placed_now);
    return;
  }
  done(std::optional<v1::TableLocation>(LocationOf(table, *placed, view_->nodes())), false);
}

void TableRouter::Unplace(std::string table, std::function<void(absl::Status)> done) {
  if (!Enqueue([this, table, done] { done(DoUnplace(table)); })) done(Stopping());
}

absl::Status TableRouter::DoUnplace(const std::string& table) {
  const std::string key = TableKey(options_.prefix, table);
  absl::StatusOr<std::optional<EtcdClient::KeyValue>> stored = etcd_->Get(key);
  if (!stored.ok()) return stored.status();
  if (!stored->has_value()) {
    absl::MutexLock lock(&tables_mu_);
    placed_here_.erase(table);
    return absl::NotFoundError(absl::StrCat("no placement of ", table));
  }
  // Only a placement on this node goes: one another node took meanwhile
  // is that node's to remove.
  absl::StatusOr<Placement> placed = ParsePlacement((*stored)->value);
  if (placed.ok() && placed->primary != options_.node_id) {
    return absl::FailedPreconditionError(
        absl::StrCat("table ", table, " is placed on node ", placed->primary, " now"));
  }
  absl::StatusOr<bool> deleted = etcd_->DeleteIfModRevision(key, (*stored)->mod_revision);
  if (!deleted.ok()) return deleted.status();
  if (!*deleted) {
    return absl::AbortedError(
        absl::StrCat("the placement of ", table, " changed while it was removed: try again"));
  }
  absl::MutexLock lock(&tables_mu_);
  placed_here_.erase(table);
  return absl::OkStatus();
}

v1::LocateResponse TableRouter::Locate() const {
  const std::map<std::string, std::string> nodes = view_->nodes();
  v1::LocateResponse response;
  const TableMover* mover = mover_.load();
  for (const auto& [table, placement] : view_->tables()) {
    v1::TableLocation* where = response.add_locations();
    *where = LocationOf(table, placement, nodes);
    if (mover == nullptr || placement.primary != options_.node_id) continue;
    const std::map<std::string, absl::Duration> lag = mover->Lag(table);
    for (const std::string& r : placement.replicas) {
      auto it = lag.find(r);
      if (it == lag.end()) continue;
      v1::ReplicaLag* l = where->add_replica_lag();
      l->set_node_id(r);
      l->set_seconds(absl::ToDoubleSeconds(it->second));
    }
  }
  const std::set<std::string> drained = view_->drained();
  for (const auto& [id, address] : nodes) {
    v1::ClusterNode* node = response.add_nodes();
    node->set_node_id(id);
    node->set_address(address);
    node->set_draining(drained.count(id) > 0);
  }
  return response;
}

}  // namespace ccbeta::cluster
