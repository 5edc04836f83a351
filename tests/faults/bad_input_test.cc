// The bad-input table: every named bad request against a real server (in
// process, unix socket, real SQLite file), each with the exact gRPC code it
// must get, and a fingerprint of the whole server state (every table's
// configuration, counters and entries, bit for bit, and the producers'
// sequence numbers) taken before and after: a refused request changes
// nothing. Then the files ccbetad must refuse at start-up, left untouched.

#include <grpcpp/create_channel.h>
#include <grpcpp/generic/generic_stub.h>
#include <unistd.h>

#include <cctype>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <functional>
#include <limits>
#include <thread>

#include "absl/strings/str_cat.h"
#include "absl/synchronization/notification.h"
#include "client/client.h"
#include "google/protobuf/unknown_field_set.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "gtest/gtest.h"
#include "server/ccbeta_server.h"
#include "server/store/sqlite.h"
#include "tests/support/last_applied.h"
#include "tests/support/server_fixture.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;
using Code = grpc::StatusCode;
using testing::Spec;

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

std::string Slurp(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

class BadInputTest : public testing::ServerFixture {
 protected:
  BadInputTest() : ServerFixture("bad") {}
  void SetUp() override {
    ServerFixture::SetUp();
    options_.limits.max_entries_per_table = 1 << 16;
    options_.limits.max_tables = 4;
    options_.max_message_bytes = 1 << 20;
  }
  void Start() { StartServer(); }

  // Everything a bad request could change.
  std::string Fingerprint() {
    std::string f;
    absl::StatusOr<std::vector<v1::Table>> tables = client_->ListTables();
    EXPECT_TRUE(tables.ok());
    for (const v1::Table& t : *tables) {
      f += t.SerializeAsString();
      EXPECT_TRUE(client_
                      ->Scan(t.name(), 0, 0,
                             [&](const v1::ScanResponse& page) { f += page.SerializeAsString(); })
                      .ok());
    }
    for (const char* producer : {"p1", "bad", "stranger"}) {
      absl::StrAppend(&f, producer, "=", LastApplied(producer), ";");
    }
    return f;
  }
  uint64_t LastApplied(const std::string& producer) {
    return testing::LastApplied(client_->stub(), producer);
  }

  // Sends `requests` on one Update stream and returns how the last one
  // ended: the stream's status if it failed, else the last reply's
  // per-batch error code (OK for an applied or duplicate batch).
  Code Stream(const std::vector<v1::UpdateRequest>& requests) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    auto stream = client_->stub()->Update(&context);
    v1::UpdateResponse reply;
    Code last = Code::OK;
    for (const v1::UpdateRequest& r : requests) {
      if (!stream->Write(r) || !stream->Read(&reply)) break;
      last = reply.has_result() ? static_cast<Code>(reply.result().error_code()) : Code::OK;
    }
    stream->WritesDone();
    while (stream->Read(&reply)) {
    }
    const grpc::Status status = stream->Finish();
    return status.ok() ? last : status.error_code();
  }
  static v1::UpdateRequest Open(const std::string& producer) {
    v1::UpdateRequest r;
    r.mutable_open()->set_producer_id(producer);
    return r;
  }
  static v1::UpdateRequest Batch(uint64_t seq, const std::string& table, std::vector<uint64_t> keys,
                                 std::vector<double> values) {
    v1::UpdateRequest r;
    r.mutable_batch()->set_seq(seq);
    r.mutable_batch()->set_table(table);
    for (uint64_t k : keys) r.mutable_batch()->add_keys(k);
    for (double v : values) r.mutable_batch()->add_values(v);
    return r;
  }
  // A bad batch as producer "bad"'s first.
  Code BadBatch(std::vector<uint64_t> keys, std::vector<double> values,
                const std::string& table = "q") {
    return Stream({Open("bad"), Batch(1, table, std::move(keys), std::move(values))});
  }
  Code Create(const v1::Table& t) {
    return static_cast<Code>(client_->CreateTable(t).status().code());
  }
  static Code C(const absl::Status& s) { return static_cast<Code>(s.code()); }

};

// Where two fingerprints part, briefly.
std::string Difference(const std::string& a, const std::string& b) {
  size_t i = 0;
  while (i < a.size() && i < b.size() && a[i] == b[i]) ++i;
  auto tail = [i](const std::string& s) {
    std::string t;
    for (char c : s.substr(i, 24)) t += std::isprint(static_cast<unsigned char>(c)) ? c : '.';
    return t;
  };
  return absl::StrCat("sizes ", a.size(), " and ", b.size(), ", first difference at byte ", i,
                      ": \"", tail(a), "\" then \"", tail(b), "\"");
}

struct BadInput {
  std::string name;
  Code expect;
  std::function<Code()> call;
};

TEST_F(BadInputTest, EveryBadRequestGetsItsCodeAndChangesNothing) {
  Start();
  // A server with history: four tables (the limit), three applied batches.
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  v1::Table fixed = Spec("f", {100});
  fixed.mutable_rule()->mutable_fixed()->set_beta(0.25);
  ASSERT_EQ(Create(fixed), Code::OK);
  ASSERT_EQ(Create(Spec("r", {8})), Code::OK);
  ASSERT_EQ(Create(Spec("s", {8})), Code::OK);
  ASSERT_EQ(Stream({Open("p1"), Batch(1, "q", {0, 5, 63}, {1, 2, 3}),
                    Batch(2, "f", {7, 7}, {0.5, -0.5}), Batch(3, "q", {5}, {4})}),
            Code::OK);
  ASSERT_TRUE(client_->Sync("").ok());

  auto with_rule = [](auto&& set) {
    v1::Table t = Spec("new");
    set(t.mutable_rule());
    return t;
  };
  const std::string long_name(64, 'a');
  const std::vector<BadInput> cases = {
      // --- update batches: a per-batch error, no seq used
      {"NaN value", Code::INVALID_ARGUMENT, [&] { return BadBatch({1}, {kNaN}); }},
      {"+Inf value", Code::INVALID_ARGUMENT, [&] { return BadBatch({1}, {kInf}); }},
      {"-Inf value", Code::INVALID_ARGUMENT, [&] { return BadBatch({1}, {-kInf}); }},
      {"NaN after good values", Code::INVALID_ARGUMENT,
       [&] {
         return BadBatch({1, 2, 3}, {1, 2, kNaN});
       }},
      {"value whose error overflows (1e308 after -1e308)", Code::INVALID_ARGUMENT,
       [&] {
         return BadBatch({4, 4}, {-1e308, 1e308});
       }},
      {"largest double", Code::INVALID_ARGUMENT,
       [&] { return BadBatch({4}, {std::numeric_limits<double>::max()}); }},
      {"key one past the end", Code::OUT_OF_RANGE, [&] { return BadBatch({64}, {1}); }},
      {"key 2^64-1", Code::OUT_OF_RANGE, [&] { return BadBatch({UINT64_MAX}, {1}); }},
      {"bad key after good keys", Code::OUT_OF_RANGE,
       [&] {
         return BadBatch({1, 2, 1000}, {1, 1, 1});
       }},
      {"more keys than values", Code::INVALID_ARGUMENT,
       [&] {
         return BadBatch({1, 2}, {1});
       }},
      {"more values than keys", Code::INVALID_ARGUMENT,
       [&] {
         return BadBatch({1}, {1, 2});
       }},
      {"empty batch", Code::INVALID_ARGUMENT, [&] { return BadBatch({}, {}); }},
      {"batch for an unknown table", Code::NOT_FOUND, [&] { return BadBatch({1}, {1}, "nope"); }},
      {"batch with no table name", Code::NOT_FOUND, [&] { return BadBatch({1}, {1}, ""); }},
      {"seq gap (3 before 1)", Code::OUT_OF_RANGE,
       [&] {
         return Stream({Open("bad"), Batch(3, "q", {1}, {1})});
       }},
      {"seq 0", Code::INVALID_ARGUMENT,
       [&] {
         return Stream({Open("bad"), Batch(0, "q", {1}, {1})});
       }},
      {"unknown producer resuming at seq 5", Code::OUT_OF_RANGE,
       [&] {
         return Stream({Open("stranger"), Batch(5, "q", {1}, {1})});
       }},
      {"replay of an applied seq (a duplicate: acknowledged, not applied)", Code::OK,
       [&] {
         return Stream({Open("p1"), Batch(2, "q", {1}, {100})});
       }},
      {"replay of an applied seq with a reply too large (still a duplicate)", Code::OK,
       [&] {
         return Stream({Open("p1"), Batch(2, "q", std::vector<uint64_t>(40000, 1),
                                          std::vector<double>(40000, 1.0))});
       }},
      {"batch over --max_message_bytes (the stream ends)", Code::RESOURCE_EXHAUSTED,
       [&] {
         std::vector<uint64_t> keys(120000, 1);  // 1.08 MB
         return BadBatch(keys, std::vector<double>(keys.size(), 1.0));
       }},
      {"batch whose reply would exceed --max_message_bytes", Code::RESOURCE_EXHAUSTED,
       [&] {
         std::vector<uint64_t> keys(40000, 1);  // a 360 kB request, a 1.4 MB reply
         return BadBatch(keys, std::vector<double>(keys.size(), 1.0));
       }},
      // --- the session protocol: the stream ends
      {"batch before open", Code::FAILED_PRECONDITION,
       [&] { return Stream({Batch(1, "q", {1}, {1})}); }},
      {"session opened twice", Code::FAILED_PRECONDITION,
       [&] {
         return Stream({Open("bad"), Open("bad")});
       }},
      {"request with neither open nor batch", Code::INVALID_ARGUMENT,
       [&] {
         return Stream({Open("bad"), v1::UpdateRequest()});
       }},
      {"empty producer_id", Code::INVALID_ARGUMENT, [&] { return Stream({Open("")}); }},
      {"producer_id of 129 bytes", Code::INVALID_ARGUMENT,
       [&] { return Stream({Open(std::string(129, 'p'))}); }},
      // --- table names and configurations
      {"empty table name", Code::INVALID_ARGUMENT, [&] { return Create(Spec("")); }},
      {"table name of 64 bytes", Code::INVALID_ARGUMENT, [&] { return Create(Spec(long_name)); }},
      {"SQL in a table name", Code::INVALID_ARGUMENT,
       [&] { return Create(Spec("q'; DROP TABLE tables; --")); }},
      {"unicode table name", Code::INVALID_ARGUMENT, [&] { return Create(Spec("q\xc3\xa9")); }},
      {"table name with a NUL", Code::INVALID_ARGUMENT,
       [&] { return Create(Spec(std::string("q\0x", 3))); }},
      {"uppercase table name", Code::INVALID_ARGUMENT, [&] { return Create(Spec("Q")); }},
      {"empty shape", Code::INVALID_ARGUMENT, [&] { return Create(Spec("new", {})); }},
      {"zero dimension", Code::INVALID_ARGUMENT,
       [&] {
         return Create(Spec("new", {16, 0}));
       }},
      {"more entries than --max_entries_per_table", Code::RESOURCE_EXHAUSTED,
       [&] {
         return Create(Spec("new", {1 << 16, 2}));
       }},
      {"shape whose product overflows 64 bits", Code::RESOURCE_EXHAUSTED,
       [&] {
         return Create(Spec("new", {UINT32_MAX, UINT32_MAX, UINT32_MAX}));
       }},
      {"ccbeta k = 1.5", Code::INVALID_ARGUMENT,
       [&] { return Create(with_rule([](v1::Rule* r) { r->mutable_ccbeta()->set_k(1.5); })); }},
      {"ccbeta k = NaN", Code::INVALID_ARGUMENT,
       [&] { return Create(with_rule([](v1::Rule* r) { r->mutable_ccbeta()->set_k(kNaN); })); }},
      {"ccbeta min_beta > max_beta", Code::INVALID_ARGUMENT,
       [&] {
         return Create(with_rule([](v1::Rule* r) {
           r->mutable_ccbeta()->set_min_beta(0.5);
           r->mutable_ccbeta()->set_max_beta(0.1);
         }));
       }},
      {"ccbeta max_beta = 2", Code::INVALID_ARGUMENT,
       [&] {
         return Create(with_rule([](v1::Rule* r) { r->mutable_ccbeta()->set_max_beta(2); }));
       }},
      {"idbd theta NaN", Code::INVALID_ARGUMENT,
       [&] { return Create(with_rule([](v1::Rule* r) { r->mutable_idbd()->set_theta(kNaN); })); }},
      {"ccpersist min_beta > max_beta", Code::INVALID_ARGUMENT,
       [&] {
         return Create(with_rule([](v1::Rule* r) {
           r->mutable_ccpersist()->set_min_beta(0.5);
           r->mutable_ccpersist()->set_max_beta(0.1);
         }));
       }},
      {"adam beta2 = 1", Code::INVALID_ARGUMENT,
       [&] { return Create(with_rule([](v1::Rule* r) { r->mutable_adam()->set_beta2(1); })); }},
      {"a rule kind this server does not know", Code::INVALID_ARGUMENT,
       [&] {
         return Create(with_rule([](v1::Rule* r) {
           r->GetReflection()->MutableUnknownFields(r)->AddLengthDelimited(99, std::string(9, 0));
         }));
       }},
      {"fixed beta 0", Code::INVALID_ARGUMENT,
       [&] { return Create(with_rule([](v1::Rule* r) { r->mutable_fixed()->set_beta(0); })); }},
      {"fixed beta -Inf", Code::INVALID_ARGUMENT,
       [&] { return Create(with_rule([](v1::Rule* r) { r->mutable_fixed()->set_beta(-kInf); })); }},
      {"NaN initial estimate", Code::INVALID_ARGUMENT,
       [&] {
         v1::Table t = Spec("new");
         t.set_initial_estimate(kNaN);
         return Create(t);
       }},
      {"description of 1025 bytes", Code::INVALID_ARGUMENT,
       [&] {
         v1::Table t = Spec("new");
         t.set_description(std::string(1025, 'd'));
         return Create(t);
       }},
      {"existing name, other configuration", Code::ALREADY_EXISTS,
       [&] {
         return Create(Spec("q", {8, 8}));
       }},
      {"one table more than --max_tables", Code::RESOURCE_EXHAUSTED,
       [&] { return Create(Spec("new")); }},
      // --- the other rpcs
      {"GetTable of an unknown table", Code::NOT_FOUND,
       [&] { return static_cast<Code>(client_->GetTable("nope").status().code()); }},
      {"DeleteTable of an unknown table", Code::NOT_FOUND,
       [&] { return C(client_->DeleteTable("nope")); }},
      {"ResetTable of an unknown table", Code::NOT_FOUND,
       [&] { return C(client_->ResetTable("nope").status()); }},
      {"Lookup past the end", Code::OUT_OF_RANGE,
       [&] {
         return C(client_->Lookup("q", {1, 64}).status());
       }},
      {"Lookup of an unknown table", Code::NOT_FOUND,
       [&] { return C(client_->Lookup("nope", {1}).status()); }},
      {"Lookup over --max_message_bytes", Code::RESOURCE_EXHAUSTED,
       [&] { return C(client_->Lookup("q", std::vector<uint64_t>(200000, 1)).status()); }},
      {"Scan from past the end", Code::OUT_OF_RANGE,
       [&] { return C(client_->Scan("q", 64, 0, [](const v1::ScanResponse&) {})); }},
      {"Watch of an unknown table", Code::NOT_FOUND,
       [&] {
         v1::WatchRequest w;
         w.set_table("nope");
         return C(
             client_->Watch(w, absl::Seconds(2), [](const v1::WatchResponse&) { return false; }));
       }},
      {"Restore of a NaN estimate", Code::INVALID_ARGUMENT,
       [&] {
         v1::Entry e;
         e.set_key(1);
         e.set_estimate(kNaN);
         return C(client_->Restore("q", {e}).status());
       }},
      {"Restore past the end", Code::OUT_OF_RANGE,
       [&] {
         absl::StatusOr<std::vector<v1::Entry>> e = client_->Lookup("q", {1});
         (*e)[0].set_key(64);
         return C(client_->Restore("q", *e).status());
       }},
      {"Restore with one bad entry among good ones", Code::INVALID_ARGUMENT,
       [&] {
         absl::StatusOr<std::vector<v1::Entry>> e = client_->Lookup("q", {0, 5});
         (*e)[0].set_estimate(42);
         (*e)[1].set_beta(kNaN);
         return C(client_->Restore("q", *e).status());
       }},
      {"Backup path leaving the folder", Code::INVALID_ARGUMENT,
       [&] { return C(client_->Backup("../escape.db").status()); }},
      {"Backup to an absolute path", Code::INVALID_ARGUMENT,
       [&] { return C(client_->Backup("/tmp/escape.db").status()); }},
  };
  // Every case above, counted (issue 18: a bound of 30 let cases go missing).
  ASSERT_EQ(cases.size(), 63u);
  const std::string before = Fingerprint();
  for (const BadInput& c : cases) {
    EXPECT_EQ(c.call(), c.expect) << c.name;
    const std::string after = Fingerprint();
    EXPECT_TRUE(after == before) << c.name
                                 << " changed the server's state: " << Difference(before, after);
  }
  // And across a restart: nothing of it reached the disk either.
  client_.reset();
  ASSERT_TRUE(server_->Shutdown().ok());
  server_.reset();
  Start();
  EXPECT_TRUE(Fingerprint() == before) << "the state on disk differs";
  std::printf("bad input: %zu named cases, each with its code, none changed anything\n",
              cases.size());
}

// Bytes any client can put on the wire, as they are: one call of `method`
// (of any kind: unary and server-streaming calls are a message and a
// half-close), every reply read until the server ends it.
class RawCall final : public grpc::ClientBidiReactor<grpc::ByteBuffer, grpc::ByteBuffer> {
 public:
  static grpc::Status Run(grpc::GenericStub* stub, const std::string& method,
                          const std::vector<std::string>& messages, int* replies = nullptr) {
    RawCall call(messages);
    call.context_.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    stub->PrepareBidiStreamingCall(&call.context_, method, grpc::StubOptions(), &call);
    call.StartRead(&call.in_);
    call.WriteNext();
    call.StartCall();
    call.done_.WaitForNotification();
    if (replies != nullptr) *replies = call.replies_;
    return call.status_;
  }

 private:
  explicit RawCall(const std::vector<std::string>& messages) : messages_(messages) {}
  void WriteNext() {
    if (next_ == messages_.size()) {
      StartWritesDone();
      return;
    }
    grpc::Slice slice(messages_[next_]);
    out_ = grpc::ByteBuffer(&slice, 1);
    StartWrite(&out_);
  }
  void OnWriteDone(bool ok) override {
    if (!ok) return;  // the server ended the call
    ++next_;
    WriteNext();
  }
  void OnReadDone(bool ok) override {
    if (!ok) return;
    ++replies_;
    StartRead(&in_);
  }
  void OnDone(const grpc::Status& status) override {
    status_ = status;
    done_.Notify();
  }

  const std::vector<std::string> messages_;
  size_t next_ = 0;
  grpc::ClientContext context_;
  grpc::ByteBuffer out_, in_;
  int replies_ = 0;
  grpc::Status status_;
  absl::Notification done_;
};

// A length-delimited field (string or message) in protobuf's wire format.
std::string Field(int number, const std::string& bytes) {
  EXPECT_LT(bytes.size(), 128u);
  return std::string{static_cast<char>(number << 3 | 2), static_cast<char>(bytes.size())} + bytes;
}

// Issue 17: with typed methods gRPC 1.51 answered a unary request that did
// not parse UNIMPLEMENTED with no message, and an Update message that did not
// parse ended the stream OK as if the client had closed it. Now every method
// of both services answers INVALID_ARGUMENT naming the message (and the
// field, for a string that is not UTF-8), changes nothing, and logs nothing.
TEST_F(BadInputTest, RequestsThatDoNotParseAreInvalidArgumentNamingTheMessage) {
  Start();
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  ASSERT_EQ(Stream({Open("p1"), Batch(1, "q", {0, 5}, {1, 2})}), Code::OK);
  ASSERT_TRUE(client_->Sync("").ok());
  grpc::GenericStub stub(channel_);
  const std::string not_utf8 = "q\xc3\x28";
  const std::string truncated = "\x0a\x05q";  // a 5-byte field with 1 byte
  struct Case {
    std::string method;
    std::vector<std::string> messages;
    std::string names;  // in the status message
  };
  const std::string open = Field(1, Field(1, "p1"));
  const std::vector<Case> cases = {
      {"/ccbeta.v1.Estimators/CreateTable",
       {Field(1, Field(1, not_utf8))},
       "string field ccbeta.v1.Table.name is not valid UTF-8"},
      {"/ccbeta.v1.Estimators/CreateTable", {truncated}, "ccbeta.v1.CreateTableRequest"},
      {"/ccbeta.v1.Estimators/GetTable", {Field(1, not_utf8)}, "ccbeta.v1.GetTableRequest.name"},
      {"/ccbeta.v1.Estimators/GetTable", {"\xff\xff\xff"}, "ccbeta.v1.GetTableRequest"},
      {"/ccbeta.v1.Estimators/ListTables", {"\x08"}, "ccbeta.v1.ListTablesRequest"},
      {"/ccbeta.v1.Estimators/DeleteTable",
       {Field(1, not_utf8)},
       "ccbeta.v1.DeleteTableRequest.name"},
      {"/ccbeta.v1.Estimators/DeleteTable", {truncated}, "ccbeta.v1.DeleteTableRequest"},
      {"/ccbeta.v1.Estimators/ResetTable",
       {Field(1, not_utf8)},
       "ccbeta.v1.ResetTableRequest.name"},
      {"/ccbeta.v1.Estimators/Lookup", {Field(1, not_utf8)}, "ccbeta.v1.LookupRequest.table"},
      {"/ccbeta.v1.Estimators/Scan", {Field(1, not_utf8)}, "ccbeta.v1.ScanRequest.table"},
      {"/ccbeta.v1.Estimators/Scan", {truncated}, "ccbeta.v1.ScanRequest"},
      {"/ccbeta.v1.Estimators/Watch", {Field(1, not_utf8)}, "ccbeta.v1.WatchRequest.table"},
      {"/ccbeta.v1.Estimators/Watch", {"\xff"}, "ccbeta.v1.WatchRequest"},
      {"/ccbeta.v1.Estimators/Sync", {Field(1, not_utf8)}, "ccbeta.v1.SyncRequest.producer_id"},
      {"/ccbeta.v1.Estimators/Backup", {Field(1, not_utf8)}, "ccbeta.v1.BackupRequest.path"},
      {"/ccbeta.v1.Estimators/Restore", {Field(1, not_utf8)}, "ccbeta.v1.RestoreRequest.table"},
      {"/ccbeta.v1.Estimators/MoveTable", {Field(1, not_utf8)}, "ccbeta.v1.MoveTableRequest.table"},
      {"/ccbeta.v1.Estimators/MoveTable",
       {Field(1, "q") + Field(2, not_utf8)},
       "ccbeta.v1.MoveTableRequest.node"},
      {"/ccbeta.v1.Estimators/MoveTable", {truncated}, "ccbeta.v1.MoveTableRequest"},
      {"/ccbeta.v1.Estimators/DrainNode", {Field(1, not_utf8)}, "ccbeta.v1.DrainNodeRequest.node"},
      {"/ccbeta.v1.Estimators/DrainNode", {truncated}, "ccbeta.v1.DrainNodeRequest"},
      {"/ccbeta.v1.Estimators/Update", {"\xff\xff"}, "ccbeta.v1.UpdateRequest"},
      {"/ccbeta.v1.Estimators/Update",
       {Field(1, Field(1, not_utf8))},
       "ccbeta.v1.OpenSession.producer_id"},
      // After a good open: the session ends, nothing of the batch applied.
      {"/ccbeta.v1.Estimators/Update",
       {open, Field(2, Field(2, not_utf8))},
       "ccbeta.v1.UpdateBatch.table"},
      {"/ccbeta.v1.Estimators/Update", {open, truncated}, "ccbeta.v1.UpdateRequest"},
      {"/grpc.health.v1.Health/Check",
       {Field(1, not_utf8)},
       "grpc.health.v1.HealthCheckRequest.service"},
      {"/grpc.health.v1.Health/Watch", {truncated}, "grpc.health.v1.HealthCheckRequest"},
  };
  const std::string before = Fingerprint();
  for (const Case& c : cases) {
    ::testing::internal::CaptureStderr();
    const grpc::Status status = RawCall::Run(&stub, c.method, c.messages);
    const std::string logged = ::testing::internal::GetCapturedStderr();
    EXPECT_EQ(status.error_code(), Code::INVALID_ARGUMENT) << c.method << ": " << status.error_message();
    EXPECT_NE(status.error_message().find(c.names), std::string::npos)
        << c.method << ": " << status.error_message();
    EXPECT_EQ(logged, "") << c.method;
    EXPECT_TRUE(Fingerprint() == before) << c.method << " changed the server's state";
  }
  // The same bytes well formed are served: the methods are the ones named.
  int replies = 0;
  EXPECT_TRUE(RawCall::Run(&stub, "/ccbeta.v1.Estimators/GetTable", {Field(1, "q")}, &replies).ok());
  EXPECT_EQ(replies, 1);
  EXPECT_TRUE(RawCall::Run(&stub, "/ccbeta.v1.Estimators/Update", {open}, &replies).ok());
  EXPECT_EQ(replies, 1);  // the session's opened reply
}

// The outsider review: one Lookup of 2M keys in a 16 MiB request built a
// 912 MB reply before gRPC refused to send it (4.4 GB of RSS; six at once
// 8.5 GB). Now a Lookup whose reply could pass --max_message_bytes (88
// bytes an entry) is refused before anything is built, and the largest one
// allowed is answered. A name no table can have is not echoed back: one of
// 8,000 bytes made a status over gRPC's metadata limit.
TEST_F(BadInputTest, LookupsAreBoundedByTheirReplyAndBadNamesAreNotEchoed) {
  Start();
  ASSERT_EQ(Create(Spec("big", {1 << 16})), Code::OK);
  const size_t max_keys = (options_.max_message_bytes - 16) / 88;
  std::vector<uint64_t> keys(max_keys);
  for (size_t i = 0; i < keys.size(); ++i) keys[i] = i;
  absl::StatusOr<std::vector<v1::Entry>> got = client_->Lookup("big", keys);
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(got->size(), max_keys);
  keys.push_back(0);
  // Untouched entries are small: before, this reply (a few bytes an entry)
  // was built and sent.
  const absl::Status refused = client_->Lookup("big", keys).status();
  EXPECT_EQ(refused.code(), absl::StatusCode::kResourceExhausted) << refused;
  EXPECT_NE(refused.message().find(absl::StrCat("at most ", max_keys, " keys")),
            std::string::npos)
      << refused;
  // A Restore is checked on the wire before it is parsed: 16 MiB of empty
  // entries (2 bytes each, ~100 parsed) peaked at 900 MB before its refusal.
  std::string empties;
  for (int i = 0; i < 1000; ++i) empties += Field(2, "");
  grpc::GenericStub stub(channel_);
  const grpc::Status restore =
      RawCall::Run(&stub, "/ccbeta.v1.Estimators/Restore", {Field(1, "big") + empties});
  EXPECT_EQ(restore.error_code(), Code::INVALID_ARGUMENT);
  EXPECT_NE(restore.error_message().find("entry 0 of the RestoreRequest is 0 bytes: too short"),
            std::string::npos)
      << restore.error_message();
  for (const std::string& name : {std::string(9000, 'q'), std::string("q\x1b[2J")}) {
    const absl::Status status = client_->GetTable(name).status();
    EXPECT_EQ(status.code(), absl::StatusCode::kNotFound) << status;
    EXPECT_LT(status.message().size(), 200u);
    EXPECT_EQ(status.message().find('\x1b'), std::string::npos);
  }
}

// --- limits ---

TEST_F(BadInputTest, StreamsBeyondMaxStreamsAreResourceExhaustedUntilOneCloses) {
  options_.max_streams = 2;
  Start();
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  // Two open Update streams take both slots.
  std::vector<std::unique_ptr<grpc::ClientContext>> contexts;
  using Rw = grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>;
  std::vector<std::unique_ptr<Rw>> open;
  for (int i = 0; i < 2; ++i) {
    contexts.push_back(std::make_unique<grpc::ClientContext>());
    open.push_back(client_->stub()->Update(contexts.back().get()));
    v1::UpdateResponse opened;
    ASSERT_TRUE(open.back()->Write(Open(absl::StrCat("s", i))) && open.back()->Read(&opened));
  }
  EXPECT_EQ(Stream({Open("third")}), Code::RESOURCE_EXHAUSTED);
  EXPECT_EQ(C(client_->Scan("q", 0, 0, [](const v1::ScanResponse&) {})), Code::RESOURCE_EXHAUSTED);
  v1::WatchRequest w;
  w.set_table("q");
  EXPECT_EQ(C(client_->Watch(w, absl::Seconds(2), [](const v1::WatchResponse&) { return false; })),
            Code::RESOURCE_EXHAUSTED);
  // Unary calls are not streams.
  EXPECT_TRUE(client_->GetTable("q").ok());
  // One closes; its slot is free again.
  open[0]->WritesDone();
  v1::UpdateResponse more;
  while (open[0]->Read(&more)) {
  }
  EXPECT_TRUE(open[0]->Finish().ok());
  Code got = Code::RESOURCE_EXHAUSTED;
  for (int i = 0; i < 200 && got == Code::RESOURCE_EXHAUSTED; ++i) {  // OnDone runs after Finish
    got = C(client_->Scan("q", 0, 0, [](const v1::ScanResponse&) {}));
    if (got == Code::RESOURCE_EXHAUSTED) absl::SleepFor(absl::Milliseconds(10));
  }
  EXPECT_EQ(got, Code::OK);
  open[1]->WritesDone();
  while (open[1]->Read(&more)) {
  }
  EXPECT_TRUE(open[1]->Finish().ok());
}

// The outsider review: Update streams that never sent anything held their
// stream slots for ever (40 of them locked every learner out of a server
// with --max_streams=32). Now one with no open after
// --stalled_stream_timeout is cancelled and its slot freed; one that has
// opened may idle.
TEST_F(BadInputTest, UpdateStreamsThatNeverOpenAreCancelledAndFreeTheirSlot) {
  options_.max_streams = 2;
  options_.stalled_stream_timeout = absl::Seconds(2);
  Start();
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  using Rw = grpc::ClientReaderWriterInterface<v1::UpdateRequest, v1::UpdateResponse>;
  grpc::ClientContext silent_context, opened_context;
  std::unique_ptr<Rw> silent = client_->stub()->Update(&silent_context);
  // The silent stream takes its slot first: the server may take two new
  // streams in either order (under ASan on a loaded machine the silent one
  // came after the third below, which it then found taking the last slot).
  absl::SleepFor(absl::Milliseconds(300));
  std::unique_ptr<Rw> opened = client_->stub()->Update(&opened_context);
  v1::UpdateResponse reply;
  ASSERT_TRUE(opened->Write(Open("idle")) && opened->Read(&reply));
  EXPECT_EQ(Stream({Open("third")}), Code::RESOURCE_EXHAUSTED);
  // The silent one ends by itself (bounded: 10 s) ...
  const absl::Time start = absl::Now();
  EXPECT_FALSE(silent->Read(&reply));
  EXPECT_EQ(silent->Finish().error_code(), Code::CANCELLED);
  const absl::Duration took = absl::Now() - start;
  EXPECT_GE(took, absl::Milliseconds(500)) << "cancelled before its timeout";
  EXPECT_LE(took, absl::Seconds(10));
  // ... and its slot goes to another, while the opened one idles on.
  Code got = Code::RESOURCE_EXHAUSTED;
  for (int i = 0; i < 200 && got == Code::RESOURCE_EXHAUSTED; ++i) {  // OnDone runs after Finish
    got = Stream({Open("third")});
    if (got == Code::RESOURCE_EXHAUSTED) absl::SleepFor(absl::Milliseconds(10));
  }
  EXPECT_EQ(got, Code::OK);
  absl::SleepFor(absl::Seconds(2));
  ASSERT_TRUE(opened->Write(Batch(1, "q", {1}, {1.0})));
  while (opened->Read(&reply) && !reply.has_result()) {
  }
  ASSERT_TRUE(reply.has_result()) << "the opened stream was ended";
  EXPECT_EQ(reply.result().error_code(), 0);
  opened->WritesDone();
  while (opened->Read(&reply)) {
  }
  EXPECT_TRUE(opened->Finish().ok());
}

// Issue 17, finding 10: a read token could hold every stream slot, and
// learners were refused. Scan and Watch now hold at most half of them.
TEST_F(BadInputTest, ReadStreamsHoldAtMostHalfTheSlots) {
  options_.max_streams = 4;
  Start();
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  std::vector<std::unique_ptr<grpc::ClientContext>> contexts;
  std::vector<std::unique_ptr<grpc::ClientReaderInterface<v1::WatchResponse>>> watches;
  v1::WatchRequest w;
  w.set_table("q");
  for (int i = 0; i < 2; ++i) {
    contexts.push_back(std::make_unique<grpc::ClientContext>());
    watches.push_back(client_->stub()->Watch(contexts.back().get(), w));
    v1::WatchResponse first;
    ASSERT_TRUE(watches.back()->Read(&first));  // open: its first state arrived
  }
  EXPECT_EQ(C(client_->Watch(w, absl::Seconds(2), [](const v1::WatchResponse&) { return false; })),
            Code::RESOURCE_EXHAUSTED);
  EXPECT_EQ(C(client_->Scan("q", 0, 0, [](const v1::ScanResponse&) {})), Code::RESOURCE_EXHAUSTED);
  // Learners still get the other half.
  EXPECT_EQ(Stream({Open("learner"), Batch(1, "q", {1}, {1.0})}), Code::OK);
  for (auto& c : contexts) c->TryCancel();
  for (auto& watch : watches) {
    v1::WatchResponse more;
    while (watch->Read(&more)) {
    }
    watch->Finish().IgnoreError();
  }
}

// Issue 19's outsider: with every slot taken by Update streams, a Scan was
// told "the server has 2 Scan and Watch streams open" when none were.
TEST_F(BadInputTest, AReaderRefusedBecauseUpdatesTookEverySlotIsToldSo) {
  options_.max_streams = 4;
  Start();
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  std::vector<std::unique_ptr<grpc::ClientContext>> contexts;
  std::vector<std::unique_ptr<grpc::ClientReaderWriterInterface<v1::UpdateRequest,
                                                                v1::UpdateResponse>>> updates;
  for (int i = 0; i < 4; ++i) {
    contexts.push_back(std::make_unique<grpc::ClientContext>());
    updates.push_back(client_->stub()->Update(contexts.back().get()));
    v1::UpdateRequest open;
    open.mutable_open()->set_producer_id("learner-" + std::to_string(i));
    ASSERT_TRUE(updates.back()->Write(open));
    v1::UpdateResponse opened;
    ASSERT_TRUE(updates.back()->Read(&opened));
  }
  const absl::Status scan = client_->Scan("q", 0, 0, [](const v1::ScanResponse&) {});
  EXPECT_EQ(C(scan), Code::RESOURCE_EXHAUSTED);
  EXPECT_NE(scan.message().find("4 streams open, its --max_streams"), std::string::npos)
      << scan.message();
  EXPECT_EQ(scan.message().find("Scan and Watch"), std::string::npos) << scan.message();
  for (auto& c : contexts) c->TryCancel();
  for (auto& u : updates) u->Finish().IgnoreError();
}

// Issue 17, finding 10: gRPC's default health service took any number of
// Watch streams, uncounted (5,000 unauthenticated ones were accepted). Now
// each holds a reader slot, and at most 1/16 of --max_streams run at once.
TEST_F(BadInputTest, HealthWatchesAreCountedAndBounded) {
  using grpc::health::v1::HealthCheckRequest;
  using grpc::health::v1::HealthCheckResponse;
  options_.max_streams = 32;  // 16 reader slots, 2 health Watches
  Start();
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  auto health = grpc::health::v1::Health::NewStub(channel_);
  struct Watcher {
    grpc::ClientContext context;
    std::unique_ptr<grpc::ClientReaderInterface<HealthCheckResponse>> reader;
  };
  auto watch = [&](const std::string& service, HealthCheckResponse* first) {
    auto w = std::make_unique<Watcher>();
    w->context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
    HealthCheckRequest request;
    request.set_service(service);
    w->reader = health->Watch(&w->context, request);
    EXPECT_TRUE(w->reader->Read(first));
    return w;
  };
  HealthCheckResponse first;
  std::vector<std::unique_ptr<Watcher>> held;
  held.push_back(watch("", &first));
  EXPECT_EQ(first.status(), HealthCheckResponse::SERVING);
  held.push_back(watch("no.such.Service", &first));
  EXPECT_EQ(first.status(), HealthCheckResponse::SERVICE_UNKNOWN);
  {
    Watcher third;
    third.reader = health->Watch(&third.context, HealthCheckRequest());
    HealthCheckResponse none;
    EXPECT_FALSE(third.reader->Read(&none));
    const grpc::Status refused = third.reader->Finish();
    EXPECT_EQ(refused.error_code(), Code::RESOURCE_EXHAUSTED) << refused.error_message();
  }
  // Check answers all the same, and knows the service by name.
  for (const std::string service : {"", "ccbeta.v1.Estimators"}) {
    grpc::ClientContext context;
    HealthCheckRequest request;
    request.set_service(service);
    HealthCheckResponse response;
    ASSERT_TRUE(health->Check(&context, request, &response).ok());
    EXPECT_EQ(response.status(), HealthCheckResponse::SERVING);
  }
  {
    grpc::ClientContext context;
    HealthCheckRequest request;
    request.set_service("no.such.Service");
    HealthCheckResponse response;
    EXPECT_EQ(health->Check(&context, request, &response).error_code(), Code::NOT_FOUND);
  }
  // The two health Watches hold reader slots: 14 data Watches fit, not 15.
  std::vector<std::unique_ptr<grpc::ClientContext>> contexts;
  std::vector<std::unique_ptr<grpc::ClientReaderInterface<v1::WatchResponse>>> watches;
  v1::WatchRequest w;
  w.set_table("q");
  for (int i = 0; i < 14; ++i) {
    contexts.push_back(std::make_unique<grpc::ClientContext>());
    watches.push_back(client_->stub()->Watch(contexts.back().get(), w));
    v1::WatchResponse state;
    ASSERT_TRUE(watches.back()->Read(&state)) << i;
  }
  EXPECT_EQ(C(client_->Watch(w, absl::Seconds(2), [](const v1::WatchResponse&) { return false; })),
            Code::RESOURCE_EXHAUSTED);
  for (auto& c : contexts) c->TryCancel();
  for (auto& watch : watches) {
    v1::WatchResponse more;
    while (watch->Read(&more)) {
    }
    watch->Finish().IgnoreError();
  }
  // At shutdown every health Watch hears NOT_SERVING, then ends: it does
  // not hold the shutdown up until its grace runs out.
  std::thread stopper([&] { EXPECT_TRUE(server_->Shutdown().ok()); });
  for (auto& h : held) {
    HealthCheckResponse next;
    HealthCheckResponse::ServingStatus last = HealthCheckResponse::UNKNOWN;
    while (h->reader->Read(&next)) last = next.status();
    const grpc::Status ended = h->reader->Finish();
    EXPECT_TRUE(ended.ok()) << ended.error_message();
    if (&h == &held.front()) {
      EXPECT_EQ(last, HealthCheckResponse::NOT_SERVING);
    }
  }
  stopper.join();
}

// Issue 17, findings 8 and 12: a Watch of key 2^64-1 ended NOT_FOUND "table
// was deleted"; a Watch could list any number of keys.
TEST_F(BadInputTest, WatchKeysAreCheckedAndBounded) {
  options_.max_message_bytes = 64 << 20;  // so that the key cap, not the size, refuses
  Start();
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  auto watch = [&](std::vector<uint64_t> keys) {
    v1::WatchRequest w;
    w.set_table("q");
    for (uint64_t k : keys) w.add_keys(k);
    return C(client_->Watch(w, absl::Seconds(5), [](const v1::WatchResponse&) { return false; }));
  };
  EXPECT_EQ(watch({UINT64_MAX}), Code::OUT_OF_RANGE);
  EXPECT_EQ(watch({1, 64}), Code::OUT_OF_RANGE);  // Spec("q") has 64 entries
  EXPECT_EQ(watch(std::vector<uint64_t>((1 << 20) + 1, 0)), Code::RESOURCE_EXHAUSTED);
  EXPECT_EQ(watch({0, 63}), Code::OK);
}

// --- files ccbetad must refuse at start-up, untouched ---

TEST_F(BadInputTest, StartRefusesBadDatabaseFilesAndLeavesThemUntouched) {
  // A real database, then damaged copies of it.
  Start();
  ASSERT_EQ(Create(Spec("q")), Code::OK);
  client_.reset();
  ASSERT_TRUE(server_->Shutdown().ok());
  server_.reset();
  const std::string good = Slurp(options_.db);
  ASSERT_GT(good.size(), 8192u);

  const fs::path newer = dir_ / "newer.db";
  fs::copy_file(options_.db, newer);
  {
    store::Database::Options o;
    auto db = store::Database::Open(newer.string(), o);
    ASSERT_TRUE(db.ok());
    ASSERT_TRUE((*db)->Exec("PRAGMA user_version=99").ok());
  }
  // Each is refused with FailedPrecondition (ccbetad exits 2), naming why.
  const struct {
    std::string name, contents;
    fs::path path;
    std::string why;
  } cases[] = {
      {"truncated to half", good.substr(0, good.size() / 2), dir_ / "half.db", "it is corrupt"},
      {"truncated to 100 bytes", good.substr(0, 100), dir_ / "short.db", "it is corrupt"},
      {"garbage", std::string(65536, '\x5a'), dir_ / "garbage.db", "not an SQLite database"},
      {"SQLite header then garbage",
       "SQLite format 3" + std::string(1, '\0') + std::string(8192, '\x01'), dir_ / "header.db",
       "it is corrupt"},
      {"a SQLite database that is not ccbeta's", "", dir_ / "other.db", "but not a ccbeta one"},
      {"a newer schema version", "", newer, "is newer than this ccbetad's"},
  };
  {
    store::Database::Options o;
    auto other = store::Database::Open((dir_ / "other.db").string(), o);
    ASSERT_TRUE(other.ok());
    ASSERT_TRUE((*other)->Exec("CREATE TABLE notes(x TEXT); INSERT INTO notes VALUES('hi')").ok());
  }
  for (const auto& c : cases) {
    if (!c.contents.empty()) std::ofstream(c.path, std::ios::binary) << c.contents;
    const std::string bytes = Slurp(c.path);
    ServerOptions o = options_;
    o.db = c.path.string();
    absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(o);
    ASSERT_FALSE(server.ok()) << c.name;
    EXPECT_EQ(server.status().code(), absl::StatusCode::kFailedPrecondition)
        << c.name << ": " << server.status();
    EXPECT_NE(server.status().message().find(c.why), std::string::npos)
        << c.name << ": " << server.status();
    EXPECT_EQ(Slurp(c.path), bytes) << c.name << ": the file was changed";
    EXPECT_FALSE(fs::exists(c.path.string() + "-wal") &&
                 fs::file_size(c.path.string() + "-wal") > 0)
        << c.name;
  }
}

}  // namespace
}  // namespace ccbeta
