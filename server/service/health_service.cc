#include "server/service/health_service.h"

#include <algorithm>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "server/service/raw_call.h"

namespace ccbeta::service {

using grpc::health::v1::HealthCheckRequest;
using grpc::health::v1::HealthCheckResponse;

// One Watch: sends the latest status whenever it differs from the last one
// sent, one write at a time; ends after the last status at shutdown.
class HealthWatchReactor final : public grpc::ServerWriteReactor<grpc::ByteBuffer> {
 public:
  HealthWatchReactor(HealthService* service, std::string name)
      : service_(service), name_(std::move(name)) {}

  const std::string& name() const { return name_; }

  // From the service, under its lock: `status` is the latest; with `last`
  // the stream ends once it is sent.
  void Notify(HealthCheckResponse::ServingStatus status, bool last) ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    latest_ = status;
    last_ = last_ || last;
    PumpLocked();
  }

 private:
  void OnWriteDone(bool ok) override {
    absl::MutexLock lock(&mu_);
    writing_ = false;
    if (!ok) {
      FinishLocked(grpc::Status::CANCELLED);
      return;
    }
    PumpLocked();
  }
  void OnCancel() override {
    absl::MutexLock lock(&mu_);
    cancelled_ = true;
    if (!writing_) FinishLocked(grpc::Status::CANCELLED);
  }
  void OnDone() override {
    service_->Remove(this);
    service_->slots_.release();
    delete this;
  }

  void PumpLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (done_ || writing_) return;
    if (cancelled_) {
      FinishLocked(grpc::Status::CANCELLED);
      return;
    }
    if (!sent_any_ || latest_ != sent_) {
      sent_any_ = true;
      sent_ = latest_;
      HealthCheckResponse response;
      response.set_status(latest_);
      if (grpc::Status serialized = SerializeMessage(response, &out_); !serialized.ok()) {
        FinishLocked(serialized);
        return;
      }
      writing_ = true;
      StartWrite(&out_);
      return;
    }
    if (last_) FinishLocked(grpc::Status::OK);
  }
  void FinishLocked(grpc::Status status) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (done_) return;
    done_ = true;
    Finish(std::move(status));
  }

  HealthService* const service_;
  const std::string name_;
  absl::Mutex mu_;
  HealthCheckResponse::ServingStatus latest_ ABSL_GUARDED_BY(mu_) = HealthCheckResponse::UNKNOWN;
  HealthCheckResponse::ServingStatus sent_ ABSL_GUARDED_BY(mu_) = HealthCheckResponse::UNKNOWN;
  bool sent_any_ ABSL_GUARDED_BY(mu_) = false;
  bool last_ ABSL_GUARDED_BY(mu_) = false;
  bool writing_ ABSL_GUARDED_BY(mu_) = false;
  bool cancelled_ ABSL_GUARDED_BY(mu_) = false;
  bool done_ ABSL_GUARDED_BY(mu_) = false;
  grpc::ByteBuffer out_ ABSL_GUARDED_BY(mu_);
};

HealthService::HealthService(StreamSlots slots, size_t max_watches)
    : slots_(std::move(slots)), max_watches_(max_watches) {}

HealthService::~HealthService() = default;

HealthCheckResponse::ServingStatus HealthService::StatusOf(const std::string& service) const {
  if (!service.empty() && service != "ccbeta.v1.Estimators") {
    return HealthCheckResponse::SERVICE_UNKNOWN;
  }
  return serving_ && !shut_down_ ? HealthCheckResponse::SERVING : HealthCheckResponse::NOT_SERVING;
}

void HealthService::SetServing(bool serving) {
  absl::MutexLock lock(&mu_);
  if (shut_down_) return;
  serving_ = serving;
  for (HealthWatchReactor* w : watchers_) w->Notify(StatusOf(w->name()), /*last=*/false);
}

void HealthService::Shutdown() {
  absl::MutexLock lock(&mu_);
  shut_down_ = true;
  for (HealthWatchReactor* w : watchers_) w->Notify(StatusOf(w->name()), /*last=*/true);
}

size_t HealthService::watches() const {
  absl::MutexLock lock(&mu_);
  return watchers_.size();
}

void HealthService::Remove(HealthWatchReactor* w) {
  absl::MutexLock lock(&mu_);
  watchers_.erase(std::remove(watchers_.begin(), watchers_.end(), w), watchers_.end());
}

grpc::ServerUnaryReactor* HealthService::Check(grpc::CallbackServerContext*,
                                               const grpc::ByteBuffer* request,
                                               grpc::ByteBuffer* response) {
  return ServeUnary<HealthCheckRequest, HealthCheckResponse>(request, response, [&](auto* call) {
    absl::MutexLock lock(&mu_);
    const HealthCheckResponse::ServingStatus status = StatusOf(call->request.service());
    if (status == HealthCheckResponse::SERVICE_UNKNOWN) {
      call->Reply(grpc::Status(grpc::StatusCode::NOT_FOUND, "unknown service"));
      return;
    }
    call->response.set_status(status);
    call->Reply(grpc::Status::OK);
  });
}

grpc::ServerWriteReactor<grpc::ByteBuffer>* HealthService::Watch(grpc::CallbackServerContext*,
                                                                 const grpc::ByteBuffer* request) {
  HealthCheckRequest watch;
  if (absl::Status parsed = ParseMessage(*request, &watch); !parsed.ok()) {
    return new RefusedWriter(parsed);
  }
  absl::MutexLock lock(&mu_);
  if (shut_down_) return new RefusedWriter(absl::UnavailableError("the server is shutting down"));
  if (watchers_.size() >= max_watches_) {
    return new RefusedWriter(absl::ResourceExhaustedError(
        absl::StrCat("the server already has ", max_watches_,
                     " health Watch streams open: poll Check instead, or try again later")));
  }
  if (!slots_.acquire()) {
    return new RefusedWriter(absl::ResourceExhaustedError(
        "the server's stream slots for readers are taken: try again later"));
  }
  auto* w = new HealthWatchReactor(this, watch.service());
  watchers_.push_back(w);
  w->Notify(StatusOf(w->name()), /*last=*/false);
  return w;
}

}  // namespace ccbeta::service
