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
#include "tests/support/loopback_proxy.h"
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

// An Update stream of producer "deaf" that writes batches of every key of
// table "t" (`keys` of them) from a thread of its own, up to 1000, and never
// reads a reply: a client that stopped reading. The destructor cancels it.
class DeafStream {
 public:
  DeafStream(v1::Estimators::StubInterface* stub, int keys)
      : stream_(stub->Update(&context_)) {
    v1::UpdateRequest request;
    request.mutable_open()->set_producer_id("deaf");
    EXPECT_TRUE(stream_->Write(request));
    v1::UpdateBatch* batch = request.mutable_batch();
    batch->set_table("t");
    for (int k = 0; k < keys; ++k) {
      batch->add_keys(static_cast<uint64_t>(k));
      batch->add_values(0.5);
    }
    writer_ = std::thread([this, request]() mutable {
      for (uint64_t seq = 1; seq <= 1000; ++seq) {
        request.mutable_batch()->set_seq(seq);
        if (!stream_->Write(request)) return;
        ++written_;
      }
    });
  }
  ~DeafStream() {
    context_.TryCancel();
    Finish().IgnoreError();
  }
  int written() const { return written_.load(); }
  // Joins the writer, reads what replies are left; how the stream ended.
  grpc::Status Finish(int* replies_left = nullptr) {
    if (finished_) return grpc::Status::OK;
    finished_ = true;
    writer_.join();
    v1::UpdateResponse ignored;
    int n = 0;
    while (stream_->Read(&ignored)) ++n;
    if (replies_left != nullptr) *replies_left = n;
    return stream_->Finish();
  }

 private:
  grpc::ClientContext context_;
  std::unique_ptr<grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>>
      stream_;
  std::atomic<int> written_{0};
  std::thread writer_;
  bool finished_ = false;
};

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
    // ccbetad says where its metrics are after it serves: a loaded machine
    // can answer first (CI once read the log before the line, and the test
    // went on without a port).
    const std::regex said("metrics on http://[^ ]+ \\(port (\\d+)\\)");
    std::string text;
    std::smatch m;
    for (int i = 0; i < 500; ++i) {
      std::ifstream log(dir_ / "ccbetad.log");
      text.assign(std::istreambuf_iterator<char>(log), {});
      if (std::regex_search(text, m, said)) break;
      absl::SleepFor(absl::Milliseconds(20));
    }
    ASSERT_TRUE(std::regex_search(text, m, said)) << text;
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
  // One stream that writes batches of 65,536 keys (a 1.2 MB request, a 2 MiB
  // reply) and never reads, until the server stops reading it and cancels
  // it (the daemon runs with a short --stalled_stream_timeout). Checks that
  // it was cancelled, that what it sent was applied whole batches at a
  // time, and that the producer can come back.
  struct Stall {
    int written = 0;       // batches the client's Write took
    uint64_t applied = 0;  // batches the server read and applied
    double before_mib = 0, peak_mib = 0;
  };
  Stall Stalled() {
    constexpr int kKeys = 65536;
    CreateTable("t", kKeys);
    Stall out;
    out.before_mib = ResidentMiB(daemon_->pid());
    DeafStream deaf(client_->stub(), kKeys);
    out.peak_mib = out.before_mib;
    const absl::Time end = absl::Now() + absl::Seconds(60);
    while (absl::Now() < end && UpdateStreams() != 0) {
      out.peak_mib = std::max(out.peak_mib, ResidentMiB(daemon_->pid()));
      absl::SleepFor(absl::Milliseconds(20));
    }
    EXPECT_EQ(UpdateStreams(), 0) << "the stalled stream was not cancelled";
    int replies_left = 0;  // whatever the cancelled stream had delivered
    const grpc::Status status = deaf.Finish(&replies_left);
    EXPECT_EQ(status.error_code(), grpc::StatusCode::CANCELLED) << status.error_message();
    out.written = deaf.written();
    out.applied = LastApplied("deaf");
    absl::StatusOr<v1::Table> t = client_->GetTable("t");
    EXPECT_TRUE(t.ok());
    if (t.ok()) {
      EXPECT_EQ(t->total_updates(), out.applied * kKeys);
    }
    std::printf(
        "stalled client: %d batches written, %llu applied before the server stopped reading, "
        "%d replies readable after the cancel, server RSS %.0f MiB -> peak %.0f MiB\n",
        out.written, static_cast<unsigned long long>(out.applied), replies_left, out.before_mib,
        out.peak_mib);
    return out;
  }

  fs::path dir_;
  std::string target_;
  int metrics_port_ = 0;
  std::unique_ptr<testing::DaemonProcess> daemon_;
  std::unique_ptr<Client> client_;
};

TEST_F(ClientFaultsTest, AClientThatStopsReadingIsCutOffAndTheServerStaysSmall) {
  // 6 s before the cancel: time enough, even under ASan on a loaded machine,
  // to fill the queue (with 2 s a loaded ASan run had read only 25).
  StartDaemon({"--stalled_stream_timeout=6s"});
  const Stall s = Stalled();
  // The queue stops at 64 MiB of replies (at least 32 of these 1.7 MiB
  // ones, before the 256 batches of --max_batches_in_flight): what the
  // server read is those and the replies the transports took on (the
  // client's receive window, the socket). Measured: 44 applied in 3 of 3
  // runs (37 to 45 under ASan), RSS +104 MiB (the queued replies and the
  // transports' copies); 1000 batches would be 2 GB.
  EXPECT_GE(s.applied, 32u);
  EXPECT_LE(s.applied, 56u);
  EXPECT_LT(s.peak_mib - s.before_mib, 160.0);
  EXPECT_LT(s.written, 1000);
}

TEST_F(ClientFaultsTest, MaxBatchesInFlightCapsWhatAStalledStreamHolds) {
  StartDaemon({"--stalled_stream_timeout=6s", "--max_batches_in_flight=4"});
  const Stall s = Stalled();
  // 4 replies queued, not 32: the flag binds before the 64 MiB. Measured: 7
  // applied in 3 of 3 runs (4 and what the transports took), RSS +26 MiB.
  EXPECT_GE(s.applied, 4u);
  EXPECT_LE(s.applied, 16u);
  EXPECT_LT(s.peak_mib - s.before_mib, 60.0);
}

// --shutdown_grace: SIGTERM waits up to the grace for streams to flush, then
// cancels them. A stream whose client stopped reading can never flush, so
// the stop takes the whole grace, and no more; with a grace of 0 it is at
// once. (Its lower bound is the behaviour; the upper ones are generous.)
TEST_F(ClientFaultsTest, ShutdownWaitsTheGraceForAStreamThatCannotFlush) {
  for (const int grace_s : {5, 0}) {
    SCOPED_TRACE(grace_s);
    StartDaemon(
        {absl::StrCat("--shutdown_grace=", grace_s, "s"), "--stalled_stream_timeout=120s"});
    constexpr int kKeys = 65536;  // 2 MiB replies: a few fill what the transports hold
    CreateTable("t", kKeys);
    DeafStream deaf(client_->stub(), kKeys);
    // Until the server stops reading: no write gets through for a second.
    int seen = -1;
    for (int i = 0; i < 60 && deaf.written() != seen; ++i) {
      seen = deaf.written();
      absl::SleepFor(absl::Seconds(1));
    }
    ASSERT_LT(deaf.written(), 1000);
    const absl::Time stop = absl::Now();
    daemon_->Signal(SIGTERM);
    const int code = daemon_->Wait();
    const absl::Duration took = absl::Now() - stop;
    EXPECT_EQ(code, 0);
    if (grace_s > 0) {
      EXPECT_GE(took, absl::Seconds(grace_s) - absl::Milliseconds(500)) << took;
      EXPECT_LT(took, absl::Seconds(grace_s + 20)) << took;
    } else {
      EXPECT_LT(took, absl::Seconds(4)) << took;
    }
    std::printf("--shutdown_grace=%ds with a stalled stream: stopped in %s\n", grace_s,
                absl::FormatDuration(took).c_str());
    deaf.Finish().IgnoreError();
    client_.reset();
    daemon_.reset();
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
}

// --keepalive_time: a client whose machine vanished (its connection a black
// hole: nothing answers, nothing closes) holds a stream slot until the
// server's keepalive ping goes unanswered: keepalive_time, then 10 s. With
// the default of 30 s that would be 40 s or more.
TEST_F(ClientFaultsTest, AVanishedPeersStreamIsClosedByKeepalive) {
  StartDaemon({"--keepalive_time=1s", "--stalled_stream_timeout=600s"});
  CreateTable("t", 16);
  testing::LoopbackProxy network(target_.substr(5));  // "unix:PATH"
  grpc::ChannelArguments args;
  args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
  auto channel = grpc::CreateCustomChannel(network.target(), grpc::InsecureChannelCredentials(),
                                           args);
  auto stub = v1::Estimators::NewStub(channel);
  grpc::ClientContext context;
  auto stream = stub->Update(&context);
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id("vanishing");
  v1::UpdateResponse opened;
  ASSERT_TRUE(stream->Write(open) && stream->Read(&opened));
  ASSERT_TRUE(opened.has_opened());
  ASSERT_EQ(UpdateStreams(), 1);
  network.Freeze();
  const absl::Time vanished = absl::Now();
  for (int i = 0; i < 600 && UpdateStreams() != 0; ++i) absl::SleepFor(absl::Milliseconds(100));
  const absl::Duration took = absl::Now() - vanished;
  EXPECT_EQ(UpdateStreams(), 0) << "still open after " << took;
  EXPECT_LT(took, absl::Seconds(30)) << took;
  std::printf("a vanished peer's stream, --keepalive_time=1s: closed after %s\n",
              absl::FormatDuration(took).c_str());
  context.TryCancel();
  stream->Finish().IgnoreError();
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
  // Measured +0.3 to +0.7 MiB in the normal build, where a leak of 3 KiB a
  // connection would pass 8; +8.9 to +9.3 MiB under ASan (its allocator
  // keeps what it frees; LeakSanitizer at the stop finds nothing), allowed 24.
  EXPECT_LT(rss_after - rss_before, testing::kAsan ? 24.0 : 8.0);
}

}  // namespace
}  // namespace ccbeta
