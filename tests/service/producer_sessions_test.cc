// The client's streams (UpdateStream, LockstepStream) when their producer id
// is used by another session, and when one batch is too large for the
// server: ends the stream must not retry, because retrying would take
// another session's seqs for its own (reporting as applied batches that
// never were) or resend a batch that ends every session. Against the real
// server, in process, on a real database; "another server" is a second
// CcbetaServer on the same database file and another socket.

#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "absl/synchronization/mutex.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/ccbeta_server.h"
#include "tests/support/server_fixture.h"

namespace ccbeta {
namespace {

using testing::Spec;

// Every result an UpdateStream delivers, by batch_id.
class Results {
 public:
  UpdateStream::ResultCallback Callback() {
    return [this](const UpdateStream::Result& r) {
      absl::MutexLock lock(&mu_);
      ++deliveries_[r.batch_id];
      results_[r.batch_id] = r;
    };
  }
  // Waits (at most 30 s) for batch `id`'s result.
  UpdateStream::Result Await(uint64_t id) {
    absl::MutexLock lock(&mu_);
    auto has = [this, id]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return results_.count(id) > 0; };
    EXPECT_TRUE(mu_.AwaitWithTimeout(absl::Condition(&has), absl::Seconds(30)))
        << "no result for batch " << id;
    return results_[id];
  }
  std::map<uint64_t, int> deliveries() {
    absl::MutexLock lock(&mu_);
    return deliveries_;
  }

 private:
  absl::Mutex mu_;
  std::map<uint64_t, UpdateStream::Result> results_ ABSL_GUARDED_BY(mu_);
  std::map<uint64_t, int> deliveries_ ABSL_GUARDED_BY(mu_);
};

std::unique_ptr<LockstepStream> Lockstep(Client* client, const std::string& producer) {
  LockstepStream::Options o;
  o.producer_id = producer;
  o.initial_backoff = absl::Milliseconds(5);
  o.max_backoff = absl::Milliseconds(50);
  return *LockstepStream::Open(client, o);
}

// One update, 1.0 to `key` of table q.
absl::StatusOr<UpdateStream::Result> ApplyOne(LockstepStream& stream, uint64_t key) {
  const double one = 1.0;
  return stream.Apply("q", {&key, 1}, {&one, 1});
}

class ProducerSessionsTest : public testing::ServerFixture {
 protected:
  ProducerSessionsTest() : ServerFixture("prod") {}
  void SetUp() override {
    ServerFixture::SetUp();
    StartServer();
    ASSERT_TRUE(client_->CreateTable(Spec("q", {8})).ok());
  }

  // Stops the server, lets a session on another server (the same database,
  // another socket) apply `batches` batches under `producer`, runs
  // `meanwhile` while both are down, and starts the first server again.
  void AnotherServerApplies(const std::string& producer, int batches,
                            const std::function<void()>& meanwhile = [] {}) {
    client_.reset();
    channel_.reset();
    ASSERT_TRUE(server_->Shutdown().ok());
    server_.reset();
    ServerOptions other_options = options_;
    other_options.listen = "unix:" + (dir_ / "other.sock").string();
    absl::StatusOr<std::unique_ptr<CcbetaServer>> other = CcbetaServer::Start(other_options);
    ASSERT_TRUE(other.ok()) << other.status();
    {
      auto elsewhere = Client::Connect(other_options.listen);
      auto stream = Lockstep(elsewhere.get(), producer);
      for (int i = 0; i < batches; ++i) ASSERT_TRUE(ApplyOne(*stream, 0).ok());
      ASSERT_TRUE(stream->Sync().ok());
    }
    ASSERT_TRUE((*other)->Shutdown().ok());
    other->reset();
    meanwhile();
    StartServer();
  }

  uint64_t Count(uint64_t key) {
    absl::StatusOr<std::vector<v1::Entry>> e = client_->Lookup("q", {key});
    EXPECT_TRUE(e.ok()) << e.status();
    return e.ok() ? (*e)[0].count() : 0;
  }

  static UpdateStream::Options StreamOptions(const std::string& producer) {
    UpdateStream::Options o;
    o.producer_id = producer;
    o.initial_backoff = absl::Milliseconds(5);
    o.max_backoff = absl::Milliseconds(50);
    return o;
  }
};

TEST_F(ProducerSessionsTest, AnUpdateStreamTakenOverByAnotherSessionEndsForGood) {
  Results seen;
  auto first = *UpdateStream::Open(client_->stub(), StreamOptions("shared"), seen.Callback());
  ASSERT_TRUE(first->AddBatch("q", {1}, {1.0}).ok());
  EXPECT_TRUE(seen.Await(1).status.ok());
  EXPECT_EQ(seen.Await(1).seq, 1u);

  auto second = Lockstep(client_.get(), "shared");
  absl::StatusOr<UpdateStream::Result> taken = ApplyOne(*second, 1);
  ASSERT_TRUE(taken.ok()) << taken.status();
  EXPECT_EQ(taken->seq, 2u);

  // The server ended the first's session (ABORTED). Its failure is final:
  // a batch added after gets it as its result, or is refused at Add if the
  // stream knew already; it is applied by nobody. Drain says so too.
  const absl::Status added = first->AddBatch("q", {1}, {1.0});
  const absl::Status error = added.ok() ? seen.Await(2).status : added;
  EXPECT_TRUE(absl::IsAborted(error)) << error;
  EXPECT_TRUE(absl::StrContains(error.message(),
                                "another update session took over producer \"shared\""))
      << error;
  EXPECT_EQ(first->Drain(absl::Seconds(30), /*durable=*/false), error);
  EXPECT_EQ(first->AddBatch("q", {1}, {1.0}), error);
  EXPECT_EQ(first->reconnects(), 0u);  // not retried: it would take the other's seqs
  EXPECT_TRUE(absl::IsAborted(first->failure()));

  // And it did not take the producer back from the second.
  absl::StatusOr<UpdateStream::Result> after = ApplyOne(*second, 1);
  ASSERT_TRUE(after.ok()) << after.status();
  EXPECT_EQ(after->seq, 3u);
  EXPECT_EQ(Count(1), 3u);
}

TEST_F(ProducerSessionsTest, AnUpdateStreamAwayWhileAnotherSessionUsedItsProducerFails) {
  auto own = Client::Connect(options_.listen);  // its channel outlives the restarts
  Results seen;
  auto away = *UpdateStream::Open(own->stub(), StreamOptions("away"), seen.Callback());
  ASSERT_TRUE(away->AddBatch("q", {0}, {1.0}).ok());
  ASSERT_TRUE(away->Drain(absl::Seconds(30), /*durable=*/true).ok());
  EXPECT_EQ(seen.Await(1).seq, 1u);

  // Seqs 2 and 3; the stream's next batch is sent once its server is back.
  ASSERT_NO_FATAL_FAILURE(AnotherServerApplies(
      "away", 2, [&] { ASSERT_TRUE(away->AddBatch("q", {0}, {1.0}).ok()); }));
  const UpdateStream::Result pending = seen.Await(2);
  EXPECT_TRUE(absl::IsAborted(pending.status)) << pending.status;
  EXPECT_EQ(std::string(pending.status.message()),
            "another session used producer \"away\" while this stream was disconnected (the "
            "server has applied up to seq 3, this stream sent up to 1): one session per "
            "producer id");
  EXPECT_EQ(pending.seq, 0u);
  EXPECT_FALSE(pending.result_lost);  // not claimed as ours
  EXPECT_EQ(away->Drain(absl::Seconds(30), /*durable=*/false), pending.status);
  EXPECT_EQ(Count(0), 3u);  // nothing claimed, nothing lost, nothing applied twice
  EXPECT_EQ(seen.deliveries(), (std::map<uint64_t, int>{{1, 1}, {2, 1}}));
}

TEST_F(ProducerSessionsTest, AStreamThatNeverSentGoesOnFromTheProducersPast) {
  // Seqs applied before a stream's first open are the producer's past (a
  // learner restarting), not another session's: no failure.
  {
    auto before = Lockstep(client_.get(), "past");
    for (int i = 0; i < 4; ++i) ASSERT_TRUE(ApplyOne(*before, 2).ok());
  }
  Results seen;
  auto resumed = *UpdateStream::Open(client_->stub(), StreamOptions("past"), seen.Callback());
  ASSERT_TRUE(resumed->AddBatch("q", {2}, {1.0}).ok());
  ASSERT_TRUE(resumed->Drain(absl::Seconds(30), /*durable=*/true).ok());
  EXPECT_EQ(seen.Await(1).seq, 5u);
  EXPECT_TRUE(seen.Await(1).status.ok());
  EXPECT_EQ(Count(2), 5u);
}

TEST_F(ProducerSessionsTest, ALockstepStreamAwayWhileAnotherSessionUsedItsProducerFails) {
  auto own = Client::Connect(options_.listen);
  auto away = Lockstep(own.get(), "robot");
  ASSERT_TRUE(ApplyOne(*away, 3).ok());
  ASSERT_TRUE(away->Sync().ok());

  ASSERT_NO_FATAL_FAILURE(AnotherServerApplies("robot", 2));
  // The Apply goes out first as seq 2 on the connection that died with the
  // server (it may have been applied, as far as the stream can tell); then
  // the reopened session says 3.
  absl::StatusOr<UpdateStream::Result> r = ApplyOne(*away, 3);
  EXPECT_TRUE(absl::IsAborted(r.status())) << r.status();
  EXPECT_EQ(std::string(r.status().message()),
            "another session used producer \"robot\" while this stream was disconnected (the "
            "server has applied up to seq 3, this stream sent up to 2): one session per "
            "producer id");
  // Final: the next call does not open a session again.
  EXPECT_EQ(ApplyOne(*away, 3).status(), r.status());
  EXPECT_EQ(away->Sync(), r.status());
  EXPECT_EQ(Count(0), 2u);
  EXPECT_EQ(Count(3), 1u);
}

TEST_F(ProducerSessionsTest, ABatchLargerThanAMessageIsRefusedAloneAndTheStreamGoesOn) {
  client_.reset();
  channel_.reset();
  ASSERT_TRUE(server_->Shutdown().ok());
  server_.reset();
  options_.max_message_bytes = 64 << 10;
  StartServer();
  ASSERT_TRUE(client_->CreateTable(Spec("big", {100000})).ok());
  Results seen;
  auto stream = *UpdateStream::Open(client_->stub(), StreamOptions("sizes"), seen.Callback());
  const std::vector<uint64_t> keys(20000, 7);  // about 200 KB packed
  const std::vector<double> values(20000, 1.0);
  ASSERT_TRUE(stream->AddBatch("big", {1}, {1.0}).ok());
  ASSERT_TRUE(stream->AddBatch("big", keys, values).ok());
  ASSERT_TRUE(stream->AddBatch("big", {2}, {1.0}).ok());
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  const UpdateStream::Result refused = seen.Await(2);
  EXPECT_TRUE(absl::IsResourceExhausted(refused.status)) << refused.status;
  EXPECT_TRUE(absl::StartsWith(refused.status.message(),
                               "a batch of 20000 pairs is larger than a message may be ("))
      << refused.status;
  EXPECT_TRUE(absl::EndsWith(refused.status.message(), "): send it in parts"));
  EXPECT_EQ(refused.seq, 0u);
  EXPECT_TRUE(seen.Await(1).status.ok());
  EXPECT_TRUE(seen.Await(3).status.ok());
  // Its seq was not used: the batches around it are 1 and 2.
  EXPECT_EQ(seen.Await(1).seq + seen.Await(3).seq, 3u);
  EXPECT_TRUE(stream->failure().ok());
  absl::StatusOr<std::vector<v1::Entry>> e = client_->Lookup("big", {1, 2, 7});
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ((*e)[0].count(), 1u);
  EXPECT_EQ((*e)[1].count(), 1u);
  EXPECT_EQ((*e)[2].count(), 0u);
  EXPECT_EQ(seen.deliveries(), (std::map<uint64_t, int>{{1, 1}, {2, 1}, {3, 1}}));
}

}  // namespace
}  // namespace ccbeta
