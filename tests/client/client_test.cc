// The client library against the generated mock stub: what it sends and how
// it maps the server's statuses, with no network. (The update stream's
// behaviour against a real server is in tests/service.)

#include "client/client.h"

#include "ccbeta/v1/ccbeta_mock.grpc.pb.h"
#include "gmock/gmock.h"
#include "gtest/gtest.h"

namespace ccbeta {
namespace {

using ::testing::_;
using ::testing::DoAll;
using ::testing::Invoke;
using ::testing::Return;

TEST(ClientTest, PassesRequestsAndResponsesThrough) {
  auto stub = std::make_shared<v1::MockEstimatorsStub>();
  EXPECT_CALL(*stub, CreateTable(_, _, _))
      .WillOnce(Invoke([](grpc::ClientContext* context, const v1::CreateTableRequest& request,
                          v1::Table* response) {
        EXPECT_NE(context->deadline(), std::chrono::system_clock::time_point::max());
        *response = request.table();
        response->set_entries(8);
        return grpc::Status::OK;
      }));
  Client client(stub, Client::Options());
  v1::Table spec;
  spec.set_name("q");
  spec.add_shape(8);
  absl::StatusOr<v1::Table> table = client.CreateTable(spec);
  ASSERT_TRUE(table.ok());
  EXPECT_EQ(table->name(), "q");
  EXPECT_EQ(table->entries(), 8u);
}

TEST(ClientTest, MapsEveryServerCodeToTheSameAbslCode) {
  auto stub = std::make_shared<v1::MockEstimatorsStub>();
  Client client(stub, Client::Options());
  for (grpc::StatusCode code :
       {grpc::StatusCode::NOT_FOUND, grpc::StatusCode::ALREADY_EXISTS,
        grpc::StatusCode::INVALID_ARGUMENT, grpc::StatusCode::OUT_OF_RANGE,
        grpc::StatusCode::RESOURCE_EXHAUSTED, grpc::StatusCode::UNAVAILABLE}) {
    EXPECT_CALL(*stub, GetTable(_, _, _)).WillOnce(Return(grpc::Status(code, "why")));
    absl::StatusOr<v1::Table> t = client.GetTable("q");
    EXPECT_EQ(static_cast<int>(t.status().code()), static_cast<int>(code));
    EXPECT_EQ(t.status().message(), "why");
  }
  EXPECT_CALL(*stub, Lookup(_, _, _))
      .WillOnce(DoAll(Invoke([](grpc::ClientContext*, const v1::LookupRequest& request,
                                v1::LookupResponse* response) {
                        EXPECT_EQ(request.keys_size(), 2);
                        for (uint64_t k : request.keys()) response->add_entries()->set_key(k);
                      }),
                      Return(grpc::Status::OK)));
  absl::StatusOr<std::vector<v1::Entry>> e = client.Lookup("q", std::vector<uint64_t>{4, 9});
  ASSERT_TRUE(e.ok());
  EXPECT_EQ((*e)[1].key(), 9u);
}

TEST(UpdateStreamTest, RejectsOptionsThatCannotWork) {
  v1::MockEstimatorsStub stub;
  UpdateStream::Options options;
  EXPECT_EQ(UpdateStream::Open(&stub, options, [](const UpdateStream::Result&) {}).status().code(),
            absl::StatusCode::kInvalidArgument);  // no producer_id
  options.producer_id = "p";
  options.max_batch_updates = 0;
  EXPECT_EQ(UpdateStream::Open(&stub, options, [](const UpdateStream::Result&) {}).status().code(),
            absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ccbeta
