#include "bench/echo_service.h"

#include <pthread.h>
#include <signal.h>

#include <cstdio>
#include <deque>

#include "absl/base/thread_annotations.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"

namespace ccbeta::bench {
namespace {

// Answers `open` with `opened` and every batch with a result whose four
// per-key arrays have the batch's length: the reply ccbetad sends, without
// applying anything. Keeps reading while a write is in flight, as ccbetad's
// reactor does, so the comparison is like for like.
class EchoReactor final : public grpc::ServerBidiReactor<v1::UpdateRequest, v1::UpdateResponse> {
 public:
  EchoReactor() { StartRead(&request_); }

 private:
  void OnReadDone(bool ok) override {
    absl::MutexLock lock(&mu_);
    if (!ok) {
      reading_done_ = true;
      PumpLocked();
      return;
    }
    auto reply = std::make_unique<v1::UpdateResponse>();
    if (request_.has_open()) {
      reply->mutable_opened()->set_last_applied_seq(0);
    } else {
      const v1::UpdateBatch& b = request_.batch();
      v1::BatchResult* r = reply->mutable_result();
      r->set_seq(b.seq());
      const int n = b.keys_size();
      r->mutable_estimates()->Add(b.values().begin(), b.values().end());
      r->mutable_betas()->Resize(n, 0.0);
      r->mutable_ccs()->Resize(n, 0.0);
      r->mutable_counts()->Resize(n, 0);
      reply->set_durable_seq(b.seq());
    }
    queue_.push_back(std::move(reply));
    PumpLocked();
    StartRead(&request_);
  }
  void OnWriteDone(bool ok) override {
    absl::MutexLock lock(&mu_);
    in_flight_.reset();
    if (!ok) broken_ = true;
    PumpLocked();
  }
  void OnDone() override { delete this; }
  void PumpLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (in_flight_ != nullptr || finished_) return;
    if (!broken_ && !queue_.empty()) {
      in_flight_ = std::move(queue_.front());
      queue_.pop_front();
      StartWrite(in_flight_.get());
      return;
    }
    if (broken_ || reading_done_) {
      finished_ = true;
      Finish(grpc::Status::OK);
    }
  }

  v1::UpdateRequest request_;
  absl::Mutex mu_;
  std::deque<std::unique_ptr<v1::UpdateResponse>> queue_ ABSL_GUARDED_BY(mu_);
  std::unique_ptr<v1::UpdateResponse> in_flight_ ABSL_GUARDED_BY(mu_);
  bool reading_done_ ABSL_GUARDED_BY(mu_) = false;
  bool broken_ ABSL_GUARDED_BY(mu_) = false;
  bool finished_ ABSL_GUARDED_BY(mu_) = false;
};

}  // namespace

grpc::ServerBidiReactor<v1::UpdateRequest, v1::UpdateResponse>* EchoService::Update(
    grpc::CallbackServerContext*) {
  return new EchoReactor();
}

std::unique_ptr<grpc::Server> StartEcho(EchoService* echo, const std::string& listen,
                                        std::string* where) {
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(listen, grpc::InsecureServerCredentials(), &port);
  builder.RegisterService(echo);
  builder.SetMaxReceiveMessageSize(16 << 20);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (server == nullptr || port == 0) {
    std::fprintf(stderr, "ccbeta-bench: cannot serve the echo on %s\n", listen.c_str());
    return nullptr;
  }
  *where = absl::StrCat(listen.substr(0, listen.rfind(':')), ":", port);
  return server;
}

int ServeEcho(const std::string& listen) {
  sigset_t stop;
  sigemptyset(&stop);
  sigaddset(&stop, SIGTERM);
  sigaddset(&stop, SIGINT);
  pthread_sigmask(SIG_BLOCK, &stop, nullptr);  // before gRPC starts its threads
  EchoService echo;
  std::string where;
  std::unique_ptr<grpc::Server> server = StartEcho(&echo, listen, &where);
  if (server == nullptr) return 1;
  std::fprintf(stderr, "ccbeta-bench: echo serving on %s\n", where.c_str());
  int signal = 0;
  sigwait(&stop, &signal);
  server->Shutdown();
  return 0;
}

}  // namespace ccbeta::bench
