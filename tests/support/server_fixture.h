// The in-process server fixture: a CcbetaServer on a fresh database in a
// folder of the test's own, and a client of it. Derive a fixture from it,
// set options_ in SetUp (after calling ServerFixture::SetUp) or in the test,
// then StartServer:
//
//   class MyTest : public testing::ServerFixture {};
//   TEST_F(MyTest, Something) {
//     options_.limits.max_tables = 2;
//     ASSERT_NO_FATAL_FAILURE(StartServer());
//     client_->CreateTable(Spec("q"));
//   }

#ifndef CCBETA_TESTS_SUPPORT_SERVER_FIXTURE_H_
#define CCBETA_TESTS_SUPPORT_SERVER_FIXTURE_H_

#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include <grpcpp/create_channel.h>
#include <grpcpp/security/credentials.h>
#include <grpcpp/support/channel_arguments.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/ccbeta_server.h"
#include "tests/support/scan_all.h"
#include "tests/support/table_spec.h"

namespace ccbeta::testing {

class ServerFixture : public ::testing::Test {
 protected:
  // dir_ is TempDir/<prefix>_<pid>_<test name>, empty but for backups/;
  // options_ listen on dir_/sock with the database dir_/ccbeta.db and
  // backups in dir_/backups.
  explicit ServerFixture(std::string prefix = "srv") : prefix_(std::move(prefix)) {}

  void SetUp() override {
    dir_ = std::filesystem::path(::testing::TempDir()) /
           absl::StrCat(prefix_, "_", getpid(), "_",
                        ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir_);
    std::filesystem::create_directories(dir_ / "backups");
    options_.listen = "unix:" + (dir_ / "sock").string();
    options_.db = (dir_ / "ccbeta.db").string();
    options_.backup_dir = (dir_ / "backups").string();
  }
  void TearDown() override {
    client_.reset();
    channel_.reset();
    server_.reset();
    std::filesystem::remove_all(dir_);
  }

  // Starts the server on options_ and, unless it serves TLS (where the test
  // makes its own clients), connects client_ to it with `client_options`:
  // without a token through channel_, which sends messages of any size (the
  // server's limit is what tests test); with one, through a channel of the
  // client's own (channel_ stays empty).
  void StartServer(const Client::Options& client_options = Client::Options()) {
    absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(options_);
    ASSERT_TRUE(server.ok()) << server.status();
    server_ = *std::move(server);
    if (!options_.tls_cert.empty()) return;
    if (!client_options.token.empty()) {
      // The client's own channel carries the token.
      client_ = Client::Connect(Target(), client_options);
      return;
    }
    grpc::ChannelArguments args;
    args.SetMaxSendMessageSize(-1);
    channel_ = grpc::CreateCustomChannel(Target(), grpc::InsecureChannelCredentials(), args);
    client_ = Client::Connect(channel_, client_options);
  }
  // An orderly stop and a start on the same database.
  void RestartServer(const Client::Options& client_options = Client::Options()) {
    client_.reset();
    channel_.reset();
    ASSERT_TRUE(server_->Shutdown().ok());
    server_.reset();
    StartServer(client_options);
  }

  // Where the running server listens: options_.listen, with the bound port
  // when it asked for port 0.
  std::string Target() const {
    if (absl::StartsWith(options_.listen, "unix:")) return options_.listen;
    return absl::StrCat("127.0.0.1:", server_->port());
  }

  // Every entry of a table, for bit-for-bit comparisons.
  std::vector<v1::Entry> All(const std::string& table) { return ScanAll(*client_, table); }

  std::filesystem::path dir_;
  ServerOptions options_;
  std::unique_ptr<CcbetaServer> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<Client> client_;

 private:
  const std::string prefix_;
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_SERVER_FIXTURE_H_
