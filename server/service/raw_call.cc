#include "server/service/raw_call.h"

#include <grpcpp/impl/codegen/proto_utils.h>

#include <mutex>
#include <string>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "google/protobuf/stubs/logging.h"

namespace ccbeta::service {
namespace {

// While a message is parsed on this thread: where protobuf's log lines go.
thread_local std::string* parse_log = nullptr;
google::protobuf::LogHandler* previous_handler = nullptr;

void RouteLog(google::protobuf::LogLevel level, const char* filename, int line,
              const std::string& message) {
  if (parse_log != nullptr) {
    if (!parse_log->empty()) parse_log->append("; ");
    // "String field 'T.f' contains invalid UTF-8 data when parsing a
    // protocol buffer. Use the 'bytes' type ...": the field is what matters.
    absl::string_view m = message;
    constexpr absl::string_view kPrefix = "String field '";
    const size_t end = m.find("' contains invalid UTF-8");
    if (absl::StartsWith(m, kPrefix) && end != absl::string_view::npos) {
      absl::StrAppend(parse_log, "string field ", m.substr(kPrefix.size(), end - kPrefix.size()),
                      " is not valid UTF-8");
    } else {
      parse_log->append(message);
    }
    return;
  }
  if (previous_handler != nullptr) previous_handler(level, filename, line, message);
}

}  // namespace

void CaptureParseLogs() {
  static std::once_flag once;
  std::call_once(once, [] { previous_handler = google::protobuf::SetLogHandler(&RouteLog); });
}

absl::Status ParseMessage(const grpc::ByteBuffer& bytes, google::protobuf::Message* message) {
  const std::string& type = message->GetDescriptor()->full_name();
  if (!bytes.Valid()) {
    return absl::InvalidArgumentError(absl::StrCat("the call carried no ", type));
  }
  grpc::ByteBuffer copy(bytes);  // the slices are shared, not copied
  std::string why;
  parse_log = &why;
  grpc::Status parsed = grpc::SerializationTraits<google::protobuf::Message>::Deserialize(
      &copy, message);
  parse_log = nullptr;
  if (parsed.ok()) return absl::OkStatus();
  message->Clear();
  return absl::InvalidArgumentError(
      absl::StrCat("the request is not a valid ", type, ": ",
                   why.empty() ? "its bytes do not parse as that message" : why));
}

grpc::Status SerializeMessage(const google::protobuf::Message& message, grpc::ByteBuffer* bytes) {
  bytes->Clear();  // a stream's buffer from its previous write
  bool own_buffer;
  return grpc::SerializationTraits<google::protobuf::Message>::Serialize(message, bytes,
                                                                         &own_buffer);
}

}  // namespace ccbeta::service
