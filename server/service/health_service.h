// `HealthService` serves the standard gRPC health protocol
// (proto/grpc/health/v1/health.proto) for "" and "ccbeta.v1.Estimators":
// SERVING while the server can persist, NOT_SERVING while it cannot (a full
// disk) and once it shuts down. It answers without a token, as load
// balancers, systemd's watchdog and `ccbeta health` expect.
//
// It replaces gRPC's default health service because that one accepts any
// number of Watch streams, uncounted and unauthenticated (issue 17 held
// 5,000). Here each Watch takes one of the server's reader stream slots
// (`StreamSlots`) and at most `max_watches` run at once; past either the
// Watch ends with RESOURCE_EXHAUSTED.
//
// Thread-safe.

#ifndef CCBETA_SERVER_SERVICE_HEALTH_SERVICE_H_
#define CCBETA_SERVER_SERVICE_HEALTH_SERVICE_H_

#include <cstddef>
#include <functional>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/synchronization/mutex.h"
#include "grpc/health/v1/health.grpc.pb.h"

namespace ccbeta::service {

class HealthWatchReactor;

// Both methods raw (raw_call.h): a request that does not parse is
// INVALID_ARGUMENT.
using RawHealthService = grpc::health::v1::Health::WithRawCallbackMethod_Check<
    grpc::health::v1::Health::WithRawCallbackMethod_Watch<grpc::health::v1::Health::Service>>;

class HealthService final : public RawHealthService {
 public:
  // A stream slot of the server's --max_streams: `acquire` returns false when
  // none is left; each true is paired with one `release`.
  struct StreamSlots {
    std::function<bool()> acquire;
    std::function<void()> release;
  };

  HealthService(StreamSlots slots, size_t max_watches);
  ~HealthService() override;

  // Every watcher hears a change at once.
  void SetServing(bool serving) ABSL_LOCKS_EXCLUDED(mu_);
  // NOT_SERVING for good; every Watch is sent it and then ends (OK).
  void Shutdown() ABSL_LOCKS_EXCLUDED(mu_);
  size_t watches() const ABSL_LOCKS_EXCLUDED(mu_);

  grpc::ServerUnaryReactor* Check(grpc::CallbackServerContext* context,
                                  const grpc::ByteBuffer* request,
                                  grpc::ByteBuffer* response) override;
  grpc::ServerWriteReactor<grpc::ByteBuffer>* Watch(grpc::CallbackServerContext* context,
                                                    const grpc::ByteBuffer* request) override;

 private:
  friend class HealthWatchReactor;

  // The status of `service`, or nullopt-like SERVICE_UNKNOWN.
  grpc::health::v1::HealthCheckResponse::ServingStatus StatusOf(const std::string& service) const
      ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_);
  void Remove(HealthWatchReactor* w) ABSL_LOCKS_EXCLUDED(mu_);

  const StreamSlots slots_;
  const size_t max_watches_;
  mutable absl::Mutex mu_;
  bool serving_ ABSL_GUARDED_BY(mu_) = true;
  bool shut_down_ ABSL_GUARDED_BY(mu_) = false;
  std::vector<HealthWatchReactor*> watchers_ ABSL_GUARDED_BY(mu_);
};

}  // namespace ccbeta::service

#endif  // CCBETA_SERVER_SERVICE_HEALTH_SERVICE_H_
