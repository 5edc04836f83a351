// A misbehaving learner for the client-fault tests, in a process of its own
// so that a test can SIGKILL it in the middle of sending a batch:
//
//   fault_client --target=unix:SOCK --producer=P --table=T --keys=65536
//
// Opens an Update stream, resumes after the server's last applied seq, and
// sends batches of `keys` updates (keys 0..keys-1, value 1) back to back,
// reading replies on a second thread, until killed or `--batches` are sent.

#include <atomic>
#include <cstdio>
#include <thread>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "client/client.h"

ABSL_FLAG(std::string, target, "", "ccbetad");
ABSL_FLAG(std::string, producer, "fault-client", "producer_id");
ABSL_FLAG(std::string, table, "t", "table");
ABSL_FLAG(int, keys, 65536, "updates per batch");
ABSL_FLAG(int, batches, 0, "stop after this many (0: until killed)");

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  auto client = ccbeta::Client::Connect(absl::GetFlag(FLAGS_target));
  grpc::ClientContext context;
  auto stream = client->stub()->Update(&context);
  ccbeta::v1::UpdateRequest request;
  request.mutable_open()->set_producer_id(absl::GetFlag(FLAGS_producer));
  ccbeta::v1::UpdateResponse opened;
  if (!stream->Write(request) || !stream->Read(&opened) || !opened.has_opened()) {
    std::fprintf(stderr, "fault_client: cannot open: %s\n",
                 stream->Finish().error_message().c_str());
    return 1;
  }
  std::thread reader([&] {
    ccbeta::v1::UpdateResponse reply;
    while (stream->Read(&reply)) {
    }
  });
  ccbeta::v1::UpdateBatch* batch = request.mutable_batch();
  batch->set_table(absl::GetFlag(FLAGS_table));
  for (int k = 0; k < absl::GetFlag(FLAGS_keys); ++k) {
    batch->add_keys(static_cast<uint64_t>(k));
    batch->add_values(1.0);
  }
  uint64_t seq = opened.opened().last_applied_seq();
  std::fprintf(stderr, "fault_client: resuming after seq %llu\n",
               static_cast<unsigned long long>(seq));
  for (int n = 0; absl::GetFlag(FLAGS_batches) == 0 || n < absl::GetFlag(FLAGS_batches); ++n) {
    batch->set_seq(++seq);
    if (!stream->Write(request)) break;
  }
  stream->WritesDone();
  reader.join();
  const grpc::Status status = stream->Finish();
  return status.ok() ? 0 : 1;
}
