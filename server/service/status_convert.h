// The one place an `absl::Status` becomes a `grpc::Status`. The codes are
// numerically identical (both follow google.rpc.Code); the message is kept.

#ifndef CCBETA_SERVER_SERVICE_STATUS_CONVERT_H_
#define CCBETA_SERVER_SERVICE_STATUS_CONVERT_H_

#include <grpcpp/support/status.h>

#include "absl/status/status.h"

namespace ccbeta::service {

grpc::Status ToGrpcStatus(const absl::Status& status);

}  // namespace ccbeta::service

#endif  // CCBETA_SERVER_SERVICE_STATUS_CONVERT_H_
