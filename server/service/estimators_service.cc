#include "server/service/estimators_service.h"

#include <grpcpp/support/proto_buffer_reader.h>

#include <algorithm>
#include <cstring>
#include <deque>
#include <filesystem>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "base/version.h"
#include "core/table_config.h"
#include "google/protobuf/io/coded_stream.h"
#include "google/protobuf/wire_format_lite.h"
#include "server/service/proto_convert.h"
#include "server/service/raw_call.h"
#include "server/service/status_convert.h"
#include "server/store/backup.h"
#include "server/store/estimator_store.h"

namespace ccbeta::service {
namespace {

namespace fs = std::filesystem;

// Entries per Scan and Watch response: about 200 KiB a message, far under
// the 16 MiB limit on any message.
constexpr uint64_t kPageEntries = 4096;

grpc::Status Unavailable(absl::string_view why) {
  return grpc::Status(grpc::StatusCode::UNAVAILABLE, std::string(why));
}

// A call about a table another node serves (ccbeta.proto, "Clusters"): its
// location goes back in the trailing metadata. `context` must not have
// finished yet.
constexpr char kMovedMetadata[] = "ccbeta-moved-bin";
grpc::Status MovedStatus(grpc::ServerContextBase* context, const v1::TableLocation& where) {
  context->AddTrailingMetadata(kMovedMetadata, where.SerializeAsString());
  if (where.primary_address().empty()) {
    return Unavailable(absl::StrCat(
        "table ", where.table(), " is not served at the moment (node ", where.primary_node(),
        ", its primary, is not live, or hands it over: a failover or a move is under way): ask "
        "Locate again shortly"));
  }
  return grpc::Status(
      grpc::StatusCode::FAILED_PRECONDITION,
      absl::StrCat("table ", where.table(), " is served by node ", where.primary_node(), " at ",
                   where.primary_address(), ", not by this node: call it there (moved)"));
}

// The most tables one Locate may name.
constexpr int kMaxLocateTables = 4096;

// The most bytes an Entry can take in a reply: key and count varints of up
// to 10 bytes, four doubles, three packed doubles, tags and lengths, and its
// own tag and length in the response (86; rounded up).
constexpr size_t kMaxEntryBytes = 88;

// The most bytes a BatchResult for `n` updates can take: three packed
// doubles and a packed varint of up to 10 bytes per update, tags, lengths
// and the other fields.
size_t ReplyBound(int n) { return 34 * static_cast<size_t>(n) + 128; }

// A Restore's entries checked on the wire, before the request is parsed:
// a valid entry holds its 3 rule_state values (26 bytes at least, packed), and
// a parsed entry takes ~100 bytes of memory, so 16 MiB of 2-byte empty
// entries made 900 MB before they were refused. Bytes that do not parse
// are left to the parser to name.
absl::Status CheckRestoreEntrySizes(const grpc::ByteBuffer& bytes) {
  constexpr uint32_t kMinEntryBytes = 26;
  constexpr uint32_t kEntriesTag = 2 << 3 | 2;  // RestoreRequest.entries
  if (!bytes.Valid()) return absl::OkStatus();
  grpc::ByteBuffer copy(bytes);  // shares the slices
  grpc::ProtoBufferReader reader(&copy);
  google::protobuf::io::CodedInputStream in(&reader);
  for (uint64_t index = 0;;) {
    const uint32_t tag = in.ReadTag();
    if (tag == 0) return absl::OkStatus();
    if (tag != kEntriesTag) {
      if (!google::protobuf::internal::WireFormatLite::SkipField(&in, tag)) {
        return absl::OkStatus();
      }
      continue;
    }
    uint32_t length;
    if (!in.ReadVarint32(&length)) return absl::OkStatus();
    if (length < kMinEntryBytes) {
      return absl::InvalidArgumentError(absl::StrCat(
          "entry ", index, " of the RestoreRequest is ", length,
          " bytes: too short to hold its 3 rule_state values (at least ", kMinEntryBytes,
          " bytes); nothing was restored"));
    }
    if (!in.Skip(static_cast<int>(length))) return absl::OkStatus();
    ++index;
  }
}

}  // namespace

// One of the service's max_streams slots, held by a stream's reactor for its
// life (the reactor deletes itself in OnDone).
class StreamSlot {
 public:
  StreamSlot(EstimatorsService* service, bool reader) : service_(service), reader_(reader) {}
  ~StreamSlot() { service_->ReleaseStream(reader_); }
  StreamSlot(const StreamSlot&) = delete;
  StreamSlot& operator=(const StreamSlot&) = delete;

 private:
  EstimatorsService* const service_;
  const bool reader_;
};

// ---------------------------------------------------------------------------
// Update: one producer's session.
//
// Requests are handled one at a time on gRPC's callback threads: validated
// and applied in memory, the reply queued. Replies leave in request order,
// one write in flight. Each reply's `durable_seq` is filled in when it is
// written, so it is always the latest known. In durable mode a reply waits at
// the head of the queue until its seq is durable. The committer thread wakes
// the stream through `OnDurable`.
class UpdateReactor final : public grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer> {
 public:
  // `grant` is the stream's token's (it outlives the service's calls). The
  // caller has taken a stream slot for it.
  UpdateReactor(EstimatorsService* service, grpc::CallbackServerContext* context,
                const access::Grant* grant)
      : service_(service),
        context_(context),
        grant_(grant),
        slot_(service, /*reader=*/false),
        started_(absl::Now()) {
    service_->AddOpening(this);
    StartRead(&request_bytes_);
  }

  // Ticker thread, under the service's sessions lock: true if a reply has
  // waited for the client longer than `limit`. Then the reactor is pinned:
  // OnDone waits (and so gRPC keeps the call's context) until
  // CancelAndUnpin, which must follow with no lock held (TryCancel may run
  // OnWriteDone on this thread).
  bool PinIfStalled(absl::Time now, absl::Duration limit) ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    if (finished_ || !writing_ || now - write_started_ < limit || cancelled_stall_) {
      return false;
    }
    cancelled_stall_ = true;
    ++pins_;
    return true;
  }
  // The same for a stream that has sent no open within `limit`: it holds
  // a stream slot and does nothing (the outsider review held every slot
  // with 40 such streams, for ever).
  bool PinIfNotOpened(absl::Time now, absl::Duration limit) ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    if (finished_ || !producer_.empty() || now - started_ < limit || cancelled_stall_) {
      return false;
    }
    cancelled_stall_ = true;
    ++pins_;
    return true;
  }
  void CancelAndUnpin() ABSL_LOCKS_EXCLUDED(mu_) {
    context_->TryCancel();
    absl::MutexLock lock(&mu_);
    --pins_;
  }

  // Committer thread: this producer's durable seq is now `durable`.
  void OnDurable(uint64_t durable) ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    durable_ = std::max(durable_, durable);
    PumpLocked();
  }

  // The server is shutting down: read no more requests.
  void StopReading() ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    draining_ = true;
  }

  // After the final commit: finish with UNAVAILABLE once every queued reply,
  // and the last durability reply, is out.
  void CloseWhenIdle() ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    draining_ = true;
    close_when_idle_ = true;
    PumpLocked();
  }

  // In a cluster, a batch for a table another node serves, or one this
  // node may not serve now (it does not hold its etcd lease: UNAVAILABLE):
  // the stream reads no more and ends, once the replies queued before are
  // out, with `why` (the table's location: the client takes its session
  // there; or a status it reconnects after).
  void EndRoutedLocked(grpc::Status why) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (finished_ || finishing_ || close_when_idle_) return;  // ending anyway
    close_status_ = std::move(why);
    moved_ = true;
    draining_ = true;
    close_when_idle_ = true;
    PumpLocked();
  }

  // Ticker thread, under the service's sessions lock: in a cluster, a
  // session whose table is served elsewhere now (moved, failed over), or
  // that this node may not serve, ends as a batch for it would, without
  // waiting for the client's next batch (the outsider's: under drain
  // churn a producer whose batches all waited for a durability the move
  // took away stood still, its session open, until its deadline).
  void EndIfRoutedAway(const Router& router) ABSL_LOCKS_EXCLUDED(mu_) {
    std::string table;
    {
      absl::MutexLock lock(&mu_);
      if (finished_ || finishing_ || close_when_idle_ || table_.empty()) return;
      table = table_;
    }
    absl::StatusOr<std::optional<v1::TableLocation>> where = router.Route(table);
    absl::MutexLock lock(&mu_);
    if (where.ok() && where->has_value()) {
      EndRoutedLocked(MovedStatus(context_, **where));
    } else if (absl::IsUnavailable(where.status())) {
      EndRoutedLocked(ToGrpcStatus(where.status()));
    }
  }

  // A newer stream opened the same producer.
  void Supersede() ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    FailLocked(grpc::Status(grpc::StatusCode::ABORTED,
                            "a newer Update stream opened the same producer_id"));
  }

 private:
  struct Pending {
    std::unique_ptr<v1::UpdateResponse> response;
    uint64_t hold_until = 0;  // durable mode: send once durable_ >= this
    size_t bytes = 0;
  };

  void EnqueueLocked(std::unique_ptr<v1::UpdateResponse> response, uint64_t hold_until)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    const size_t bytes = response->ByteSizeLong();
    queued_bytes_ += bytes;
    queue_.push_back({std::move(response), hold_until, bytes});
  }
  void ClearQueueLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    queue_.clear();
    queued_bytes_ = 0;
  }
  // Too much waiting to go out to read another request.
  bool QueueFullLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    return queue_.size() >= service_->options_.max_queued_replies ||
           queued_bytes_ >= service_->options_.max_queued_reply_bytes;
  }

  void OnReadDone(bool ok) override {
    if (!ok) {  // the client half-closed, or the call is over
      absl::MutexLock lock(&mu_);
      client_done_ = true;
      PumpLocked();
      return;
    }
    absl::Status parsed = ParseMessage(request_bytes_, &request_);
    request_bytes_.Clear();
    if (!parsed.ok()) {
      absl::MutexLock lock(&mu_);
      FailLocked(ToGrpcStatus(parsed));
      return;
    }
    if (request_.kind_case() == v1::UpdateRequest::kOpen) {
      HandleOpen();
    } else if (request_.kind_case() == v1::UpdateRequest::kBatch) {
      HandleBatch();
    } else {
      absl::MutexLock lock(&mu_);
      FailLocked(grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                              "an UpdateRequest must set open or batch"));
    }
  }

  void HandleOpen() ABSL_LOCKS_EXCLUDED(mu_) {
    service_->RemoveOpening(this);  // it has sent its open (sessions_mu_, not under mu_)
    {
      absl::MutexLock lock(&mu_);
      if (!producer_.empty()) {
        FailLocked(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                "the session is already open: send open only once"));
        return;
      }
    }
    const v1::OpenSession& open = request_.open();
    if (service_->shutting_down_.load()) {
      absl::MutexLock lock(&mu_);
      FailLocked(Unavailable("the server is shutting down"));
      return;
    }
    std::optional<std::string> key = SessionKeyOrFail(open);
    if (!key.has_value()) return;
    // Register first, then read the sequence numbers, so no durability news
    // falls between the two. The registry's session pins a known producer
    // (it does not expire while this stream is open) and checks the id; an
    // unknown one is added at its first batch.
    service_->RegisterSession(*key, this);
    absl::StatusOr<EstimatorRegistry::Session> session =
        service_->registry_->OpenSession(*key, /*add=*/false);
    if (!session.ok()) service_->UnregisterSession(*key, this);
    absl::MutexLock lock(&mu_);
    if (!session.ok()) {
      FailLocked(ToGrpcStatus(session.status()));
      return;
    }
    producer_ = *std::move(key);
    table_ = open.table();
    pinned_ = session->pinned;
    ack_when_durable_ = open.ack_when_durable();
    durable_ = std::max(durable_, service_->options_.replication == nullptr
                                      ? session->durable
                                      : service_->options_.replication->DurableSeq(producer_));
    auto response = std::make_unique<v1::UpdateResponse>();
    response->mutable_opened()->set_last_applied_seq(session->last_applied);
    EnqueueLocked(std::move(response), 0);
    ContinueReadingLocked();
    PumpLocked();
  }

  // The registry's key for the session `open` asks for: its producer_id,
  // or in a cluster its table's (`TableProducerKey`). Nullopt, the stream
  // failing, for an open the server refuses (in a cluster: one naming no
  // table, or a table another node serves, with the moved trailer).
  std::optional<std::string> SessionKeyOrFail(const v1::OpenSession& open)
      ABSL_LOCKS_EXCLUDED(mu_) {
    grpc::Status refused;
    if (absl::Status id = ValidateProducerId(open.producer_id()); !id.ok()) {
      refused = ToGrpcStatus(id);
    } else if (absl::Status name = ValidateTableName(open.table());
               !open.table().empty() && !name.ok()) {
      refused = grpc::Status(grpc::StatusCode::INVALID_ARGUMENT,
                             absl::StrCat("OpenSession.table: ", name.message()));
    } else if (service_->options_.router == nullptr) {
      return open.producer_id();
    } else if (open.table().empty()) {
      refused = grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                             "in a cluster an update session names its table (OpenSession.table): "
                             "a producer's seqs are kept per table, with the table");
    } else if (absl::StatusOr<std::optional<v1::TableLocation>> where =
                   service_->options_.router->Route(open.table());
               !where.ok() || where->has_value()) {
      if (where.ok()) {
        refused = MovedStatus(context_, **where);
      } else if (absl::IsUnavailable(where.status())) {
        refused = ToGrpcStatus(where.status());  // the client tries again
      } else {
        // Placed nowhere yet: the session opens (its batches are NOT_FOUND).
        return TableProducerKey(open.table(), open.producer_id());
      }
    } else {  // here, or placed nowhere yet (its batches are NOT_FOUND)
      return TableProducerKey(open.table(), open.producer_id());
    }
    absl::MutexLock lock(&mu_);
    FailLocked(std::move(refused));
    return std::nullopt;
  }

  // The kernel's outputs, written in place into the reply's packed arrays:
  // no per-update allocation. None when keys and values differ in length
  // (the batch is refused).
  static UpdateOutputs PrepareOutputs(v1::BatchResult* result, int n, bool lengths_match) {
    if (!lengths_match) return UpdateOutputs{};
    result->mutable_estimates()->Resize(n, 0.0);
    result->mutable_betas()->Resize(n, 0.0);
    result->mutable_ccs()->Resize(n, 0.0);
    result->mutable_counts()->Resize(n, 0);
    return UpdateOutputs{
        absl::MakeSpan(result->mutable_estimates()->mutable_data(), n),
        absl::MakeSpan(result->mutable_betas()->mutable_data(), n),
        absl::MakeSpan(result->mutable_ccs()->mutable_data(), n),
        absl::MakeSpan(reinterpret_cast<uint64_t*>(result->mutable_counts()->mutable_data()), n)};
  }

  // Whether the batch may be applied at all. A batch for a table outside
  // the token's prefix, or one whose reply could not be sent, is rejected
  // like any other bad batch: nothing applied, the seq not used.
  absl::Status AdmitBatch(const std::string& producer, bool pinned, const v1::UpdateBatch& batch)
      ABSL_LOCKS_EXCLUDED(mu_) {
    absl::Status allowed =
        access::AccessPolicy::Authorize(*grant_, access::Rpc::kUpdate, batch.table());
    if (allowed.ok() && !pinned) {
      // A new producer's first batch: it is added (past --max_producers, the
      // batch is refused with nothing used) and pinned for this stream.
      absl::StatusOr<EstimatorRegistry::Session> session =
          service_->registry_->OpenSession(producer, /*add=*/true);
      allowed = session.status();
      if (session.ok()) {
        absl::MutexLock lock(&mu_);
        pinned_ = true;
      }
    }
    // (A resent duplicate is still acknowledged: its reply carries no arrays.)
    const int n = batch.keys_size();
    const size_t limit = service_->options_.max_message_bytes;
    if (allowed.ok() && ReplyBound(n) > limit &&
        batch.seq() > service_->registry_->LastApplied(producer)) {
      allowed = absl::ResourceExhaustedError(absl::StrCat(
          "a batch of ", n, " updates needs a reply of up to ", ReplyBound(n),
          " bytes, more than the server's --max_message_bytes (", limit, "): send at most ",
          (limit - 128) / 34, " updates per batch"));
    }
    return allowed;
  }

  // The reply's result for what the registry did; returns the seq the reply
  // waits to be durable for (0: none).
  static uint64_t FinishResult(const absl::StatusOr<EstimatorRegistry::Disposition>& done,
                               uint64_t seq, v1::BatchResult* result) {
    const bool duplicate = done.ok() && *done == EstimatorRegistry::Disposition::kDuplicate;
    if (!done.ok() || duplicate) {
      result->clear_estimates();
      result->clear_betas();
      result->clear_ccs();
      result->clear_counts();
    }
    if (!done.ok()) {
      result->set_error_code(static_cast<int32_t>(done.status().code()));
      result->set_error_message(std::string(done.status().message()));
      return 0;
    }
    result->set_duplicate(duplicate);
    return seq;
  }

  void HandleBatch() ABSL_LOCKS_EXCLUDED(mu_) {
    std::string producer, other_table;  // the session's, for a batch of another
    bool pinned;
    {
      absl::MutexLock lock(&mu_);
      if (producer_.empty()) {
        FailLocked(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                "the first UpdateRequest of a stream must be open"));
        return;
      }
      producer = producer_;
      pinned = pinned_;
      if (!table_.empty() && table_ != request_.batch().table()) other_table = table_;
    }
    const v1::UpdateBatch& batch = request_.batch();
    // Refused alone: a batch for a table other than the session's; in a
    // cluster, NotFound for a table placed nowhere.
    absl::Status routed;
    if (!other_table.empty()) {
      routed = absl::FailedPreconditionError(
          absl::StrCat("this session writes table ", other_table,
                       " (OpenSession.table): open a session for each table"));
    } else if (service_->options_.router != nullptr) {
      absl::StatusOr<std::optional<v1::TableLocation>> where =
          service_->options_.router->Route(batch.table());
      if (where.ok() && where->has_value()) {
        absl::MutexLock lock(&mu_);
        EndRoutedLocked(MovedStatus(context_, **where));
        return;
      }
      if (absl::IsUnavailable(where.status())) {
        absl::MutexLock lock(&mu_);
        EndRoutedLocked(ToGrpcStatus(where.status()));
        return;
      }
      routed = where.status();
    }
    auto response = std::make_unique<v1::UpdateResponse>();
    v1::BatchResult* result = response->mutable_result();
    result->set_seq(batch.seq());
    const int n = batch.keys_size();
    const UpdateOutputs outputs = PrepareOutputs(result, n, batch.values_size() == n);
    // Timed only for the metrics: nothing extra on the update path without them.
    const bool observed = static_cast<bool>(service_->options_.on_batch);
    const absl::Time apply_start = observed ? absl::Now() : absl::InfinitePast();
    absl::Status allowed = routed.ok() ? AdmitBatch(producer, pinned, batch) : routed;
    absl::StatusOr<EstimatorRegistry::Disposition> done =
        !allowed.ok()
            ? absl::StatusOr<EstimatorRegistry::Disposition>(std::move(allowed))
            : service_->registry_->ApplyBatch(
                  producer, batch.seq(), batch.table(),
                  absl::MakeConstSpan(reinterpret_cast<const uint64_t*>(batch.keys().data()),
                                      static_cast<size_t>(n)),
                  absl::MakeConstSpan(batch.values().data(),
                                      static_cast<size_t>(batch.values_size())),
                  outputs);
    if (observed) {
      service_->options_.on_batch(
          absl::Now() - apply_start, n,
          !done.ok() ? EstimatorsService::BatchOutcome::kRejected
          : *done == EstimatorRegistry::Disposition::kDuplicate
              ? EstimatorsService::BatchOutcome::kDuplicate
              : EstimatorsService::BatchOutcome::kApplied);
    }
    const uint64_t hold = FinishResult(done, batch.seq(), result);
    absl::MutexLock lock(&mu_);
    EnqueueLocked(std::move(response), ack_when_durable_ ? hold : 0);
    ContinueReadingLocked();
    PumpLocked();
  }

  void OnWriteDone(bool ok) override {
    absl::MutexLock lock(&mu_);
    writing_ = false;
    out_.Clear();
    if (!ok) {  // the call is broken or cancelled: nothing more will go out
      ClearQueueLocked();
      broken_ = true;
    }
    PumpLocked();
  }

  void OnCancel() override {
    absl::MutexLock lock(&mu_);
    ClearQueueLocked();
    broken_ = true;
    PumpLocked();
  }

  void OnDone() override {
    std::string producer;
    {
      absl::MutexLock lock(&mu_);
      producer = producer_;
    }
    bool pinned;
    {
      absl::MutexLock lock(&mu_);
      pinned = pinned_;
    }
    service_->RemoveOpening(this);
    if (!producer.empty()) service_->UnregisterSession(producer, this);
    if (pinned) service_->registry_->CloseSession(producer);
    {
      absl::MutexLock lock(&mu_);
      auto unpinned = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return pins_ == 0; };
      mu_.Await(absl::Condition(&unpinned));
    }
    delete this;
  }

  // Reads the next request unless too many replies are waiting.
  void ContinueReadingLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (finishing_ || client_done_ || draining_) return;
    if (QueueFullLocked()) {
      read_paused_ = true;
      return;
    }
    StartRead(&request_bytes_);
  }

  // A protocol violation or supersession: stop reading, drop queued replies,
  // finish with `status` once the write in flight is done.
  void FailLocked(grpc::Status status) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (finishing_) return;
    finishing_ = true;
    final_status_ = std::move(status);
    ClearQueueLocked();
    PumpLocked();
  }

  // Starts writing `response` (whose durable_seq is durable_): false, and
  // the stream failing, if it cannot be serialized.
  bool WriteLocked(const v1::UpdateResponse& response) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (grpc::Status serialized = SerializeMessage(response, &out_); !serialized.ok()) {
      FailLocked(serialized);
      return false;
    }
    durable_sent_ = durable_;
    write_started_ = absl::Now();
    writing_ = true;
    StartWrite(&out_);
    return true;
  }

  // Starts the next write, resumes reading, or finishes: whatever is due.
  void PumpLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (finished_ || writing_) return;
    if (!broken_ && !queue_.empty() && queue_.front().hold_until <= durable_) {
      std::unique_ptr<v1::UpdateResponse> response = std::move(queue_.front().response);
      queued_bytes_ -= queue_.front().bytes;
      queue_.pop_front();
      response->set_durable_seq(durable_);
      if (!WriteLocked(*response)) return;
      if (read_paused_ && !draining_ && queue_.size() < service_->options_.max_queued_replies / 2 &&
          queued_bytes_ < service_->options_.max_queued_reply_bytes / 2) {
        read_paused_ = false;
        StartRead(&request_bytes_);
      }
      return;
    }
    const bool idle = queue_.empty();
    if (!broken_ && !finishing_ && idle && !producer_.empty() && durable_ > durable_sent_) {
      // A bare durability reply: nothing else is going out to carry it.
      v1::UpdateResponse response;
      response.set_durable_seq(durable_);
      WriteLocked(response);
      return;
    }
    if (broken_ || finishing_ || (client_done_ && idle)) {
      finished_ = true;
      Finish(broken_ && !finishing_  ? grpc::Status::CANCELLED
             : moved_ && !finishing_ ? close_status_
                                     : final_status_);
    } else if (close_when_idle_ && (idle || (moved_ && queue_.front().hold_until > durable_))) {
      // (Routed away: the replies left wait for a durability this node no
      // longer decides. The client sends their batches again where the
      // table is, and is told there which were applied.)
      finished_ = true;
      Finish(close_status_);
    }
  }

  EstimatorsService* const service_;
  grpc::CallbackServerContext* const context_;
  const access::Grant* const grant_;
  StreamSlot slot_;
  const absl::Time started_;
  grpc::ByteBuffer request_bytes_;  // one read at a time, owned by the read
  v1::UpdateRequest request_;       // parsed from it

  absl::Mutex mu_;
  // The registry's key of this session's producer (SessionKeyOrFail).
  std::string producer_ ABSL_GUARDED_BY(mu_);
  bool pinned_ ABSL_GUARDED_BY(mu_) = false;  // the registry's session is open
  bool ack_when_durable_ ABSL_GUARDED_BY(mu_) = false;
  std::deque<Pending> queue_ ABSL_GUARDED_BY(mu_);
  bool writing_ ABSL_GUARDED_BY(mu_) = false;  // out_ is being written
  grpc::ByteBuffer out_ ABSL_GUARDED_BY(mu_);
  uint64_t durable_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t durable_sent_ ABSL_GUARDED_BY(mu_) = 0;
  bool read_paused_ ABSL_GUARDED_BY(mu_) = false;
  bool client_done_ ABSL_GUARDED_BY(mu_) = false;
  bool broken_ ABSL_GUARDED_BY(mu_) = false;
  bool finishing_ ABSL_GUARDED_BY(mu_) = false;
  bool draining_ ABSL_GUARDED_BY(mu_) = false;
  bool close_when_idle_ ABSL_GUARDED_BY(mu_) = false;
  // How a stream closed when idle ends: the shutdown's status, or the
  // refusal of a batch for a table another node serves (`moved_`).
  grpc::Status close_status_ ABSL_GUARDED_BY(mu_) =
      Unavailable("the server is shutting down: reconnect and resume after last_applied_seq");
  bool moved_ ABSL_GUARDED_BY(mu_) = false;
  // The one table this session writes (OpenSession.table), or empty.
  std::string table_ ABSL_GUARDED_BY(mu_);
  bool finished_ ABSL_GUARDED_BY(mu_) = false;
  bool cancelled_stall_ ABSL_GUARDED_BY(mu_) = false;
  int pins_ ABSL_GUARDED_BY(mu_) = 0;
  size_t queued_bytes_ ABSL_GUARDED_BY(mu_) = 0;  // of the replies in queue_
  absl::Time write_started_ ABSL_GUARDED_BY(mu_);
  grpc::Status final_status_ ABSL_GUARDED_BY(mu_);
};

// ---------------------------------------------------------------------------
// Scan: pages of up to kPageEntries entries, one write at a time.
class ScanReactor final : public grpc::ServerWriteReactor<grpc::ByteBuffer> {
 public:
  ScanReactor(EstimatorsService* service, const v1::ScanRequest& request)
      : registry_(service->registry_),
        slot_(service, /*reader=*/true),
        table_(request.table()),
        next_(request.start_key()),
        left_(request.limit() == 0 ? UINT64_MAX : request.limit()) {
    NextPage(/*first=*/true);
  }

 private:
  void NextPage(bool first) {
    if (left_ == 0) {
      Finish(grpc::Status::OK);
      return;
    }
    absl::StatusOr<std::vector<EntryState>> page =
        registry_->Read(table_, next_, std::min(left_, kPageEntries));
    if (!page.ok()) {
      // Past the end after the first page is simply the end of the table.
      Finish(first || !absl::IsOutOfRange(page.status()) ? ToGrpcStatus(page.status())
                                                         : grpc::Status::OK);
      return;
    }
    response_.Clear();
    for (size_t i = 0; i < page->size(); ++i) {
      EntryToProto(next_ + i, (*page)[i], response_.add_entries());
    }
    next_ += page->size();
    left_ -= page->size();
    if (grpc::Status serialized = SerializeMessage(response_, &out_); !serialized.ok()) {
      Finish(serialized);
      return;
    }
    StartWrite(&out_);
  }
  void OnWriteDone(bool ok) override {
    if (!ok) {
      Finish(grpc::Status::CANCELLED);
      return;
    }
    NextPage(/*first=*/false);
  }
  void OnDone() override { delete this; }

  EstimatorRegistry* const registry_;
  StreamSlot slot_;
  const std::string table_;
  uint64_t next_;
  uint64_t left_;
  v1::ScanResponse response_;
  grpc::ByteBuffer out_;
};

// ---------------------------------------------------------------------------
// Watch: driven by the service's ticker thread. The first response carries
// every watched entry; later ones the entries whose state differs from what
// this watcher last sent (compared bit for bit, over the chunks the registry
// reports changed).
class WatchReactor final : public grpc::ServerWriteReactor<grpc::ByteBuffer> {
 public:
  WatchReactor(EstimatorsService* service, const v1::WatchRequest& request)
      : service_(service),
        slot_(service, /*reader=*/true),
        table_(request.table()),
        keys_(request.keys().begin(), request.keys().end()),
        interval_(absl::Milliseconds(request.min_interval_ms() == 0
                                         ? 100
                                         : std::max<uint32_t>(10, request.min_interval_ms()))) {}

  // Checks the request; on success the reactor is registered for ticks.
  void Start() {
    absl::StatusOr<TableInfo> info = service_->registry_->GetTable(table_);
    if (!info.ok()) {
      Finish(ToGrpcStatus(info.status()));
      return;
    }
    if (keys_.empty() && info->entries > service_->options_.max_watch_entries) {
      Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          absl::StrCat("a Watch of a whole table is limited to ",
                                       service_->options_.max_watch_entries,
                                       " entries; list the keys to watch")));
      return;
    }
    if (keys_.size() > service_->options_.max_watch_entries) {
      Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          absl::StrCat("a Watch may list at most ",
                                       service_->options_.max_watch_entries, " keys")));
      return;
    }
    for (size_t i = 0; i < keys_.size(); ++i) {
      if (keys_[i] >= info->entries) {
        Finish(ToGrpcStatus(KeyOutOfRangeError(keys_[i], i, info->entries)));
        return;
      }
    }
    // Each watched entry once, in order: the last state sent of each is
    // kept densely (64 bytes an entry), found by position.
    std::sort(keys_.begin(), keys_.end());
    keys_.erase(std::unique(keys_.begin(), keys_.end()), keys_.end());
    table_id_ = info->id;
    watched_ = keys_.empty() ? info->entries : keys_.size();
    if (!service_->AddWatcher(this, watched_)) {
      watched_ = 0;
      Finish(grpc::Status(grpc::StatusCode::RESOURCE_EXHAUSTED,
                          absl::StrCat("the server's Watches already follow their limit of ",
                                       service_->options_.max_watched_entries,
                                       " entries in all; try again later")));
      return;
    }
  }

  // Ticker thread.
  void Tick(absl::Time now) ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    if (done_ || writing_ || now < next_) return;
    if (cancelled_) {
      EndLocked(grpc::Status::CANCELLED);
      return;
    }
    if (service_->shutting_down_.load()) {
      EndLocked(Unavailable("the server is shutting down"));
      return;
    }
    next_ = now + interval_;
    absl::StatusOr<EstimatorRegistry::Changes> changes =
        service_->registry_->ChangedSince(table_, version_, keys_);
    if (changes.ok() ? changes->table_id != table_id_ : absl::IsNotFound(changes.status())) {
      EndLocked(grpc::Status(grpc::StatusCode::NOT_FOUND,
                             absl::StrCat("table \"", table_, "\" was deleted")));
      return;
    }
    if (!changes.ok()) {
      EndLocked(ToGrpcStatus(changes.status()));
      return;
    }
    version_ = changes->version;
    // Keep only what differs from what this watcher last sent, in place.
    pending_ = std::move(changes->entries);
    if (sent_.empty()) sent_.resize(watched_);
    size_t kept = 0;
    for (const auto& [key, state] : pending_) {
      EntryState& last =
          sent_[keys_.empty() ? key
                              : static_cast<size_t>(std::lower_bound(keys_.begin(), keys_.end(),
                                                                     key) -
                                                    keys_.begin())];
      if (sent_first_ && std::memcmp(&last, &state, sizeof state) == 0) continue;
      last = state;
      pending_[kept++] = {key, state};
    }
    pending_.resize(kept);
    next_pending_ = 0;
    if (pending_.empty() && sent_first_) return;
    sent_first_ = true;
    WriteNextPageLocked();
  }

  void Stop() ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    EndLocked(Unavailable("the server is shutting down"));
  }

 private:
  // Sends the next page of `pending_` (the rest of one tick's changes).
  void WriteNextPageLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    response_.Clear();
    const size_t end = std::min(pending_.size(), next_pending_ + kPageEntries);
    for (; next_pending_ < end; ++next_pending_) {
      EntryToProto(pending_[next_pending_].first, pending_[next_pending_].second,
                   response_.add_entries());
    }
    if (next_pending_ == pending_.size()) {
      pending_.clear();
      pending_.shrink_to_fit();  // a whole table's first state is large
      next_pending_ = 0;
    } else {
      response_.set_more(true);
    }
    if (grpc::Status serialized = SerializeMessage(response_, &out_); !serialized.ok()) {
      EndLocked(serialized);
      return;
    }
    writing_ = true;
    StartWrite(&out_);
  }

  void OnWriteDone(bool ok) override {
    absl::MutexLock lock(&mu_);
    writing_ = false;
    if (!ok) {
      EndLocked(grpc::Status::CANCELLED);
      return;
    }
    if (done_ || cancelled_) return;
    if (!pending_.empty()) WriteNextPageLocked();  // the same tick's next page
  }
  void OnCancel() override {
    absl::MutexLock lock(&mu_);
    if (!writing_) EndLocked(grpc::Status::CANCELLED);
    cancelled_ = true;
  }
  void OnDone() override {
    service_->RemoveWatcher(this, watched_);
    delete this;
  }
  void EndLocked(grpc::Status status) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (done_) return;
    done_ = true;
    Finish(cancelled_ ? grpc::Status::CANCELLED : std::move(status));
  }

  EstimatorsService* const service_;
  StreamSlot slot_;
  const std::string table_;
  std::vector<uint64_t> keys_;  // sorted, each once, by Start
  const absl::Duration interval_;
  uint64_t table_id_ = 0;
  uint64_t watched_ = 0;  // entries counted against max_watched_entries

  absl::Mutex mu_;
  bool done_ ABSL_GUARDED_BY(mu_) = false;
  bool writing_ ABSL_GUARDED_BY(mu_) = false;
  bool cancelled_ ABSL_GUARDED_BY(mu_) = false;
  bool sent_first_ ABSL_GUARDED_BY(mu_) = false;
  absl::Time next_ ABSL_GUARDED_BY(mu_) = absl::InfinitePast();
  uint64_t version_ ABSL_GUARDED_BY(mu_) = 0;
  // The last state sent of each watched entry: by key for a whole table,
  // by position in `keys_` otherwise.
  std::vector<EntryState> sent_ ABSL_GUARDED_BY(mu_);
  // One tick's changes not yet written, from `next_pending_` on.
  std::vector<std::pair<uint64_t, EntryState>> pending_ ABSL_GUARDED_BY(mu_);
  size_t next_pending_ ABSL_GUARDED_BY(mu_) = 0;
  v1::WatchResponse response_ ABSL_GUARDED_BY(mu_);
  grpc::ByteBuffer out_ ABSL_GUARDED_BY(mu_);
};

// ---------------------------------------------------------------------------

EstimatorsService::EstimatorsService(EstimatorRegistry* registry,
                                     store::GroupCommitter* committer, const Options& options)
    : registry_(registry), committer_(committer), options_(options) {
  backup_worker_ = std::thread([this] { RunBackups(); });
  ticker_ = std::thread([this] {
    absl::Time next_stall_check = absl::Now();
    absl::Time next_route_check = absl::Now();
    while (true) {
      {
        absl::MutexLock lock(&watchers_mu_);
        auto stop = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(watchers_mu_) { return stop_ticker_; };
        if (watchers_mu_.AwaitWithTimeout(absl::Condition(&stop), absl::Milliseconds(5))) return;
      }
      TickWatchers();
      if (absl::Now() >= next_route_check) {
        EndRoutedAwaySessions();
        next_route_check = absl::Now() + absl::Milliseconds(100);
      }
      // Stalls are checked a few times per timeout, at most every 100 ms.
      if (absl::Now() >= next_stall_check) {
        CancelStalledSessions();
        next_stall_check =
            absl::Now() + std::max(absl::Milliseconds(100), options_.stalled_stream_timeout / 4);
      }
    }
  });
}

EstimatorsService::~EstimatorsService() {
  {
    absl::MutexLock lock(&watchers_mu_);
    stop_ticker_ = true;
  }
  ticker_.join();
  {
    absl::MutexLock lock(&backups_mu_);
    stop_backups_ = true;
  }
  backup_worker_.join();
}

void EstimatorsService::BeginShutdown() {
  shutting_down_.store(true);
  {
    absl::MutexLock lock(&sessions_mu_);
    for (auto& [producer, reactor] : sessions_) reactor->StopReading();
  }
  // A watcher leaves the list only in OnDone, under this lock: every one in
  // it is alive while the lock is held.
  absl::MutexLock lock(&watchers_mu_);
  for (WatchReactor* w : watchers_) w->Stop();
}

void EstimatorsService::CloseSessions() {
  absl::MutexLock lock(&sessions_mu_);
  for (auto& [producer, reactor] : sessions_) reactor->CloseWhenIdle();
}

void EstimatorsService::OnDurable(const std::vector<std::pair<std::string, uint64_t>>& producers) {
  absl::MutexLock lock(&sessions_mu_);
  for (const auto& [producer, seq] : producers) {
    auto it = sessions_.find(producer);
    if (it != sessions_.end()) it->second->OnDurable(seq);
  }
}

size_t EstimatorsService::open_sessions() const {
  absl::MutexLock lock(&sessions_mu_);
  return sessions_.size();
}

void EstimatorsService::RegisterSession(const std::string& producer, UpdateReactor* reactor) {
  absl::MutexLock lock(&sessions_mu_);
  UpdateReactor*& slot = sessions_[producer];
  if (slot != nullptr && slot != reactor) slot->Supersede();
  slot = reactor;
}

void EstimatorsService::UnregisterSession(const std::string& producer, UpdateReactor* reactor) {
  absl::MutexLock lock(&sessions_mu_);
  auto it = sessions_.find(producer);
  if (it != sessions_.end() && it->second == reactor) sessions_.erase(it);
}

bool EstimatorsService::AcquireStream(bool reader) {
  // Readers (Scan, Watch) hold at most half the slots together, so that
  // however many a read token opens, learners still get streams.
  if (reader && read_streams_.fetch_add(1) >= ReaderStreams()) {
    read_streams_.fetch_sub(1);
    return false;
  }
  if (streams_.fetch_add(1) < options_.max_streams) return true;
  streams_.fetch_sub(1);
  if (reader) read_streams_.fetch_sub(1);
  return false;
}

void EstimatorsService::ReleaseStream(bool reader) {
  streams_.fetch_sub(1);
  if (reader) read_streams_.fetch_sub(1);
}

absl::Status EstimatorsService::TooManyStreams(bool reader) const {
  // A reader refused because all the streams are taken (by Update streams)
  // is told that, not that the readers' half is full.
  if (reader && read_streams_.load() >= ReaderStreams()) {
    return absl::ResourceExhaustedError(absl::StrCat(
        "the server has ", ReaderStreams(),
        " Scan and Watch streams open, half its --max_streams: try again later"));
  }
  return absl::ResourceExhaustedError(absl::StrCat(
      "the server has ", options_.max_streams, " streams open, its --max_streams: try again later"));
}

void EstimatorsService::AddOpening(UpdateReactor* reactor) {
  absl::MutexLock lock(&sessions_mu_);
  opening_.insert(reactor);
}

void EstimatorsService::RemoveOpening(UpdateReactor* reactor) {
  absl::MutexLock lock(&sessions_mu_);
  opening_.erase(reactor);
}

void EstimatorsService::EndRoutedAwaySessions() {
  if (options_.router == nullptr) return;
  absl::MutexLock lock(&sessions_mu_);
  for (auto& [producer, reactor] : sessions_) reactor->EndIfRoutedAway(*options_.router);
}

void EstimatorsService::CancelStalledSessions() {
  std::vector<UpdateReactor*> stalled;
  {
    absl::MutexLock lock(&sessions_mu_);
    const absl::Time now = absl::Now();
    for (auto& [producer, reactor] : sessions_) {
      if (reactor->PinIfStalled(now, options_.stalled_stream_timeout)) stalled.push_back(reactor);
    }
    for (UpdateReactor* reactor : opening_) {
      if (reactor->PinIfNotOpened(now, options_.stalled_stream_timeout)) {
        stalled.push_back(reactor);
      }
    }
  }
  for (UpdateReactor* reactor : stalled) reactor->CancelAndUnpin();
}

bool EstimatorsService::AddWatcher(WatchReactor* w, uint64_t entries) {
  absl::MutexLock lock(&watchers_mu_);
  if (watched_entries_ + entries > options_.max_watched_entries) return false;
  watched_entries_ += entries;
  watchers_.push_back(w);
  return true;
}

void EstimatorsService::RemoveWatcher(WatchReactor* w, uint64_t entries) {
  absl::MutexLock lock(&watchers_mu_);
  const size_t before = watchers_.size();
  watchers_.erase(std::remove(watchers_.begin(), watchers_.end(), w), watchers_.end());
  if (watchers_.size() != before) watched_entries_ -= entries;
}

void EstimatorsService::TickWatchers() {
  absl::MutexLock lock(&watchers_mu_);
  const absl::Time now = absl::Now();
  for (WatchReactor* w : watchers_) w->Tick(now);
}

absl::StatusOr<const access::Grant*> EstimatorsService::Admit(
    grpc::CallbackServerContext* context, access::Rpc rpc,
    std::optional<absl::string_view> table) const {
  absl::string_view header;
  const auto& metadata = context->client_metadata();
  if (auto it = metadata.find("authorization"); it != metadata.end()) {
    header = absl::string_view(it->second.data(), it->second.size());
  }
  absl::StatusOr<const access::Grant*> grant = options_.policy.Authenticate(header);
  if (!grant.ok()) return grant.status();
  absl::Status allowed = table.has_value() ? access::AccessPolicy::Authorize(**grant, rpc, *table)
                                           : access::AccessPolicy::AuthorizeRole(**grant, rpc);
  if (!allowed.ok()) return allowed;
  return grant;
}

bool EstimatorsService::Refused(grpc::CallbackServerContext* context, UnaryReply* call,
                                access::Rpc rpc, absl::string_view table) const {
  absl::StatusOr<const access::Grant*> grant = Admit(context, rpc, table);
  if (grant.ok()) return false;
  call->Reply(ToGrpcStatus(grant.status()));
  return true;
}

std::optional<grpc::Status> EstimatorsService::Elsewhere(grpc::CallbackServerContext* context,
                                                         absl::string_view table) const {
  if (options_.router == nullptr) return std::nullopt;
  absl::StatusOr<std::optional<v1::TableLocation>> where = options_.router->Route(table);
  if (!where.ok()) return ToGrpcStatus(where.status());
  if (!where->has_value()) return std::nullopt;
  return MovedStatus(context, **where);
}

bool EstimatorsService::ServedHere(absl::string_view table) const {
  if (options_.router == nullptr) return true;
  absl::StatusOr<std::optional<v1::TableLocation>> where = options_.router->Route(table);
  return where.ok() && !where->has_value();
}

bool EstimatorsService::RefusedOrElsewhere(grpc::CallbackServerContext* context, UnaryReply* call,
                                           access::Rpc rpc, absl::string_view table) const {
  if (Refused(context, call, rpc, table)) return true;
  std::optional<grpc::Status> elsewhere = Elsewhere(context, table);
  if (!elsewhere.has_value()) return false;
  call->Reply(*elsewhere);
  return true;
}

void EstimatorsService::ReplyWhenDurable(UnaryReply* call, grpc::Status status) {
  committer_->WhenDurable(committer_->Ticket(), [call, status](absl::Status durable) {
    if (durable.ok()) {
      call->Reply(status);
      return;
    }
    // The disk failed after the change was made in memory (a change made
    // while it is known to be failing is refused before: NotWhileFailing).
    // The change stays, and is written once the disk can take it.
    call->Reply(grpc::Status(
        static_cast<grpc::StatusCode>(durable.code()),
        absl::StrCat("done, but not yet durable: ", durable.message(),
                     "; the change is kept and written once the database can be written")));
  });
}

bool EstimatorsService::NotWhileFailing(UnaryReply* call) const {
  if (committer_->healthy()) return false;
  call->Reply(Unavailable(
      "the server cannot write its database at the moment (a full disk?): nothing was "
      "changed; try again later"));
  return true;
}

grpc::ServerUnaryReactor* EstimatorsService::CreateTable(grpc::CallbackServerContext* context,
                                                         const grpc::ByteBuffer* request,
                                                         grpc::ByteBuffer* response) {
  return ServeUnary<v1::CreateTableRequest, v1::Table>(request, response, [&](auto* call) {
    if (Refused(context, call, access::Rpc::kCreateTable, call->request.table().name())) return;
    if (NotWhileFailing(call)) return;
    absl::StatusOr<TableConfig> config = ConfigFromProto(call->request.table());
    if (!config.ok()) {
      call->Reply(ToGrpcStatus(config.status()));
      return;
    }
    if (options_.router == nullptr) {
      CreateHere(call, *config);
      return;
    }
    // Checked before it is placed: a table no node could create leaves no
    // placement behind (the outsider's finding).
    if (absl::Status s = registry_->CheckNewTable(*config); !s.ok()) {
      call->Reply(ToGrpcStatus(s));
      return;
    }
    // In a cluster the table is placed first (an etcd transaction, on the
    // router's thread): concurrent creators agree on one primary.
    std::string name = config->name;  // before the lambda takes config
    options_.router->Place(
        std::move(name), [this, context, call, config = *std::move(config)](
                             absl::StatusOr<std::optional<v1::TableLocation>> where, bool) {
          if (!where.ok()) {
            const std::string why = absl::StrCat("could not place the table in the cluster: ",
                                                 where.status().message());
            // A placement in etcd that cannot be read is no outage to wait out.
            call->Reply(absl::IsDataLoss(where.status())
                            ? grpc::Status(grpc::StatusCode::DATA_LOSS, why)
                            : Unavailable(why));
          } else if (where->has_value()) {
            call->Reply(MovedStatus(context, **where));
          } else {
            CreateHere(call, config);
          }
        });
  });
}

void EstimatorsService::CreateHere(UnaryCall<v1::CreateTableRequest, v1::Table>* call,
                                   const TableConfig& config) {
  // A copy held here that was not served (placed elsewhere when this node
  // started) is no table of the cluster's: the new one replaces it.
  if (options_.router != nullptr && options_.router->TakeStale(config.name)) {
    registry_->DeleteTable(config.name).IgnoreError();
  }
  absl::StatusOr<EstimatorRegistry::Created> created = registry_->CreateTable(config);
  if (!created.ok()) {
    if (options_.router == nullptr ||
        !absl::IsNotFound(registry_->GetTable(config.name).status())) {
      call->Reply(ToGrpcStatus(created.status()));
      return;
    }
    // Placed here for a table this node cannot hold: the placement goes
    // again (whoever wrote it), then the refusal.
    options_.router->Unplace(config.name, [call, refusal = created.status()](absl::Status) {
      call->Reply(ToGrpcStatus(refusal));
    });
    return;
  }
  TableToProto(created->info, &call->response);
  // An existing identical table may have been created a moment ago and not
  // be durable yet either: wait in both cases.
  ReplyWhenDurable(call, grpc::Status::OK);
}

grpc::ServerUnaryReactor* EstimatorsService::GetTable(grpc::CallbackServerContext* context,
                                                      const grpc::ByteBuffer* request,
                                                      grpc::ByteBuffer* response) {
  return ServeUnary<v1::GetTableRequest, v1::Table>(request, response, [&](auto* call) {
    if (RefusedOrElsewhere(context, call, access::Rpc::kGetTable, call->request.name())) return;
    absl::StatusOr<TableInfo> info = registry_->GetTable(call->request.name());
    if (info.ok()) TableToProto(*info, &call->response);
    call->Reply(ToGrpcStatus(info.status()));
  });
}

grpc::ServerUnaryReactor* EstimatorsService::ListTables(grpc::CallbackServerContext* context,
                                                        const grpc::ByteBuffer* request,
                                                        grpc::ByteBuffer* response) {
  return ServeUnary<v1::ListTablesRequest, v1::ListTablesResponse>(
      request, response, [&](auto* call) {
        absl::StatusOr<const access::Grant*> grant = Admit(context, access::Rpc::kListTables, "");
        if (!grant.ok()) {
          call->Reply(ToGrpcStatus(grant.status()));
          return;
        }
        for (const TableInfo& info : registry_->ListTables()) {
          // A token with a prefix sees only its own tables; in a cluster,
          // a node lists the tables it serves, not copies it holds.
          if ((*grant)->Covers(info.config.name) && ServedHere(info.config.name)) {
            TableToProto(info, call->response.add_tables());
          }
        }
        call->Reply(grpc::Status::OK);
      });
}

grpc::ServerUnaryReactor* EstimatorsService::DeleteTable(grpc::CallbackServerContext* context,
                                                         const grpc::ByteBuffer* request,
                                                         grpc::ByteBuffer* response) {
  return ServeUnary<v1::DeleteTableRequest, v1::DeleteTableResponse>(
      request, response, [&](auto* call) {
        const std::string& name = call->request.name();
        if (RefusedOrElsewhere(context, call, access::Rpc::kDeleteTable, name)) return;
        if (NotWhileFailing(call)) return;
        absl::Status status = registry_->DeleteTable(name);
        // In a cluster its placement goes too, after the table: a table
        // placed here but not held (its creation or deletion cut short)
        // is cleaned up by deleting it.
        if (options_.router != nullptr && (status.ok() || absl::IsNotFound(status))) {
          options_.router->Unplace(name, [this, call, status](absl::Status unplaced) {
            if (!unplaced.ok() && !absl::IsNotFound(unplaced)) {
              ReplyWhenDurable(call, Unavailable(absl::StrCat(
                                         status.ok() ? "the table is deleted, but " : "",
                                         "its placement in the cluster could not be removed: ",
                                         unplaced.message(), "; DeleteTable again")));
            } else if (status.ok() || unplaced.ok()) {
              ReplyWhenDurable(call, grpc::Status::OK);
            } else {
              call->Reply(ToGrpcStatus(status));
            }
          });
          return;
        }
        if (!status.ok()) {
          call->Reply(ToGrpcStatus(status));
          return;
        }
        ReplyWhenDurable(call, grpc::Status::OK);
      });
}

grpc::ServerUnaryReactor* EstimatorsService::ResetTable(grpc::CallbackServerContext* context,
                                                        const grpc::ByteBuffer* request,
                                                        grpc::ByteBuffer* response) {
  return ServeUnary<v1::ResetTableRequest, v1::Table>(request, response, [&](auto* call) {
    if (RefusedOrElsewhere(context, call, access::Rpc::kResetTable, call->request.name())) return;
    if (NotWhileFailing(call)) return;
    absl::StatusOr<TableInfo> info = registry_->ResetTable(call->request.name());
    if (!info.ok()) {
      call->Reply(ToGrpcStatus(info.status()));
      return;
    }
    TableToProto(*info, &call->response);
    ReplyWhenDurable(call, grpc::Status::OK);
  });
}

grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>* EstimatorsService::Update(
    grpc::CallbackServerContext* context) {
  // The role is checked here, each batch's table as it comes.
  absl::StatusOr<const access::Grant*> grant = Admit(context, access::Rpc::kUpdate, std::nullopt);
  if (!grant.ok()) return new RefusedBidi(grant.status());
  if (!AcquireStream(/*reader=*/false)) return new RefusedBidi(TooManyStreams(false));
  return new UpdateReactor(this, context, *grant);
}

grpc::ServerUnaryReactor* EstimatorsService::Lookup(grpc::CallbackServerContext* context,
                                                    const grpc::ByteBuffer* request,
                                                    grpc::ByteBuffer* response) {
  return ServeUnary<v1::LookupRequest, v1::LookupResponse>(request, response, [&](auto* call) {
    const v1::LookupRequest& lookup = call->request;
    if (RefusedOrElsewhere(context, call, access::Rpc::kLookup, lookup.table())) return;
    // Refused before any of it is built: a 16 MiB request of 2M keys made a
    // reply of 912 MB, and several at once took gigabytes.
    const size_t max_keys = (options_.max_message_bytes - 16) / kMaxEntryBytes;
    if (static_cast<size_t>(lookup.keys_size()) > max_keys) {
      call->Reply(ToGrpcStatus(absl::ResourceExhaustedError(absl::StrCat(
          "a Lookup of ", lookup.keys_size(), " keys could need a reply larger than the "
          "server's --max_message_bytes (", options_.max_message_bytes, "): ask for at most ",
          max_keys, " keys at a time"))));
      return;
    }
    const absl::Span<const uint64_t> keys(reinterpret_cast<const uint64_t*>(lookup.keys().data()),
                                          static_cast<size_t>(lookup.keys_size()));
    absl::StatusOr<std::vector<EntryState>> states = registry_->Lookup(lookup.table(), keys);
    if (states.ok()) {
      for (size_t i = 0; i < keys.size(); ++i) {
        EntryToProto(keys[i], (*states)[i], call->response.add_entries());
      }
    }
    call->Reply(ToGrpcStatus(states.status()));
  });
}

template <class Request>
grpc::Status EstimatorsService::OpenReader(grpc::CallbackServerContext* context,
                                           const grpc::ByteBuffer& bytes, access::Rpc rpc,
                                           Request* request) {
  if (absl::Status parsed = ParseMessage(bytes, request); !parsed.ok()) {
    return ToGrpcStatus(parsed);
  }
  if (absl::StatusOr<const access::Grant*> g = Admit(context, rpc, request->table()); !g.ok()) {
    return ToGrpcStatus(g.status());
  }
  if (std::optional<grpc::Status> elsewhere = Elsewhere(context, request->table())) {
    return *elsewhere;
  }
  if (!AcquireStream(/*reader=*/true)) return ToGrpcStatus(TooManyStreams(true));
  return grpc::Status::OK;
}

grpc::ServerWriteReactor<grpc::ByteBuffer>* EstimatorsService::Scan(
    grpc::CallbackServerContext* context, const grpc::ByteBuffer* request) {
  v1::ScanRequest scan;
  if (grpc::Status open = OpenReader(context, *request, access::Rpc::kScan, &scan); !open.ok()) {
    return new RefusedWriter(open);
  }
  return new ScanReactor(this, scan);
}

grpc::ServerWriteReactor<grpc::ByteBuffer>* EstimatorsService::Watch(
    grpc::CallbackServerContext* context, const grpc::ByteBuffer* request) {
  v1::WatchRequest watch;
  if (grpc::Status open = OpenReader(context, *request, access::Rpc::kWatch, &watch); !open.ok()) {
    return new RefusedWriter(open);
  }
  auto* reactor = new WatchReactor(this, watch);
  if (shutting_down_.load()) {
    reactor->Finish(Unavailable("the server is shutting down"));
  } else {
    reactor->Start();
  }
  return reactor;
}

grpc::ServerUnaryReactor* EstimatorsService::Sync(grpc::CallbackServerContext* context,
                                                  const grpc::ByteBuffer* request,
                                                  grpc::ByteBuffer* response) {
  return ServeUnary<v1::SyncRequest, v1::SyncResponse>(request, response, [&](auto* call) {
    if (Refused(context, call, access::Rpc::kSync, "")) return;
    if (NotWhileFailing(call)) return;
    // In a cluster a producer's seqs are its table's: the table names them.
    std::string key = call->request.producer_id();
    if (options_.router != nullptr && !key.empty()) {
      const std::string& table = call->request.table();
      if (table.empty() || !ValidateTableName(table).ok()) {
        call->Reply(grpc::Status(grpc::StatusCode::FAILED_PRECONDITION,
                                 "in a cluster Sync names the table of the producer's session "
                                 "(SyncRequest.table)"));
        return;
      }
      if (std::optional<grpc::Status> elsewhere = Elsewhere(context, table)) {
        call->Reply(*elsewhere);
        return;
      }
      key = TableProducerKey(table, key);
    }
    EstimatorRegistry* registry = registry_;
    Replication* replication = options_.replication;
    std::string table = call->request.table();
    committer_->WhenDurable(committer_->Ticket(), [=](absl::Status durable) {
      if (!durable.ok() || key.empty()) {
        call->Reply(ToGrpcStatus(durable));
      } else if (replication == nullptr) {
        call->response.set_durable_seq(registry->DurableSeq(key));
        call->Reply(grpc::Status::OK);
      } else {
        // In a cluster: once the table's replicas have it too (sync).
        replication->WhenReplicated(table, key, [=](absl::Status replicated) {
          if (replicated.ok()) call->response.set_durable_seq(replication->DurableSeq(key));
          call->Reply(ToGrpcStatus(replicated));
        });
      }
    });
  });
}

grpc::ServerUnaryReactor* EstimatorsService::Restore(grpc::CallbackServerContext* context,
                                                     const grpc::ByteBuffer* request,
                                                     grpc::ByteBuffer* response) {
  if (absl::Status sizes = CheckRestoreEntrySizes(*request); !sizes.ok()) {
    auto* call = new UnaryCall<v1::RestoreRequest, v1::RestoreResponse>(response);
    call->Reply(ToGrpcStatus(sizes));
    return call;
  }
  return ServeUnary<v1::RestoreRequest, v1::RestoreResponse>(request, response, [&](auto* call) {
    const v1::RestoreRequest& restore = call->request;
    if (RefusedOrElsewhere(context, call, access::Rpc::kRestore, restore.table())) return;
    if (NotWhileFailing(call)) return;
    std::vector<std::pair<uint64_t, EntryState>> entries;
    entries.reserve(static_cast<size_t>(restore.entries_size()));
    for (const v1::Entry& e : restore.entries()) {
      absl::StatusOr<std::pair<uint64_t, EntryState>> entry = EntryFromProto(e);
      if (!entry.ok()) {
        call->Reply(ToGrpcStatus(entry.status()));
        return;
      }
      entries.push_back(*entry);
    }
    absl::Status status = registry_->RestoreEntries(restore.table(), entries);
    if (!status.ok()) {
      call->Reply(ToGrpcStatus(status));
      return;
    }
    call->response.set_restored(entries.size());
    ReplyWhenDurable(call, grpc::Status::OK);
  });
}

grpc::ServerUnaryReactor* EstimatorsService::GetServerInfo(grpc::CallbackServerContext* context,
                                                           const grpc::ByteBuffer* request,
                                                           grpc::ByteBuffer* response) {
  return ServeUnary<v1::GetServerInfoRequest, v1::ServerInfo>(request, response, [&](auto* call) {
    if (Refused(context, call, access::Rpc::kGetServerInfo, "")) return;
    call->response.set_version(Version());
    call->response.set_revision(Revision());
    call->response.set_uptime_seconds(absl::ToDoubleSeconds(absl::Now() - started_));
    call->Reply(grpc::Status::OK);
  });
}

v1::LocateResponse EstimatorsService::LocalLocations() const {
  v1::LocateResponse response;
  for (const TableInfo& info : registry_->ListTables()) {
    response.add_locations()->set_table(info.config.name);
  }
  return response;
}

grpc::ServerUnaryReactor* EstimatorsService::MoveTable(grpc::CallbackServerContext* context,
                                                       const grpc::ByteBuffer* request,
                                                       grpc::ByteBuffer* response) {
  return ServeUnary<v1::MoveTableRequest, v1::TableLocation>(request, response, [&](auto* call) {
    const std::string& table = call->request.table();
    if (Refused(context, call, access::Rpc::kMoveTable, table)) return;
    if (absl::Status valid = ValidateTableName(table); !valid.ok()) {
      call->Reply(ToGrpcStatus(valid));
      return;
    }
    if (options_.router == nullptr) {
      call->Reply(ToGrpcStatus(absl::FailedPreconditionError(
          "this server is not in a cluster: a table moves between the nodes of one")));
      return;
    }
    if (std::optional<grpc::Status> elsewhere = Elsewhere(context, table)) {
      call->Reply(*elsewhere);
      return;
    }
    // The move gives up a little before the call does, so that its answer
    // (what happened) reaches the caller rather than gRPC's own "Deadline
    // Exceeded", which leaves the outcome unknown (the outsider's).
    const absl::Time now = absl::Now();
    const absl::Time called =
        std::min(absl::FromChrono(context->deadline()), now + absl::Minutes(10));
    const absl::Time deadline = called - std::min(absl::Milliseconds(500), (called - now) / 4);
    options_.router->Move(table, call->request.node(), deadline,
                          [call](absl::StatusOr<v1::TableLocation> where) {
                            if (!where.ok()) {
                              call->Reply(ToGrpcStatus(where.status()));
                              return;
                            }
                            call->response = *std::move(where);
                            call->Reply(grpc::Status::OK);
                          });
  });
}

grpc::ServerUnaryReactor* EstimatorsService::DrainNode(grpc::CallbackServerContext* context,
                                                       const grpc::ByteBuffer* request,
                                                       grpc::ByteBuffer* response) {
  return ServeUnary<v1::DrainNodeRequest, v1::DrainNodeResponse>(
      request, response, [&](auto* call) {
        if (Refused(context, call, access::Rpc::kDrainNode, "")) return;
        if (options_.router == nullptr) {
          call->Reply(ToGrpcStatus(absl::FailedPreconditionError(
              "this server is not in a cluster: only a cluster's nodes are drained")));
          return;
        }
        options_.router->Drain(call->request.node(), call->request.undo(),
                               [call](absl::StatusOr<bool> was) {
                                 if (was.ok()) call->response.set_was_draining(*was);
                                 call->Reply(ToGrpcStatus(was.status()));
                               });
      });
}

grpc::ServerUnaryReactor* EstimatorsService::Locate(grpc::CallbackServerContext* context,
                                                    const grpc::ByteBuffer* request,
                                                    grpc::ByteBuffer* response) {
  return ServeUnary<v1::LocateRequest, v1::LocateResponse>(request, response, [&](auto* call) {
    absl::StatusOr<const access::Grant*> grant = Admit(context, access::Rpc::kLocate, "");
    if (!grant.ok()) {
      call->Reply(ToGrpcStatus(grant.status()));
      return;
    }
    const auto& named = call->request.tables();
    if (named.size() > kMaxLocateTables) {
      call->Reply(ToGrpcStatus(absl::ResourceExhaustedError(
          absl::StrCat("a Locate may name at most ", kMaxLocateTables, " tables, not ",
                       named.size(), ": ask in parts, or for every table"))));
      return;
    }
    for (const std::string& table : named) {
      if (absl::Status valid = ValidateTableName(table); !valid.ok()) {
        call->Reply(ToGrpcStatus(valid));
        return;
      }
      absl::Status allowed = access::AccessPolicy::Authorize(**grant, access::Rpc::kLocate, table);
      if (!allowed.ok()) {
        call->Reply(ToGrpcStatus(allowed));
        return;
      }
    }
    // A node out of touch with etcd cannot vouch for its view (the
    // outsider's `cluster status` that looked healthy with etcd down).
    if (options_.router != nullptr) {
      if (absl::Status current = options_.router->MayServe(); !current.ok()) {
        call->Reply(ToGrpcStatus(current));
        return;
      }
    }
    v1::LocateResponse all =
        options_.router != nullptr ? options_.router->Locate() : LocalLocations();
    v1::LocateResponse& out = call->response;
    *out.mutable_nodes() = std::move(*all.mutable_nodes());
    const auto& locations = all.locations();  // in name order
    auto before = [](const v1::TableLocation& l, const std::string& name) {
      return l.table() < name;
    };
    for (const std::string& table : named) {
      auto it = std::lower_bound(locations.begin(), locations.end(), table, before);
      if (it == locations.end() || it->table() != table) {
        call->Reply(ToGrpcStatus(absl::NotFoundError(absl::StrCat(
            "no table named \"", table, "\"",
            options_.router != nullptr ? " is placed in the cluster" : " on this server"))));
        return;
      }
      *out.add_locations() = *it;
    }
    if (named.empty()) {
      for (v1::TableLocation& l : *all.mutable_locations()) {
        if ((*grant)->Covers(l.table())) *out.add_locations() = std::move(l);
      }
    }
    if (out.ByteSizeLong() > options_.max_message_bytes) {
      call->Reply(ToGrpcStatus(absl::ResourceExhaustedError(absl::StrCat(
          "the locations of ", out.locations_size(), " tables take ", out.ByteSizeLong(),
          " bytes, more than the server's --max_message_bytes: name the tables, in parts"))));
      return;
    }
    call->Reply(grpc::Status::OK);
  });
}

grpc::ServerUnaryReactor* EstimatorsService::Backup(grpc::CallbackServerContext* context,
                                                    const grpc::ByteBuffer* request,
                                                    grpc::ByteBuffer* response) {
  return ServeUnary<v1::BackupRequest, v1::BackupResponse>(request, response, [&](auto* call) {
    if (Refused(context, call, access::Rpc::kBackup, "")) return;
    absl::Status check = options_.backup_dir.empty()
                             ? absl::FailedPreconditionError(
                                   "this server has no --backup_dir: Backup is disabled")
                             : store::CheckBackupName(call->request.path());
    if (!check.ok()) {
      call->Reply(ToGrpcStatus(check));
      return;
    }
    // The copy can take seconds for a large database: not on a gRPC thread.
    absl::MutexLock lock(&backups_mu_);
    if (backup_queue_.size() + (backup_running_ ? 1 : 0) > kMaxQueuedBackups) {
      call->Reply(ToGrpcStatus(absl::ResourceExhaustedError(
          absl::StrCat(kMaxQueuedBackups + 1, " backups are already running or waiting: retry "
                                              "when they are done"))));
      return;
    }
    backup_queue_.push_back(call);
  });
}

void EstimatorsService::RunBackups() {
  while (true) {
    BackupCall* call;
    {
      absl::MutexLock lock(&backups_mu_);
      auto ready = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(backups_mu_) {
        return stop_backups_ || !backup_queue_.empty();
      };
      backups_mu_.Await(absl::Condition(&ready));
      if (backup_queue_.empty()) return;  // stopping, nothing left
      call = backup_queue_.front();
      backup_queue_.pop_front();
      backup_running_ = true;
    }
    // It reads through its own connection, which sees the last commit.
    absl::StatusOr<uint64_t> bytes =
        store::BackupDatabase(options_.db_path, options_.backup_dir, call->request.path());
    if (bytes.ok()) call->response.set_bytes(*bytes);
    call->Reply(ToGrpcStatus(bytes.status()));
    absl::MutexLock lock(&backups_mu_);
    backup_running_ = false;
  }
}

}  // namespace ccbeta::service
