// `EstimatorsService` adapts the `ccbeta.v1.Estimators` gRPC service (callback
// API) to the core: it looks up, delegates to `EstimatorRegistry` or the
// `GroupCommitter`, and converts with `ToGrpcStatus`. No reactor touches the
// disk or waits for it; replies that must be durable are finished from the
// committer's callbacks.
//
// Thread-safe. The committer thread reaches the update streams through
// `OnDurable`; a ticker thread drives `Watch` streams.

#ifndef CCBETA_SERVER_SERVICE_ESTIMATORS_SERVICE_H_
#define CCBETA_SERVER_SERVICE_ESTIMATORS_SERVICE_H_

#include <atomic>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <unordered_map>
#include <unordered_set>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "core/registry.h"
#include "server/access/access.h"
#include "server/service/raw_call.h"
#include "server/service/replication.h"
#include "server/service/router.h"
#include "server/store/group_committer.h"

namespace ccbeta::service {

class UpdateReactor;
class WatchReactor;
class ScanReactor;

// Every method raw: requests that do not parse are answered by the service
// (raw_call.h), not by gRPC.
using RawEstimatorsService = v1::Estimators::WithRawCallbackMethod_CreateTable<
    v1::Estimators::WithRawCallbackMethod_GetTable<v1::Estimators::WithRawCallbackMethod_ListTables<
        v1::Estimators::WithRawCallbackMethod_DeleteTable<
            v1::Estimators::WithRawCallbackMethod_ResetTable<
                v1::Estimators::WithRawCallbackMethod_Update<
                    v1::Estimators::WithRawCallbackMethod_Lookup<
                        v1::Estimators::WithRawCallbackMethod_Scan<
                            v1::Estimators::WithRawCallbackMethod_Watch<
                                v1::Estimators::WithRawCallbackMethod_Sync<
                                    v1::Estimators::WithRawCallbackMethod_Backup<
                                        v1::Estimators::WithRawCallbackMethod_Restore<
                                            v1::Estimators::WithRawCallbackMethod_GetServerInfo<
                                                v1::Estimators::WithRawCallbackMethod_Locate<
                                                    v1::Estimators::WithRawCallbackMethod_MoveTable<
                                                        v1::Estimators::
                                                            WithRawCallbackMethod_DrainNode<
                                                                v1::Estimators::
                                                                    Service>>>>>>>>>>>>>>>>;

class EstimatorsService final : public RawEstimatorsService {
 public:
  enum class BatchOutcome { kApplied, kDuplicate, kRejected };

  struct Options {
    std::string db_path;     // for Backup's own read connection
    std::string backup_dir;  // empty: Backup is FAILED_PRECONDITION
    // Replies queued on one update stream before the server stops reading
    // it (a client that does not read its replies cannot grow the server).
    size_t max_queued_replies = 256;
    // And bytes: replies can be large (a 16 MiB batch's results).
    size_t max_queued_reply_bytes = 64 << 20;
    // Streams (Update, Scan, Watch) open at once; more are refused with
    // RESOURCE_EXHAUSTED.
    size_t max_streams = 1024;
    // An Update stream whose client has taken no reply for this long while
    // one is waiting to go out is cancelled: a client that stops reading
    // cannot hold the server's memory for ever. So is one that has sent no
    // open for this long: it cannot hold a stream slot for ever.
    absl::Duration stalled_stream_timeout = absl::Seconds(60);
    // The server's largest message: a batch whose reply would be larger is
    // refused before it is applied.
    size_t max_message_bytes = 16 << 20;
    // A Watch of more entries than this must list its keys; more keys than
    // this are RESOURCE_EXHAUSTED. All Watches together may follow at most
    // `max_watched_entries`. Each followed entry costs 64 bytes (the last
    // state sent) while its Watch runs, and 72 more while an update of it is
    // being sent (held while a client does not read).
    uint64_t max_watch_entries = uint64_t{1} << 20;
    uint64_t max_watched_entries = uint64_t{1} << 22;
    // Called on a gRPC thread after each update batch (for the metrics):
    // how long validating and applying it took, its pairs, and how it
    // ended. Must not block.
    std::function<void(absl::Duration apply, int pairs, BatchOutcome outcome)> on_batch;
    // Who may call what (access.h); default: everyone, everything.
    access::AccessPolicy policy;
    // In a cluster, where each table is served (router.h); it must outlive
    // the service. Null for a server alone: it serves every table it holds.
    Router* router = nullptr;
    // And its replication (replication.h): the durable seqs it reports,
    // and what Sync waits for. Null alone.
    Replication* replication = nullptr;
  };

  // `registry` and `committer` must outlive the service.
  EstimatorsService(EstimatorRegistry* registry, store::GroupCommitter* committer,
                    const Options& options);
  ~EstimatorsService() override;

  // From the committer thread: these producers' durable seqs advanced.
  void OnDurable(const std::vector<std::pair<std::string, uint64_t>>& producers)
      ABSL_LOCKS_EXCLUDED(sessions_mu_);

  // Update streams open now.
  size_t open_sessions() const ABSL_LOCKS_EXCLUDED(sessions_mu_);

  // Takes one of the max_streams slots: false if none is left, or, for a
  // reader (Scan, Watch, health Watch), if readers hold `ReaderStreams()`
  // already. Every successful call is paired with ReleaseStream(reader).
  bool AcquireStream(bool reader);
  void ReleaseStream(bool reader);
  // Streams of every kind open now.
  size_t open_streams() const { return streams_.load(); }

  // Shutting down: new update sessions and watches are refused with
  // UNAVAILABLE, open watches end, update streams read no more requests.
  void BeginShutdown() ABSL_LOCKS_EXCLUDED(watchers_mu_, sessions_mu_);
  // After the final commit: update streams close with UNAVAILABLE once their
  // replies (the last durability reply included) are out.
  void CloseSessions() ABSL_LOCKS_EXCLUDED(sessions_mu_);

  // The rpcs, raw (raw_call.h): each parses its request itself.
  grpc::ServerUnaryReactor* CreateTable(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* GetTable(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* ListTables(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* DeleteTable(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* ResetTable(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* Lookup(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* Sync(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* Backup(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* Restore(grpc::CallbackServerContext* context,
                              const grpc::ByteBuffer* request, grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* GetServerInfo(grpc::CallbackServerContext* context,
                                          const grpc::ByteBuffer* request,
                                          grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* Locate(grpc::CallbackServerContext* context,
                                   const grpc::ByteBuffer* request,
                                   grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* MoveTable(grpc::CallbackServerContext* context,
                                      const grpc::ByteBuffer* request,
                                      grpc::ByteBuffer* response) override;
  grpc::ServerUnaryReactor* DrainNode(grpc::CallbackServerContext* context,
                                      const grpc::ByteBuffer* request,
                                      grpc::ByteBuffer* response) override;
  grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer>* Update(
      grpc::CallbackServerContext* context) override;
  grpc::ServerWriteReactor<grpc::ByteBuffer>* Scan(grpc::CallbackServerContext* context,
                                                   const grpc::ByteBuffer* request) override;
  grpc::ServerWriteReactor<grpc::ByteBuffer>* Watch(grpc::CallbackServerContext* context,
                                                    const grpc::ByteBuffer* request) override;

 private:
  friend class UpdateReactor;
  friend class WatchReactor;
  friend class ScanReactor;
  friend class StreamSlot;

  // Makes `reactor` the session of `producer`, ending any older one with
  // ABORTED.
  void RegisterSession(const std::string& producer, UpdateReactor* reactor)
      ABSL_LOCKS_EXCLUDED(sessions_mu_);
  void UnregisterSession(const std::string& producer, UpdateReactor* reactor)
      ABSL_LOCKS_EXCLUDED(sessions_mu_);
  // Update streams that have not sent their open yet (timed out by the
  // ticker after stalled_stream_timeout).
  void AddOpening(UpdateReactor* reactor) ABSL_LOCKS_EXCLUDED(sessions_mu_);
  void RemoveOpening(UpdateReactor* reactor) ABSL_LOCKS_EXCLUDED(sessions_mu_);
  // False (nothing added) when `entries` more would pass max_watched_entries.
  bool AddWatcher(WatchReactor* w, uint64_t entries) ABSL_LOCKS_EXCLUDED(watchers_mu_);
  void RemoveWatcher(WatchReactor* w, uint64_t entries) ABSL_LOCKS_EXCLUDED(watchers_mu_);
  void TickWatchers() ABSL_LOCKS_EXCLUDED(watchers_mu_);
  void CancelStalledSessions() ABSL_LOCKS_EXCLUDED(sessions_mu_);
  // Ticker, every 100 ms in a cluster: sessions whose table is served
  // elsewhere now end (UpdateReactor::EndIfRoutedAway).
  void EndRoutedAwaySessions() ABSL_LOCKS_EXCLUDED(sessions_mu_);
  size_t ReaderStreams() const { return std::max<size_t>(1, options_.max_streams / 2); }
  absl::Status TooManyStreams(bool reader) const;
  // The caller's grant for `rpc` on `table` (nullopt: the role only):
  // Unauthenticated or PermissionDenied when the call's token does not
  // allow it.
  absl::StatusOr<const access::Grant*> Admit(grpc::CallbackServerContext* context, access::Rpc rpc,
                                     std::optional<absl::string_view> table) const;
  // A Scan or Watch: `bytes` parsed into `request`, admitted for its table,
  // and a reader slot taken (released by the reactor); else the refusal.
  template <class Request>
  grpc::Status OpenReader(grpc::CallbackServerContext* context, const grpc::ByteBuffer& bytes,
                          access::Rpc rpc, Request* request);
  // Admit, replying to `call` with the refusal: true if refused.
  bool Refused(grpc::CallbackServerContext* context, UnaryReply* call, access::Rpc rpc,
               absl::string_view table) const;
  // In a cluster: the refusal of a call about `table` when another node
  // serves it (its location in the trailing metadata), else nullopt.
  std::optional<grpc::Status> Elsewhere(grpc::CallbackServerContext* context,
                                        absl::string_view table) const;
  // Whether this server serves `table` (in a cluster: its primary), asking
  // nothing of the call (Elsewhere adds the moved trailer to it).
  bool ServedHere(absl::string_view table) const;
  // Refused, then Elsewhere, replying to `call`: true if either refused.
  bool RefusedOrElsewhere(grpc::CallbackServerContext* context, UnaryReply* call, access::Rpc rpc,
                          absl::string_view table) const;
  // CreateTable's part once the table is to be created here (in a
  // cluster: placed here), undoing the placement if the creation fails.
  void CreateHere(UnaryCall<v1::CreateTableRequest, v1::Table>* call, const TableConfig& config);
  // The tables this server holds, as a LocateResponse (a server alone).
  v1::LocateResponse LocalLocations() const;
  // Replies to `call` once everything applied so far is durable.
  void ReplyWhenDurable(UnaryReply* call, grpc::Status status);
  // A change (CreateTable, DeleteTable, ResetTable, Restore) or Sync while
  // the database cannot be written: refused with UNAVAILABLE before
  // anything changes, true. (Update batches are still applied and held.)
  bool NotWhileFailing(UnaryReply* call) const;

  EstimatorRegistry* const registry_;
  store::GroupCommitter* const committer_;
  const Options options_;
  const absl::Time started_ = absl::Now();  // for ServerInfo's uptime
  std::atomic<bool> shutting_down_{false};
  std::atomic<size_t> streams_{0};
  std::atomic<size_t> read_streams_{0};  // of streams_, Scan and Watch

  mutable absl::Mutex sessions_mu_;
  std::unordered_map<std::string, UpdateReactor*> sessions_ ABSL_GUARDED_BY(sessions_mu_);
  std::unordered_set<UpdateReactor*> opening_ ABSL_GUARDED_BY(sessions_mu_);

  absl::Mutex watchers_mu_;
  std::vector<WatchReactor*> watchers_ ABSL_GUARDED_BY(watchers_mu_);
  uint64_t watched_entries_ ABSL_GUARDED_BY(watchers_mu_) = 0;
  bool stop_ticker_ ABSL_GUARDED_BY(watchers_mu_) = false;
  std::thread ticker_;

  // Backups run one at a time on one worker (they compete for the same
  // disk), at most `kMaxQueuedBackups` waiting; the worker goes with the
  // service.
  static constexpr size_t kMaxQueuedBackups = 4;
  using BackupCall = UnaryCall<v1::BackupRequest, v1::BackupResponse>;
  void RunBackups() ABSL_LOCKS_EXCLUDED(backups_mu_);
  absl::Mutex backups_mu_;
  std::deque<BackupCall*> backup_queue_ ABSL_GUARDED_BY(backups_mu_);
  bool backup_running_ ABSL_GUARDED_BY(backups_mu_) = false;
  bool stop_backups_ ABSL_GUARDED_BY(backups_mu_) = false;
  std::thread backup_worker_;
};

}  // namespace ccbeta::service

#endif  // CCBETA_SERVER_SERVICE_ESTIMATORS_SERVICE_H_
