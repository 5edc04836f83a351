// Where a cluster serves each table (issue 21), with real ccbetad nodes and
// a real etcd member: CreateTable places a table on its rendezvous primary
// through an etcd transaction (concurrent creators agree), a node serves
// only the tables it is primary of and names the primary of the others in
// the "ccbeta-moved-bin" trailer, Locate answers from any node, a node
// adopts the tables it holds at start, and DeleteTable takes the placement
// with it.

#include <grpcpp/grpcpp.h>
#include <stdio.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>
#include <unistd.h>

#include <filesystem>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "nlohmann/json.hpp"
#include "server/cluster/placement.h"
#include "tests/support/cluster_nodes.h"
#include "tests/support/table_spec.h"

namespace ccbeta::cluster {
namespace {

using ::ccbeta::testing::DaemonProcess;
using ::ccbeta::testing::Spec;

// One unary call's outcome as the wire has it: the status and the moved
// trailer's location, if any.
struct Outcome {
  grpc::Status status;
  std::optional<v1::TableLocation> moved;
};

Outcome MovedOf(const grpc::ClientContext& context, grpc::Status status) {
  Outcome out{std::move(status), std::nullopt};
  const auto& trailers = context.GetServerTrailingMetadata();
  if (auto it = trailers.find("ccbeta-moved-bin"); it != trailers.end()) {
    v1::TableLocation where;
    EXPECT_TRUE(where.ParseFromString(std::string(it->second.data(), it->second.size())));
    out.moved = where;
  }
  return out;
}

class RoutingTest : public testing::ClusterNodesTest {
 protected:
  // Nodes a, b, c (ids node-a, node-b, node-c), each serving and registered.
  void StartThree(std::vector<std::string> extra = {}) {
    for (const std::string name : {"a", "b", "c"}) ServingNode(name, "node-" + name, extra);
    ASSERT_TRUE(AllSeeNodes(3)) << ReadLog("a") << ReadLog("b") << ReadLog("c");
  }
  std::unique_ptr<v1::Estimators::Stub> Stub(const std::string& name) {
    return v1::Estimators::NewStub(
        grpc::CreateChannel(Address(name), grpc::InsecureChannelCredentials()));
  }
  static void Deadline(grpc::ClientContext* context) {
    context->set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
  }
  Outcome Create(const std::string& node, const v1::Table& table) {
    grpc::ClientContext context;
    Deadline(&context);
    v1::CreateTableRequest request;
    *request.mutable_table() = table;
    v1::Table response;
    grpc::Status status = Stub(node)->CreateTable(&context, request, &response);
    return MovedOf(context, status);
  }
  Outcome Get(const std::string& node, const std::string& table) {
    grpc::ClientContext context;
    Deadline(&context);
    v1::GetTableRequest request;
    request.set_name(table);
    v1::Table response;
    grpc::Status status = Stub(node)->GetTable(&context, request, &response);
    return MovedOf(context, status);
  }
  absl::StatusOr<v1::LocateResponse> Locate(const std::string& node,
                                            std::vector<std::string> tables = {}) {
    grpc::ClientContext context;
    Deadline(&context);
    v1::LocateRequest request;
    for (std::string& t : tables) request.add_tables(std::move(t));
    v1::LocateResponse response;
    grpc::Status status = Stub(node)->Locate(&context, request, &response);
    if (!status.ok()) {
      return absl::Status(static_cast<absl::StatusCode>(status.error_code()),
                          status.error_message());
    }
    return response;
  }
  // Waits until every started node's view lists `n` live nodes.
  bool AllSeeNodes(int n) {
    for (int i = 0; i < 200; ++i) {
      bool all = true;
      for (const std::string name : {"a", "b", "c"}) {
        if (!fs_exists(name)) continue;
        absl::StatusOr<v1::LocateResponse> r = Locate(name);
        all = all && r.ok() && r->nodes_size() == n;
      }
      if (all) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return false;
  }
  bool fs_exists(const std::string& name) const { return std::filesystem::exists(Socket(name)); }
  static std::string NameOf(const std::string& node_id) { return node_id.substr(5); }
  // `batches` single updates of `table` by `producer`, straight to the
  // table's primary, durable.
  void ApplyOnPrimary(const std::string& table, const std::string& producer, int batches) {
    std::unique_ptr<Client> primary = Client::Connect(Address(NameOf(Primary(table))));
    LockstepStream::Options options;
    options.producer_id = producer;
    options.table = table;
    absl::StatusOr<std::unique_ptr<LockstepStream>> s =
        LockstepStream::Open(primary.get(), options);
    ASSERT_TRUE(s.ok());
    for (int i = 0; i < batches; ++i) {
      const uint64_t key = 0;
      const double value = 1.0;
      ASSERT_TRUE(
          (*s)->Apply(table, absl::MakeConstSpan(&key, 1), absl::MakeConstSpan(&value, 1)).ok());
    }
    ASSERT_TRUE((*s)->Sync().ok());
  }
  // The first table named PREFIX0, PREFIX1, ... whose primary is not node-a.
  static std::string NotOnA(const std::string& prefix) {
    for (int i = 0;; ++i) {
      if (Primary(absl::StrCat(prefix, i)) != "node-a") return absl::StrCat(prefix, i);
    }
  }
  static std::string Primary(const std::string& table) {
    absl::StatusOr<Placement> p = ChoosePlacement(table, {"node-a", "node-b", "node-c"}, 2);
    EXPECT_TRUE(p.ok());
    return p->primary;
  }
};

TEST_F(RoutingTest, ATableIsCreatedOnItsPrimaryAndTheOtherNodesNameIt) {
  StartThree();
  std::map<std::string, int> per_node;
  for (int i = 0; i < 12; ++i) {
    const std::string table = absl::StrCat("t", i);
    const std::string primary = Primary(table);
    ++per_node[primary];
    // Created through node a: done there, or refused with the primary's
    // location (nothing created on a).
    Outcome first = Create("a", Spec(table));
    if (primary == "node-a") {
      ASSERT_TRUE(first.status.ok()) << table << ": " << first.status.error_message();
      EXPECT_FALSE(first.moved.has_value());
    } else {
      ASSERT_EQ(first.status.error_code(), grpc::StatusCode::FAILED_PRECONDITION)
          << table << ": " << first.status.error_message();
      ASSERT_TRUE(first.moved.has_value()) << table;
      EXPECT_EQ(first.moved->table(), table);
      EXPECT_EQ(first.moved->primary_node(), primary);
      EXPECT_EQ(first.moved->primary_address(), Address(NameOf(primary)));
      EXPECT_EQ(first.moved->epoch(), 1u);
      EXPECT_EQ(first.moved->replica_nodes_size(), 2);
      EXPECT_NE(first.status.error_message().find(primary), std::string::npos);
      // The placement is in etcd already; the primary creates it.
      Outcome there = Create(NameOf(primary), Spec(table));
      ASSERT_TRUE(there.status.ok()) << there.status.error_message();
    }
    // Only the primary serves it; the others name it.
    for (const std::string node : {"a", "b", "c"}) {
      Outcome got = Get(node, table);
      if ("node-" + node == primary) {
        EXPECT_TRUE(got.status.ok())
            << table << " on " << node << ": " << got.status.error_message();
      } else {
        EXPECT_EQ(got.status.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << table;
        ASSERT_TRUE(got.moved.has_value());
        EXPECT_EQ(got.moved->primary_node(), primary);
      }
    }
  }
  // Rendezvous hashing spread the twelve over all three (checked on the
  // names: a change of the hash would show here first).
  EXPECT_EQ(per_node.size(), 3u);

  // Every node locates every table alike, and lists only its own. (Once
  // every replica has joined its table's in-sync set: they join as they
  // catch up, a moment after the creation, and the views follow.)
  auto all_in_sync = [&](const std::string& node) {
    absl::StatusOr<v1::LocateResponse> r = Locate(node);
    if (!r.ok()) return false;
    for (const v1::TableLocation& l : r->locations()) {
      if (l.in_sync_nodes_size() != l.replica_nodes_size()) return false;
    }
    return true;
  };
  for (const std::string node : {"a", "b", "c"}) {
    for (int i = 0; i < 200 && !all_in_sync(node); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }
  absl::StatusOr<v1::LocateResponse> from_a = Locate("a");
  ASSERT_TRUE(from_a.ok()) << from_a.status();
  ASSERT_EQ(from_a->locations_size(), 12);
  ASSERT_EQ(from_a->nodes_size(), 3);
  EXPECT_EQ(from_a->nodes(1).node_id(), "node-b");
  EXPECT_EQ(from_a->nodes(1).address(), Address("b"));
  // Every node answers alike, but for the replication lag, which each
  // primary tells for its own tables only.
  auto without_lag = [](v1::LocateResponse r) {
    for (v1::TableLocation& l : *r.mutable_locations()) l.clear_replica_lag();
    return r.SerializeAsString();
  };
  for (const v1::TableLocation& l : from_a->locations()) {
    EXPECT_EQ(l.replica_lag_size(), l.primary_node() == "node-a" ? l.replica_nodes_size() : 0)
        << l.table();
  }
  for (const std::string node : {"b", "c"}) {
    absl::StatusOr<v1::LocateResponse> other = Locate(node);
    ASSERT_TRUE(other.ok());
    EXPECT_EQ(without_lag(*other), without_lag(*from_a)) << node;
    absl::StatusOr<std::vector<v1::Table>> listed = Client::Connect(Address(node))->ListTables();
    ASSERT_TRUE(listed.ok());
    EXPECT_EQ(static_cast<int>(listed->size()), per_node["node-" + node]);
    for (const v1::Table& t : *listed) EXPECT_EQ(Primary(t.name()), "node-" + node);
  }
  for (const v1::TableLocation& l : from_a->locations()) {
    EXPECT_EQ(l.primary_node(), Primary(l.table()));
    // The placement etcd holds is the one located.
    auto kv = client_->Get("/ccbeta/tables/" + l.table());
    ASSERT_TRUE(kv.ok() && kv->has_value());
    absl::StatusOr<Placement> stored = ParsePlacement((*kv)->value);
    ASSERT_TRUE(stored.ok());
    EXPECT_EQ(stored->primary, l.primary_node());
  }
  // Named: in the order asked; an unknown one is NOT_FOUND, a bad name
  // INVALID_ARGUMENT, too many RESOURCE_EXHAUSTED.
  absl::StatusOr<v1::LocateResponse> two = Locate("b", {"t3", "t1"});
  ASSERT_TRUE(two.ok());
  ASSERT_EQ(two->locations_size(), 2);
  EXPECT_EQ(two->locations(0).table(), "t3");
  EXPECT_EQ(Locate("b", {"t1", "nope"}).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(Locate("b", {"Bad Name"}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(Locate("b", {"\xff\xfe"}).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(Locate("b", std::vector<std::string>(4097, "t1")).status().code(),
            absl::StatusCode::kResourceExhausted);
  EXPECT_TRUE(Locate("b", std::vector<std::string>(4096, "t1")).ok());
}

TEST_F(RoutingTest, TheClientFollowsARefusalToThePrimaryUnlessToldNot) {
  StartThree();
  const std::string table = NotOnA("f");
  std::unique_ptr<Client> a = Client::Connect(Address("a"));
  absl::StatusOr<v1::Table> created = a->CreateTable(Spec(table));
  ASSERT_TRUE(created.ok()) << created.status();
  absl::StatusOr<std::vector<v1::Entry>> read = a->Lookup(table, {1, 2});
  ASSERT_TRUE(read.ok()) << read.status();
  EXPECT_EQ(read->size(), 2u);
  // Created on its primary, not on a.
  EXPECT_TRUE(Get(NameOf(Primary(table)), table).status.ok());
  absl::StatusOr<std::vector<v1::Table>> on_a = a->ListTables();
  ASSERT_TRUE(on_a.ok());
  EXPECT_TRUE(on_a->empty());

  Client::Options options;
  options.follow_moved = false;
  absl::StatusOr<v1::Table> refused = Client::Connect(Address("a"), options)->GetTable(table);
  EXPECT_EQ(refused.status().code(), absl::StatusCode::kFailedPrecondition) << refused.status();
  std::optional<v1::TableLocation> moved = MovedTo(refused.status());
  ASSERT_TRUE(moved.has_value());
  EXPECT_EQ(moved->primary_node(), Primary(table));
  EXPECT_EQ(moved->primary_address(), Address(NameOf(Primary(table))));
  EXPECT_FALSE(MovedTo(absl::NotFoundError("x")).has_value());
}

// `ccbeta --server=NODE ARGS` as a user runs it: its exit code and output.
std::pair<int, std::string> Cli(const std::string& server, const std::string& args) {
  const std::string command =
      absl::StrCat(CCBETA_CLI_PATH, " --timeout=30s --server=", server, " ", args, " 2>&1");
  FILE* pipe = popen(command.c_str(), "r");
  std::string out;
  char buffer[4096];
  for (size_t n; (n = fread(buffer, 1, sizeof buffer, pipe)) > 0;) out.append(buffer, n);
  const int status = pclose(pipe);
  return {WIFEXITED(status) ? WEXITSTATUS(status) : -1, out};
}

TEST_F(RoutingTest, TheCliShowsTheClusterAndFollowsATableToItsPrimary) {
  StartThree();
  for (int i = 0; i < 6; ++i) {
    ASSERT_TRUE(Client::Connect(Address("a"))->CreateTable(Spec(absl::StrCat("t", i))).ok());
  }
  auto [exit, out] = Cli(Address("c"), "cluster status");
  ASSERT_EQ(exit, 0) << out;
  std::map<std::string, int> per_node;
  for (int i = 0; i < 6; ++i) {
    const std::string primary = Primary(absl::StrCat("t", i));
    ++per_node[primary];
    // TABLE  PRIMARY  REPLICAS  EPOCH, one line per table.
    EXPECT_NE(out.find(absl::StrCat("t", i, "     ", primary)), std::string::npos) << out;
  }
  for (const std::string name : {"a", "b", "c"}) {
    EXPECT_NE(out.find(absl::StrCat("node-", name, "  ", Address(name))), std::string::npos) << out;
  }
  auto [json_exit, json] = Cli(Address("b"), "cluster status -o json");
  ASSERT_EQ(json_exit, 0) << json;
  const nlohmann::json parsed = nlohmann::json::parse(json, nullptr, false);
  ASSERT_TRUE(parsed.is_object()) << json;
  ASSERT_EQ(parsed["nodes"].size(), 3u);
  ASSERT_EQ(parsed["tables"].size(), 6u);
  EXPECT_EQ(parsed["tables"][0]["table"], "t0");
  EXPECT_EQ(parsed["tables"][0]["primary"], Primary("t0"));
  EXPECT_EQ(parsed["tables"][0]["replicas"].size(), 2u);
  // A table's commands work through any node.
  for (const std::string name : {"a", "b", "c"}) {
    auto [described, text] = Cli(Address(name), "describe t0");
    EXPECT_EQ(described, 0) << name << ": " << text;
  }
}

TEST_F(RoutingTest, AnUpdateStreamOpenedOnTheWrongNodeIsTakenToThePrimaryAndAppliesOnce) {
  StartThree();
  const std::string table = NotOnA("s");
  std::unique_ptr<Client> a = Client::Connect(Address("a"));
  ASSERT_TRUE(a->CreateTable(Spec(table)).ok());
  // The producer has a past on the primary (seqs 1-5), none on node a: the
  // seqs node a's session starts from mean nothing there (the outsider's
  // finding: a batch numbered from them was taken for applied, and lost).
  ApplyOnPrimary(table, "robot/" + table, 5);
  UpdateStream::Options options;
  options.producer_id = "robot/" + table;
  options.table = table;
  options.max_batch_updates = 10;
  absl::Mutex mu;
  std::vector<UpdateStream::Result> results;
  absl::StatusOr<std::unique_ptr<UpdateStream>> stream =
      UpdateStream::Open(a.get(), options, [&](const UpdateStream::Result& r) {
        absl::MutexLock lock(&mu);
        results.push_back(r);
      });
  ASSERT_TRUE(stream.ok()) << stream.status();
  for (int i = 0; i < 200; ++i) ASSERT_TRUE((*stream)->Add(table, i % 64, 1.0 * i).ok());
  ASSERT_TRUE((*stream)->Drain(absl::Seconds(30), /*durable=*/true).ok());
  EXPECT_GE((*stream)->reconnects(), 1u) << "never left node a";
  (*stream)->Close();
  absl::MutexLock lock(&mu);
  ASSERT_EQ(results.size(), 20u);
  for (size_t i = 0; i < results.size(); ++i) {
    EXPECT_TRUE(results[i].status.ok()) << results[i].status;
    EXPECT_EQ(results[i].seq, i + 6);
  }
  // Each update once, on the primary; none on node a.
  absl::StatusOr<v1::Table> there =
      Client::Connect(Address(NameOf(Primary(table))))->GetTable(table);
  ASSERT_TRUE(there.ok());
  EXPECT_EQ(there->total_updates(), 5u + 200u);
  // Sync through node a is taken there too; without the table it is refused.
  EXPECT_EQ(a->Sync(options.producer_id, table).value_or(99), 25u);  // 5 + 20 batches
  EXPECT_TRUE(absl::IsFailedPrecondition(a->Sync(options.producer_id).status()));
}

TEST_F(RoutingTest, ALockstepStreamIsTakenToThePrimaryAndSyncsThere) {
  StartThree();
  const std::string table = NotOnA("l");
  std::unique_ptr<Client> a = Client::Connect(Address("a"));
  ASSERT_TRUE(a->CreateTable(Spec(table)).ok());
  ApplyOnPrimary(table, "robot/" + table, 3);  // a past there, as above
  LockstepStream::Options options;
  options.producer_id = "robot/" + table;
  options.table = table;
  absl::StatusOr<std::unique_ptr<LockstepStream>> stream = LockstepStream::Open(a.get(), options);
  ASSERT_TRUE(stream.ok());
  for (uint64_t i = 1; i <= 30; ++i) {
    const uint64_t key = i % 8;
    const double value = 0.5 * static_cast<double>(i);
    absl::StatusOr<UpdateStream::Result> r =
        (*stream)->Apply(table, absl::MakeConstSpan(&key, 1), absl::MakeConstSpan(&value, 1));
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_EQ(r->seq, i + 3);
  }
  ASSERT_TRUE((*stream)->Sync().ok());
  EXPECT_EQ((*stream)->durable_seq(), 33u);
  EXPECT_EQ((*stream)->retained_batches(), 0u);
  absl::StatusOr<v1::Table> there =
      Client::Connect(Address(NameOf(Primary(table))))->GetTable(table);
  ASSERT_TRUE(there.ok());
  EXPECT_EQ(there->total_updates(), 33u);
}

TEST_F(RoutingTest, ConcurrentCreatesOfOneTableThroughEveryNodeAgreeOnOnePrimary) {
  StartThree();
  for (int i = 0; i < 8; ++i) {
    const std::string table = absl::StrCat("race", i);
    std::vector<Outcome> outcomes(3);
    std::vector<std::thread> creators;
    const std::vector<std::string> names = {"a", "b", "c"};
    for (int n = 0; n < 3; ++n) {
      creators.emplace_back([&, n] { outcomes[n] = Create(names[n], Spec(table)); });
    }
    for (std::thread& t : creators) t.join();
    int created = 0;
    for (int n = 0; n < 3; ++n) {
      if (outcomes[n].status.ok()) {
        ++created;
        EXPECT_EQ("node-" + names[n], Primary(table));
      } else {
        ASSERT_TRUE(outcomes[n].moved.has_value()) << outcomes[n].status.error_message();
        EXPECT_EQ(outcomes[n].moved->primary_node(), Primary(table));
      }
    }
    EXPECT_EQ(created, 1) << table;
  }
}

TEST_F(RoutingTest, EveryTableCallElsewhereIsRefusedWithTheLocationAndChangesNothing) {
  StartThree();
  const std::string table = "t0";
  const std::string primary = NameOf(Primary(table));
  ASSERT_TRUE(Create(primary, Spec(table)).status.ok());
  std::string other = primary == "a" ? "b" : "a";
  std::unique_ptr<v1::Estimators::Stub> stub = Stub(other);
  auto check = [&](const char* rpc, grpc::ClientContext& context, const grpc::Status& status) {
    Outcome out = MovedOf(context, status);
    EXPECT_EQ(out.status.error_code(), grpc::StatusCode::FAILED_PRECONDITION)
        << rpc << ": " << out.status.error_message();
    ASSERT_TRUE(out.moved.has_value()) << rpc;
    EXPECT_EQ(out.moved->primary_address(), Address(primary)) << rpc;
  };
  {
    grpc::ClientContext c;
    Deadline(&c);
    v1::LookupRequest r;
    r.set_table(table);
    r.add_keys(1);
    v1::LookupResponse out;
    check("Lookup", c, stub->Lookup(&c, r, &out));
  }
  {
    grpc::ClientContext c;
    Deadline(&c);
    v1::ResetTableRequest r;
    r.set_name(table);
    v1::Table out;
    check("ResetTable", c, stub->ResetTable(&c, r, &out));
  }
  {
    grpc::ClientContext c;
    Deadline(&c);
    v1::DeleteTableRequest r;
    r.set_name(table);
    v1::DeleteTableResponse out;
    check("DeleteTable", c, stub->DeleteTable(&c, r, &out));
  }
  {
    grpc::ClientContext c;
    Deadline(&c);
    v1::RestoreRequest r;
    r.set_table(table);
    v1::RestoreResponse out;
    check("Restore", c, stub->Restore(&c, r, &out));
  }
  // The two server streams: refused before their first message.
  auto refused_stream = [&](const char* rpc, auto request, auto open, auto page) {
    grpc::ClientContext c;
    Deadline(&c);
    request.set_table(table);
    auto reader = ((*stub).*open)(&c, request);
    EXPECT_FALSE(reader->Read(&page)) << rpc;
    check(rpc, c, reader->Finish());
  };
  refused_stream("Scan", v1::ScanRequest(), &v1::Estimators::Stub::Scan, v1::ScanResponse());
  refused_stream("Watch", v1::WatchRequest(), &v1::Estimators::Stub::Watch, v1::WatchResponse());
  // The table is as it was, on its primary; the placement too.
  Outcome still = Get(primary, table);
  EXPECT_TRUE(still.status.ok());
  auto kv = client_->Get("/ccbeta/tables/" + table);
  ASSERT_TRUE(kv.ok() && kv->has_value());
}

// The raw Update stream: `batches` (table names, seqs 1, 2, ...) sent on
// one session; the results read and the stream's end.
struct StreamEnd {
  std::vector<v1::BatchResult> results;
  Outcome end;
};
StreamEnd Stream(v1::Estimators::Stub* stub, const std::string& producer,
                 const std::string& session_table, const std::vector<std::string>& batches) {
  grpc::ClientContext context;
  context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
  auto stream = stub->Update(&context);
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id(producer);
  open.mutable_open()->set_table(session_table);
  StreamEnd out;
  v1::UpdateResponse reply;
  if (stream->Write(open) && stream->Read(&reply)) {
    uint64_t seq = reply.opened().last_applied_seq();
    for (const std::string& table : batches) {
      v1::UpdateRequest batch;
      batch.mutable_batch()->set_seq(++seq);
      batch.mutable_batch()->set_table(table);
      batch.mutable_batch()->add_keys(1);
      batch.mutable_batch()->add_values(0.5);
      if (!stream->Write(batch)) break;
    }
    stream->WritesDone();
    while (stream->Read(&reply)) {
      if (reply.has_result()) out.results.push_back(reply.result());
    }
  }
  grpc::Status status = stream->Finish();
  out.end = MovedOf(context, status);
  return out;
}

TEST_F(RoutingTest, AnUpdateSessionIsOpenedOnlyWhereItsTableIsServed) {
  StartThree();
  std::string here_table, there_table;
  for (int i = 0; here_table.empty() || there_table.empty(); ++i) {
    const std::string t = absl::StrCat("u", i);
    (Primary(t) == "node-a" ? here_table : there_table) = t;
  }
  ASSERT_TRUE(Create("a", Spec(here_table)).status.ok());
  const std::string there = NameOf(Primary(there_table));
  ASSERT_TRUE(Create(there, Spec(there_table)).status.ok());
  std::unique_ptr<v1::Estimators::Stub> a = Stub("a");

  // Opened for a table another node serves: refused at the open, moved.
  StreamEnd moved = Stream(a.get(), "robot", there_table, {there_table});
  EXPECT_TRUE(moved.results.empty());
  EXPECT_EQ(moved.end.status.error_code(), grpc::StatusCode::FAILED_PRECONDITION)
      << moved.end.status.error_message();
  ASSERT_TRUE(moved.end.moved.has_value());
  EXPECT_EQ(moved.end.moved->table(), there_table);
  EXPECT_EQ(moved.end.moved->primary_address(), Address(there));
  // Naming no table: refused, with no trailer.
  StreamEnd unnamed = Stream(a.get(), "robot", "", {here_table});
  EXPECT_EQ(unnamed.end.status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  EXPECT_NE(unnamed.end.status.error_message().find("OpenSession.table"), std::string::npos)
      << unnamed.end.status.error_message();
  EXPECT_FALSE(unnamed.end.moved.has_value());
  // Opened here, a batch for another table is refused alone (its seq
  // unused: the next batch, numbered as it was, applies).
  StreamEnd mixed = Stream(a.get(), "robot", here_table, {there_table, here_table});
  EXPECT_TRUE(mixed.end.status.ok()) << mixed.end.status.error_message();
  ASSERT_EQ(mixed.results.size(), 2u);
  EXPECT_EQ(mixed.results[0].error_code(), static_cast<int>(grpc::StatusCode::FAILED_PRECONDITION));
  EXPECT_NE(mixed.results[0].error_message().find("writes table " + here_table), std::string::npos)
      << mixed.results[0].error_message();
  EXPECT_EQ(mixed.results[1].error_code(), static_cast<int>(grpc::StatusCode::OUT_OF_RANGE))
      << "seq 2 after an unused seq 1 is a gap";
  absl::StatusOr<v1::Table> untouched = Client::Connect(Address(there))->GetTable(there_table);
  ASSERT_TRUE(untouched.ok());
  EXPECT_EQ(untouched->total_updates(), 0u);
}

TEST_F(RoutingTest, ABatchForATableCreatedElsewhereAfterTheOpenEndsTheStreamMoved) {
  StartThree();
  const std::string table = NotOnA("w");
  std::unique_ptr<v1::Estimators::Stub> a = Stub("a");
  grpc::ClientContext context;
  Deadline(&context);
  auto stream = a->Update(&context);
  v1::UpdateRequest request;
  request.mutable_open()->set_producer_id("robot");
  request.mutable_open()->set_table(table);  // placed nowhere yet: opened here
  v1::UpdateResponse reply;
  ASSERT_TRUE(stream->Write(request) && stream->Read(&reply) && reply.has_opened());
  request.mutable_batch()->set_seq(1);
  request.mutable_batch()->set_table(table);
  request.mutable_batch()->add_keys(1);
  request.mutable_batch()->add_values(0.5);
  ASSERT_TRUE(stream->Write(request) && stream->Read(&reply) && reply.has_result());
  EXPECT_EQ(reply.result().error_code(), static_cast<int>(grpc::StatusCode::NOT_FOUND));
  const std::string there = NameOf(Primary(table));
  ASSERT_TRUE(Create(there, Spec(table)).status.ok());
  // Once node a's view has the placement, the same batch ends the stream.
  bool ended = false;
  for (int i = 0; i < 200 && !ended; ++i) {
    if (!stream->Write(request)) break;
    ended = !stream->Read(&reply);
    if (!ended) {
      ASSERT_EQ(reply.result().error_code(), static_cast<int>(grpc::StatusCode::NOT_FOUND));
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
  }
  if (!ended) ended = !stream->Read(&reply);
  ASSERT_TRUE(ended);
  Outcome end = MovedOf(context, stream->Finish());
  EXPECT_EQ(end.status.error_code(), grpc::StatusCode::FAILED_PRECONDITION);
  ASSERT_TRUE(end.moved.has_value());
  EXPECT_EQ(end.moved->primary_address(), Address(there));
  EXPECT_EQ(Client::Connect(Address(there))->GetTable(table)->total_updates(), 0u);
}

TEST_F(RoutingTest, InAClusterAProducersSeqsAreKeptPerTable) {
  // One node: every table is its own.
  ServingNode("a", "node-a");
  ASSERT_TRUE(Create("a", Spec("p")).status.ok());
  ASSERT_TRUE(Create("a", Spec("q")).status.ok());
  std::unique_ptr<v1::Estimators::Stub> a = Stub("a");
  // One producer_id, a session per table: each numbered from 1.
  for (const char* table : {"p", "q", "p"}) {
    StreamEnd end = Stream(a.get(), "robot", table, {table, table});
    EXPECT_TRUE(end.end.status.ok()) << end.end.status.error_message();
    ASSERT_EQ(end.results.size(), 2u);
    for (const v1::BatchResult& r : end.results) EXPECT_EQ(r.error_code(), 0) << r.error_message();
  }
  std::unique_ptr<Client> c = Client::Connect(Address("a"));
  EXPECT_EQ(c->GetTable("p")->total_updates(), 4u);
  EXPECT_EQ(c->GetTable("q")->total_updates(), 2u);
  EXPECT_EQ(c->Sync("robot", "p").value_or(0), 4u);
  EXPECT_EQ(c->Sync("robot", "q").value_or(0), 2u);
}

TEST_F(RoutingTest, ANodeAdoptsItsTablesAndDoesNotServeOnesPlacedElsewhere) {
  // Tables made by a server alone...
  {
    DaemonProcess& alone = Node("a", {});
    ASSERT_TRUE(alone.WaitServing(Address("a"), absl::Seconds(30))) << ReadLog("a");
    std::unique_ptr<Client> c = Client::Connect(Address("a"));
    ASSERT_TRUE(c->CreateTable(Spec("p")).ok());
    ASSERT_TRUE(c->CreateTable(Spec("q")).ok());
    ASSERT_TRUE(c->CreateTable(Spec("r")).ok());
    absl::StatusOr<v1::LocateResponse> local = Locate("a");
    ASSERT_TRUE(local.ok()) << local.status();
    ASSERT_EQ(local->locations_size(), 3);
    EXPECT_EQ(local->locations(0).table(), "p");
    EXPECT_EQ(local->locations(0).primary_node(), "");
    EXPECT_EQ(local->nodes_size(), 0);
    EXPECT_EQ(Locate("a", {"s"}).status().code(), absl::StatusCode::kNotFound);
    ASSERT_EQ(alone.Stop(), 0);
  }
  // ...q placed on another node meanwhile, r's placement a value that
  // cannot be read (one bad value keeps one table from being served, not
  // the node from starting).
  ASSERT_TRUE(client_->Put("/ccbeta/tables/q", PlacementJson(Placement{"node-b", {}, {}, 3})).ok());
  ASSERT_TRUE(client_->Put("/ccbeta/tables/r", "corrupt").ok());
  ServingNode("a", "node-a", {"--adopt_tables"});
  auto p = client_->Get("/ccbeta/tables/p");
  ASSERT_TRUE(p.ok() && p->has_value()) << ReadLog("a");
  EXPECT_EQ(ParsePlacement((*p)->value)->primary, "node-a");
  EXPECT_TRUE(Get("a", "p").status.ok());
  // node-b is not live: UNAVAILABLE, the location without an address.
  Outcome q = Get("a", "q");
  EXPECT_EQ(q.status.error_code(), grpc::StatusCode::UNAVAILABLE) << q.status.error_message();
  ASSERT_TRUE(q.moved.has_value());
  EXPECT_EQ(q.moved->primary_node(), "node-b");
  EXPECT_EQ(q.moved->primary_address(), "");
  EXPECT_EQ(q.moved->epoch(), 3u);
  EXPECT_NE(ReadLog("a").find("table \"q\" is placed on node node-b"), std::string::npos)
      << ReadLog("a");
  EXPECT_NE(ReadLog("a").find("table \"r\" has a placement in etcd that cannot be read"),
            std::string::npos)
      << ReadLog("a");
  EXPECT_EQ(Get("a", "r").status.error_code(), grpc::StatusCode::NOT_FOUND);
  // The node lists what it serves, not the copies it holds, and says
  // nothing of where those are (no moved trailer per copy: a node holding
  // a hundred would have passed gRPC's 8 KiB metadata limit).
  {
    grpc::ClientContext context;
    Deadline(&context);
    v1::ListTablesResponse listed;
    ASSERT_TRUE(Stub("a")->ListTables(&context, v1::ListTablesRequest(), &listed).ok());
    ASSERT_EQ(listed.tables_size(), 1);
    EXPECT_EQ(listed.tables(0).name(), "p");
    EXPECT_EQ(context.GetServerTrailingMetadata().count("ccbeta-moved-bin"), 0u);
  }

  // q's placement goes (its table deleted on node-b, say): no node serves
  // it, the stale copy here included (the outsider's finding: it came back
  // with its old data)...
  ASSERT_TRUE(client_->Delete("/ccbeta/tables/q").ok());
  for (int i = 0; i < 100 && Locate("a", {"q"}).ok(); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  Outcome gone = Get("a", "q");
  EXPECT_EQ(gone.status.error_code(), grpc::StatusCode::NOT_FOUND) << gone.status.error_message();
  // ...and a table created by that name here is a new one, not that copy.
  Outcome fresh = Create("a", Spec("q", {8, 8}));
  ASSERT_TRUE(fresh.status.ok()) << fresh.status.error_message();
  absl::StatusOr<v1::Table> q8 = Client::Connect(Address("a"))->GetTable("q");
  ASSERT_TRUE(q8.ok());
  EXPECT_EQ(q8->entries(), 64u);

  // Without --adopt_tables a node places nothing at start: p, whose
  // placement went while the node was down (deleted elsewhere), is served
  // by no one and stays unplaced.
  ASSERT_EQ(nodes_.back()->Stop(), 0);
  ASSERT_TRUE(client_->Delete("/ccbeta/tables/p").ok());
  ServingNode("a2", "node-a", {"--db=" + dir_ + "/a.db"});
  EXPECT_EQ(Get("a2", "p").status.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_FALSE(client_->Get("/ccbeta/tables/p")->has_value());
  EXPECT_NE(ReadLog("a2").find("table \"p\" is placed nowhere"), std::string::npos)
      << ReadLog("a2");
}

TEST_F(RoutingTest, DeletingATableTakesItsPlacementAndARefusedCreateLeavesNone) {
  ServingNode("a", "node-a", {"--max_entries_per_table=1000"});
  ASSERT_TRUE(Create("a", Spec("p")).status.ok());
  ASSERT_TRUE(client_->Get("/ccbeta/tables/p")->has_value());
  std::unique_ptr<Client> c = Client::Connect(Address("a"));
  ASSERT_TRUE(c->DeleteTable("p").ok());
  EXPECT_FALSE(client_->Get("/ccbeta/tables/p")->has_value());
  EXPECT_EQ(Locate("a", {"p"}).status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(c->DeleteTable("p").code(), absl::StatusCode::kNotFound);

  // Too large for the node: refused, and no placement left behind.
  Outcome big = Create("a", Spec("big", {1000, 2}));
  EXPECT_EQ(big.status.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED)
      << big.status.error_message();
  EXPECT_FALSE(client_->Get("/ccbeta/tables/big")->has_value());

  // A placement here whose table this node does not hold (a creation cut
  // short) goes with a DeleteTable.
  ASSERT_TRUE(
      client_->Put("/ccbeta/tables/orphan", PlacementJson(Placement{"node-a", {}, {}, 1})).ok());
  for (int i = 0; i < 100 && Locate("a", {"orphan"}).status().ok() == false; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(c->DeleteTable("orphan").ok());
  EXPECT_FALSE(client_->Get("/ccbeta/tables/orphan")->has_value());
}

// The outsider's finding: the node that created a table went on serving it,
// and applying batches, after its placement was deleted from etcd (a
// creator's own table was served before the view had its placement, and
// that never ended).
TEST_F(RoutingTest, ATablePlacedNowhereIsServedByNoNodeNotEvenItsCreator) {
  ServingNode("a", "node-a");
  ASSERT_TRUE(Create("a", Spec("gone")).status.ok());
  EXPECT_TRUE(Get("a", "gone").status.ok());
  ASSERT_TRUE(client_->Delete("/ccbeta/tables/gone").ok());
  grpc::Status got;
  for (int i = 0; i < 100; ++i) {
    got = Get("a", "gone").status;
    if (!got.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(got.error_code(), grpc::StatusCode::NOT_FOUND) << got.error_message();
  // A placement that does not parse (written by hand): the same, but said,
  // to the caller and in the log (the outsider's: it vanished without a
  // trace); the value mended, the table is back.
  ASSERT_TRUE(Create("a", Spec("mangled")).status.ok());
  auto kv = client_->Get("/ccbeta/tables/mangled");
  ASSERT_TRUE(kv.ok() && kv->has_value());
  ASSERT_TRUE(client_->Put("/ccbeta/tables/mangled", "{\"primary\": 7}").ok());
  for (int i = 0; i < 100; ++i) {
    got = Get("a", "mangled").status;
    if (!got.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_EQ(got.error_code(), grpc::StatusCode::NOT_FOUND) << got.error_message();
  EXPECT_NE(got.error_message().find("placement in etcd is damaged"), std::string::npos)
      << got.error_message();
  EXPECT_NE(ReadLog("a").find("etcd key \"/ccbeta/tables/mangled\" left out of this node's view"),
            std::string::npos)
      << ReadLog("a");
  ASSERT_TRUE(client_->Put("/ccbeta/tables/mangled", (*kv)->value).ok());
  for (int i = 0; i < 100; ++i) {
    got = Get("a", "mangled").status;
    if (got.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  EXPECT_TRUE(got.ok()) << got.error_message();
}

}  // namespace
}  // namespace ccbeta::cluster

namespace ccbeta::cluster {
namespace {

// A unix socket that listens and never accepts: a connection to it is
// made (the backlog) and never answered, as by a node that hangs.
int Blackhole(const std::string& path) {
  const int fd = ::socket(AF_UNIX, SOCK_STREAM, 0);
  sockaddr_un addr = {};
  addr.sun_family = AF_UNIX;
  std::snprintf(addr.sun_path, sizeof addr.sun_path, "%s", path.c_str());
  EXPECT_EQ(::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0) << path;
  EXPECT_EQ(::listen(fd, 64), 0);
  return fd;
}

// Found in review: a call whose node is gone asked every node it
// knew where the table is, each for up to 2 s, however long its timeout:
// 5 seeds that never answer held a 3-s call 10 s. Now all the asking
// together ends within the call's timeout.
TEST(RelocateTest, SeedsThatNeverAnswerHoldACallNoLongerThanItsTimeout) {
  char dir[] = "/tmp/ccbeta-relocate-XXXXXX";
  ASSERT_NE(mkdtemp(dir), nullptr);
  Client::Options options;
  options.timeout = absl::Seconds(3);
  std::vector<int> holes;
  for (int i = 0; i < 5; ++i) {
    const std::string path = absl::StrCat(dir, "/hole", i);
    holes.push_back(Blackhole(path));
    options.seeds.push_back("unix:" + path);
  }
  std::unique_ptr<Client> client = Client::Connect(absl::StrCat("unix:", dir, "/nobody"), options);
  const absl::Time start = absl::Now();
  absl::StatusOr<v1::Table> table = client->GetTable("t");
  const absl::Duration took = absl::Now() - start;
  EXPECT_FALSE(table.ok());
  std::printf("a call with 5 seeds that never answer ended after %s (timeout 3s): %s\n",
              absl::FormatDuration(took).c_str(), table.status().ToString().c_str());
  // The call's own 3 s, plus the seeds' asking within it: under 6.5 s
  // (was 10 s and more).
  EXPECT_LT(took, absl::Milliseconds(6500));
  for (int fd : holes) ::close(fd);
  std::filesystem::remove_all(dir);
}

}  // namespace
}  // namespace ccbeta::cluster
