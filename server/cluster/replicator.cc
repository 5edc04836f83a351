#include "server/cluster/replicator.h"

#include <grpcpp/grpcpp.h>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <optional>

#include "absl/strings/str_cat.h"
#include "server/cluster/replica_service.h"
#include "server/service/proto_convert.h"

namespace ccbeta::cluster {

namespace {

constexpr size_t kRecordBytes = sizeof(uint64_t) + sizeof(EntryState);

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
                        std::function<void(const Producers&)> release) {
  registry_ = registry;
  release_ = std::move(release);
  replica_->Attach(registry, std::move(when_durable));
  ticker_ = std::thread([this] { Tick(); });
}

grpc::Service* Replicator::service() { return replica_.get(); }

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
  for (const EstimatorRegistry::Cut::Chunk& c : cut.chunks) {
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
  for (const auto& [key, seq] : cut.producers) {
    const absl::string_view table = TableOfProducerKey(key);
    if (table.empty()) continue;
    for (Item& i : items) {
      if (i.table == table && !i.deleted) {
        i.producers.emplace_back(key, seq);
        break;
      }
    }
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
  if (item->deleted && !item->created) link->queued.erase(item->table);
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
  link->restart = false;
}

void Replicator::EnsureSnapshot(Link* link, const std::string& table) {
  if (link->restart || link->queued.contains(table)) return;
  auto marker = std::make_shared<Item>();
  marker->table = table;
  marker->commit = last_committed_;
  marker->snapshot = true;
  Enqueue(link, std::move(marker));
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
      if (options_.mode == Mode::kSync && !i.producers.empty()) {
        gates_[i.table].push_back(Gate{i.commit, i.producers});
      }
      if (placement.has_value()) {
        auto shared = std::make_shared<const Item>(std::move(i));
        for (const std::string& replica : placement->replicas) {
          Link* link = LinkTo(replica);
          if (link->queued.contains(shared->table)) {
            Enqueue(link, shared);
          } else if (!shared->deleted || shared->created) {
            EnsureSnapshot(link, shared->table);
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
      waiters_[table].push_back(Waiter{last_committed_, std::move(key), seq, std::move(done)});
      CheckGates(table, &released, &run);
    }
  }
  Publish(std::move(released), std::move(run));
}

bool Replicator::Replicated(const std::string& table, uint64_t commit,
                            const Placement& placement) const {
  for (const std::string& replica : placement.replicas) {
    auto link = links_.find(replica);
    if (link == links_.end()) return false;
    auto queued = link->second->queued.find(table);
    if (queued == link->second->queued.end()) return false;
    auto acked = link->second->acked.find(table);
    if (acked == link->second->acked.end() || acked->second < std::min(commit, queued->second)) {
      return false;
    }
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
    CheckGates(table, &released, &run);
  }
  Publish(std::move(released), std::move(run));
}

void Replicator::Tick() {
  while (true) {
    std::vector<TableInfo> held = registry_->ListTables();
    std::map<std::string, Placement, std::less<>> placed = view_->tables();
    Producers released;
    std::vector<std::function<void(absl::Status)>> run;
    {
      absl::MutexLock lock(&mu_);
      if (stop_) return;
      for (const TableInfo& t : held) {
        auto p = placed.find(t.config.name);
        if (p == placed.end() || p->second.primary != options_.node_id) continue;
        for (const std::string& replica : p->second.replicas) {
          EnsureSnapshot(LinkTo(replica), t.config.name);
        }
      }
      std::vector<std::string> tables;
      for (const auto& [table, gates] : gates_) tables.push_back(table);
      for (const auto& [table, waiters] : waiters_) tables.push_back(table);
      for (const std::string& table : tables) CheckGates(table, &released, &run);
    }
    Publish(std::move(released), std::move(run));
    absl::MutexLock lock(&mu_);
    auto stopping = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return stop_; };
    mu_.AwaitWithTimeout(absl::Condition(&stopping), options_.tick);
  }
}

int64_t Replicator::EpochOf(const std::string& table) const {
  std::optional<Placement> placement = view_->PlacementOf(table);
  return placement.has_value() ? placement->epoch : 0;
}

bool Replicator::Send(Stream* stream, const Item& item) {
  const int64_t epoch = EpochOf(item.table);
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
  auto stub = rv1::Replication::NewStub(
      grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args));
  grpc::ClientContext context;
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
  std::unique_ptr<Stream> stream = stub->Replicate(&context);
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
