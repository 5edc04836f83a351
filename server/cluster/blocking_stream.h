#ifndef CCBETA_SERVER_CLUSTER_BLOCKING_STREAM_H_
#define CCBETA_SERVER_CLUSTER_BLOCKING_STREAM_H_

// A client's bidirectional stream with blocking Write, Read and Finish, as
// grpc::ClientReaderWriter has, driven by gRPC's callback API.
//
// Why not grpc::ClientReaderWriter: a thread blocked in its Read waits in a
// completion queue, and with gRPC's epoll engine such a thread polls every
// socket of the process and runs what arrives on it, the server's streams
// too. In ccbetad the etcd watch's thread was blocked so nearly all the
// time, and serving through it cost cluster mode about a tenth of a node's
// update throughput (docs/PERFORMANCE.md, "Cluster"). Here the callback
// threads do all the polling, and a caller waits on a mutex.
//
// One Read and one Write may be outstanding at a time, from two threads
// (a reader and a writer); Finish once, after the last of them returned.
//
//   grpc::ClientContext context;
//   BlockingStream<Feed, Ack> stream(&context, [&](auto* ctx, auto* reactor) {
//     stub->async()->Replicate(ctx, reactor);
//   });
//   if (stream.Write(hello)) while (stream.Read(&ack)) ...;
//   grpc::Status status = stream.Finish();

#include <grpcpp/grpcpp.h>
#include <grpcpp/support/client_callback.h>

#include <functional>

#include "absl/synchronization/mutex.h"

namespace ccbeta::cluster {

template <typename W, typename R>
class BlockingStream final : public grpc::ClientBidiReactor<W, R> {
 public:
  // `start` binds the call to the reactor (a stub's async() method); the
  // call starts here. `context` outlives the stream.
  using Start = std::function<void(grpc::ClientContext*, grpc::ClientBidiReactor<W, R>*)>;
  BlockingStream(grpc::ClientContext* context, const Start& start) : context_(context) {
    start(context, this);
    this->AddHold();  // Read and Write start from outside the reactions
    this->StartCall();
  }
  // Cancels the call if Finish was not called, and waits for its end.
  ~BlockingStream() override {
    if (!finished_) {
      context_->TryCancel();
      Finish();
    }
  }
  BlockingStream(const BlockingStream&) = delete;
  BlockingStream& operator=(const BlockingStream&) = delete;

  // Whether `message` went out; false once the call is over.
  bool Write(const W& message) {
    Begin(&write_);
    this->StartWrite(&message);
    return End(&write_);
  }
  // Whether a message came into `message`; false at the call's end.
  bool Read(R* message) {
    Begin(&read_);
    this->StartRead(message);
    return End(&read_);
  }
  // The call's status, once it is over (TryCancel on the context ends it).
  grpc::Status Finish() {
    finished_ = true;
    this->RemoveHold();
    absl::MutexLock lock(&mu_);
    mu_.Await(absl::Condition(&done_));
    return status_;
  }

 private:
  enum class Op { kIdle, kPending, kOk, kFailed };

  void OnWriteDone(bool ok) override { Done(&write_, ok); }
  void OnReadDone(bool ok) override { Done(&read_, ok); }
  void OnDone(const grpc::Status& status) override {
    absl::MutexLock lock(&mu_);
    status_ = status;
    done_ = true;
  }

  void Begin(Op* op) {
    absl::MutexLock lock(&mu_);
    *op = Op::kPending;
  }
  void Done(Op* op, bool ok) {
    absl::MutexLock lock(&mu_);
    *op = ok ? Op::kOk : Op::kFailed;
  }
  bool End(Op* op) {
    absl::MutexLock lock(&mu_);
    mu_.Await(absl::Condition(
        +[](Op* o) { return *o != Op::kPending; }, op));
    const bool ok = *op == Op::kOk;
    *op = Op::kIdle;
    return ok;
  }

  grpc::ClientContext* const context_;
  bool finished_ = false;  // Finish's caller's
  absl::Mutex mu_;
  Op read_ ABSL_GUARDED_BY(mu_) = Op::kIdle;
  Op write_ ABSL_GUARDED_BY(mu_) = Op::kIdle;
  bool done_ ABSL_GUARDED_BY(mu_) = false;
  grpc::Status status_ ABSL_GUARDED_BY(mu_);
};

}  // namespace ccbeta::cluster

#endif  // CCBETA_SERVER_CLUSTER_BLOCKING_STREAM_H_
