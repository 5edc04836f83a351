// The C++ client of a ccbetad server.
//
// `Client` has one typed call per rpc of ccbeta.v1.Estimators, each
// returning `absl::Status`/`absl::StatusOr` with the server's code and
// message. `UpdateStream` is the learner's side of the `Update` stream: it
// batches updates by size and time, numbers batches, keeps every batch until
// the server says it is durable, reconnects with backoff and resends from the
// server's last applied seq, so each batch is applied exactly once across
// dropped connections and server crashes. Each batch's result reaches the
// caller once.
//
// Both take a `v1::Estimators::StubInterface`, so they can run against the
// generated mock stub or any channel (tests use an in-process server on a
// unix socket). Thread-safe.
//
// Example:
//
//   auto client = ccbeta::Client::Connect("127.0.0.1:50051");
//   v1::Table spec;
//   spec.set_name("q");
//   spec.add_shape(1024);
//   spec.add_shape(4);
//   absl::StatusOr<v1::Table> table = client->CreateTable(spec);
//
//   UpdateStream::Options options;
//   options.producer_id = "stumpy/q";   // stable across restarts
//   auto stream = UpdateStream::Open(client.get(), options,
//       [](const UpdateStream::Result& r) { /* r.estimates[i], r.betas[i] */ });
//   (*stream)->Add("q", 17, 0.25);
//   (*stream)->Drain(absl::Seconds(5), /*durable=*/true);

#ifndef CCBETA_CLIENT_CLIENT_H_
#define CCBETA_CLIENT_CLIENT_H_

#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/time.h"
#include "absl/types/span.h"
#include "base/backoff.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"

namespace ccbeta {

// In a cluster (docs/CLUSTER.md), a call about a table another node serves
// is refused with that table's location; the client's status carries it as
// a payload under this type URL (a serialized v1::TableLocation).
inline constexpr char kMovedPayload[] = "type.googleapis.com/ccbeta.v1.TableLocation";
// The location a refusal names, or nullopt for any other status.
std::optional<v1::TableLocation> MovedTo(const absl::Status& status);

class Client {
 public:
  struct Options {
    absl::Duration timeout = absl::Seconds(30);  // per unary call; infinite: no deadline
    // How soon a channel tries again after losing the server. gRPC's
    // defaults (1 s, growing to 120 s) are far too slow for a robot whose
    // server restarts.
    absl::Duration min_reconnect_backoff = absl::Milliseconds(100);
    absl::Duration max_reconnect_backoff = absl::Seconds(2);
    // How long one connection attempt may take, TCP and TLS handshakes and
    // the server's first HTTP/2 SETTINGS frame included, before gRPC gives
    // it up. gRPC reads it from GRPC_ARG_MIN_RECONNECT_BACKOFF_MS, so that
    // argument is not a backoff at all: it once carried the 100 ms above,
    // and every connection whose handshake took longer (a loaded machine,
    // a robot on Wi-Fi) failed UNAVAILABLE at once.
    absl::Duration connect_timeout = absl::Seconds(20);
    // While a call is under way, a ping after this long without a frame
    // from the server, and the connection given up if the ping is not
    // answered within keepalive_timeout: a server that went silent (its
    // machine gone, its process stopped, the network cut) ends the call,
    // UNAVAILABLE, and a stream reconnects (in a cluster, to wherever its
    // table failed over) instead of waiting for ever. Zero: no pings.
    // ccbetad accepts pings 1 s apart or more.
    absl::Duration keepalive_time = absl::Seconds(10);
    absl::Duration keepalive_timeout = absl::Seconds(5);

    // Transport security and identity (docs/SECURITY.md). PEM contents, not
    // paths: LoadSecurityFiles reads the files.
    bool tls = false;          // TLS; implied by any of the three below
    std::string tls_ca_pem;    // CA of the server's certificate (empty: system CAs)
    std::string tls_cert_pem;  // this client's certificate chain, for mutual TLS
    std::string tls_key_pem;   // and its private key
    // The name the server's certificate must carry, when it is not the
    // target's host (an IP address, say).
    std::string tls_server_name;
    // A unary call refused because another node of a cluster serves its
    // table is made again on that node (at most 3 times a call), over a
    // channel the client opens to it with these same options and keeps.
    // Only for a client made by Connect(target, options); false: the
    // refusal is returned (MovedTo reads it).
    bool follow_moved = true;
    // In a cluster: other nodes' addresses, as the target's. When the node
    // serving a stream's table stops answering (it died, or is cut off,
    // and the table fails over), the stream asks these, the target, and the
    // live nodes their answers name where the table is served now (Locate,
    // each asked with a deadline of at most 2 s) and resumes there. So do
    // the unary calls about one table (GetTable, Lookup, DeleteTable,
    // ResetTable, Restore, MoveTable, and Scan before its first page) when
    // their node does not answer, once; and CreateTable, Locate and
    // DrainNode, which any node answers, go to the first other node that
    // does. Calls about one node (its ListTables, GetServerInfo, Sync,
    // Backup) and Watch do not. Only for a client made by
    // Connect(target, options).
    std::vector<std::string> seeds;
    // Sent as "authorization: Bearer TOKEN" with every call; empty: none.
    std::string token;
  };

  // Paths of the files behind Options' security fields; empty: not used.
  struct SecurityFiles {
    std::string tls_ca, tls_cert, tls_key;
    std::string token_file;  // the token on its first line
  };
  // Reads `files` into `options`. InvalidArgument naming the file that
  // cannot be read or that holds no PEM block (no token).
  static absl::Status LoadSecurityFiles(const SecurityFiles& files, Options* options);

  // A client over a channel to `target` ("host:port" or "unix:PATH"), with
  // TLS and a token as `options` say. Connecting is lazy: the first call
  // connects.
  static std::unique_ptr<Client> Connect(const std::string& target, const Options& options);
  static std::unique_ptr<Client> Connect(const std::string& target) {
    return Connect(target, Options());
  }
  // A client over an existing channel (e.g. a server's in-process channel).
  static std::unique_ptr<Client> Connect(std::shared_ptr<grpc::Channel> channel,
                                         const Options& options);
  Client(std::shared_ptr<v1::Estimators::StubInterface> stub, const Options& options);

  v1::Estimators::StubInterface* stub() const { return stub_.get(); }

  // grpc.health.v1 Check of the whole server: "SERVING", "NOT_SERVING", ...
  // FailedPrecondition for a client made from a bare stub (no channel).
  absl::StatusOr<std::string> Health();

  absl::StatusOr<v1::Table> CreateTable(const v1::Table& table);
  absl::StatusOr<v1::Table> GetTable(const std::string& name);
  absl::StatusOr<std::vector<v1::Table>> ListTables();
  absl::Status DeleteTable(const std::string& name);
  absl::StatusOr<v1::Table> ResetTable(const std::string& name);
  absl::StatusOr<std::vector<v1::Entry>> Lookup(const std::string& table,
                                                absl::Span<const uint64_t> keys);
  // Calls `page` with each ScanResponse, in key order.
  absl::Status Scan(const std::string& table, uint64_t start_key, uint64_t limit,
                    const std::function<void(const v1::ScanResponse&)>& page);
  // Calls `changes` with each WatchResponse until it returns false, the
  // stream ends, or `timeout` passes (then OK).
  absl::Status Watch(const v1::WatchRequest& request, absl::Duration timeout,
                     const std::function<bool(const v1::WatchResponse&)>& changes);
  // `table`: the producer's session's (required in a cluster).
  absl::StatusOr<uint64_t> Sync(const std::string& producer_id, const std::string& table = "");
  absl::StatusOr<uint64_t> Backup(const std::string& path);
  // Returns the number of entries restored.
  absl::StatusOr<uint64_t> Restore(const std::string& table, absl::Span<const v1::Entry> entries);
  // The server's version, git revision and uptime. UNIMPLEMENTED from a
  // server older than the call.
  absl::StatusOr<v1::ServerInfo> GetServerInfo();
  // Where the tables are served (empty: every table) and the cluster's
  // live nodes. UNIMPLEMENTED from a server older than the call.
  absl::StatusOr<v1::LocateResponse> Locate(const std::vector<std::string>& tables = {});
  // Moves `table`'s primary to node `node` of its cluster (see MoveTable
  // in ccbeta.proto; the call's deadline is Options::timeout): its new
  // location.
  absl::StatusOr<v1::TableLocation> MoveTable(const std::string& table, const std::string& node);
  // Drains node `node` of the cluster, or ends its draining (`undo`; see
  // DrainNode in ccbeta.proto): returns once the mark is in etcd, whether
  // the node was marked drained before.
  absl::StatusOr<bool> DrainNode(const std::string& node, bool undo = false);
  // The nodes this client asks where a table went when its node stops
  // answering (see Options::seeds), in the order it asks them.
  std::vector<std::string> KnownNodes() const ABSL_LOCKS_EXCLUDED(stubs_mu_);

 private:
  // Where a unary call goes when its node does not answer (Options::seeds).
  enum class Elsewhere { kNowhere, kWhereTheTableIs, kAnyNode };
  // One unary call with the configured deadline; when its node does not
  // answer, once again `elsewhere` (`table`'s primary, or another node).
  template <class Request, class Response>
  absl::StatusOr<Response> Unary(grpc::Status (v1::Estimators::StubInterface::*method)(
                                     grpc::ClientContext*, const Request&, Response*),
                                 const Request& request, Elsewhere elsewhere = Elsewhere::kNowhere,
                                 const std::string& table = "") const;

  // They follow moved sessions through StubFor.
  friend class UpdateStream;
  friend class LockstepStream;

  // Runs `call` on the server's stub and, while it is refused because
  // another node serves the table (and follow_moved), again on that node.
  absl::Status Follow(const std::function<absl::Status(v1::Estimators::StubInterface* stub)>& call,
                      v1::Estimators::StubInterface* from = nullptr) const;
  // The first node this client knows, other than the target, that answers
  // (Locate); null for none. Each node is given at most 2 s, all of them
  // together at most Options::timeout.
  v1::Estimators::StubInterface* AnyOther() const ABSL_LOCKS_EXCLUDED(stubs_mu_);
  // Whether `status` says the node did not answer (not a refusal), with
  // another node to ask.
  bool Unanswered(const absl::Status& status) const ABSL_LOCKS_EXCLUDED(stubs_mu_);
  // The stub for a node `address` names (a moved call's), opened once.
  v1::Estimators::StubInterface* StubFor(const std::string& address) const
      ABSL_LOCKS_EXCLUDED(stubs_mu_);
  // Where `table` is served now, asked of the nodes this client knows (see
  // Options::seeds): its primary's stub, or null when none answered with
  // a live primary by `deadline` (and within Options::timeout; each node
  // at most 2 s).
  v1::Estimators::StubInterface* Relocate(const std::string& table,
                                          absl::Time deadline = absl::InfiniteFuture()) const
      ABSL_LOCKS_EXCLUDED(stubs_mu_);
  // `once` on the target, following refusals to the table's primary
  // (Follow); when the node does not answer, once again where `table` is
  // (kWhereTheTableIs: Relocate) or on the first other node that answers
  // (kAnyNode); and, kWhereTheTableIs, while no node serves the table,
  // again (WhileBetweenPrimaries). Each retry only while `again` (none:
  // always) says `once` may be made again (a scan that delivered pages
  // may not). The last status.
  absl::Status Reach(const std::function<absl::Status(v1::Estimators::StubInterface* stub)>& once,
                     Elsewhere elsewhere, const std::string& table,
                     const std::function<bool()>& again = nullptr) const
      ABSL_LOCKS_EXCLUDED(stubs_mu_);
  // While `status` says no node serves `table` at the moment (UNAVAILABLE
  // with the moved trailer and no address: a failover or a move under
  // way), runs `call` again where Relocate says, backing off from 50 ms to
  // 500 ms, for at most Options::timeout; its last status.
  absl::Status WhileBetweenPrimaries(
      absl::Status status, const std::string& table,
      const std::function<absl::Status(v1::Estimators::StubInterface* stub)>& call) const
      ABSL_LOCKS_EXCLUDED(stubs_mu_);
  // Whether a stream that ended with `status` should look for its table
  // elsewhere (the node stopped answering; not a refusal naming where).
  bool ShouldRelocate(const absl::Status& status, const std::string& table) const;

  std::shared_ptr<v1::Estimators::StubInterface> stub_;
  std::shared_ptr<grpc::Channel> channel_;  // set by Connect
  Options options_;
  // Connect(target, options)'s: opens a channel to another node.
  std::function<std::shared_ptr<grpc::Channel>(const std::string& target)> open_;
  mutable absl::Mutex stubs_mu_;
  mutable std::map<std::string, std::unique_ptr<v1::Estimators::StubInterface>> stubs_
      ABSL_GUARDED_BY(stubs_mu_);
  // The nodes Relocate asks: the target, the seeds, and the live nodes
  // named by answers since, each once: at most kMaxKnownNodes (the target
  // and the seeds always), none of an address longer than kMaxKnownAddress.
  static constexpr size_t kMaxKnownNodes = 64;
  static constexpr size_t kMaxKnownAddress = 1024;
  mutable std::vector<std::string> known_ ABSL_GUARDED_BY(stubs_mu_);
};

// Asks `target` for its tables until it answers, each try on a fresh
// channel (a channel that failed to connect waits out its reconnect
// backoff) with a 200 ms deadline, 10 ms apart: for a program that has just
// started a server, or waits for one at boot. OK once it answers;
// DeadlineExceeded after `timeout`; Aborted as soon as `give_up` (when
// given) returns true, say because the server's process has exited.
// `options` for TLS and a token (its timeout is not used).
absl::Status WaitUntilServing(const std::string& target, absl::Duration timeout,
                              Client::Options options = Client::Options(),
                              const std::function<bool()>& give_up = nullptr);

class UpdateStream {
 public:
  struct Options {
    std::string producer_id;        // required; stable per learner
    // The one table the stream writes (OpenSession.table): required in a
    // cluster, where the producer's seqs are kept per table; empty alone
    // writes any table.
    std::string table;
    bool ack_when_durable = false;  // see OpenSession.ack_when_durable
    size_t max_batch_updates = 4096;                      // flush a batch at this size
    absl::Duration max_batch_delay = absl::Milliseconds(2);  // or this old
    // What the stream keeps until the server reports it durable (it resends
    // it after a server restart), bounded in batches and in bytes (16 a
    // pair, plus the table's name; the batch being gathered counts). At a
    // bound Add and AddBatch wait for room, or with `block_when_full` false
    // fail at once with ResourceExhausted. A batch is taken while less than
    // the bound is kept: the bytes can pass it by that one batch.
    size_t max_retained_batches = 256;
    size_t max_retained_bytes = size_t{64} << 20;
    bool block_when_full = true;
    absl::Duration initial_backoff = absl::Milliseconds(20);
    absl::Duration max_backoff = absl::Seconds(2);
  };

  // What one batch did. Delivered once per batch, in batch order.
  struct Result {
    uint64_t batch_id = 0;  // 1, 2, ... in the order batches were formed
    uint64_t seq = 0;       // the seq it was applied under (0 if rejected)
    std::string table;
    std::vector<uint64_t> keys;
    absl::Status status;    // the server's per-batch error, if any
    // Applied, but its per-key results were lost with a connection (the
    // server had applied it before the stream broke).
    bool result_lost = false;
    std::vector<double> estimates, betas, ccs;
    std::vector<uint64_t> counts;
  };
  using ResultCallback = std::function<void(const Result&)>;

  // Starts the stream's threads; the first connection is made in the
  // background. `stub` must outlive the stream. `on_result` runs on the
  // stream's reader thread and must not block for long.
  static absl::StatusOr<std::unique_ptr<UpdateStream>> Open(v1::Estimators::StubInterface* stub,
                                                            const Options& options,
                                                            ResultCallback on_result);
  // The same over `client`'s server (it must outlive the stream). In a
  // cluster a session the server ends because another node serves the
  // table (its batch was not applied) is taken to that node, and resumes
  // there from its last applied seq, as after any reconnect (unless the
  // client's follow_moved is off; then it ends, FailedPrecondition).
  static absl::StatusOr<std::unique_ptr<UpdateStream>> Open(const Client* client,
                                                            const Options& options,
                                                            ResultCallback on_result);
  ~UpdateStream();  // Close()

  // Queues one update into the table's open batch. At the retention bounds
  // (Options) it waits for room, or fails with ResourceExhausted if
  // `block_when_full` is false. FailedPrecondition once the stream is
  // closed.
  //
  // The stream ends for good, instead of retrying, when retrying cannot
  // help or would be wrong: a session the server refuses (PermissionDenied,
  // Unauthenticated, InvalidArgument, Unimplemented at open) or ends
  // (Aborted: another stream opened the same producer_id; InvalidArgument,
  // FailedPrecondition, PermissionDenied, Unauthenticated), and a reopened
  // session in which the server has applied seqs beyond any this stream
  // numbered (Aborted: another session used the producer_id while this one
  // was disconnected; taking those seqs for its own would report as applied
  // batches that never were). Add, AddBatch and Drain then return that
  // error, and every batch without a result gets it as its result (one
  // sent but unanswered may or may not have been applied). A batch larger
  // than the server's message limit ends the session too
  // (ResourceExhausted); it alone is refused, with that status as its
  // result, and the stream goes on.
  absl::Status Add(const std::string& table, uint64_t key, double value);
  // Queues a whole batch as it is (flushing the table's open batch first).
  absl::Status AddBatch(const std::string& table, absl::Span<const uint64_t> keys,
                        absl::Span<const double> values);
  // Sends every open batch now.
  void Flush();
  // Flushes, then waits until every batch has its result, delivered to the
  // callback (and, with `durable`, is durable). DeadlineExceeded after
  // `timeout`.
  absl::Status Drain(absl::Duration timeout, bool durable);
  // Stops the threads; batches not yet durable are dropped (a new stream with
  // the same producer_id resumes from the server's state).
  void Close();

  uint64_t durable_seq() const;
  uint64_t reconnects() const;
  // What the stream keeps until durable now (see Options).
  size_t retained_batches() const;
  size_t retained_bytes() const;
  // The server's final refusal of the session, or OK.
  absl::Status failure() const;

 private:
  struct Frame {
    uint64_t batch_id;
    uint64_t seq = 0;  // 0 until sent
    std::string table;
    std::vector<uint64_t> keys;
    std::vector<double> values;
    bool delivered = false;  // the caller has its result
    bool awaiting = false;   // sent on the current connection, no reply yet
    bool abandoned = false;  // its reply will be a gap error to ignore
  };

  UpdateStream(v1::Estimators::StubInterface* stub, const Client* client, const Options& options,
               ResultCallback cb);
  static absl::StatusOr<std::unique_ptr<UpdateStream>> Open(v1::Estimators::StubInterface* stub,
                                                            const Client* client,
                                                            const Options& options,
                                                            ResultCallback on_result);
  void Run();  // connection thread: connect, resend, send, reconnect
  // One connection's life; returns when it breaks or the stream closes.
  void Serve() ABSL_LOCKS_EXCLUDED(mu_);
  // Serve's parts. The session's open and its reply; on `opened`, what
  // the server applied is reconciled with what is held, and results lost
  // with the last connection are delivered.
  using Stream = grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>;
  enum class SessionStart { kCallEnded, kNotOpened, kOpen };
  SessionStart OpenSession(Stream* stream, const grpc::ClientContext& context)
      ABSL_LOCKS_EXCLUDED(mu_);
  std::vector<Result> ReconcileLocked(uint64_t last_applied) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // The reader thread: each reply matched to its frame, results delivered.
  void ReadReplies(Stream* stream) ABSL_LOCKS_EXCLUDED(mu_);
  // False for a reply nobody asked for (the connection is then dropped).
  bool TakeReplyLocked(const v1::UpdateResponse& response, std::vector<Result>* results)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void RenumberAfterRejectLocked(std::deque<Frame>::iterator rejected)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // How a session that was open ended (`ended`, the call's status): a
  // final end fails the stream, a size error refuses the batch it was
  // about. The results to deliver.
  std::vector<Result> SessionEndedLocked(const absl::Status& ended)
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Closes the stream for good with `failure`; the results it gives every
  // batch that had none.
  std::vector<Result> FailLocked(absl::Status failure) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  static void FillBatch(const Frame& frame, v1::UpdateBatch* batch);
  // The writer: resends, then new batches, until the connection breaks.
  void WriteBatches(Stream* stream) ABSL_LOCKS_EXCLUDED(mu_);
  bool NextRequestLocked(v1::UpdateRequest* request) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  static Result ResultOf(const Frame& frame);  // its batch_id, seq, table, keys
  // Runs the callback on `results` outside the lock (callbacks_running_
  // was raised for them).
  void Deliver(const std::vector<Result>& results) ABSL_LOCKS_EXCLUDED(mu_);
  void CloseBatchLocked(const std::string& name) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void TrimDurableLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  size_t RetainedLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  // Waits (or, not blocking, checks) until what is kept is under the
  // bounds; OK, the closed stream's error, or ResourceExhausted.
  absl::Status AwaitRoomLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  static size_t BytesOf(const Frame& frame) {
    return frame.keys.size() * (sizeof(uint64_t) + sizeof(double)) + frame.table.size();
  }
  absl::Status ClosedErrorLocked() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);

  // The server's, or a node a moved session was taken to; the connection
  // thread's alone.
  v1::Estimators::StubInterface* stub_;
  const Client* const client_;  // Open(client)'s, else null
  const Options options_;
  const ResultCallback on_result_;

  mutable absl::Mutex mu_;
  bool closed_ ABSL_GUARDED_BY(mu_) = false;
  absl::Status failure_ ABSL_GUARDED_BY(mu_);  // why the server refused, for good
  uint64_t next_batch_id_ ABSL_GUARDED_BY(mu_) = 1;
  // BytesOf every batch kept: open, unsent, and sent but not abandoned.
  size_t retained_bytes_ ABSL_GUARDED_BY(mu_) = 0;
  // Open batches per table, and when each was started.
  std::map<std::string, Frame> open_ ABSL_GUARDED_BY(mu_);
  std::map<std::string, absl::Time> opened_at_ ABSL_GUARDED_BY(mu_);
  std::deque<Frame> unsent_ ABSL_GUARDED_BY(mu_);
  // Sent and not yet durable, in seq order.
  std::deque<Frame> sent_ ABSL_GUARDED_BY(mu_);
  uint64_t next_seq_ ABSL_GUARDED_BY(mu_) = 0;  // known after the first open
  // The highest seq this stream has numbered; at the first open, the
  // server's last applied (what came before is the producer's past).
  uint64_t max_seq_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t durable_ ABSL_GUARDED_BY(mu_) = 0;
  uint64_t reconnects_ ABSL_GUARDED_BY(mu_) = 0;
  absl::Status last_end_ ABSL_GUARDED_BY(mu_);  // how the last connection ended
  bool broken_ ABSL_GUARDED_BY(mu_) = false;  // the current connection's reader ended
  // Result callbacks under way outside the lock; Drain waits for them.
  int callbacks_running_ ABSL_GUARDED_BY(mu_) = 0;
  grpc::ClientContext* context_ ABSL_GUARDED_BY(mu_) = nullptr;  // current connection
  std::thread thread_;
};

// The `Update` stream for a learner that needs each batch's result before it
// acts again (C-Trace closing a trace, the robot bridge): one batch in flight,
// sent and answered on the caller's thread with no thread hand-offs, so a
// round trip costs what gRPC itself costs. Exactly once, nothing acknowledged
// lost, like `UpdateStream`: every batch carries the producer's next seq and
// is kept until the server reports it durable; after a broken connection the
// stream reopens the session and resends, in order, every kept batch the
// server no longer has (it crashed before committing them), so the server
// ends up where the caller was told it is. A batch the server had applied
// but whose reply was lost is not sent again: its entries' states are read
// back instead (`result_lost`). Not thread-safe: one caller at a time.
//
//   LockstepStream::Options options;
//   options.producer_id = "stumpy/q";
//   auto stream = LockstepStream::Open(client.get(), options);
//   absl::StatusOr<UpdateStream::Result> r = (*stream)->Apply("q", keys, values);
//   ...
//   (*stream)->Sync();  // everything applied is on disk
class LockstepStream {
 public:
  struct Options {
    std::string producer_id;  // required; stable per learner
    std::string table;        // as UpdateStream::Options::table
    // How long Apply and Sync keep trying to reach the server before
    // UNAVAILABLE.
    absl::Duration timeout = absl::Seconds(60);
    absl::Duration initial_backoff = absl::Milliseconds(20);
    absl::Duration max_backoff = absl::Seconds(2);
    // Applied batches kept until durable (to resend after a server
    // restart); at this many, or this many bytes (16 a pair, plus the
    // table's name), Apply first waits for the server to commit them.
    size_t max_retained_batches = 1024;
    size_t max_retained_bytes = size_t{64} << 20;
  };

  // `client` must outlive the stream. The first Apply connects.
  static absl::StatusOr<std::unique_ptr<LockstepStream>> Open(Client* client,
                                                              const Options& options);
  ~LockstepStream();

  // Sends one batch and returns what it did. A batch the server rejects
  // (unknown table, key out of range, a non-finite value) returns the
  // server's status and consumes no seq; the stream stays usable. A batch
  // applied before a broken connection returns `result_lost` with each
  // key's current estimate, beta, cc and count read back (per key, not per
  // pair: a key listed twice gets its final state twice). ABORTED if another
  // stream took over the producer_id, or used it while this one was
  // disconnected (the server had applied seqs beyond any this stream sent);
  // that ends the stream: every later Apply and Sync returns the same
  // error, so that two streams never take the producer from each other in
  // turn. UNAVAILABLE when the server stays
  // unreachable for `timeout`: the batch is then kept, and applied exactly
  // once, ahead of any later batch, when the server is back (the next Apply
  // or Sync); its per-key result is not delivered.
  absl::StatusOr<UpdateStream::Result> Apply(const std::string& table,
                                             absl::Span<const uint64_t> keys,
                                             absl::Span<const double> values);

  // Returns once every batch applied so far is durable.
  absl::Status Sync();

  uint64_t durable_seq() const { return durable_; }  // as last reported
  uint64_t last_seq() const { return next_seq_ == 0 ? 0 : next_seq_ - 1; }
  uint64_t reconnects() const { return reconnects_; }
  // What is kept until durable (see Options).
  size_t retained_batches() const { return kept_.size(); }
  size_t retained_bytes() const { return kept_bytes_; }
  // Batches sent again after a reconnect because the server had lost them.
  uint64_t resent() const { return resent_; }

 private:
  struct Kept {
    uint64_t seq;  // 0: never numbered (no session was ever open)
    v1::UpdateRequest request;
  };

  LockstepStream(Client* client, const Options& options)
      : client_(client), stub_(client->stub()), options_(options) {}
  // Opens a session and resends the kept batches the server lacks. Returns
  // the server's last applied seq before the resends; FailedPrecondition if
  // a kept batch was rejected (and dropped).
  absl::StatusOr<uint64_t> Connect();
  // Writes `request` and reads up to its result (skipping bare durability
  // replies); false if the connection broke.
  bool RoundTrip(const v1::UpdateRequest& request, v1::UpdateResponse* response);
  // Ends the current connection (cancelling it first if it may still be
  // live); returns how it ended.
  absl::Status Disconnect(bool cancel);
  void Trim();
  void Keep(uint64_t seq, v1::UpdateRequest request);
  static size_t BytesOf(const v1::UpdateRequest& request);
  // Apply's batch was applied under `seq` before the connection broke and
  // its reply with it: the entries' values now, read back, as its result.
  absl::StatusOr<UpdateStream::Result> RecoverLostResult(uint64_t seq, v1::UpdateRequest request,
                                                         UpdateStream::Result result);
  // Apply's batch, sent under `seq`, has its reply `br`: the result, or the
  // server's error for it.
  absl::StatusOr<UpdateStream::Result> AcceptResult(const v1::BatchResult& br, uint64_t seq,
                                                    v1::UpdateRequest request,
                                                    UpdateStream::Result result);
  // Sleeps `backoff`'s next delay before the next attempt; UNAVAILABLE (with
  // `why`) if that would pass `give_up`.
  absl::Status Wait(absl::Time give_up, Backoff& backoff, const absl::Status& why);

  Client* const client_;
  // The client's server, or the node a moved session was taken to (in a
  // cluster, where the table is served; see Client::Options::follow_moved).
  v1::Estimators::StubInterface* stub_;
  const Options options_;
  std::unique_ptr<grpc::ClientContext> context_;
  std::unique_ptr<grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>>
      stream_;
  std::deque<Kept> kept_;  // applied, not yet durable, in seq order
  size_t kept_bytes_ = 0;  // BytesOf every kept request
  uint64_t next_seq_ = 0;  // 0 until the first session is open
  // The highest seq this stream has sent; at the first open, the server's
  // last applied.
  uint64_t max_seq_ = 0;
  absl::Status failure_;  // ABORTED: the stream has ended for good
  uint64_t durable_ = 0;
  uint64_t reconnects_ = 0;
  uint64_t resent_ = 0;
  uint64_t batch_id_ = 0;
};

}  // namespace ccbeta

#endif  // CCBETA_CLIENT_CLIENT_H_
