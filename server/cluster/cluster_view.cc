#include "server/cluster/cluster_view.h"

#include <algorithm>
#include <cstdio>
#include <utility>

#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "base/backoff.h"
#include "core/table_config.h"
#include "nlohmann/json.hpp"
#include "server/cluster/address.h"
#include "server/cluster/node_registration.h"

namespace ccbeta::cluster {

absl::StatusOr<std::unique_ptr<ClusterView>> ClusterView::Start(EtcdClient* etcd,
                                                                std::string prefix) {
  std::unique_ptr<ClusterView> view(new ClusterView(etcd, std::move(prefix)));
  if (absl::Status s = view->Reload(); !s.ok()) return s;
  view->maintainer_ = std::thread([v = view.get()] { v->Maintain(); });
  return view;
}

ClusterView::~ClusterView() {
  {
    absl::MutexLock lock(&mu_);
    stopping_ = true;
  }
  if (maintainer_.joinable()) maintainer_.join();
  watch_.reset();
}

absl::Status ClusterView::Reload() {
  const std::string under = prefix_ + "/";
  absl::StatusOr<EtcdClient::Range> range = etcd_->GetPrefix(under);
  if (!range.ok()) return range.status();
  {
    absl::MutexLock lock(&mu_);
    nodes_.clear();
    tables_.clear();
    drained_.clear();
    damaged_.clear();
    for (const EtcdClient::KeyValue& kv : range->kvs) Apply(kv.key, &kv);
    revision_ = std::max(revision_, range->revision);
    watch_ended_ = false;
  }
  EtcdClient::WatchCallbacks callbacks;
  callbacks.on_events = [this](std::vector<EtcdClient::Event> events, int64_t revision) {
    absl::MutexLock lock(&mu_);
    for (const EtcdClient::Event& e : events) {
      Apply(e.kv.key, e.type == EtcdClient::Event::Type::kPut ? &e.kv : nullptr);
    }
    revision_ = std::max(revision_, revision);
  };
  callbacks.on_end = [this](absl::Status) {
    absl::MutexLock lock(&mu_);
    watch_ended_ = true;
  };
  absl::StatusOr<std::unique_ptr<EtcdClient::Watch>> watch =
      etcd_->WatchPrefix(under, range->revision + 1, std::move(callbacks));
  if (!watch.ok()) return watch.status();
  watch_ = std::move(*watch);
  return absl::OkStatus();
}

void ClusterView::Apply(const std::string& key, const EtcdClient::KeyValue* kv) {
  ApplyEntry(key, kv);
  // (Said once per write: the outsider's garbage placement made its table
  // vanish from every view without a trace.)
  if (auto d = damaged_.find(key); d != damaged_.end()) {
    std::fprintf(stderr, "ccbetad: etcd key \"%s\" left out of this node's view: %s\n",
                 absl::CHexEscape(key.substr(0, 300)).c_str(), absl::CHexEscape(d->second).c_str());
  }
}

void ClusterView::ApplyEntry(const std::string& key, const EtcdClient::KeyValue* kv) {
  const std::string* value = kv != nullptr ? &kv->value : nullptr;
  const std::string nodes = prefix_ + "/nodes/", tables = prefix_ + "/tables/";
  const std::string drain = DrainPrefix(prefix_);
  damaged_.erase(key);
  if (absl::StartsWith(key, drain)) {
    const std::string id = key.substr(drain.size());
    drained_.erase(id);
    if (value == nullptr) return;
    if (!IsNodeId(id)) {
      damaged_[key] = "not a node id";
      return;
    }
    drained_.insert(id);
    return;
  }
  if (absl::StartsWith(key, nodes)) {
    const std::string id = key.substr(nodes.size());
    nodes_.erase(id);
    if (value == nullptr) return;
    if (!IsNodeId(id)) {
      damaged_[key] = "not a node id";
      return;
    }
    // A node registers under its lease, with its own id and where it
    // serves: a key under no lease (written by hand) names no live node,
    // and one whose record names another id or a hostile address is none.
    if (kv->lease == 0) {
      damaged_[key] = "under no lease: not a live node's registration";
      return;
    }
    const nlohmann::json json = nlohmann::json::parse(*value, nullptr, false);
    const bool has = json.is_object() && json.contains("advertise") &&
                     json["advertise"].is_string() && json.contains("node_id") &&
                     json["node_id"].is_string() && json["node_id"] == id;
    const std::string advertise = has ? json["advertise"].get<std::string>() : "";
    if (!has || !CheckAddress("advertise", advertise).ok()) {
      damaged_[key] = "not a node's record (JSON with its node_id and an advertise address)";
      return;
    }
    nodes_[id] = advertise;
  } else if (absl::StartsWith(key, tables)) {
    const std::string name = key.substr(tables.size());
    tables_.erase(name);
    if (value == nullptr) return;
    if (!ValidateTableName(name).ok()) {
      damaged_[key] = "not a table name";
      return;
    }
    absl::StatusOr<Placement> p = ParsePlacement(*value);
    if (!p.ok()) {
      damaged_[key] = std::string(p.status().message());
      return;
    }
    p->mod_revision = kv->mod_revision;
    tables_[name] = *std::move(p);
  }
}

void ClusterView::Maintain() {
  Backoff backoff(absl::Milliseconds(100), absl::Seconds(2));
  while (true) {
    {
      absl::MutexLock lock(&mu_);
      auto woken = [this]()
                       ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return watch_ended_ || stopping_; };
      mu_.Await(absl::Condition(&woken));
      if (stopping_) return;
    }
    watch_.reset();  // it ended: its thread is done with its callbacks
    while (!Reload().ok()) {
      absl::MutexLock lock(&mu_);
      auto stopped = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stopping_; };
      if (mu_.AwaitWithTimeout(absl::Condition(&stopped), backoff.Next())) return;
    }
    backoff.Reset();
  }
}

std::map<std::string, std::string> ClusterView::nodes() const {
  absl::MutexLock lock(&mu_);
  return nodes_;
}

ClusterView::Owner ClusterView::OwnerOf(absl::string_view table, absl::string_view node) const {
  absl::MutexLock lock(&mu_);
  auto it = tables_.find(table);
  if (it == tables_.end()) return Owner::kNobody;
  return it->second.primary == node ? Owner::kNode : Owner::kOther;
}

std::map<std::string, Placement, std::less<>> ClusterView::tables() const {
  absl::MutexLock lock(&mu_);
  return tables_;
}

std::set<std::string> ClusterView::drained() const {
  absl::MutexLock lock(&mu_);
  return drained_;
}

std::optional<Placement> ClusterView::PlacementOf(const std::string& table) const {
  absl::MutexLock lock(&mu_);
  auto it = tables_.find(table);
  if (it == tables_.end()) return std::nullopt;
  return it->second;
}

std::map<std::string, std::string> ClusterView::damaged() const {
  absl::MutexLock lock(&mu_);
  return damaged_;
}

int64_t ClusterView::revision() const {
  absl::MutexLock lock(&mu_);
  return revision_;
}

bool ClusterView::WaitFor(int64_t revision, absl::Duration timeout) const {
  absl::MutexLock lock(&mu_);
  auto there = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return revision_ >= revision; };
  return mu_.AwaitWithTimeout(absl::Condition(&there), timeout);
}

}  // namespace ccbeta::cluster
