// The last seq a server applied for a producer, read the way a reconnecting
// learner reads it: open a session, take `opened`, close. Changes no table,
// but a newer session ends the producer's live one (ABORTED): call it only
// when no client of that producer is streaming.

#ifndef CCBETA_TESTS_SUPPORT_LAST_APPLIED_H_
#define CCBETA_TESTS_SUPPORT_LAST_APPLIED_H_

#include <string>

#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "gtest/gtest.h"

namespace ccbeta::testing {

inline uint64_t LastApplied(v1::Estimators::StubInterface* stub, const std::string& producer) {
  grpc::ClientContext context;
  auto stream = stub->Update(&context);
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id(producer);
  v1::UpdateResponse opened, more;
  EXPECT_TRUE(stream->Write(open) && stream->Read(&opened));
  stream->WritesDone();
  while (stream->Read(&more)) {
  }
  EXPECT_TRUE(stream->Finish().ok());
  return opened.opened().last_applied_seq();
}

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_LAST_APPLIED_H_
