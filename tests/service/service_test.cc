// Every rpc of ccbeta.v1.Estimators against a real server (in process, on a
// unix socket, with a real SQLite file), through the client library and, for
// the stream protocol, the raw stub.

#include <grpcpp/create_channel.h>
#include <grpcpp/health_check_service_interface.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <set>

#include <atomic>
#include <thread>

#include "absl/synchronization/notification.h"
#include "base/version.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/ccbeta_server.h"
#include "tests/support/last_applied.h"
#include "tests/support/server_fixture.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;
using grpc::StatusCode;
using testing::Spec;

class ServiceTest : public testing::ServerFixture {
 protected:
  ServiceTest() : ServerFixture("svc") {}
  void SetUp() override {
    ServerFixture::SetUp();
    options_.limits.max_entries_per_table = 1 << 20;
    options_.limits.max_tables = 8;
    StartServer();
  }
};

bool SameEntries(const std::vector<v1::Entry>& a, const std::vector<v1::Entry>& b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (a[i].SerializeAsString() != b[i].SerializeAsString()) return false;
  }
  return true;
}

// A raw Update stream, to test the protocol itself.
class RawStream {
 public:
  explicit RawStream(v1::Estimators::StubInterface* stub) : stream_(stub->Update(&context_)) {}
  bool Open(const std::string& producer, bool durable = false) {
    v1::UpdateRequest r;
    r.mutable_open()->set_producer_id(producer);
    r.mutable_open()->set_ack_when_durable(durable);
    return stream_->Write(r);
  }
  bool Batch(uint64_t seq, const std::string& table, std::vector<uint64_t> keys,
             std::vector<double> values) {
    v1::UpdateRequest r;
    r.mutable_batch()->set_seq(seq);
    r.mutable_batch()->set_table(table);
    for (uint64_t k : keys) r.mutable_batch()->add_keys(k);
    for (double v : values) r.mutable_batch()->add_values(v);
    return stream_->Write(r);
  }
  // The next response that is not a bare durability reply.
  bool Next(v1::UpdateResponse* out) {
    while (stream_->Read(out)) {
      if (out->kind_case() != v1::UpdateResponse::KIND_NOT_SET) return true;
    }
    return false;
  }
  grpc::Status Finish() {
    stream_->WritesDone();
    v1::UpdateResponse ignored;
    while (stream_->Read(&ignored)) {
    }
    return stream_->Finish();
  }
  grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>* get() {
    return stream_.get();
  }

 private:
  grpc::ClientContext context_;
  std::unique_ptr<grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>> stream_;
};

TEST_F(ServiceTest, GetServerInfoGivesTheVersionRevisionAndUptime) {
  absl::StatusOr<v1::ServerInfo> info = client_->GetServerInfo();
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_EQ(info->version(), Version());
  EXPECT_EQ(info->revision(), Revision());
  EXPECT_GE(info->uptime_seconds(), 0.0);
  EXPECT_LT(info->uptime_seconds(), 3600.0);
  absl::SleepFor(absl::Milliseconds(20));
  EXPECT_GT(client_->GetServerInfo()->uptime_seconds(), info->uptime_seconds());
}

TEST_F(ServiceTest, CreateTableSucceedsAndIsIdempotent) {
  absl::StatusOr<v1::Table> t = client_->CreateTable(Spec("q"));
  ASSERT_TRUE(t.ok()) << t.status();
  EXPECT_EQ(t->entries(), 64u);
  EXPECT_TRUE(t->rule().has_ccbeta());
  EXPECT_EQ(t->rule().ccbeta().k(), 0.9);  // unset parameters take the paper's values
  // Same again, with the defaults now spelled out: identical, so OK.
  v1::Table explicit_defaults = Spec("q");
  explicit_defaults.mutable_rule()->mutable_ccbeta()->set_k(0.9);
  EXPECT_TRUE(client_->CreateTable(explicit_defaults).ok());
  v1::Table different = Spec("q");
  different.mutable_rule()->mutable_fixed()->set_beta(0.1);
  EXPECT_EQ(client_->CreateTable(different).status().code(), absl::StatusCode::kAlreadyExists);
  EXPECT_EQ(client_->ListTables()->size(), 1u);
}

TEST_F(ServiceTest, CreateTableRejectsBadRequestsWithSpecificCodes) {
  v1::Table bad_name = Spec("Bad Name");
  EXPECT_EQ(client_->CreateTable(bad_name).status().code(), absl::StatusCode::kInvalidArgument);
  v1::Table bad_k = Spec("k");
  bad_k.mutable_rule()->mutable_ccbeta()->set_k(1.5);
  absl::StatusOr<v1::Table> r = client_->CreateTable(bad_k);
  EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(r.status().message().find("k must"), absl::string_view::npos);
  v1::Table bad_beta = Spec("b");
  bad_beta.mutable_rule()->mutable_fixed()->set_beta(0);
  EXPECT_EQ(client_->CreateTable(bad_beta).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->CreateTable(Spec("z", {4, 0})).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->CreateTable(Spec("e", {})).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->CreateTable(Spec("big", {1 << 20, 2})).status().code(),
            absl::StatusCode::kResourceExhausted);
  v1::Table nan = Spec("n");
  nan.set_initial_estimate(std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(client_->CreateTable(nan).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(client_->ListTables()->empty());  // nothing was created
}

TEST_F(ServiceTest, GetListDeleteReset) {
  EXPECT_EQ(client_->GetTable("q").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(client_->DeleteTable("q").code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(client_->ResetTable("q").status().code(), absl::StatusCode::kNotFound);
  ASSERT_TRUE(client_->CreateTable(Spec("b")).ok());
  ASSERT_TRUE(client_->CreateTable(Spec("a", {3})).ok());
  absl::StatusOr<std::vector<v1::Table>> list = client_->ListTables();
  ASSERT_EQ(list->size(), 2u);
  EXPECT_EQ((*list)[0].name(), "a");
  EXPECT_EQ((*list)[1].entries(), 64u);

  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("p"));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  ASSERT_TRUE(s.Batch(1, "a", {0, 1, 2}, {1, 2, 3}));
  ASSERT_TRUE(s.Next(&r));
  EXPECT_EQ(client_->GetTable("a")->total_updates(), 3u);
  absl::StatusOr<v1::Table> reset = client_->ResetTable("a");
  ASSERT_TRUE(reset.ok());
  EXPECT_EQ(reset->total_updates(), 0u);
  EXPECT_EQ((*client_->Lookup("a", std::vector<uint64_t>{1}))[0].count(), 0u);
  EXPECT_TRUE(client_->DeleteTable("a").ok());
  EXPECT_EQ(client_->GetTable("a").status().code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(s.Finish().ok());
}

TEST_F(ServiceTest, UpdateAppliesAndReportsPerKeyResults) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("robot/q"));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  ASSERT_TRUE(r.has_opened());
  EXPECT_EQ(r.opened().last_applied_seq(), 0u);
  ASSERT_TRUE(s.Batch(1, "q", {5, 5}, {0.5, 0.7}));
  ASSERT_TRUE(s.Next(&r));
  ASSERT_TRUE(r.has_result());
  const v1::BatchResult& b = r.result();
  EXPECT_EQ(b.seq(), 1u);
  EXPECT_EQ(b.error_code(), 0);
  ASSERT_EQ(b.estimates_size(), 2);
  // First update beta = 1; second cc = 1/sqrt(1.9) (see the rule tests).
  EXPECT_EQ(b.estimates(0), 0.5);
  EXPECT_EQ(b.betas(0), 1.0);
  EXPECT_NEAR(b.betas(1), 1 / std::sqrt(1.9), 1e-12);
  EXPECT_NEAR(b.ccs(1), 1 / std::sqrt(1.9), 1e-12);
  EXPECT_EQ(b.counts(1), 2u);
  std::vector<v1::Entry> e = *client_->Lookup("q", std::vector<uint64_t>{5});
  EXPECT_EQ(e[0].estimate(), b.estimates(1));
  EXPECT_EQ(e[0].count(), 2u);
  EXPECT_TRUE(s.Finish().ok());
}

TEST_F(ServiceTest, UpdateDuplicatesGapsAndBadBatchesChangeNothing) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("p"));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  ASSERT_TRUE(s.Batch(1, "q", {1, 2}, {1.0, 2.0}));
  ASSERT_TRUE(s.Next(&r));
  const std::vector<v1::Entry> before = All("q");

  ASSERT_TRUE(s.Batch(1, "q", {1, 2}, {9.0, 9.0}));  // a resend
  ASSERT_TRUE(s.Next(&r));
  EXPECT_TRUE(r.result().duplicate());
  EXPECT_EQ(r.result().estimates_size(), 0);

  struct Bad {
    uint64_t seq;
    std::string table;
    std::vector<uint64_t> keys;
    std::vector<double> values;
    int code;
    const char* names;
  };
  const double nan = std::numeric_limits<double>::quiet_NaN();
  const double inf = std::numeric_limits<double>::infinity();
  const std::vector<Bad> bad = {
      {3, "q", {1}, {1.0}, static_cast<int>(StatusCode::OUT_OF_RANGE), "expected seq 2"},
      {2, "q", {1, 2, 3}, {1.0, nan, 3.0}, static_cast<int>(StatusCode::INVALID_ARGUMENT),
       "index 1"},
      {2, "q", {1, 2}, {-inf, 1.0}, static_cast<int>(StatusCode::INVALID_ARGUMENT), "index 0"},
      {2, "q", {1, 64}, {1.0, 1.0}, static_cast<int>(StatusCode::OUT_OF_RANGE), "index 1"},
      {2, "q", {1, 2}, {1.0}, static_cast<int>(StatusCode::INVALID_ARGUMENT), "differ"},
      {2, "nope", {1}, {1.0}, static_cast<int>(StatusCode::NOT_FOUND), "nope"},
  };
  for (const Bad& b : bad) {
    ASSERT_TRUE(s.Batch(b.seq, b.table, b.keys, b.values));
    ASSERT_TRUE(s.Next(&r)) << b.names;
    EXPECT_EQ(r.result().error_code(), b.code) << b.names;
    EXPECT_NE(r.result().error_message().find(b.names), std::string::npos)
        << r.result().error_message();
    EXPECT_EQ(r.result().estimates_size(), 0);
  }
  EXPECT_TRUE(SameEntries(All("q"), before));
  EXPECT_EQ(client_->GetTable("q")->total_updates(), 2u);
  // The stream is still open, and seq 2 was never consumed.
  ASSERT_TRUE(s.Batch(2, "q", {3}, {4.0}));
  ASSERT_TRUE(s.Next(&r));
  EXPECT_EQ(r.result().error_code(), 0);
  EXPECT_EQ(r.result().counts(0), 1u);
  EXPECT_TRUE(s.Finish().ok());
}

TEST_F(ServiceTest, UpdateProtocolViolationsEndTheStream) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  {
    RawStream s(client_->stub());
    ASSERT_TRUE(s.Batch(1, "q", {1}, {1.0}));  // no open first
    EXPECT_EQ(s.Finish().error_code(), StatusCode::FAILED_PRECONDITION);
  }
  {
    RawStream s(client_->stub());
    ASSERT_TRUE(s.Open("p"));
    ASSERT_TRUE(s.Open("p"));
    EXPECT_EQ(s.Finish().error_code(), StatusCode::FAILED_PRECONDITION);
  }
  {
    RawStream s(client_->stub());
    ASSERT_TRUE(s.Open(""));
    EXPECT_EQ(s.Finish().error_code(), StatusCode::INVALID_ARGUMENT);
  }
  {
    RawStream s(client_->stub());
    v1::UpdateRequest empty;
    ASSERT_TRUE(s.get()->Write(empty));
    EXPECT_EQ(s.Finish().error_code(), StatusCode::INVALID_ARGUMENT);
  }
  EXPECT_EQ(client_->GetTable("q")->total_updates(), 0u);
}

TEST_F(ServiceTest, ANewerStreamForTheSameProducerAbortsTheOlder) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  RawStream old_stream(client_->stub());
  ASSERT_TRUE(old_stream.Open("p"));
  v1::UpdateResponse r;
  ASSERT_TRUE(old_stream.Next(&r));
  ASSERT_TRUE(old_stream.Batch(1, "q", {1}, {1.0}));
  ASSERT_TRUE(old_stream.Next(&r));
  RawStream newer(client_->stub());
  ASSERT_TRUE(newer.Open("p"));
  ASSERT_TRUE(newer.Next(&r));
  EXPECT_EQ(r.opened().last_applied_seq(), 1u);  // resume after what the old one applied
  EXPECT_EQ(old_stream.Finish().error_code(), StatusCode::ABORTED);
  ASSERT_TRUE(newer.Batch(2, "q", {1}, {1.0}));
  ASSERT_TRUE(newer.Next(&r));
  EXPECT_EQ(r.result().error_code(), 0);
  EXPECT_TRUE(newer.Finish().ok());
}

TEST_F(ServiceTest, DurableSeqAdvancesAndDurableModeHoldsReplies) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  {
    RawStream s(client_->stub());
    ASSERT_TRUE(s.Open("fast"));
    v1::UpdateResponse r;
    ASSERT_TRUE(s.Next(&r));
    ASSERT_TRUE(s.Batch(1, "q", {1}, {1.0}));
    // Read until a response reports seq 1 durable (a bare durability reply
    // or the result itself); bounded by the stream's own deadline-free
    // reads, the committer commits within milliseconds.
    bool durable = false;
    for (int i = 0; i < 100 && !durable; ++i) {
      ASSERT_TRUE(s.get()->Read(&r));
      durable = r.durable_seq() >= 1;
    }
    EXPECT_TRUE(durable);
    EXPECT_TRUE(s.Finish().ok());
  }
  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("careful", /*durable=*/true));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  for (uint64_t seq = 1; seq <= 5; ++seq) {
    ASSERT_TRUE(s.Batch(seq, "q", {seq}, {1.0}));
    ASSERT_TRUE(s.Next(&r));
    EXPECT_EQ(r.result().seq(), seq);
    EXPECT_GE(r.durable_seq(), seq);  // held until durable
  }
  EXPECT_TRUE(s.Finish().ok());
  absl::StatusOr<uint64_t> synced = client_->Sync("careful");
  ASSERT_TRUE(synced.ok());
  EXPECT_EQ(*synced, 5u);
}

TEST_F(ServiceTest, LookupScanAndTheirErrors) {
  ASSERT_TRUE(client_->CreateTable(Spec("big", {10000})).ok());
  EXPECT_EQ(client_->Lookup("none", std::vector<uint64_t>{1}).status().code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(client_->Lookup("big", std::vector<uint64_t>{1, 10000}).status().code(),
            absl::StatusCode::kOutOfRange);
  std::vector<v1::Entry> e = *client_->Lookup("big", std::vector<uint64_t>{7, 7, 3});
  ASSERT_EQ(e.size(), 3u);
  EXPECT_EQ(e[2].key(), 3u);
  int pages = 0;
  uint64_t seen = 0, next = 9000;
  ASSERT_TRUE(client_
                  ->Scan("big", 9000, 0,
                         [&](const v1::ScanResponse& page) {
                           ++pages;
                           for (const v1::Entry& entry : page.entries()) {
                             EXPECT_EQ(entry.key(), next++);
                             ++seen;
                           }
                         })
                  .ok());
  EXPECT_EQ(seen, 1000u);
  seen = 0;
  ASSERT_TRUE(client_->Scan("big", 0, 0, [&](const v1::ScanResponse& p) {
                seen += p.entries_size();
                ++pages;
              }).ok());
  EXPECT_EQ(seen, 10000u);
  EXPECT_GE(pages, 1 + 3);  // 10,000 entries come in pages of at most 4,096
  ASSERT_TRUE(client_->Scan("big", 10, 5, [&](const v1::ScanResponse& p) {
                EXPECT_EQ(p.entries_size(), 5);
              }).ok());
  EXPECT_EQ(client_->Scan("big", 10000, 0, [](const v1::ScanResponse&) {}).code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(client_->Scan("none", 0, 0, [](const v1::ScanResponse&) {}).code(),
            absl::StatusCode::kNotFound);
}

TEST_F(ServiceTest, WatchSendsTheStateThenOnlyChanges) {
  ASSERT_TRUE(client_->CreateTable(Spec("q", {200})).ok());
  v1::WatchRequest request;
  request.set_table("q");
  request.add_keys(3);
  request.add_keys(150);
  request.set_min_interval_ms(10);
  std::vector<v1::WatchResponse> got;
  absl::Notification first;
  std::thread watcher([&] {
    EXPECT_TRUE(client_
                    ->Watch(request, absl::Seconds(30),
                            [&](const v1::WatchResponse& r) {
                              got.push_back(r);
                              if (got.size() == 1) first.Notify();
                              return got.size() < 2;
                            })
                    .ok());
  });
  ASSERT_TRUE(first.WaitForNotificationWithTimeout(absl::Seconds(30)));
  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("p"));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  ASSERT_TRUE(s.Batch(1, "q", {150, 151, 150}, {1, 1, 2}));  // 151 is not watched
  ASSERT_TRUE(s.Next(&r));
  watcher.join();
  ASSERT_EQ(got.size(), 2u);
  EXPECT_EQ(got[0].entries_size(), 2);
  ASSERT_EQ(got[1].entries_size(), 1);  // coalesced: key 150 once, at its latest state
  EXPECT_EQ(got[1].entries(0).key(), 150u);
  EXPECT_EQ(got[1].entries(0).count(), 2u);
  EXPECT_TRUE(s.Finish().ok());

  v1::WatchRequest missing;
  missing.set_table("none");
  EXPECT_EQ(client_->Watch(missing, absl::Seconds(5), [](const v1::WatchResponse&) {
              return true;
            }).code(),
            absl::StatusCode::kNotFound);
}

TEST_F(ServiceTest, WatchEndsWithNotFoundWhenItsTableIsDeleted) {
  ASSERT_TRUE(client_->CreateTable(Spec("q", {100})).ok());
  v1::WatchRequest request;
  request.set_table("q");
  request.set_min_interval_ms(10);
  absl::Notification first;
  absl::Status ended;
  int responses = 0;
  std::thread watcher([&] {
    ended = client_->Watch(request, absl::Seconds(60), [&](const v1::WatchResponse&) {
      if (++responses == 1) first.Notify();
      return true;  // follows until the server ends it
    });
  });
  ASSERT_TRUE(first.WaitForNotificationWithTimeout(absl::Seconds(30)));
  ASSERT_TRUE(client_->DeleteTable("q").ok());
  watcher.join();
  EXPECT_EQ(ended.code(), absl::StatusCode::kNotFound) << ended;
  EXPECT_EQ(responses, 1);
}

// Applies batches that each update every key of `table` once, one batch at
// a time, until `stop` (or `max_batches`): in any consistent view of the
// table every entry then has the same count.
class EveryKeyWriter {
 public:
  EveryKeyWriter(v1::Estimators::StubInterface* stub, std::string table, uint64_t keys,
                 int max_batches)
      : thread_([this, stub, table, keys, max_batches] {
          RawStream s(stub);
          v1::UpdateResponse r;
          if (!s.Open("writer") || !s.Next(&r)) return;
          std::vector<uint64_t> all(keys);
          for (uint64_t k = 0; k < keys; ++k) all[k] = k;
          const std::vector<double> values(keys, 1.0);
          for (int seq = 1; seq <= max_batches && !stop_.load(); ++seq) {
            if (!s.Batch(seq, table, all, values) || !s.Next(&r) || !r.has_result() ||
                r.result().error_code() != 0) {
              return;
            }
            applied_.store(seq);
          }
          s.Finish().IgnoreError();
        }) {}
  ~EveryKeyWriter() { Stop(); }
  void Stop() {
    stop_.store(true);
    if (thread_.joinable()) thread_.join();
  }
  int applied() const { return applied_.load(); }

 private:
  std::atomic<bool> stop_{false};
  std::atomic<int> applied_{0};
  std::thread thread_;
};

TEST_F(ServiceTest, EachScanPageIsASnapshotWhileWritesRun) {
  // Two full pages of 4,096 entries and a part: every batch changes every
  // entry, so a page read while a batch was half applied would show counts
  // that differ.
  constexpr uint64_t kKeys = 10000;
  ASSERT_TRUE(client_->CreateTable(Spec("q", {kKeys})).ok());
  EveryKeyWriter writer(client_->stub(), "q", kKeys, 100000);
  int scans = 0, pages = 0, torn = 0;
  std::set<uint64_t> counts_seen;
  for (; scans < 200 && (scans < 20 || counts_seen.size() < 10); ++scans) {
    ASSERT_TRUE(client_->Scan("q", 0, 0, [&](const v1::ScanResponse& page) {
                  ++pages;
                  if (page.entries_size() == 0) return;
                  const uint64_t count = page.entries(0).count();
                  counts_seen.insert(count);
                  for (const v1::Entry& e : page.entries()) torn += e.count() != count;
                }).ok());
  }
  const int applied = writer.applied();
  writer.Stop();
  EXPECT_EQ(torn, 0) << "entries of one page at different counts";
  EXPECT_EQ(pages, 3 * scans);
  // The scans really ran while the writes did: they saw many states.
  EXPECT_GE(counts_seen.size(), 10u) << applied << " batches applied over " << scans << " scans";
}

TEST_F(ServiceTest, BackupIsAnOnlineConsistentCopyWhileWritesRun) {
  constexpr uint64_t kKeys = 4096;
  ASSERT_TRUE(client_->CreateTable(Spec("q", {kKeys})).ok());
  EveryKeyWriter writer(client_->stub(), "q", kKeys, 100000);
  // Backups while the writer runs, each after more batches were applied.
  std::vector<int> applied_before;
  for (int b = 0; b < 5; ++b) {
    const int want = writer.applied() + 5;
    for (int i = 0; i < 3000 && writer.applied() < want; ++i) {
      absl::SleepFor(absl::Milliseconds(10));
    }
    applied_before.push_back(writer.applied());
    absl::StatusOr<uint64_t> bytes = client_->Backup(absl::StrCat("online", b, ".db"));
    ASSERT_TRUE(bytes.ok()) << bytes.status();
  }
  writer.Stop();
  ASSERT_GT(writer.applied(), applied_before.back()) << "the writes went on past the last backup";
  client_.reset();
  ASSERT_TRUE(server_->Shutdown().ok());
  server_.reset();
  // Each copy is one cut: every entry at one count, and the producer's
  // last_applied the same batch (the rows and the producer in one commit).
  uint64_t previous = 0;
  for (int b = 0; b < 5; ++b) {
    SCOPED_TRACE(b);
    options_.db = (dir_ / "backups" / absl::StrCat("online", b, ".db")).string();
    ASSERT_NO_FATAL_FAILURE(StartServer());
    const std::vector<v1::Entry> entries = All("q");
    ASSERT_EQ(entries.size(), kKeys);
    const uint64_t last = testing::LastApplied(client_->stub(), "writer");
    // Later copies hold later cuts (the committer runs every 5 ms).
    EXPECT_GE(last, previous);
    previous = last;
    int off = 0;
    for (const v1::Entry& e : entries) off += e.count() != last;
    EXPECT_EQ(off, 0) << "entries not at the producer's last_applied " << last;
    client_.reset();
    ASSERT_TRUE(server_->Shutdown().ok());
    server_.reset();
  }
  EXPECT_GT(previous, 0u) << "the last copy holds none of the writes";
}

TEST_F(ServiceTest, AWholeTableWatchOfTheLargestAllowedTableComesInPages) {
  // 2^20 entries, the default cap for a whole-table Watch: its first state
  // is ~40 MiB of protobuf, over the 16 MiB a message may hold.
  constexpr uint64_t kEntries = uint64_t{1} << 20;
  ASSERT_TRUE(client_->CreateTable(Spec("huge", {static_cast<uint32_t>(kEntries)})).ok());
  v1::WatchRequest request;
  request.set_table("huge");
  request.set_min_interval_ms(10);
  uint64_t first_state = 0, first_pages = 0, next_key = 0;
  bool in_first = true, ordered = true, small_pages = true;
  std::vector<v1::WatchResponse> after;
  absl::Notification first_done;
  std::thread watcher([&] {
    const absl::Status s = client_->Watch(request, absl::Seconds(120),
                                          [&](const v1::WatchResponse& r) {
      if (!in_first) {
        after.push_back(r);
        return false;
      }
      ++first_pages;
      if (r.entries_size() > 4096) small_pages = false;
      for (const v1::Entry& e : r.entries()) {
        if (e.key() != next_key++) ordered = false;
      }
      first_state += r.entries_size();
      if (!r.more()) {
        in_first = false;
        first_done.Notify();
      }
      return true;
    });
    EXPECT_TRUE(s.ok()) << s;
  });
  ASSERT_TRUE(first_done.WaitForNotificationWithTimeout(absl::Seconds(120)));
  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("p"));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  ASSERT_TRUE(s.Batch(1, "huge", {kEntries - 1}, {3.0}));
  ASSERT_TRUE(s.Next(&r));
  watcher.join();
  EXPECT_EQ(first_state, kEntries);
  EXPECT_TRUE(ordered) << "every key once, in order";
  EXPECT_TRUE(small_pages) << "no page over 4,096 entries";
  EXPECT_EQ(first_pages, kEntries / 4096);
  ASSERT_EQ(after.size(), 1u);
  ASSERT_EQ(after[0].entries_size(), 1);
  EXPECT_EQ(after[0].entries(0).key(), kEntries - 1);
  EXPECT_FALSE(after[0].more());
  EXPECT_TRUE(s.Finish().ok());
}

TEST_F(ServiceTest, BackupWritesALoadableCopyInsideTheFolderOnly) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("p"));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  ASSERT_TRUE(s.Batch(1, "q", {1, 2, 3}, {1, 2, 3}));
  ASSERT_TRUE(s.Next(&r));
  EXPECT_TRUE(s.Finish().ok());
  ASSERT_TRUE(client_->Sync("p").ok());

  absl::StatusOr<uint64_t> bytes = client_->Backup("snap.db");
  ASSERT_TRUE(bytes.ok()) << bytes.status();
  EXPECT_EQ(*bytes, fs::file_size(dir_ / "backups" / "snap.db"));
  EXPECT_EQ(client_->Backup("snap.db").status().code(), absl::StatusCode::kAlreadyExists);
  for (const char* escape : {"", "../x.db", "/tmp/x.db", "a/../../x.db", "nodir/x.db"}) {
    EXPECT_EQ(client_->Backup(escape).status().code(), absl::StatusCode::kInvalidArgument)
        << escape;
  }
  fs::create_symlink(dir_, dir_ / "backups" / "link");
  EXPECT_EQ(client_->Backup("link/x.db").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_FALSE(fs::exists(dir_ / "x.db"));

  // The copy serves as a database of its own.
  const std::vector<v1::Entry> live = All("q");
  client_.reset();
  ASSERT_TRUE(server_->Shutdown().ok());
  server_.reset();
  options_.db = (dir_ / "backups" / "snap.db").string();
  StartServer();
  EXPECT_TRUE(SameEntries(All("q"), live));
}

TEST_F(ServiceTest, BackupIsRefusedWithoutABackupDir) {
  client_.reset();
  server_.reset();
  options_.backup_dir.clear();
  StartServer();
  EXPECT_EQ(client_->Backup("x.db").status().code(), absl::StatusCode::kFailedPrecondition);
}

TEST_F(ServiceTest, HealthIsServing) {
  // grpc.health.v1.Health/Check of the server as a whole.
  absl::StatusOr<std::string> health = Client::Connect(options_.listen)->Health();
  ASSERT_TRUE(health.ok()) << health.status();
  EXPECT_EQ(*health, "SERVING");
}

TEST_F(ServiceTest, RestartKeepsEveryEntryBitForBit) {
  v1::Table spec = Spec("q", {256, 4});
  ASSERT_TRUE(client_->CreateTable(spec).ok());
  v1::Table fixed = Spec("f", {100});
  fixed.mutable_rule()->mutable_fixed()->set_beta(0.3);
  ASSERT_TRUE(client_->CreateTable(fixed).ok());
  {
    UpdateStream::Options o;
    o.producer_id = "robot";
    std::atomic<int> results{0};
    auto stream = *UpdateStream::Open(client_->stub(), o,
                                      [&](const UpdateStream::Result& r) {
                                        EXPECT_TRUE(r.status.ok()) << r.status;
                                        ++results;
                                      });
    uint64_t x = 12345;
    for (int i = 0; i < 20000; ++i) {
      x = x * 6364136223846793005u + 1442695040888963407u;
      ASSERT_TRUE(stream->Add(i % 3 ? "q" : "f", (x >> 33) % (i % 3 ? 1024 : 100),
                              static_cast<double>(x >> 11) * 0x1.0p-53)
                      .ok());
    }
    ASSERT_TRUE(stream->Drain(absl::Seconds(60), /*durable=*/true).ok());
    EXPECT_GT(results.load(), 0);
  }
  const std::vector<v1::Entry> q = All("q"), f = All("f");
  const v1::Table before = *client_->GetTable("q");
  RestartServer();
  EXPECT_TRUE(SameEntries(All("q"), q));
  EXPECT_TRUE(SameEntries(All("f"), f));
  EXPECT_EQ(client_->GetTable("q")->SerializeAsString(), before.SerializeAsString());
}

}  // namespace
}  // namespace ccbeta

namespace ccbeta {
namespace {

TEST_F(ServiceTest, OversizedMessageEndsTheStreamWithResourceExhausted) {
  client_.reset();
  server_.reset();
  options_.max_message_bytes = 64 << 10;
  StartServer();
  ASSERT_TRUE(client_->CreateTable(Spec("q", {100000})).ok());
  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("p"));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  std::vector<uint64_t> keys(20000, 1);  // ~200 KB packed
  std::vector<double> values(20000, 1.0);
  s.Batch(1, "q", keys, values);
  EXPECT_EQ(s.Finish().error_code(), StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_EQ(client_->GetTable("q")->total_updates(), 0u);
}

TEST_F(ServiceTest, ShutdownFlushesOpenStreamsAndKeepsWhatTheyApplied) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  RawStream s(client_->stub());
  ASSERT_TRUE(s.Open("p"));
  v1::UpdateResponse r;
  ASSERT_TRUE(s.Next(&r));
  for (uint64_t seq = 1; seq <= 20; ++seq) ASSERT_TRUE(s.Batch(seq, "q", {seq % 64}, {1.0}));
  int results = 0;
  uint64_t durable = 0;
  while (results < 20 && s.get()->Read(&r)) {
    if (r.has_result()) ++results;
    durable = std::max(durable, r.durable_seq());
  }
  ASSERT_EQ(results, 20);
  ASSERT_TRUE(server_->Shutdown().ok());
  // The stream is told to reconnect, after a last durability reply.
  while (s.get()->Read(&r)) durable = std::max(durable, r.durable_seq());
  EXPECT_EQ(durable, 20u);
  EXPECT_EQ(s.get()->Finish().error_code(), StatusCode::UNAVAILABLE);
  server_.reset();
  StartServer();
  RawStream again(client_->stub());
  ASSERT_TRUE(again.Open("p"));
  ASSERT_TRUE(again.Next(&r));
  EXPECT_EQ(r.opened().last_applied_seq(), 20u);
  EXPECT_EQ(r.durable_seq(), 20u);
  EXPECT_TRUE(again.Finish().ok());
}

TEST_F(ServiceTest, RestoreWritesFullStatesAndRejectsBadOnesWhole) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  std::vector<v1::Entry> entries(2);
  entries[0].set_key(3);
  entries[0].set_estimate(0.25);
  entries[0].set_beta(0.5);
  entries[0].set_count(7);
  entries[1].set_key(9);
  entries[1].set_count(2);
  for (v1::Entry& e : entries) {
    for (double v : {1.5, -0.5, 1.0}) e.add_rule_state(v);
  }
  absl::StatusOr<uint64_t> n = client_->Restore("q", entries);
  ASSERT_TRUE(n.ok()) << n.status();
  EXPECT_EQ(*n, 2u);
  std::vector<v1::Entry> got = *client_->Lookup("q", std::vector<uint64_t>{3, 9});
  EXPECT_EQ(got[0].SerializeAsString(), entries[0].SerializeAsString());
  EXPECT_EQ(client_->GetTable("q")->total_updates(), 9u);

  const std::vector<v1::Entry> before = All("q");
  std::vector<v1::Entry> bad = entries;
  bad[1].set_estimate(std::numeric_limits<double>::quiet_NaN());
  EXPECT_EQ(client_->Restore("q", bad).status().code(), absl::StatusCode::kInvalidArgument);
  bad = entries;
  bad[1].set_key(64);
  EXPECT_EQ(client_->Restore("q", bad).status().code(), absl::StatusCode::kOutOfRange);
  bad = entries;
  bad[0].clear_rule_state();
  EXPECT_EQ(client_->Restore("q", bad).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(client_->Restore("none", entries).status().code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(SameEntries(All("q"), before));
  // Restored entries are durable and survive a restart.
  RestartServer();
  EXPECT_TRUE(SameEntries(All("q"), before));
}

}  // namespace
}  // namespace ccbeta

namespace ccbeta {
namespace {

// A learner's batches, the same every time: batch j of 8 pairs into [16, 4].
void LearnerBatch(int j, std::vector<uint64_t>& keys, std::vector<double>& values) {
  keys.clear();
  values.clear();
  for (int i = 0; i < 8; ++i) {
    keys.push_back(static_cast<uint64_t>((j * 7 + i * 13) % 64));
    values.push_back(std::sin(j * 0.37 + i) + (j > 60 ? 1.0 : 0.0));
  }
}

TEST_F(ServiceTest, LockstepStreamAppliesEachBatchOnceAcrossARestart) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  // Its own client: the channel reconnects after the restart.
  auto own = Client::Connect(options_.listen);
  LockstepStream::Options o;
  o.producer_id = "stumpy/q";
  o.initial_backoff = absl::Milliseconds(5);
  auto stream = *LockstepStream::Open(own.get(), o);
  EstimatorTable replay = *EstimatorTable::Create(64, *CcBetaRule::Create({}), 0.0);
  std::vector<uint64_t> keys;
  std::vector<double> values;
  for (int j = 1; j <= 120; ++j) {
    if (j == 61) RestartServer();
    LearnerBatch(j, keys, values);
    absl::StatusOr<UpdateStream::Result> r = stream->Apply("q", keys, values);
    ASSERT_TRUE(r.ok()) << "batch " << j << ": " << r.status();
    EXPECT_EQ(r->seq, static_cast<uint64_t>(j));
    EXPECT_FALSE(r->result_lost);
    std::vector<double> want(keys.size()), betas(keys.size()), ccs(keys.size());
    std::vector<uint64_t> counts(keys.size());
    ASSERT_TRUE(replay
                    .Apply(keys, values,
                           {absl::MakeSpan(want), absl::MakeSpan(betas), absl::MakeSpan(ccs),
                            absl::MakeSpan(counts)})
                    .ok());
    for (size_t i = 0; i < keys.size(); ++i) {
      ASSERT_EQ(r->estimates[i], want[i]) << "batch " << j << " pair " << i;
    }
  }
  EXPECT_EQ(stream->reconnects(), 1u);
  ASSERT_TRUE(stream->Sync().ok());
  EXPECT_EQ(stream->durable_seq(), 120u);
  EXPECT_EQ(client_->GetTable("q")->total_updates(), 120u * 8);
  RestartServer();
  const std::vector<v1::Entry> after = All("q");
  for (uint64_t k = 0; k < 64; ++k) EXPECT_EQ(after[k].estimate(), replay.entry(k).estimate);
}

TEST_F(ServiceTest, LockstepStreamRejectsBadBatchesWithoutUsingASeq) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  LockstepStream::Options o;
  o.producer_id = "p";
  auto stream = *LockstepStream::Open(client_.get(), o);
  const uint64_t key = 3, far = 64;
  const double one = 1.0, nan = std::nan("");
  ASSERT_TRUE(stream->Apply("q", {&key, 1}, {&one, 1}).ok());
  EXPECT_EQ(stream->Apply("nope", {&key, 1}, {&one, 1}).status().code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(stream->Apply("q", {&far, 1}, {&one, 1}).status().code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(stream->Apply("q", {&key, 1}, {&nan, 1}).status().code(),
            absl::StatusCode::kInvalidArgument);
  absl::StatusOr<UpdateStream::Result> r = stream->Apply("q", {&key, 1}, {&one, 1});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->seq, 2u);
  EXPECT_EQ(r->counts[0], 2u);
  EXPECT_EQ(client_->GetTable("q")->total_updates(), 2u);
  EXPECT_EQ(LockstepStream::Open(client_.get(), {}).status().code(),
            absl::StatusCode::kInvalidArgument);
}

TEST_F(ServiceTest, LockstepStreamIsAbortedWhenAnotherTakesItsProducer) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  LockstepStream::Options o;
  o.producer_id = "p";
  auto first = *LockstepStream::Open(client_.get(), o);
  auto second = *LockstepStream::Open(client_.get(), o);
  const uint64_t key = 1;
  const double one = 1.0;
  ASSERT_TRUE(first->Apply("q", {&key, 1}, {&one, 1}).ok());
  absl::StatusOr<UpdateStream::Result> taken = second->Apply("q", {&key, 1}, {&one, 1});
  ASSERT_TRUE(taken.ok()) << taken.status();
  EXPECT_EQ(taken->seq, 2u);
  const absl::Status aborted = first->Apply("q", {&key, 1}, {&one, 1}).status();
  EXPECT_EQ(aborted.code(), absl::StatusCode::kAborted);
  // For good: a retry would open a session that ends the second's, and the
  // two would take the producer from each other in turn.
  EXPECT_EQ(first->Apply("q", {&key, 1}, {&one, 1}).status(), aborted);
  EXPECT_EQ(first->Sync(), aborted);
  absl::StatusOr<UpdateStream::Result> after = second->Apply("q", {&key, 1}, {&one, 1});
  ASSERT_TRUE(after.ok()) << after.status();
  EXPECT_EQ(after->seq, 3u);
  EXPECT_EQ(second->reconnects(), 0u);
  EXPECT_EQ(client_->GetTable("q")->total_updates(), 3u);
}

TEST_F(ServiceTest, LockstepStreamGivesUpWhenTheServerStaysAway) {
  ASSERT_TRUE(client_->CreateTable(Spec("q")).ok());
  auto own = Client::Connect(options_.listen);
  LockstepStream::Options o;
  o.producer_id = "p";
  o.timeout = absl::Milliseconds(300);
  o.initial_backoff = absl::Milliseconds(10);
  o.max_backoff = absl::Milliseconds(50);
  auto stream = *LockstepStream::Open(own.get(), o);
  const uint64_t key = 1;
  const double one = 1.0;
  ASSERT_TRUE(stream->Apply("q", {&key, 1}, {&one, 1}).ok());
  client_.reset();
  ASSERT_TRUE(server_->Shutdown().ok());
  server_.reset();
  const absl::Time start = absl::Now();
  EXPECT_EQ(stream->Apply("q", {&key, 1}, {&one, 1}).status().code(),
            absl::StatusCode::kUnavailable);
  EXPECT_LT(absl::Now() - start, absl::Seconds(10));  // bounded, not a hang
  StartServer();
  // The batch it could not deliver is kept and applied once the server is
  // back: Sync until the channel has reconnected.
  absl::Status synced;
  for (int i = 0; i < 40 && !(synced = stream->Sync()).ok(); ++i) {
    EXPECT_TRUE(absl::IsUnavailable(synced)) << synced;
  }
  ASSERT_TRUE(synced.ok()) << synced;
  EXPECT_EQ(stream->last_seq(), 2u);
  EXPECT_EQ(client_->GetTable("q")->total_updates(), 2u);
  absl::StatusOr<UpdateStream::Result> r = stream->Apply("q", {&key, 1}, {&one, 1});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->counts[0], 3u);
}

}  // namespace
}  // namespace ccbeta
