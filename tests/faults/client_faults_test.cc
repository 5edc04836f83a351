// Clients that misbehave, against a real ccbetad process: one that stops
// reading its replies, one that is killed in the middle of sending a batch,
// and thousands that connect for one call and go. The server's memory and
// file descriptors are read from /proc.

#include <grpcpp/create_channel.h>
#include <signal.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <random>
#include <regex>
#include <thread>

#include "absl/strings/str_cat.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "tests/support/daemon_process.h"
#include "tests/support/last_applied.h"
#include "tests/support/scrape.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

int OpenFds(pid_t pid) {
  int n = 0;
  for (const auto& e : fs::directory_iterator(absl::StrCat("/proc/", pid, "/fd"))) {
    (void)e;
    ++n;
  }
  return n;
}

class ClientFaultsTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() { testing::ShrinkAsanQuarantine(); }
  void SetUp() override {
    dir_ = fs::path(::testing::TempDir()) /
           ("faults_" + std::to_string(::getpid()) + "_" +
            ::testing::UnitTest::GetInstance()->current_test_info()->name());
    fs::remove_all(dir_);
    fs::create_directories(dir_);
    target_ = "unix:" + (dir_ / "sock").string();
  }
  void TearDown() override {
    client_.reset();
    if (daemon_ != nullptr) {
      EXPECT_EQ(daemon_->Stop(), 0);
    }
    fs::remove_all(dir_);
  }
  void StartDaemon(std::vector<std::string> extra) {
    std::vector<std::string> args = {"--listen=" + target_, "--db=" + (dir_ / "db").string(),
                                     "--metrics_listen=127.0.0.1:0"};
    args.insert(args.end(), extra.begin(), extra.end());
    daemon_ = std::make_unique<testing::DaemonProcess>(CCBETAD_PATH, args);
    daemon_->set_output((dir_ / "ccbetad.log").string());
    ASSERT_TRUE(daemon_->Start());
    ASSERT_TRUE(daemon_->WaitServing(target_, absl::Seconds(30)));
    std::ifstream log(dir_ / "ccbetad.log");
    const std::string text((std::istreambuf_iterator<char>(log)), {});
    std::smatch m;
    ASSERT_TRUE(std::regex_search(text, m, std::regex("metrics on http://[^ ]+ \\(port (\\d+)\\)")))
        << text;
    metrics_port_ = std::stoi(m[1]);
    client_ = Client::Connect(target_);
  }
  // The ccbeta_update_streams gauge.
  int UpdateStreams() {
    std::smatch m;
    const std::string body = testing::Scrape(metrics_port_);
    if (!std::regex_search(body, m, std::regex("\nccbeta_update_streams (\\d+)"))) return -1;
    return std::stoi(m[1]);
  }
  // Waits up to 10 s for no Update stream to be open.
  bool WaitNoStreams() {
    for (int i = 0; i < 1000; ++i) {
      if (UpdateStreams() == 0) return true;
      absl::SleepFor(absl::Milliseconds(10));
    }
    return false;
  }
  void CreateTable(const std::string& name, uint32_t entries) {
    v1::Table spec;
    spec.set_name(name);
    spec.add_shape(entries);
    ASSERT_TRUE(client_->CreateTable(spec).ok());
  }
  uint64_t LastApplied(const std::string& producer) {
    return testing::LastApplied(client_->stub(), producer);
  }

  fs::path dir_;
  std::string target_;
  int metrics_port_ = 0;
  std::unique_ptr<testing::DaemonProcess> daemon_;
  std::unique_ptr<Client> client_;
};

TEST_F(ClientFaultsTest, AClientThatStopsReadingIsCutOffAndTheServerStaysSmall) {
  StartDaemon({"--stalled_stream_timeout=2s"});
  constexpr int kKeys = 65536;  // a 1.2 MB request, a 2 MB reply
  CreateTable("t", kKeys);
  const double before = ResidentMiB(daemon_->pid());

  grpc::ClientContext context;
  auto stream = client_->stub()->Update(&context);
  v1::UpdateRequest request;
  request.mutable_open()->set_producer_id("deaf");
  ASSERT_TRUE(stream->Write(request));
  v1::UpdateBatch* batch = request.mutable_batch();
  batch->set_table("t");
  for (int k = 0; k < kKeys; ++k) {
    batch->add_keys(static_cast<uint64_t>(k));
    batch->add_values(0.5);
  }
  // Writes until the server stops reading and, 2 s later, cancels the
  // stream. Never reads a reply. 1000 batches would be 2 GB of replies.
  std::atomic<int> written{0};
  std::thread writer([&] {
    for (uint64_t seq = 1; seq <= 1000; ++seq) {
      batch->set_seq(seq);
      if (!stream->Write(request)) return;
      ++written;
    }
  });
  double peak = before;
  const absl::Time end = absl::Now() + absl::Seconds(60);
  while (absl::Now() < end && UpdateStreams() != 0) {
    peak = std::max(peak, ResidentMiB(daemon_->pid()));
    absl::SleepFor(absl::Milliseconds(20));
  }
  EXPECT_EQ(UpdateStreams(), 0) << "the stalled stream was not cancelled";
  writer.join();
  v1::UpdateResponse ignored;
  int replies_left = 0;  // whatever the cancelled stream had delivered
  while (stream->Read(&ignored)) ++replies_left;
  const grpc::Status status = stream->Finish();
  EXPECT_EQ(status.error_code(), grpc::StatusCode::CANCELLED) << status.error_message();
  std::printf(
      "stalled client: %d batches written before the server stopped reading, %d replies "
      "readable after the cancel, server RSS %.0f MiB -> peak %.0f MiB\n",
      written.load(), replies_left, before, peak);
  // 256 replies of 2 MB would be 512 MiB; queued replies are capped at 64 MiB.
  EXPECT_LT(peak - before, 200.0);
  EXPECT_LT(written.load(), 1000);

  // What it sent was applied whole batches at a time, and the producer can
  // come back.
  const uint64_t applied = LastApplied("deaf");
  EXPECT_GT(applied, 0u);
  absl::StatusOr<v1::Table> t = client_->GetTable("t");
  ASSERT_TRUE(t.ok());
  EXPECT_EQ(t->total_updates(), applied * kKeys);
}

TEST_F(ClientFaultsTest, ClientsKilledMidBatchLeaveNoHalfBatchAndNoStream) {
  StartDaemon({});
  constexpr int kKeys = 200000;  // 2.6 MB per request: a kill lands mid-message
  CreateTable("t", kKeys);
  std::mt19937 rng(7);
  int kills = 0;
  for (int round = 0; round < 8; ++round) {
    testing::DaemonProcess fault(FAULT_CLIENT_PATH, {"--target=" + target_, "--producer=vanishing",
                                                     "--table=t", absl::StrCat("--keys=", kKeys)});
    fault.set_output((dir_ / "fault_client.log").string());
    ASSERT_TRUE(fault.Start());
    // The first client lives until one of its batches is in (bounded): on a
    // loaded machine (a sanitizer build, tests two at a time) 600 ms may not
    // see a 2.6 MB batch through, and a test in which nothing was applied
    // would prove nothing. The later ones die at random moments. Watched
    // through the table: LastApplied opens a session of the producer, which
    // ends the client's own (ABORTED), and polling with it once starved
    // every batch for the whole 30 s (CI, under ASan: 0 applied).
    for (int i = 0; round == 0 && i < 300 && client_->GetTable("t")->total_updates() == 0; ++i) {
      absl::SleepFor(absl::Milliseconds(100));
    }
    absl::SleepFor(absl::Milliseconds(std::uniform_int_distribution<int>(100, 600)(rng)));
    fault.Kill();
    ++kills;
  }
  EXPECT_TRUE(WaitNoStreams()) << UpdateStreams() << " streams still open";
  const uint64_t applied = LastApplied("vanishing");
  absl::StatusOr<v1::Table> t = client_->GetTable("t");
  ASSERT_TRUE(t.ok());
  EXPECT_EQ(t->total_updates(), applied * kKeys) << "a batch was half applied";
  // Every key got every applied batch once.
  absl::StatusOr<std::vector<v1::Entry>> some = client_->Lookup("t", {0, kKeys / 2, kKeys - 1});
  ASSERT_TRUE(some.ok());
  for (const v1::Entry& e : *some) EXPECT_EQ(e.count(), applied);
  std::printf("vanishing clients: %d killed mid-stream, %llu batches of %d applied, none half\n",
              kills, static_cast<unsigned long long>(applied), kKeys);
  EXPECT_GT(applied, 0u);
}

TEST_F(ClientFaultsTest, ThousandsOfShortConnectionsLeaveNothingBehind) {
  StartDaemon({});
  CreateTable("t", 16);
  // Warm up, then measure.
  auto once = [&] {
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);  // a connection of its own
    auto channel = grpc::CreateCustomChannel(target_, grpc::InsecureChannelCredentials(), args);
    Client c(v1::Estimators::NewStub(channel), Client::Options());
    return c.GetTable("t").ok();
  };
  for (int i = 0; i < 100; ++i) ASSERT_TRUE(once());
  absl::SleepFor(absl::Milliseconds(500));
  const int fds_before = OpenFds(daemon_->pid());
  const double rss_before = ResidentMiB(daemon_->pid());
  constexpr int kConnections = 3000;
  int failed = 0;
  const absl::Time start = absl::Now();
  for (int i = 0; i < kConnections; ++i) failed += once() ? 0 : 1;
  const absl::Duration took = absl::Now() - start;
  EXPECT_EQ(failed, 0);
  // Closed connections are reaped by the server's event loop: give it a moment.
  int fds_after = 0;
  for (int i = 0; i < 200; ++i) {
    fds_after = OpenFds(daemon_->pid());
    if (fds_after <= fds_before + 2) break;
    absl::SleepFor(absl::Milliseconds(25));
  }
  const double rss_after = ResidentMiB(daemon_->pid());
  std::printf("%d short connections in %.1f s: server fds %d -> %d, RSS %.1f -> %.1f MiB\n",
              kConnections, absl::ToDoubleSeconds(took), fds_before, fds_after, rss_before,
              rss_after);
  EXPECT_LE(fds_after, fds_before + 2);
  EXPECT_LT(rss_after - rss_before, 32.0);
}

}  // namespace
}  // namespace ccbeta
