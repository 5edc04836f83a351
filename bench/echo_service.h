// The ceiling ccbeta-bench measures ccbetad against: a bare gRPC service of
// the same Update stream that answers every batch without applying it.

#ifndef CCBETA_BENCH_ECHO_SERVICE_H_
#define CCBETA_BENCH_ECHO_SERVICE_H_

#include <grpcpp/grpcpp.h>

#include <memory>
#include <string>

#include "ccbeta/v1/ccbeta.grpc.pb.h"

namespace ccbeta::bench {

class EchoService final : public v1::Estimators::CallbackService {
  grpc::ServerBidiReactor<v1::UpdateRequest, v1::UpdateResponse>* Update(
      grpc::CallbackServerContext*) override;
};

// Starts the echo service on `listen` (port 0: any free one); sets `*where`
// to its address. Null, with a message on stderr, if it cannot.
std::unique_ptr<grpc::Server> StartEcho(EchoService* echo, const std::string& listen,
                                        std::string* where);

// --serve_echo: the echo alone, until SIGTERM or SIGINT. The exit code.
int ServeEcho(const std::string& listen);

}  // namespace ccbeta::bench

#endif  // CCBETA_BENCH_ECHO_SERVICE_H_
