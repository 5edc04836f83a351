// EtcdClient against a real etcd member (tests/support/etcd_process.h): the
// calls cluster mode builds on, their conditions and leases, what etcd
// refuses, and a member that is not there.

#include "server/cluster/etcd_client.h"

#include <stdlib.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "gtest/gtest.h"
#include "tests/support/etcd_process.h"

namespace ccbeta::cluster {
namespace {

class EtcdClientTest : public testing::EtcdTest {
 protected:
  // The key's value, or "(absent)".
  std::string ValueOf(const std::string& key) {
    auto kv = client_->Get(key);
    EXPECT_TRUE(kv.ok()) << kv.status();
    return kv.ok() && kv->has_value() ? (*kv)->value : "(absent)";
  }
};

// What a watch delivered, for the test thread to wait on.
class Seen {
 public:
  EtcdClient::WatchCallbacks Callbacks() {
    return {[this](std::vector<EtcdClient::Event> events, int64_t revision) {
              absl::MutexLock lock(&mu_);
              for (EtcdClient::Event& e : events) events_.push_back(std::move(e));
              revision_ = revision;
            },
            [this](absl::Status status) {
              absl::MutexLock lock(&mu_);
              ended_ = std::move(status);
            }};
  }
  // Waits, at most `limit`, for `n` events; all of them so far.
  std::vector<EtcdClient::Event> WaitEvents(size_t n, absl::Duration limit = absl::Seconds(10)) {
    absl::MutexLock lock(&mu_);
    auto enough = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return events_.size() >= n; };
    mu_.AwaitWithTimeout(absl::Condition(&enough), limit);
    return events_;
  }
  // Waits, at most 15 s, for the end.
  std::optional<absl::Status> WaitEnd() {
    absl::MutexLock lock(&mu_);
    auto over = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return ended_.has_value(); };
    mu_.AwaitWithTimeout(absl::Condition(&over), absl::Seconds(15));
    return ended_;
  }
  size_t count() {
    absl::MutexLock lock(&mu_);
    return events_.size();
  }
  bool ended() {
    absl::MutexLock lock(&mu_);
    return ended_.has_value();
  }

 private:
  absl::Mutex mu_;
  std::vector<EtcdClient::Event> events_ ABSL_GUARDED_BY(mu_);
  int64_t revision_ ABSL_GUARDED_BY(mu_) = 0;
  std::optional<absl::Status> ended_ ABSL_GUARDED_BY(mu_);
};

// "PUT key=value" or "DELETE key", for comparing.
std::vector<std::string> Describe(const std::vector<EtcdClient::Event>& events) {
  std::vector<std::string> out;
  for (const EtcdClient::Event& e : events) {
    out.push_back(e.type == EtcdClient::Event::Type::kPut
                      ? absl::StrCat("PUT ", e.kv.key, "=", e.kv.value)
                      : absl::StrCat("DELETE ", e.kv.key));
  }
  return out;
}

TEST_F(EtcdClientTest, KeysAndValuesAreBytesAndAPrefixReadsExactlyItsKeys) {
  const std::string odd_key("/t/\xff\x00k", 6), odd_value("\x80\x00\xfe not UTF-8", 14);
  auto r1 = client_->Put("/t/a", "1");
  ASSERT_TRUE(r1.ok()) << r1.status();
  ASSERT_TRUE(client_->Put(odd_key, odd_value).ok());
  ASSERT_TRUE(client_->Put("/t0", "outside").ok());  // '0' follows '/': not under "/t/"
  ASSERT_TRUE(client_->Put("/s", "before").ok());
  auto r2 = client_->Put("/t/a", "2");
  ASSERT_TRUE(r2.ok());
  EXPECT_GT(*r2, *r1);

  auto a = client_->Get("/t/a");
  ASSERT_TRUE(a.ok() && a->has_value()) << a.status();
  EXPECT_EQ((*a)->value, "2");
  EXPECT_EQ((*a)->version, 2);
  EXPECT_EQ((*a)->mod_revision, *r2);
  EXPECT_LT((*a)->create_revision, (*a)->mod_revision);
  EXPECT_EQ(ValueOf(odd_key), odd_value);
  auto missing = client_->Get("/t/missing");
  ASSERT_TRUE(missing.ok());
  EXPECT_FALSE(missing->has_value());

  auto range = client_->GetPrefix("/t/");
  ASSERT_TRUE(range.ok()) << range.status();
  ASSERT_EQ(range->kvs.size(), 2u);
  EXPECT_EQ(range->kvs[0].key, "/t/a");
  EXPECT_EQ(range->kvs[1].key, odd_key);
  EXPECT_GE(range->revision, *r2);

  // A prefix of 0xff bytes has no next key of its length: its range is
  // every key from it on.
  const std::string high("\xff\xff", 2);
  ASSERT_TRUE(client_->Put(high + "x", "h").ok());
  auto highs = client_->GetPrefix(high);
  ASSERT_TRUE(highs.ok());
  ASSERT_EQ(highs->kvs.size(), 1u);
  EXPECT_EQ(highs->kvs[0].value, "h");

  auto deleted = client_->Delete("/t/a");
  ASSERT_TRUE(deleted.ok());
  EXPECT_TRUE(*deleted);
  auto again = client_->Delete("/t/a");
  ASSERT_TRUE(again.ok());
  EXPECT_FALSE(*again);
  EXPECT_EQ(ValueOf("/t/a"), "(absent)");
}

TEST_F(EtcdClientTest, AConditionalWriteTakesEffectOnlyWhenItsConditionHolds) {
  auto first = client_->PutIfAbsent("/p/table", "node-a");
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_TRUE(*first);
  auto second = client_->PutIfAbsent("/p/table", "node-b");
  ASSERT_TRUE(second.ok());
  EXPECT_FALSE(*second);
  EXPECT_EQ(ValueOf("/p/table"), "node-a");

  auto kv = client_->Get("/p/table");
  ASSERT_TRUE(kv.ok() && kv->has_value());
  const int64_t seen = (*kv)->mod_revision;
  ASSERT_TRUE(client_->Put("/p/other", "x").ok());  // the store moves on; this key does not
  auto stale = client_->PutIfModRevision("/p/table", "node-c", seen - 1);
  ASSERT_TRUE(stale.ok());
  EXPECT_FALSE(*stale);
  EXPECT_EQ(ValueOf("/p/table"), "node-a");
  auto current = client_->PutIfModRevision("/p/table", "node-c", seen);
  ASSERT_TRUE(current.ok());
  EXPECT_TRUE(*current);
  EXPECT_EQ(ValueOf("/p/table"), "node-c");
  // Two writers that read the same revision: only one wins.
  auto late = client_->PutIfModRevision("/p/table", "node-d", seen);
  ASSERT_TRUE(late.ok());
  EXPECT_FALSE(*late);
  EXPECT_EQ(ValueOf("/p/table"), "node-c");
}

TEST_F(EtcdClientTest, AKeyUnderALeaseStaysWhileItIsKeptAliveAndGoesWhenItLapses) {
  auto kept = client_->GrantLease(absl::Seconds(2));
  ASSERT_TRUE(kept.ok()) << kept.status();
  auto lapsing = client_->GrantLease(absl::Seconds(2));
  ASSERT_TRUE(lapsing.ok());
  ASSERT_TRUE(client_->Put("/l/kept", "k", *kept).ok());
  ASSERT_TRUE(client_->PutIfAbsent("/l/lapsing", "l", *lapsing).ok());
  auto kv = client_->Get("/l/kept");
  ASSERT_TRUE(kv.ok() && kv->has_value());
  EXPECT_EQ((*kv)->lease, *kept);

  // Kept alive for twice its TTL; the other one is not.
  const absl::Time start = absl::Now();
  absl::Time lapsed = absl::InfiniteFuture();
  while (absl::Now() - start < absl::Seconds(4)) {
    auto ttl = client_->KeepAlive(*kept);
    ASSERT_TRUE(ttl.ok()) << ttl.status();
    EXPECT_GE(*ttl, absl::Seconds(1));
    if (lapsed == absl::InfiniteFuture() && ValueOf("/l/lapsing") == "(absent)") {
      lapsed = absl::Now();
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
  }
  EXPECT_EQ(ValueOf("/l/kept"), "k");
  ASSERT_NE(lapsed, absl::InfiniteFuture()) << "a lease not kept alive never lapsed";
  EXPECT_GE(lapsed - start, absl::Seconds(1)) << "it lapsed before its TTL";
  auto gone = client_->KeepAlive(*lapsing);
  EXPECT_EQ(gone.status().code(), absl::StatusCode::kNotFound) << gone.status();

  // Revoked: its key goes at once, and the lease is no more.
  ASSERT_TRUE(client_->RevokeLease(*kept).ok());
  EXPECT_EQ(ValueOf("/l/kept"), "(absent)");
  EXPECT_EQ(client_->KeepAlive(*kept).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(client_->RevokeLease(*kept).code(), absl::StatusCode::kNotFound);
}

TEST_F(EtcdClientTest, WhatEtcdRefusesKeepsItsCodeAndChangesNothing) {
  ASSERT_TRUE(client_->Put("/b/k", "before").ok());
  EXPECT_EQ(client_->Put("", "v").status().code(), absl::StatusCode::kInvalidArgument);
  // Past etcd's request limit (1.5 MiB by default), and past its gRPC
  // server's message limit (that and 512 KiB).
  auto too_big = client_->Put("/b/k", std::string(1600 << 10, 'x'));
  EXPECT_EQ(too_big.status().code(), absl::StatusCode::kInvalidArgument) << too_big.status();
  auto far_too_big = client_->Put("/b/k", std::string(3 << 20, 'x'));
  EXPECT_EQ(far_too_big.status().code(), absl::StatusCode::kResourceExhausted)
      << far_too_big.status();
  EXPECT_EQ(ValueOf("/b/k"), "before");
  // A lease that was never granted.
  EXPECT_EQ(client_->Put("/b/k", "after", 12345).status().code(), absl::StatusCode::kNotFound);
  auto txn = client_->PutIfModRevision("/b/k", "after", 0, 12345);
  EXPECT_FALSE(txn.ok() && *txn);
  EXPECT_EQ(ValueOf("/b/k"), "before");
  EXPECT_EQ(client_->RevokeLease(12345).code(), absl::StatusCode::kNotFound);
  // TTLs etcd cannot hold, refused here.
  EXPECT_EQ(client_->GrantLease(absl::ZeroDuration()).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->GrantLease(-absl::Seconds(5)).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->GrantLease(absl::InfiniteDuration()).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->GetPrefix("").status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(EtcdClientTest, EndpointsThatAreNotAddressesAreRefused) {
  for (const char* bad : {"", "host", "host:", ":2379", "host:0", "host:65536", "host:-1",
                          "host:12x", "unix:", "unix:relative", "a,b:1", "::1:2379", "host:2379\n",
                          "host:2379\r", "host: 2379", "ftp://host:2379"}) {
    EtcdClient::Options options;
    options.endpoints = {bad};
    EXPECT_EQ(EtcdClient::Connect(options).status().code(), absl::StatusCode::kInvalidArgument)
        << '"' << bad << '"';
  }
  // etcd's own tools take URLs, whose scheme must agree with the TLS.
  EtcdClient::Options url;
  url.endpoints = {"http://127.0.0.1:2379"};
  EXPECT_TRUE(EtcdClient::Connect(url).ok());
  url.endpoints = {"https://127.0.0.1:2379"};
  EXPECT_EQ(EtcdClient::Connect(url).status().code(), absl::StatusCode::kInvalidArgument);
  url.credentials = grpc::SslCredentials(grpc::SslCredentialsOptions());
  EXPECT_TRUE(EtcdClient::Connect(url).ok());
  url.endpoints = {"http://127.0.0.1:2379"};
  EXPECT_EQ(EtcdClient::Connect(url).status().code(), absl::StatusCode::kInvalidArgument);
  EtcdClient::Options none;
  EXPECT_EQ(EtcdClient::Connect(none).status().code(), absl::StatusCode::kInvalidArgument);
  EtcdClient::Options no_time;
  no_time.endpoints = {"127.0.0.1:2379"};
  no_time.timeout = absl::ZeroDuration();
  EXPECT_EQ(EtcdClient::Connect(no_time).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST_F(EtcdClientTest, AMemberThatIsNotThereIsPassedOverAndNamedWhenNoneAnswers) {
  const std::string nobody = "unix:" + dir_ + "/nobody-listens";
  std::unique_ptr<EtcdClient> both = Connect({nobody, etcd_->endpoint()});
  ASSERT_NE(both, nullptr);
  ASSERT_TRUE(both->Put("/m/k", "v").ok());
  EXPECT_EQ(ValueOf("/m/k"), "v");

  std::unique_ptr<EtcdClient> alone = Connect({nobody}, absl::Seconds(2));
  ASSERT_NE(alone, nullptr);
  const absl::Time start = absl::Now();
  auto get = alone->Get("/m/k");
  EXPECT_LT(absl::Now() - start, absl::Seconds(5));
  EXPECT_EQ(get.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_NE(get.status().message().find("nobody-listens"), std::string::npos) << get.status();

  // The member killed: calls fail within their timeout; started again on
  // its data, it has the key, and the same client reaches it.
  etcd_->process().Kill();
  std::unique_ptr<EtcdClient> short_wait = Connect({etcd_->endpoint()}, absl::Seconds(2));
  const absl::Time kill = absl::Now();
  auto dead = short_wait->Get("/m/k");
  EXPECT_FALSE(dead.ok());
  EXPECT_LT(absl::Now() - kill, absl::Seconds(5));
  ASSERT_TRUE(etcd_->Start()) << etcd_->log();
  absl::StatusOr<std::optional<EtcdClient::KeyValue>> back = absl::UnavailableError("");
  for (const absl::Time end = absl::Now() + absl::Seconds(20); absl::Now() < end && !back.ok();) {
    back = short_wait->Get("/m/k");
    if (!back.ok()) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_TRUE(back->has_value());
  EXPECT_EQ((*back)->value, "v");
}

TEST_F(EtcdClientTest, AWatchSeesEveryChangeUnderItsPrefixInOrderAndCanReplayHistory) {
  Seen now;
  auto watch = client_->WatchPrefix("/w/", 0, now.Callbacks());
  ASSERT_TRUE(watch.ok()) << watch.status();
  // The watch is set up on its own thread: a change made before it is, is
  // not "from now". A first key, once seen, marks the start.
  absl::StatusOr<int64_t> first = absl::UnavailableError("");
  for (int i = 0; i < 50 && now.count() == 0; ++i) {
    first = client_->Put("/w/start", "0");
    ASSERT_TRUE(first.ok());
    now.WaitEvents(1, absl::Milliseconds(200));
  }
  ASSERT_GE(now.count(), 1u) << "the watch saw nothing";
  std::this_thread::sleep_for(std::chrono::milliseconds(200));  // a late one of those
  const size_t start = now.count();
  first = client_->Put("/w/start", "0");  // the replay's start
  ASSERT_TRUE(first.ok());
  ASSERT_EQ(now.WaitEvents(start + 1).size(), start + 1);
  ASSERT_TRUE(client_->Put("/w/a", "1").ok());
  ASSERT_TRUE(client_->Put("/x", "outside").ok());
  ASSERT_TRUE(client_->Put("/w/b", "2").ok());
  ASSERT_TRUE(client_->Delete("/w/a").ok());
  ASSERT_TRUE(client_->Put("/w/a", "3").ok());
  const std::vector<std::string> want = {"PUT /w/a=1", "PUT /w/b=2", "DELETE /w/a", "PUT /w/a=3"};
  std::vector<EtcdClient::Event> got = now.WaitEvents(start + 1 + want.size());
  got.erase(got.begin(), got.begin() + static_cast<ptrdiff_t>(start + 1));
  EXPECT_EQ(Describe(got), want);
  for (size_t i = 1; i < got.size(); ++i)
    EXPECT_GT(got[i].kv.mod_revision, got[i - 1].kv.mod_revision);

  // From a revision in the past: the same history again, from the start key.
  Seen past;
  auto replay = client_->WatchPrefix("/w/", *first, past.Callbacks());
  ASSERT_TRUE(replay.ok());
  std::vector<EtcdClient::Event> again = past.WaitEvents(1 + want.size());
  ASSERT_GE(again.size(), 1u);
  EXPECT_EQ(Describe(again).front(), "PUT /w/start=0");
  again.erase(again.begin());
  EXPECT_EQ(Describe(again), want);
  // Destroyed: no callback after, whatever changes.
  watch->reset();
  replay->reset();
  const size_t seen = now.count();
  ASSERT_TRUE(client_->Put("/w/c", "4").ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(now.count(), seen);
  EXPECT_FALSE(now.ended()) << "a destroyed watch is not told it ended";
}

TEST_F(EtcdClientTest, AWatchFromACompactedRevisionEndsWithOutOfRange) {
  absl::StatusOr<int64_t> old = client_->Put("/c/k", "1");
  ASSERT_TRUE(old.ok());
  absl::StatusOr<int64_t> newer = client_->Put("/c/k", "2");
  ASSERT_TRUE(newer.ok());
  ASSERT_TRUE(client_->Compact(*newer).ok());
  Seen seen;
  auto watch = client_->WatchPrefix("/c/", *old, seen.Callbacks());
  ASSERT_TRUE(watch.ok());
  std::optional<absl::Status> end = seen.WaitEnd();
  ASSERT_TRUE(end.has_value()) << "the watch did not end";
  EXPECT_EQ(end->code(), absl::StatusCode::kOutOfRange) << *end;
  EXPECT_EQ(seen.count(), 0u);
  EXPECT_EQ(client_->WatchPrefix("", 0, {}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->WatchPrefix("/c/", -1, {}).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(EtcdClientTest, AWatchWhoseMemberDiesEndsWithUnavailable) {
  Seen seen;
  auto watch = client_->WatchPrefix("/d/", 0, seen.Callbacks());
  ASSERT_TRUE(watch.ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  etcd_->process().Kill();
  std::optional<absl::Status> end = seen.WaitEnd();
  ASSERT_TRUE(end.has_value()) << "the watch did not end with its member";
  EXPECT_EQ(end->code(), absl::StatusCode::kUnavailable) << *end;
}

}  // namespace
}  // namespace ccbeta::cluster
