// The client library against a real ccbetad process: what it sends, how it
// maps the server's statuses, its deadlines, and its connection attempts
// over a slow link (a loopback proxy that holds the server's first bytes
// back). The update stream's behaviour is in tests/service.

#include "client/client.h"

#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/security/server_credentials.h>
#include <grpcpp/server_builder.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "gtest/gtest.h"
#include "tests/support/daemon_process.h"
#include "tests/support/loopback_proxy.h"
#include "tests/support/table_spec.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

class ClientTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) / ("client_test_" + std::to_string(getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    socket_ = (dir_ / "sock").string();
    target_ = "unix:" + socket_;
    daemon_ = std::make_unique<testing::DaemonProcess>(
        CCBETAD_PATH,
        std::vector<std::string>{"--listen=" + target_, "--db=" + (dir_ / "db").string()});
    daemon_->set_output((dir_ / "ccbetad.log").string());
    ASSERT_TRUE(daemon_->Start());
    ASSERT_TRUE(daemon_->WaitServing(target_, absl::Seconds(60)));
  }
  void TearDown() override {
    if (daemon_ != nullptr) {
      EXPECT_EQ(daemon_->Stop(), 0);
    }
    fs::remove_all(dir_);
  }

  static v1::Table Spec(const std::string& name, uint32_t entries) {
    return testing::Spec(name, {entries});
  }

  fs::path dir_;
  std::string socket_, target_;
  std::unique_ptr<testing::DaemonProcess> daemon_;
};

TEST_F(ClientTest, PassesRequestsAndResponsesThrough) {
  auto client = Client::Connect(target_);
  v1::Table spec = Spec("q", 8);
  spec.set_description("eight");
  absl::StatusOr<v1::Table> created = client->CreateTable(spec);
  ASSERT_TRUE(created.ok()) << created.status();
  EXPECT_EQ(created->name(), "q");
  EXPECT_EQ(created->entries(), 8u);
  EXPECT_EQ(created->description(), "eight");

  absl::StatusOr<v1::Table> got = client->GetTable("q");
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(got->entries(), 8u);
  absl::StatusOr<std::vector<v1::Table>> listed = client->ListTables();
  ASSERT_TRUE(listed.ok()) << listed.status();
  ASSERT_EQ(listed->size(), 1u);
  EXPECT_EQ((*listed)[0].name(), "q");

  absl::StatusOr<std::vector<v1::Entry>> e = client->Lookup("q", std::vector<uint64_t>{4, 7, 4});
  ASSERT_TRUE(e.ok()) << e.status();
  ASSERT_EQ(e->size(), 3u);
  EXPECT_EQ((*e)[0].key(), 4u);
  EXPECT_EQ((*e)[1].key(), 7u);
  EXPECT_EQ((*e)[2].key(), 4u);

  ASSERT_TRUE(client->DeleteTable("q").ok());
  EXPECT_TRUE(client->ListTables()->empty());
  absl::StatusOr<std::string> health = client->Health();
  ASSERT_TRUE(health.ok()) << health.status();
  EXPECT_EQ(*health, "SERVING");
}

TEST_F(ClientTest, MapsTheServersCodesToTheSameAbslCodes) {
  auto client = Client::Connect(target_);
  ASSERT_TRUE(client->CreateTable(Spec("q", 8)).ok());
  const absl::Status missing = client->GetTable("missing").status();
  EXPECT_EQ(missing.code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(absl::StrContains(missing.message(), "missing")) << missing;
  // The same spec again is answered with the table; another is refused.
  EXPECT_TRUE(client->CreateTable(Spec("q", 8)).ok());
  EXPECT_EQ(client->CreateTable(Spec("q", 9)).status().code(), absl::StatusCode::kAlreadyExists);
  EXPECT_EQ(client->CreateTable(Spec("", 8)).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client->Lookup("q", std::vector<uint64_t>{8}).status().code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(client->DeleteTable("missing").code(), absl::StatusCode::kNotFound);
  // No server at all.
  auto nobody = Client::Connect("unix:" + (dir_ / "nobody").string());
  EXPECT_EQ(nobody->ListTables().status().code(), absl::StatusCode::kUnavailable);
}

TEST_F(ClientTest, EveryCallCarriesTheDeadlineOfItsOptions) {
  // Through a link that takes 300 ms to answer: a call given 50 ms ends
  // DEADLINE_EXCEEDED, one given the default 30 s is answered.
  testing::LoopbackProxy proxy(socket_, std::chrono::milliseconds(300));
  Client::Options hurried;
  hurried.timeout = absl::Milliseconds(50);
  EXPECT_EQ(Client::Connect(proxy.target(), hurried)->ListTables().status().code(),
            absl::StatusCode::kDeadlineExceeded);
  EXPECT_TRUE(Client::Connect(proxy.target())->ListTables().ok());
}

TEST_F(ClientTest, AConnectionWhoseHandshakeIsSlowIsWaitedFor) {
  // gRPC gives one connection attempt GRPC_ARG_MIN_RECONNECT_BACKOFF_MS;
  // it once got the 100 ms minimum backoff, and a handshake slower than
  // that failed UNAVAILABLE at once (seen in CI under ASan). The proxy
  // holds the server's first SETTINGS frame back 500 ms.
  testing::LoopbackProxy proxy(socket_, std::chrono::milliseconds(500));
  const absl::StatusOr<std::vector<v1::Table>> slow = Client::Connect(proxy.target())->ListTables();
  EXPECT_TRUE(slow.ok()) << slow.status();
  EXPECT_EQ(proxy.connections(), 1);  // one attempt, waited for

  // The same link with a 100 ms connection attempt: the failure it was.
  Client::Options impatient;
  impatient.connect_timeout = absl::Milliseconds(100);
  const absl::Status failed = Client::Connect(proxy.target(), impatient)->ListTables().status();
  EXPECT_EQ(failed.code(), absl::StatusCode::kUnavailable) << failed;
}

// A node that answers every update stream UNAVAILABLE and every Locate
// with 10,000 nodes (one of a 5,000-byte address) and no primary: a hostile
// or broken cluster member, in this process.
class FloodingNode final : public v1::Estimators::Service {
 public:
  grpc::Status Locate(grpc::ServerContext*, const v1::LocateRequest* request,
                      v1::LocateResponse* response) override {
    ++locates;
    response->add_nodes()->set_address("unix:/nonexistent/" + std::string(5000, 'a'));
    for (int i = 0; i < 10000; ++i) {
      response->add_nodes()->set_address(absl::StrCat("unix:/nonexistent/n", i));
    }
    for (const std::string& t : request->tables()) response->add_locations()->set_table(t);
    return grpc::Status::OK;
  }
  grpc::Status Update(grpc::ServerContext*,
                      grpc::ServerReaderWriter<v1::UpdateResponse, v1::UpdateRequest>*) override {
    return grpc::Status(grpc::StatusCode::UNAVAILABLE, "flooding node");
  }
  std::atomic<int> locates{0};
};

TEST_F(ClientTest, ANodeThatNamesThousandsOfNodesIsNotBelievedWithoutBound) {
  FloodingNode node;
  const std::string target = "unix:" + (dir_ / "flood.sock").string();
  grpc::ServerBuilder builder;
  builder.AddListeningPort(target, grpc::InsecureServerCredentials());
  builder.RegisterService(&node);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  ASSERT_NE(server, nullptr);
  Client::Options options;
  options.seeds = {"unix:/nonexistent/seed"};
  std::unique_ptr<Client> client = Client::Connect(target, options);
  UpdateStream::Options stream_options;
  stream_options.producer_id = "robot";
  stream_options.table = "t";
  absl::StatusOr<std::unique_ptr<UpdateStream>> stream =
      UpdateStream::Open(client.get(), stream_options, [](const UpdateStream::Result&) {});
  ASSERT_TRUE(stream.ok()) << stream.status();
  // The stream looks for its table after each refusal: twice at least,
  // the second time asking every node it kept.
  for (int i = 0; i < 200 && node.locates.load() < 2; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_GE(node.locates.load(), 2);
  (*stream)->Close();
  const std::vector<std::string> known = client->KnownNodes();
  ASSERT_EQ(known.size(), 64u);
  EXPECT_EQ(known[0], target);
  EXPECT_EQ(known[1], "unix:/nonexistent/seed");
  EXPECT_EQ(known[2], "unix:/nonexistent/n0");  // the long one left out
  for (const std::string& a : known) EXPECT_LE(a.size(), 1024u);
  server->Shutdown();
}

TEST(UpdateStreamTest, RejectsOptionsThatCannotWork) {
  // Refused before anything is sent: no server is needed behind the stub.
  auto stub = v1::Estimators::NewStub(
      grpc::CreateChannel("unix:/nonexistent/ccbeta.sock", grpc::InsecureChannelCredentials()));
  UpdateStream::Options options;
  EXPECT_EQ(
      UpdateStream::Open(stub.get(), options, [](const UpdateStream::Result&) {}).status().code(),
      absl::StatusCode::kInvalidArgument);  // no producer_id
  options.producer_id = "p";
  options.max_batch_updates = 0;
  EXPECT_EQ(
      UpdateStream::Open(stub.get(), options, [](const UpdateStream::Result&) {}).status().code(),
      absl::StatusCode::kInvalidArgument);
  options.max_batch_updates = 1;
  options.max_retained_bytes = 0;  // a bound nothing fits under
  EXPECT_EQ(
      UpdateStream::Open(stub.get(), options, [](const UpdateStream::Result&) {}).status().code(),
      absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ccbeta
