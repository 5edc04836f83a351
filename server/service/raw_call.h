// Calls whose messages the service parses and serializes itself.
//
// Every method of the services is registered raw (`WithRawCallbackMethod_*`):
// gRPC hands over the request's bytes and takes the reply's. With typed
// methods gRPC 1.51 answers a unary request that does not parse
// UNIMPLEMENTED with no message, and ends a stream whose message does not
// parse as if the client had closed it, with OK. Here such a request is
// INVALID_ARGUMENT naming the message (and the field, for a string that is
// not UTF-8) and changes nothing.
//
// And the reactors of streams refused before they start.

#ifndef CCBETA_SERVER_SERVICE_RAW_CALL_H_
#define CCBETA_SERVER_SERVICE_RAW_CALL_H_

#include <grpcpp/support/byte_buffer.h>
#include <grpcpp/support/server_callback.h>
#include <grpcpp/support/status.h>

#include <utility>

#include "absl/status/status.h"
#include "google/protobuf/message.h"
#include "server/service/status_convert.h"

namespace ccbeta::service {

// `bytes` parsed into `message`; INVALID_ARGUMENT naming the message type
// (and, when protobuf says why, the reason) if they do not parse.
absl::Status ParseMessage(const grpc::ByteBuffer& bytes, google::protobuf::Message* message);

// `message` serialized into `bytes` for a write (INTERNAL only past
// protobuf's 2 GiB limit, which the server's own limits keep far off).
grpc::Status SerializeMessage(const google::protobuf::Message& message, grpc::ByteBuffer* bytes);

// A unary call's reactor whose reply is finished with `Reply`, from any
// thread: the response is serialized first when the status is OK.
class UnaryReply : public grpc::ServerUnaryReactor {
 public:
  virtual void Reply(const grpc::Status& status) = 0;
};

// The request and response of one unary call, alive until gRPC is done with
// the call.
template <class Request, class Response>
class UnaryCall final : public UnaryReply {
 public:
  explicit UnaryCall(grpc::ByteBuffer* out) : out_(out) {}

  Request request;
  Response response;

  void Reply(const grpc::Status& status) override {
    if (status.ok()) {
      grpc::Status serialized = SerializeMessage(response, out_);
      if (!serialized.ok()) {
        Finish(serialized);
        return;
      }
    }
    Finish(status);
  }

 private:
  void OnDone() override { delete this; }

  grpc::ByteBuffer* const out_;  // gRPC's, alive until OnDone
};

// A raw unary method: parses `in` and runs `handler(call)`, which replies
// now or later; a request that does not parse is answered INVALID_ARGUMENT.
template <class Request, class Response, class Handler>
grpc::ServerUnaryReactor* ServeUnary(const grpc::ByteBuffer* in, grpc::ByteBuffer* out,
                                     Handler&& handler) {
  auto* call = new UnaryCall<Request, Response>(out);
  if (absl::Status parsed = ParseMessage(*in, &call->request); !parsed.ok()) {
    call->Reply(ToGrpcStatus(parsed));
    return call;
  }
  std::forward<Handler>(handler)(call);
  return call;
}

// A server-streaming call refused before it started: finished at once.
class RefusedWriter final : public grpc::ServerWriteReactor<grpc::ByteBuffer> {
 public:
  explicit RefusedWriter(const absl::Status& why) { Finish(ToGrpcStatus(why)); }
  explicit RefusedWriter(const grpc::Status& why) { Finish(why); }
  void OnDone() override { delete this; }
};

// The same for a bidirectional stream.
class RefusedBidi final : public grpc::ServerBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer> {
 public:
  explicit RefusedBidi(const absl::Status& why) { Finish(ToGrpcStatus(why)); }
  void OnDone() override { delete this; }
};

// Routes protobuf's log lines about a message being parsed on this thread
// (a string field that is not UTF-8) into the parse's error instead of
// stderr, so that a flood of bad requests is not a flood of log lines. Call
// once before serving; other log lines go where they went before.
void CaptureParseLogs();

}  // namespace ccbeta::service

#endif  // CCBETA_SERVER_SERVICE_RAW_CALL_H_
