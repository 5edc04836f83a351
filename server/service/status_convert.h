// The one place an `absl::Status` becomes a `grpc::Status`. The codes are
// numerically identical (both follow google.rpc.Code); the message is kept.
// And the reactors of streams refused before they start.

#ifndef CCBETA_SERVER_SERVICE_STATUS_CONVERT_H_
#define CCBETA_SERVER_SERVICE_STATUS_CONVERT_H_

#include <grpcpp/support/server_callback.h>
#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace ccbeta::service {

grpc::Status ToGrpcStatus(const absl::Status& status);

// A server-streaming call refused before it started: finished at once.
template <class Response>
class RefusedWriter final : public grpc::ServerWriteReactor<Response> {
 public:
  explicit RefusedWriter(const absl::Status& why) { this->Finish(ToGrpcStatus(why)); }
  void OnDone() override { delete this; }
};

// The same for a bidirectional stream.
template <class Request, class Response>
class RefusedBidi final : public grpc::ServerBidiReactor<Request, Response> {
 public:
  explicit RefusedBidi(const absl::Status& why) { this->Finish(ToGrpcStatus(why)); }
  void OnDone() override { delete this; }
};

}  // namespace ccbeta::service

#endif  // CCBETA_SERVER_SERVICE_STATUS_CONVERT_H_
