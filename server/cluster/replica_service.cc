#include "server/cluster/replica_service.h"

#include <algorithm>
#include <cstring>
#include <deque>
#include <memory>
#include <optional>
#include <utility>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "core/table_config.h"
#include "server/service/proto_convert.h"

namespace ccbeta::cluster {

namespace rv1 = ::ccbeta::replication::v1;

namespace {

constexpr size_t kRecordBytes = sizeof(uint64_t) + sizeof(EntryState);

grpc::Status Refuse(grpc::StatusCode code, std::string message) {
  return grpc::Status(code, std::move(message));
}

grpc::Status FromAbsl(const absl::Status& s) {
  return grpc::Status(static_cast<grpc::StatusCode>(s.code()), std::string(s.message()));
}

// The 72-byte records of `bytes`; InvalidArgument for a length that is not
// a multiple.
absl::StatusOr<std::vector<std::pair<uint64_t, EntryState>>> Records(const std::string& bytes) {
  if (bytes.size() % kRecordBytes != 0) {
    return absl::InvalidArgumentError(
        absl::StrCat("entries of ", bytes.size(), " bytes: not a multiple of ", kRecordBytes));
  }
  std::vector<std::pair<uint64_t, EntryState>> out(bytes.size() / kRecordBytes);
  for (size_t i = 0; i < out.size(); ++i) {
    std::memcpy(&out[i].first, bytes.data() + i * kRecordBytes, sizeof(uint64_t));
    std::memcpy(static_cast<void*>(&out[i].second), bytes.data() + i * kRecordBytes + 8,
                sizeof(EntryState));
  }
  return out;
}

}  // namespace

// What outlives the reactor: the acks the committer's callbacks queue.
struct AckQueue {
  absl::Mutex mu;
  grpc::ServerBidiReactor<rv1::ReplicaFeed, rv1::ReplicaAck>* reactor ABSL_GUARDED_BY(mu) = nullptr;
  std::deque<rv1::ReplicaAck> acks ABSL_GUARDED_BY(mu);
  rv1::ReplicaAck writing_ack ABSL_GUARDED_BY(mu);
  bool writing ABSL_GUARDED_BY(mu) = false;
  bool reading_done ABSL_GUARDED_BY(mu) = false;  // no more feeds: finish when idle
  bool finished ABSL_GUARDED_BY(mu) = false;
  grpc::Status final_status ABSL_GUARDED_BY(mu);

  // Starts the next write, or finishes: whatever is due.
  void PumpLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
    if (reactor == nullptr || finished || writing) return;
    if (!acks.empty() && final_status.ok()) {
      writing_ack = std::move(acks.front());
      acks.pop_front();
      writing = true;
      reactor->StartWrite(&writing_ack);
      return;
    }
    if (reading_done || !final_status.ok()) {
      finished = true;
      reactor->Finish(final_status);
    }
  }
  void Push(rv1::ReplicaAck ack) ABSL_LOCKS_EXCLUDED(mu) {
    absl::MutexLock lock(&mu);
    // A later ack of the same table replaces one not yet written.
    for (rv1::ReplicaAck& queued : acks) {
      if (queued.table() == ack.table()) {
        queued.set_commit(std::max(queued.commit(), ack.commit()));
        return;
      }
    }
    acks.push_back(std::move(ack));
    PumpLocked();
  }
};

class ReplicaReactor final : public grpc::ServerBidiReactor<rv1::ReplicaFeed, rv1::ReplicaAck> {
 public:
  ReplicaReactor(ReplicaService* service, std::shared_ptr<AckQueue> acks)
      : service_(service), acks_(std::move(acks)) {
    {
      absl::MutexLock lock(&acks_->mu);
      acks_->reactor = this;
    }
    StartRead(&feed_);
  }

 private:
  void OnReadDone(bool ok) override {
    grpc::Status status = ok ? Handle() : grpc::Status::OK;
    absl::MutexLock lock(&acks_->mu);
    if (!ok) {
      acks_->reading_done = true;
    } else if (!status.ok()) {
      acks_->final_status = std::move(status);
    } else {
      StartRead(&feed_);
      return;
    }
    acks_->PumpLocked();
  }
  void OnWriteDone(bool ok) override {
    absl::MutexLock lock(&acks_->mu);
    acks_->writing = false;
    if (!ok) acks_->final_status = grpc::Status(grpc::StatusCode::CANCELLED, "ack not sent");
    acks_->PumpLocked();
  }
  void OnDone() override {
    {
      absl::MutexLock lock(&acks_->mu);
      acks_->reactor = nullptr;
    }
    {
      absl::MutexLock lock(&service_->mu_);
      service_->streams_.erase(acks_);
    }
    delete this;
  }

  grpc::Status Handle() {
    absl::ReaderMutexLock applying(&service_->apply_mu_);
    if (feed_.kind_case() == rv1::ReplicaFeed::kHello) {
      if (!primary_.empty() || feed_.hello().primary_node().empty()) {
        return Refuse(grpc::StatusCode::INVALID_ARGUMENT, "one hello, naming the primary, first");
      }
      primary_ = feed_.hello().primary_node();
      return grpc::Status::OK;
    }
    if (feed_.kind_case() != rv1::ReplicaFeed::kCommit || primary_.empty()) {
      return Refuse(grpc::StatusCode::INVALID_ARGUMENT, "a hello first, then commits");
    }
    const rv1::TableCommit& c = feed_.commit();
    if (grpc::Status allowed = Allowed(c); !allowed.ok()) return allowed;
    fed_[c.table()] = c.epoch();
    service_->Fed(c.table());
    return c.snapshot() ? ApplySnapshotPiece(c) : ApplyCommitPiece(c);
  }

  // Whether this stream's sender may write `c`'s table here.
  grpc::Status Allowed(const rv1::TableCommit& c) const {
    std::optional<Placement> placement = service_->view_->PlacementOf(c.table());
    if (auto fed = fed_.find(c.table());
        !placement.has_value() && c.deleted() && fed != fed_.end() && fed->second == c.epoch()) {
      // The table's delete, from the primary this stream has fed it from:
      // its placement went from etcd with it, often before this commit
      // (the outsider's finding: most replicas kept deleted tables).
      return grpc::Status::OK;
    }
    if (!placement.has_value()) {
      return Refuse(grpc::StatusCode::UNAVAILABLE,
                    absl::StrCat("no placement of table ", c.table(), " in this node's view"));
    }
    if (placement->primary != primary_) {
      return Refuse(grpc::StatusCode::FAILED_PRECONDITION,
                    absl::StrCat("table ", c.table(), "'s primary is ", placement->primary,
                                 ", not ", primary_));
    }
    if (std::find(placement->replicas.begin(), placement->replicas.end(), service_->node_id_) ==
        placement->replicas.end()) {
      return Refuse(
          grpc::StatusCode::FAILED_PRECONDITION,
          absl::StrCat("node ", service_->node_id_, " is not a replica of table ", c.table()));
    }
    if (static_cast<int64_t>(c.epoch()) != placement->epoch) {
      return Refuse(static_cast<int64_t>(c.epoch()) < placement->epoch
                        ? grpc::StatusCode::FAILED_PRECONDITION
                        : grpc::StatusCode::UNAVAILABLE,
                    absl::StrCat("epoch ", c.epoch(), " of table ", c.table(),
                                 "; this node's view "
                                 "has ",
                                 placement->epoch));
    }
    return grpc::Status::OK;
  }

  // Makes the table `config` (the commit's own table), keeping a copy that
  // already is.
  grpc::Status MakeTable(const std::string& table, const ccbeta::v1::Table& proto) {
    if (proto.name() != table) {
      // (The outsider's finding: a `created` commit for a table whose
      // primary the sender is could replace any other table here.)
      return Refuse(grpc::StatusCode::INVALID_ARGUMENT,
                    absl::StrCat("a commit of table ", table, " creating another table"));
    }
    absl::StatusOr<TableConfig> config = service::ConfigFromProto(proto);
    if (!config.ok()) return FromAbsl(config.status());
    EstimatorRegistry* registry = service_->registry_;
    absl::StatusOr<TableInfo> held = registry->GetTable(config->name);
    if (held.ok() && (!SameConfig(held->config, *config) || !held->damage.empty())) {
      if (absl::Status s = registry->DeleteTable(config->name); !s.ok()) return FromAbsl(s);
    }
    absl::StatusOr<EstimatorRegistry::Created> made = registry->CreateTable(*config);
    return made.ok() ? grpc::Status::OK : FromAbsl(made.status());
  }

  grpc::Status ApplySnapshotPiece(const rv1::TableCommit& c) {
    if (c.has_config()) {
      if (grpc::Status made = MakeTable(c.table(), c.config()); !made.ok()) return made;
    }
    absl::StatusOr<std::vector<std::pair<uint64_t, EntryState>>> entries = Records(c.entries());
    if (!entries.ok()) return FromAbsl(entries.status());
    if (absl::Status s =
            service_->registry_->ApplyCopy(c.table(), *entries, std::nullopt,
                                           absl::Span<const std::pair<std::string, uint64_t>>());
        !s.ok()) {
      return FromAbsl(s);
    }
    return c.complete() ? Complete(c, {}) : grpc::Status::OK;
  }

  grpc::Status ApplyCommitPiece(const rv1::TableCommit& c) {
    rv1::TableCommit& gathered = gathering_[c.table()];
    if (gathered.table().empty()) {
      gathered = c;
    } else {
      if (gathered.commit() != c.commit()) {
        return Refuse(grpc::StatusCode::INVALID_ARGUMENT, "a commit's pieces interleaved");
      }
      gathered.mutable_entries()->append(c.entries());
      gathered.set_complete(c.complete());
      gathered.set_total_updates(c.total_updates());
      *gathered.mutable_producers() = c.producers();
    }
    // (The first piece too: before, only those after it were bounded.)
    if (grpc::Status bounded = Bounded(gathered); !bounded.ok()) return bounded;
    if (!c.complete()) return grpc::Status::OK;
    rv1::TableCommit whole = std::move(gathered);
    gathering_.erase(c.table());
    EstimatorRegistry* registry = service_->registry_;
    if (whole.deleted()) {
      // (Created too: created and deleted again within the commit, and
      // nothing of it remains.)
      absl::Status s = registry->DeleteTable(whole.table());
      if (!s.ok() && !absl::IsNotFound(s)) return FromAbsl(s);
      return Complete(whole, {});
    }
    if (whole.created()) {
      // A new table: a copy held from before (of a table of that name
      // deleted while this node was away) goes, whatever its configuration.
      // (Checked first: a refused commit changes nothing.)
      if (whole.config().name() != whole.table()) return MakeTable(whole.table(), whole.config());
      if (absl::StatusOr<TableConfig> c = service::ConfigFromProto(whole.config()); !c.ok()) {
        return FromAbsl(c.status());
      }
      if (absl::Status s = registry->DeleteTable(whole.table()); !s.ok() && !absl::IsNotFound(s)) {
        return FromAbsl(s);
      }
      if (grpc::Status made = MakeTable(whole.table(), whole.config()); !made.ok()) return made;
    }
    if (whole.reset()) {
      if (absl::StatusOr<TableInfo> r = registry->ResetTable(whole.table()); !r.ok()) {
        return FromAbsl(r.status());
      }
    }
    absl::StatusOr<std::vector<std::pair<uint64_t, EntryState>>> entries = Records(whole.entries());
    if (!entries.ok()) return FromAbsl(entries.status());
    return Complete(whole, *entries);
  }

  // A commit's pieces hold at most one record per entry of its table (the
  // one it creates, if it does): a sender that sends more is refused
  // before it fills this node's memory.
  grpc::Status Bounded(const rv1::TableCommit& gathered) const {
    if (gathered.entries().empty()) return grpc::Status::OK;  // (a delete's, say)
    uint64_t entries = 0;
    if (gathered.created()) {
      absl::StatusOr<TableConfig> config = service::ConfigFromProto(gathered.config());
      if (!config.ok()) return FromAbsl(config.status());
      absl::StatusOr<uint64_t> n = ShapeEntries(config->shape, UINT64_MAX);
      if (!n.ok()) return FromAbsl(n.status());
      entries = *n;
    } else {
      absl::StatusOr<TableInfo> held = service_->registry_->GetTable(gathered.table());
      if (!held.ok()) return FromAbsl(held.status());
      entries = held->entries;
    }
    if (gathered.entries().size() / kRecordBytes > entries) {
      return Refuse(grpc::StatusCode::RESOURCE_EXHAUSTED,
                    absl::StrCat("a commit of table ", gathered.table(), " with more than its ",
                                 entries, " entries"));
    }
    return grpc::Status::OK;
  }

  // The commit's last piece: its entries, total and producers in one step,
  // then an ack once this node's commit holds them.
  grpc::Status Complete(const rv1::TableCommit& c,
                        const std::vector<std::pair<uint64_t, EntryState>>& entries) {
    if (!c.deleted()) {
      std::vector<std::pair<std::string, uint64_t>> producers;
      for (const rv1::ProducerSeq& p : c.producers()) producers.emplace_back(p.key(), p.last_seq());
      if (absl::Status s = service_->registry_->ApplyCopy(
              c.table(), entries, c.total_updates(), producers, /*all_producers=*/c.snapshot());
          !s.ok()) {
        return FromAbsl(s);
      }
    }
    rv1::ReplicaAck ack;
    ack.set_table(c.table());
    ack.set_commit(c.commit());
    service_->when_durable_([acks = acks_, ack = std::move(ack)](absl::Status durable) mutable {
      if (durable.ok()) acks->Push(std::move(ack));
    });
    return grpc::Status::OK;
  }

  ReplicaService* const service_;
  const std::shared_ptr<AckQueue> acks_;
  rv1::ReplicaFeed feed_;                                         // one read at a time
  std::string primary_;                                           // from the hello
  absl::flat_hash_map<std::string, rv1::TableCommit> gathering_;  // a commit's pieces so far
  absl::flat_hash_map<std::string, uint64_t> fed_;  // tables this stream has fed, at their epoch
};

grpc::ServerBidiReactor<rv1::ReplicaFeed, rv1::ReplicaAck>* ReplicaService::Replicate(
    grpc::CallbackServerContext* context) {
  absl::MutexLock lock(&mu_);
  class Refused final : public grpc::ServerBidiReactor<rv1::ReplicaFeed, rv1::ReplicaAck> {
   public:
    explicit Refused(const grpc::Status& why) { Finish(why); }
    void OnDone() override { delete this; }
  };
  if (registry_ == nullptr || shutting_down_) {
    return new Refused(grpc::Status(grpc::StatusCode::UNAVAILABLE, "not serving"));
  }
  if (admit_) {
    const auto& metadata = context->client_metadata();
    auto header = metadata.find("authorization");
    const absl::string_view authorization =
        header == metadata.end() ? absl::string_view()
                                 : absl::string_view(header->second.data(), header->second.size());
    if (absl::Status admitted = admit_(authorization); !admitted.ok()) {
      refused_.fetch_add(1, std::memory_order_relaxed);
      return new Refused(grpc::Status(static_cast<grpc::StatusCode>(admitted.code()),
                                      std::string(admitted.message())));
    }
  }
  if (streams_.size() >= kMaxStreams) {
    return new Refused(
        grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                     absl::StrCat("more than ", kMaxStreams, " replication streams")));
  }
  auto acks = std::make_shared<AckQueue>();
  streams_.insert(acks);
  return new ReplicaReactor(this, std::move(acks));
}

void ReplicaService::Fed(const std::string& table) {
  absl::MutexLock lock(&fed_mu_);
  last_fed_[table] = absl::Now();
}

absl::StatusOr<bool> ReplicaService::DeleteIfUnfed(const std::string& table, absl::Time since,
                                                   const std::function<bool()>& stray) {
  absl::MutexLock applying(&apply_mu_);
  {
    absl::MutexLock lock(&fed_mu_);
    auto fed = last_fed_.find(table);
    if (fed != last_fed_.end() && fed->second >= since) return false;
  }
  if (!stray()) return false;
  if (absl::Status deleted = registry_->DeleteTable(table); !deleted.ok()) return deleted;
  absl::MutexLock lock(&fed_mu_);
  last_fed_.erase(table);
  return true;
}

void ReplicaService::Shutdown() {
  absl::MutexLock lock(&mu_);
  shutting_down_ = true;
  for (const std::shared_ptr<AckQueue>& acks : streams_) {
    absl::MutexLock stream_lock(&acks->mu);
    if (acks->final_status.ok()) {
      acks->final_status =
          grpc::Status(grpc::StatusCode::UNAVAILABLE, "the replica is shutting down");
    }
    acks->PumpLocked();
  }
}

}  // namespace ccbeta::cluster
