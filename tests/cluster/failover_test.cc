// Failover (issue 21, docs/CLUSTER.md "Failover"), with real ccbetad nodes
// and a real etcd member: when a table's primary dies (SIGKILL) or is cut
// off past its lease (SIGSTOP), one of its in-sync replicas takes it over
// (epoch + 1), and a producer streaming through the real client resumes
// there exactly once: every update it was told is durable is applied, none
// twice. A replica that stops answering leaves the in-sync set (durability
// goes on without it), cannot take the table over while out, and joins
// again once it has caught up. A deposed primary that wakes refuses writes.

#include <grpcpp/grpcpp.h>
#include <signal.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <regex>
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
#include "tests/support/replicated_nodes.h"
#include "tests/support/scrape.h"
#include "tests/support/table_spec.h"

namespace ccbeta::cluster {
namespace {

using ::ccbeta::testing::Spec;

constexpr int kKeys = 64;
constexpr int kManyKeys = 16384;  // a heavier table for a replica to keep up with

// The CLI's output (stdout and stderr) for `args` against `server`.
std::string Cli(const std::string& server, const std::string& args) {
  const std::string command =
      absl::StrCat(CCBETA_CLI_PATH, " --timeout=10s --server=", server, " ", args, " 2>&1");
  FILE* pipe = popen(command.c_str(), "r");
  std::string out;
  char buffer[4096];
  for (size_t n; (n = fread(buffer, 1, sizeof buffer, pipe)) > 0;) out.append(buffer, n);
  pclose(pipe);
  return out;
}

class FailoverTest : public testing::ReplicatedNodesTest {
 protected:
  // Nodes a, b and c (with `extra` flags), and a table of 64 entries whose
  // primary is node-a, its two replicas in sync.
  void StartThree(const std::vector<std::string>& extra) {
    for (const std::string name : {"a", "b", "c"}) ServingNode(name, "node-" + name, extra);
    ASSERT_TRUE(AllSee({"a", "b", "c"}, 3));
    PickTableOf("node-a");
    ASSERT_TRUE(Client::Connect(Address("a"))->CreateTable(Spec(table_, {kKeys})).ok());
    ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.in_sync == p.replicas; }))
        << "the replicas join the in-sync set once they have the table";
  }

  // A table name whose placement over the three has `primary` first.
  void PickTableOf(const std::string& primary) {
    for (int i = 0; table_.empty(); ++i) {
      const std::string t = absl::StrCat("f", i);
      if (PlacementOver(t, {"node-a", "node-b", "node-c"}, 2).primary == primary) table_ = t;
    }
  }
  std::optional<Placement> Stored() { return StoredPlacement(table_); }
  bool WaitPlacement(const std::function<bool(const Placement&)>& want) {
    return ReplicatedNodesTest::WaitPlacement(table_, want);
  }

  // A client of node a that knows the others, and notices a silent node
  // within about 2 s.
  std::unique_ptr<Client> Learner() {
    Client::Options options;
    options.seeds = {Address("b"), Address("c")};
    options.keepalive_time = absl::Seconds(1);
    options.keepalive_timeout = absl::Seconds(1);
    return Client::Connect(Address("a"), options);
  }
  // An update stream of producer "robot/TABLE" whose results must all be OK.
  std::unique_ptr<UpdateStream> Open(Client* client) {
    UpdateStream::Options options;
    options.producer_id = "robot/" + table_;
    options.table = table_;
    options.max_batch_updates = 16;
    absl::StatusOr<std::unique_ptr<UpdateStream>> stream =
        UpdateStream::Open(client, options, [this](const UpdateStream::Result& r) {
          if (!r.status.ok()) ++failed_;
        });
    EXPECT_TRUE(stream.ok()) << stream.status();
    return stream.ok() ? *std::move(stream) : nullptr;
  }
  // `n` updates of 1.0, round the keys, counted in sent_.
  void Add(UpdateStream* stream, int n) {
    for (int i = 0; i < n; ++i) {
      const int key = next_key_++ % kKeys;
      ASSERT_TRUE(stream->Add(table_, key, 1.0).ok());
      ++sent_[key];
    }
  }
  // Each key's count, read through `via` (followed to the primary), equals
  // the updates sent to it: each applied once.
  void ExpectEachAppliedOnce(const std::string& via) {
    std::vector<uint64_t> keys;
    for (int k = 0; k < keys_; ++k) keys.push_back(k);
    absl::StatusOr<std::vector<v1::Entry>> entries =
        Client::Connect(Address(via))->Lookup(table_, keys);
    ASSERT_TRUE(entries.ok()) << entries.status();
    int wrong = 0;
    for (const v1::Entry& e : *entries) {
      if (e.count() != static_cast<uint64_t>(sent_[e.key()])) {
        ++wrong;
        ADD_FAILURE() << "key " << e.key() << ": applied " << e.count() << " times, sent "
                      << sent_[e.key()];
      }
    }
    EXPECT_EQ(wrong, 0);
    EXPECT_EQ(failed_.load(), 0);
  }

  std::string table_;
  int keys_ = kKeys;  // the table's entries
  std::map<int, int> sent_;
  int next_key_ = 0;
  std::atomic<int> failed_{0};
};

TEST_F(FailoverTest, AProducerResumesExactlyOnceOnTheReplicaThatTakesOverFromAKilledPrimary) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2"}));
  std::unique_ptr<Client> client = Learner();
  std::unique_ptr<UpdateStream> stream = Open(client.get());
  ASSERT_NE(stream, nullptr);
  Add(stream.get(), 5000);
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  Add(stream.get(), 3000);  // in flight when the primary dies
  nodes_[0]->Kill();
  const absl::Time killed = absl::Now();
  Add(stream.get(), 5000);
  ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.primary != "node-a"; }));
  const absl::Duration took = absl::Now() - killed;
  absl::Status drained = stream->Drain(absl::Seconds(60), /*durable=*/true);
  ASSERT_TRUE(drained.ok()) << drained << "\nb:\n" << ReadLog("b") << "\nc:\n" << ReadLog("c");
  stream->Close();
  const Placement p = *Stored();
  EXPECT_EQ(p.epoch, 2);
  EXPECT_EQ(p.replicas.size(), 2u);
  std::printf(
      "a killed primary's table taken over by %s (epoch %lld) %s after the kill "
      "(--node_lease=2s)\n",
      p.primary.c_str(), static_cast<long long>(p.epoch), absl::FormatDuration(took).c_str());
  const std::string primary = NameOf(p.primary);
  ExpectEachAppliedOnce(primary);
  // The other replica catches up from the new primary, bit for bit.
  const std::string other = primary == "b" ? "c" : "b";
  ASSERT_TRUE(WaitPlacement([&](const Placement& q) { return q.InSync("node-" + other); }));
  ExpectSameTable(primary, other, table_);
}

TEST_F(FailoverTest, APrimaryStoppedPastItsLeaseIsReplacedAndRefusesWritesWhenItWakes) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2"}));
  std::unique_ptr<Client> client = Learner();
  std::unique_ptr<UpdateStream> stream = Open(client.get());
  ASSERT_NE(stream, nullptr);
  Add(stream.get(), 4000);
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  nodes_[0]->Signal(SIGSTOP);  // as if cut off from etcd and everyone
  Add(stream.get(), 4000);
  ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.primary != "node-a"; }));
  absl::Status drained = stream->Drain(absl::Seconds(60), /*durable=*/true);
  ASSERT_TRUE(drained.ok()) << drained;
  const Placement p = *Stored();
  nodes_[0]->Signal(SIGCONT);
  // At once, before it has heard of etcd: a batch on the old primary is
  // not applied (its lease has lapsed by its own clock).
  {
    auto stub = v1::Estimators::NewStub(
        grpc::CreateChannel(Address("a"), grpc::InsecureChannelCredentials()));
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    auto raw = stub->Update(&context);
    v1::UpdateRequest request;
    request.mutable_open()->set_producer_id("robot/" + table_);
    request.mutable_open()->set_table(table_);
    v1::UpdateResponse reply;
    if (raw->Write(request) && raw->Read(&reply) && reply.has_opened()) {
      request.Clear();
      request.mutable_batch()->set_seq(reply.opened().last_applied_seq() + 1);
      request.mutable_batch()->set_table(table_);
      request.mutable_batch()->add_keys(0);
      request.mutable_batch()->add_values(1.0);
      const bool answered = raw->Write(request) && raw->Read(&reply);
      EXPECT_FALSE(answered && reply.has_result() && reply.result().error_code() == 0)
          << "the deposed primary applied a batch";
    }
    raw->WritesDone();
    const grpc::Status ended = raw->Finish();
    EXPECT_FALSE(ended.ok());
    std::printf("the deposed primary, woken, ended the session: %d %s\n", ended.error_code(),
                ended.error_message().c_str());
  }
  Add(stream.get(), 1000);  // the stream goes on, on the new primary
  ASSERT_TRUE(stream->Drain(absl::Seconds(60), /*durable=*/true).ok());
  stream->Close();
  ExpectEachAppliedOnce(NameOf(p.primary));
  // The old primary is a replica now, and catches up.
  ASSERT_TRUE(WaitPlacement([](const Placement& q) { return q.InSync("node-a"); })) << ReadLog("a");
  ExpectSameTable(NameOf(p.primary), "a", table_);
}

TEST_F(FailoverTest, AReplicaThatStopsAnsweringLeavesTheInSyncSetAndCannotTakeOver) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2", "--replica_timeout=300ms"}));
  std::unique_ptr<Client> client = Learner();
  std::unique_ptr<UpdateStream> stream = Open(client.get());
  ASSERT_NE(stream, nullptr);
  Add(stream.get(), 2000);
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  // node-b stops, for less than its lease: still live, but silent.
  testing::DaemonProcess& b = *nodes_[1];
  b.Signal(SIGSTOP);
  Add(stream.get(), 2000);
  // Durable without it, once it is out of the set.
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  std::optional<Placement> out = Stored();
  ASSERT_TRUE(out.has_value());
  EXPECT_FALSE(out->InSync("node-b"));
  EXPECT_TRUE(out->InSync("node-c"));
  // Any node tells, and the CLI shows it.
  absl::StatusOr<v1::LocateResponse> located = Client::Connect(Address("c"))->Locate({table_});
  ASSERT_TRUE(located.ok()) << located.status();
  EXPECT_EQ(std::vector<std::string>(located->locations(0).in_sync_nodes().begin(),
                                     located->locations(0).in_sync_nodes().end()),
            std::vector<std::string>{"node-c"});
  const std::string status = Cli(Address("c"), "cluster status");
  EXPECT_NE(status.find("node-b (behind)"), std::string::npos) << status;
  EXPECT_EQ(status.find("node-c (behind)"), std::string::npos) << status;
  // The primary dies while node-b is out: node-c, in sync, takes over;
  // node-b, behind, must not.
  nodes_[0]->Kill();
  ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.primary != "node-a"; }));
  EXPECT_EQ(Stored()->primary, "node-c");
  b.Signal(SIGCONT);
  Add(stream.get(), 1000);
  ASSERT_TRUE(stream->Drain(absl::Seconds(60), /*durable=*/true).ok());
  stream->Close();
  ExpectEachAppliedOnce("c");
  // node-b catches up from node-c and joins again.
  ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.InSync("node-b"); })) << ReadLog("b");
  ExpectSameTable("c", "b", table_);
}

// A replica in sync that stops answering holds a durable write back for
// one --replica_timeout, not two. It was two: taken out of the set, it was
// required again at once (a mark of the primary's queue, not kept while it
// was in sync, said it was close behind), and durability waited for it
// until that timed out too (4.04 s with 2 s).
TEST_F(FailoverTest, AStoppedInSyncReplicaHoldsADurableWriteBackForOneReplicaTimeout) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2"}));  // --replica_timeout=2s
  std::unique_ptr<Client> client = Learner();
  std::unique_ptr<UpdateStream> stream = Open(client.get());
  ASSERT_NE(stream, nullptr);
  // A while in sync, so that anything it was marked with is old.
  absl::SleepFor(absl::Milliseconds(2500));
  Add(stream.get(), 16);
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  nodes_[1]->Signal(SIGSTOP);
  Add(stream.get(), 16);
  const absl::Time start = absl::Now();
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  const absl::Duration held = absl::Now() - start;
  nodes_[1]->Signal(SIGCONT);
  std::printf("a stopped replica held a durable write back %s (--replica_timeout=2s)\n",
              absl::FormatDuration(held).c_str());
  // At least the timeout; under 3.5 s, where two timeouts are 4 (measured
  // 2.01 to 2.05 s; the margin is for the sanitizer build under load).
  EXPECT_GE(held, absl::Milliseconds(1900));
  EXPECT_LT(held, absl::Milliseconds(3500)) << ReadLog("a");
  stream->Close();
  ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.InSync("node-b"); })) << ReadLog("a");
}

// A new table's replicas join its in-sync set while a producer streams
// into it without a pause, even one that runs a quarter of the time (a
// slower machine). The CI's hang: the producer keeps a commit in flight to
// the slow replica at every moment, so "everything queued acknowledged"
// was never seen; once its wait as a new replica timed out, it was behind
// the primary for good, the table's in-sync set held only the other
// replica (or none), and a primary killed then left its table to nobody.
// Now a new replica joins once it has the commit that created the table:
// it was waited for from that commit on.
TEST_F(FailoverTest, ASlowReplicaOfANewTableJoinsTheInSyncSetWhileAProducerStreamsWithoutPause) {
  for (const std::string name : {"a", "b", "c"}) {
    // (2 s, the default: with 1 s, the sanitizer build's slowed node-b
    // left the set again once in CI, held back past it under load.)
    ServingNode(name, "node-" + name, {"--replicas=2", "--replica_timeout=2s"});
  }
  ASSERT_TRUE(AllSee({"a", "b", "c"}, 3));
  PickTableOf("node-a");
  testing::DaemonProcess& b = *nodes_[1];
  std::atomic<bool> slowed{true};
  std::thread slow([&] {
    while (slowed.load()) {
      b.Signal(SIGSTOP);
      absl::SleepFor(absl::Milliseconds(30));
      b.Signal(SIGCONT);
      absl::SleepFor(absl::Milliseconds(10));
    }
  });
  std::unique_ptr<Client> client = Learner();
  keys_ = kManyKeys;
  ASSERT_TRUE(client->CreateTable(Spec(table_, {kManyKeys})).ok());
  std::unique_ptr<UpdateStream> stream = Open(client.get());
  ASSERT_NE(stream, nullptr);
  std::atomic<bool> stop{false};
  std::atomic<int> pause_ms{0};
  std::map<int, int> sent;
  std::thread producer([&] {
    // As fast as durability allows (the stream's window always full), or
    // paced; each commit touches thousands of entries.
    std::vector<uint64_t> keys(256);
    const std::vector<double> values(keys.size(), 1.0);
    for (uint64_t n = 0; !stop.load(); ++n) {
      for (size_t i = 0; i < keys.size(); ++i) keys[i] = (n * 257 + i * 61) % kManyKeys;
      if (!stream->AddBatch(table_, keys, values).ok()) return;
      for (uint64_t k : keys) ++sent[k];
      absl::SleepFor(absl::Milliseconds(pause_ms.load()));
    }
  });
  const absl::Time created = absl::Now();
  // (At most 120 s: the sanitizer build under CI's load took 33 s.)
  const bool joined = ReplicatedNodesTest::WaitPlacement(
      table_, [](const Placement& p) { return p.in_sync.size() == 2; }, 120);
  const absl::Duration took = absl::Now() - created;
  // Still in the set a second later, the producer paced by node-b.
  absl::SleepFor(absl::Seconds(1));
  const bool stayed = joined && Stored()->InSync("node-b");
  slowed = false;
  slow.join();
  b.Signal(SIGCONT);
  // Then node-b is silent past --replica_timeout, leaves the set, and
  // wakes at full speed, behind: it joins again, the producer streaming,
  // paced now at 100 batches a second. (Unpaced, the primary runs ahead
  // of a replica no faster than itself for as long as that lasts; the
  // sanitizer build's node-b never caught up: docs/CLUSTER.md.)
  pause_ms = 10;
  b.Signal(SIGSTOP);
  const bool left = WaitPlacement([](const Placement& p) { return !p.InSync("node-b"); });
  absl::SleepFor(absl::Milliseconds(500));
  b.Signal(SIGCONT);
  const absl::Time woke = absl::Now();
  const bool back = left && ReplicatedNodesTest::WaitPlacement(
                                table_, [](const Placement& p) { return p.InSync("node-b"); }, 120);
  const absl::Duration rejoined = absl::Now() - woke;
  const bool streaming = !stop.load() && stream->failure().ok();
  stop = true;
  producer.join();
  EXPECT_TRUE(joined) << "both replicas join while the producer streams\n" << ReadLog("a");
  EXPECT_TRUE(stayed) << "node-b stays in the set, the producer paced by it\n" << ReadLog("a");
  EXPECT_TRUE(left);
  EXPECT_TRUE(back) << "node-b joins again while the producer streams\n" << ReadLog("a");
  EXPECT_TRUE(streaming);
  std::printf(
      "both replicas in sync %s after the creation (node-b slowed), node-b again %s after it "
      "woke, the producer streaming\n",
      absl::FormatDuration(took).c_str(), absl::FormatDuration(rejoined).c_str());
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  stream->Close();
  sent_ = sent;
  ExpectEachAppliedOnce("a");
  ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.in_sync.size() == 2; }));
  ExpectSameTable("a", "b", table_);
  ExpectSameTable("a", "c", table_);
}

// Seeds for unary calls and the CLI (docs/CLUSTER.md "Which node serves a
// table"): with the node a client was made for dead, a call about a table
// asks the seeds where it is, and a call any node answers goes to the
// first seed that answers. Without seeds, the call fails UNAVAILABLE.
TEST_F(FailoverTest, WithItsNodeDeadAClientsUnaryCallsAndTheCliAskTheSeeds) {
  ASSERT_NO_FATAL_FAILURE(StartThree({}));
  nodes_[2]->Kill();  // node-c, a replica
  Client::Options options;
  options.seeds = {Address("b"), Address("a")};
  options.timeout = absl::Seconds(5);
  std::unique_ptr<Client> via_c = Client::Connect(Address("c"), options);
  absl::StatusOr<v1::Table> got = via_c->GetTable(table_);
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(got->name(), table_);
  EXPECT_TRUE(via_c->Lookup(table_, {0, 1}).ok());
  EXPECT_TRUE(via_c->ResetTable(table_).ok());
  absl::StatusOr<v1::LocateResponse> located = via_c->Locate();
  ASSERT_TRUE(located.ok()) << located.status();
  EXPECT_EQ(located->locations_size(), 1);
  absl::StatusOr<v1::Table> created = via_c->CreateTable(Spec("made.via.seed", {kKeys}));
  EXPECT_TRUE(created.ok()) << created.status();
  EXPECT_TRUE(Client::Connect(Address("a"))->GetTable("made.via.seed").ok());
  // Calls about one node do not go elsewhere; nor does a client without seeds.
  EXPECT_EQ(via_c->GetServerInfo().status().code(), absl::StatusCode::kUnavailable);
  Client::Options alone;
  alone.timeout = absl::Seconds(2);
  EXPECT_EQ(Client::Connect(Address("c"), alone)->GetTable(table_).status().code(),
            absl::StatusCode::kUnavailable);
  // The CLI: --seeds.
  const std::string described =
      Cli(Address("c"), "--seeds=" + Address("b") + "," + Address("a") + " describe " + table_);
  EXPECT_NE(described.find(table_), std::string::npos) << described;
  EXPECT_EQ(described.find("UNAVAILABLE"), std::string::npos) << described;
  const std::string without = Cli(Address("c"), "describe " + table_);
  EXPECT_NE(without.find("UNAVAILABLE"), std::string::npos) << without;
}

// The port a node's log announces for "metrics" or "web view".
int PortIn(const std::string& log, const std::string& what) {
  std::smatch m;
  return std::regex_search(log, m, std::regex(what + " on [^ ]+ \\(port ([0-9]+)\\)"))
             ? std::stoi(m[1])
             : 0;
}

// Each replica's lag, as the primary tells it in Locate (no other node
// knows), the CLI, the metrics; and the web view names each table's node.
TEST_F(FailoverTest, AStoppedReplicasLagGrowsAndItsPrimaryTellsItEverywhere) {
  ASSERT_NO_FATAL_FAILURE(
      StartThree({"--metrics_listen=127.0.0.1:0", "--http_listen=127.0.0.1:0"}));
  std::unique_ptr<Client> client = Learner();
  std::unique_ptr<UpdateStream> stream = Open(client.get());
  ASSERT_NE(stream, nullptr);
  Add(stream.get(), 500);
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  auto lag = [&](const std::string& via) {
    std::map<std::string, double> out;
    absl::StatusOr<v1::LocateResponse> l = Client::Connect(Address(via))->Locate({table_});
    EXPECT_TRUE(l.ok()) << l.status();
    if (!l.ok()) return out;
    for (const v1::ReplicaLag& r : l->locations(0).replica_lag()) out[r.node_id()] = r.seconds();
    return out;
  };
  // Durable with sync replication: both hold everything.
  EXPECT_EQ(lag("a"), (std::map<std::string, double>{{"node-b", 0}, {"node-c", 0}}));
  EXPECT_TRUE(lag("c").empty()) << "only the primary knows";
  // node-b stops (for less than its lease); node-c goes on.
  testing::DaemonProcess& b = *nodes_[1];
  b.Signal(SIGSTOP);
  const absl::Time stopped = absl::Now();
  Add(stream.get(), 1000);
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  absl::SleepFor(absl::Seconds(1) - (absl::Now() - stopped));
  const std::map<std::string, double> behind = lag("a");
  const double most = absl::ToDoubleSeconds(absl::Now() - stopped);
  ASSERT_EQ(behind.count("node-b"), 1u);
  EXPECT_GE(behind.at("node-b"), 1.0);
  EXPECT_LE(behind.at("node-b"), most);
  EXPECT_EQ(behind.at("node-c"), 0.0);
  const std::string status = Cli(Address("c"), "cluster status");
  // (In replica_nodes' order; node-b's lease may have lapsed meanwhile:
  // then it is down too.)
  EXPECT_TRUE(std::regex_search(status, std::regex("node-b (\\(down\\) )?\\(behind\\) [0-9.]+s")))
      << status;
  EXPECT_NE(status.find("node-c 0"), std::string::npos) << status;
  const std::string json_text = Cli(Address("c"), "cluster status -o json");  // (and stderr)
  const nlohmann::json json =
      nlohmann::json::parse(json_text.substr(json_text.find('{')), nullptr, false);
  ASSERT_TRUE(json.is_object()) << json_text;
  EXPECT_GE(json["tables"][0]["lag_seconds"]["node-b"].get<double>(), 1.0) << json;
  const std::string metrics = testing::Scrape(PortIn(ReadLog("a"), "metrics"));
  EXPECT_GE(testing::Value(metrics, "ccbeta_replication_lag_seconds{table=\"" + table_ +
                                        "\",replica=\"node-b\"}"),
            1.0)
      << metrics;
  EXPECT_EQ(testing::Value(metrics, "ccbeta_cluster_primary_tables"), 1) << metrics;
  EXPECT_EQ(testing::Value(metrics, "ccbeta_cluster_replica_tables"), 0) << metrics;
  const std::string on_c = testing::Scrape(PortIn(ReadLog("c"), "metrics"));
  EXPECT_EQ(testing::Value(on_c, "ccbeta_cluster_primary_tables"), 0) << on_c;
  EXPECT_EQ(testing::Value(on_c, "ccbeta_cluster_replica_tables"), 1) << on_c;
  EXPECT_EQ(on_c.find("ccbeta_replication_lag_seconds{"), std::string::npos) << on_c;
  // The web view: served here on node-a; node-c shows its copy of node-a's.
  for (const std::string name : {"a", "c"}) {
    const testing::HttpResponse web =
        testing::HttpGet(PortIn(ReadLog(name), "web view"), "/api/tables");
    ASSERT_EQ(web.status, 200) << web.body;
    const nlohmann::json tables = nlohmann::json::parse(web.body, nullptr, false);
    ASSERT_TRUE(tables.is_array() && tables.size() == 1) << web.body;
    const nlohmann::json& placement = tables[0]["placement"];
    EXPECT_EQ(placement["primary_node"], "node-a") << web.body;
    EXPECT_EQ(placement["primary_address"], Address("a")) << web.body;
    EXPECT_EQ(placement["served_here"], name == "a") << web.body;
    EXPECT_EQ(placement["epoch"], 1) << web.body;
  }
  // Back, caught up: no lag.
  b.Signal(SIGCONT);
  ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.in_sync == p.replicas; }));
  std::map<std::string, double> now;
  for (int i = 0; i < 100 && now != std::map<std::string, double>{{"node-b", 0}, {"node-c", 0}};
       ++i) {
    absl::SleepFor(absl::Milliseconds(50));
    now = lag("a");
  }
  EXPECT_EQ(now, (std::map<std::string, double>{{"node-b", 0}, {"node-c", 0}}));
  stream->Close();
}

TEST_F(FailoverTest, APrimaryThatCannotRenewItsLeaseStopsServingBeforeItCouldLapse) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2"}));
  Client::Options direct;
  direct.follow_moved = false;
  direct.timeout = absl::Seconds(1);
  std::unique_ptr<Client> a = Client::Connect(Address("a"), direct);
  ASSERT_TRUE(a->GetTable(table_).ok());
  etcd_->process().Signal(SIGSTOP);  // no renewal answers from now on
  const absl::Time stopped = absl::Now();
  absl::Status refused;
  absl::Duration took;
  for (int i = 0; i < 100; ++i) {
    refused = a->GetTable(table_).status();
    took = absl::Now() - stopped;
    if (!refused.ok()) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  // Nor does it vouch for its view of the cluster: Locate, and so `ccbeta
  // cluster status`, say it is out of touch (the outsider saw a healthy
  // status with etcd down).
  absl::StatusOr<v1::LocateResponse> located = a->Locate();
  const std::string status = Cli(Address("a"), "cluster status");
  etcd_->process().Signal(SIGCONT);
  EXPECT_TRUE(absl::IsUnavailable(located.status())) << located.status();
  EXPECT_NE(status.find("cannot renew its lease in etcd"), std::string::npos) << status;
  EXPECT_TRUE(absl::IsUnavailable(refused)) << refused;
  // Before the lease (2 s, renewed last at most 2/3 s before the stop) can
  // have lapsed in etcd: no other node can have taken the table yet.
  EXPECT_LT(took, absl::Seconds(2));
  std::printf("a primary out of touch with etcd stopped serving %s after etcd stopped: %s\n",
              absl::FormatDuration(took).c_str(), refused.ToString().c_str());
  // etcd back: the table is served again, by its primary or after a
  // failover by another node.
  Client::Options follow;
  follow.timeout = absl::Seconds(1);
  std::unique_ptr<Client> b = Client::Connect(Address("b"), follow);
  bool served = false;
  for (int i = 0; i < 300 && !served; ++i) {
    served = b->GetTable(table_).ok();
    if (!served) std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  EXPECT_TRUE(served) << ReadLog("a");
}

// Moving a table (MoveTable, `ccbeta move`): a planned change of primary.
class MoveTest : public FailoverTest {
 protected:
  // A producer through a client that knows every node, streaming `table_`
  // without a pause (pacing each batch of 16 by `pause`) until Stop.
  struct Producer {
    std::unique_ptr<Client> client;
    std::unique_ptr<UpdateStream> stream;
    std::atomic<bool> stop{false};
    std::map<int, int> sent;
    std::thread thread;
    // The longest time durable_seq stood still while batches waited.
    absl::Duration longest;
  };
  std::unique_ptr<Producer> Produce(absl::Duration pause) {
    auto p = std::make_unique<Producer>();
    p->client = Learner();
    p->stream = Open(p->client.get());
    if (p->stream == nullptr) return nullptr;
    p->thread = std::thread([this, p = p.get(), pause] {
      uint64_t durable = 0;
      absl::Time since = absl::Now();
      for (int key = 0; !p->stop.load(); key = (key + 1) % kKeys) {
        if (!p->stream->Add(table_, key, 1.0).ok()) return;
        ++p->sent[key];
        if (key % 16 == 15) absl::SleepFor(pause);
        const uint64_t now = p->stream->durable_seq();
        if (now != durable || p->stream->retained_batches() == 0) {
          durable = now;
          since = absl::Now();
        }
        p->longest = std::max(p->longest, absl::Now() - since);
      }
    });
    return p;
  }
  // Stops it, drains it (every batch durable), and checks each update
  // applied once, read through `via`.
  void Finish(Producer* p, const std::string& via) {
    p->stop = true;
    if (p->thread.joinable()) p->thread.join();
    absl::Status drained = p->stream->Drain(absl::Seconds(30), /*durable=*/true);
    EXPECT_TRUE(drained.ok()) << drained;
    p->stream->Close();
    sent_ = p->sent;
    ExpectEachAppliedOnce(via);
  }
  // Streams on, after a stop (paced as Produce's, by 200 us).
  void Resume(Producer* p) {
    p->stop = false;
    p->thread = std::thread([p, this] {
      for (int key = 0; !p->stop.load(); key = (key + 1) % kKeys) {
        if (!p->stream->Add(table_, key, 1.0).ok()) return;
        ++p->sent[key];
        if (key % 16 == 15) absl::SleepFor(absl::Microseconds(200));
      }
    });
  }
  absl::StatusOr<v1::TableLocation> Move(const std::string& via, const std::string& node,
                                         absl::Duration timeout = absl::Seconds(30)) {
    Client::Options options;
    options.timeout = timeout;
    return Client::Connect(Address(via), options)->MoveTable(table_, node);
  }
};

TEST_F(MoveTest, AProducerResumesExactlyOnceOnTheReplicaItsTableIsMovedTo) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2"}));
  // node-a takes node-b's place among the replicas, in its order.
  std::vector<std::string> replicas = Stored()->replicas;
  std::replace(replicas.begin(), replicas.end(), std::string("node-b"), std::string("node-a"));
  std::unique_ptr<Producer> producer = Produce(absl::Microseconds(200));
  ASSERT_NE(producer, nullptr);
  absl::SleepFor(absl::Seconds(1));
  const absl::Time asked = absl::Now();
  absl::StatusOr<v1::TableLocation> moved = Move("c", "node-b");  // asked of a replica: followed
  const absl::Duration took = absl::Now() - asked;
  ASSERT_TRUE(moved.ok()) << moved.status() << "\n" << ReadLog("a");
  EXPECT_EQ(moved->primary_node(), "node-b");
  EXPECT_EQ(moved->epoch(), 2u);
  EXPECT_EQ(std::vector<std::string>(moved->replica_nodes().begin(), moved->replica_nodes().end()),
            replicas);
  absl::SleepFor(absl::Seconds(1));  // streaming on, at node-b
  Finish(producer.get(), "b");
  const Placement p = *Stored();
  EXPECT_EQ(p.primary, "node-b");
  EXPECT_EQ(p.epoch, 2);
  std::printf(
      "a table moved from node-a to node-b in %s while a producer streamed; the producer's "
      "longest wait for durability %s, %llu reconnects\n",
      absl::FormatDuration(took).c_str(), absl::FormatDuration(producer->longest).c_str(),
      static_cast<unsigned long long>(producer->stream->reconnects()));
  // node-a, a replica now, and node-c catch up from node-b, bit for bit.
  ASSERT_TRUE(WaitPlacement([](const Placement& q) { return q.in_sync.size() == 2; }));
  ExpectSameTable("b", "a", table_);
  ExpectSameTable("b", "c", table_);
  // Moved back: the same again.
  moved = Move("b", "node-a");
  ASSERT_TRUE(moved.ok()) << moved.status();
  EXPECT_EQ(moved->primary_node(), "node-a");
  EXPECT_EQ(moved->epoch(), 3u);
}

TEST_F(MoveTest, ATableMovedToANodeThatWasNoReplicaLeavesItsOldPrimary) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=1"}));
  const Placement before = *Stored();
  ASSERT_EQ(before.replicas.size(), 1u);
  const std::string other = before.replicas[0] == "node-b" ? "node-c" : "node-b";
  std::unique_ptr<Producer> producer = Produce(absl::Microseconds(200));
  ASSERT_NE(producer, nullptr);
  absl::SleepFor(absl::Milliseconds(500));
  absl::StatusOr<v1::TableLocation> moved = Move("a", other);
  ASSERT_TRUE(moved.ok()) << moved.status() << "\n" << ReadLog("a");
  EXPECT_EQ(moved->primary_node(), other);
  EXPECT_EQ(std::vector<std::string>(moved->replica_nodes().begin(), moved->replica_nodes().end()),
            before.replicas);
  absl::SleepFor(absl::Milliseconds(500));
  Finish(producer.get(), NameOf(other));
  ASSERT_TRUE(WaitPlacement([](const Placement& q) { return q.in_sync.size() == 1; }));
  ExpectSameTable(NameOf(other), NameOf(before.replicas[0]), table_);
  // node-a's copy goes: it is out of the placement.
  bool gone = false;
  for (int i = 0; i < 100 && !gone; ++i) {
    testing::Loaded a = testing::Load(Db("a"));
    gone = a.status.ok() && absl::IsNotFound(a.registry->GetTable(table_).status());
    if (!gone) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_TRUE(gone) << ReadLog("a");
}

// The outsider's: moved to a node that was no replica, back, and to it
// again, the table's primary did not hold it (NOT_FOUND; a create then
// replaced every copy with an empty table), and random moves lost updates
// from entries while the totals kept them. The primary's stream to a node
// still counted that node as having the table from the first time, and sent
// it no snapshot.
TEST_F(MoveTest, ATableMovedBackAndForthBetweenNodesThatWereNoReplicasStaysWhole) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=1"}));
  const std::string replica = Stored()->replicas[0];
  const std::string other = replica == "node-b" ? "node-c" : "node-b";
  // Updates first, then moves with nothing streaming (a commit sent to a
  // node without the table restarted the stream, with snapshots: a
  // producer streaming hid the fault), then moves while one streams.
  std::unique_ptr<Producer> producer = Produce(absl::Microseconds(200));
  ASSERT_NE(producer, nullptr);
  absl::SleepFor(absl::Milliseconds(300));
  producer->stop = true;
  producer->thread.join();
  ASSERT_TRUE(producer->stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  const std::vector<std::string> route = {other, "node-a", other, "node-a", other, "node-a"};
  for (size_t i = 0; i < route.size(); ++i) {
    if (i == 3) Resume(producer.get());  // streaming again
    absl::StatusOr<v1::TableLocation> moved = Move(NameOf(Stored()->primary), route[i]);
    ASSERT_TRUE(moved.ok()) << "move " << i << " to " << route[i] << ": " << moved.status();
    EXPECT_EQ(moved->primary_node(), route[i]);
    EXPECT_EQ(
        std::vector<std::string>(moved->replica_nodes().begin(), moved->replica_nodes().end()),
        std::vector<std::string>{replica});
    // Served, whole, where it went.
    absl::StatusOr<v1::Table> held = Client::Connect(Address(NameOf(route[i])))->GetTable(table_);
    ASSERT_TRUE(held.ok()) << "move " << i << " to " << route[i] << ": " << held.status();
    absl::SleepFor(absl::Milliseconds(300));
  }
  Finish(producer.get(), NameOf(route.back()));
  absl::StatusOr<v1::Table> t = Client::Connect(Address("a"))->GetTable(table_);
  ASSERT_TRUE(t.ok()) << t.status();
  uint64_t sent = 0;
  for (const auto& [key, n] : sent_) sent += n;
  EXPECT_EQ(t->total_updates(), sent);
  ASSERT_TRUE(WaitPlacement([](const Placement& q) { return q.in_sync.size() == 1; }));
  ExpectSameTable(NameOf(route.back()), NameOf(replica), table_);
}

// Found by review: a move abandoned after its target had copied the table
// (its deadline passed between the copy and the target's joining the
// in-sync set) took the target out of the placement, but the primary's
// stream to it still counted it as holding the table. Made a replica again
// (same epoch), it got only the commits after that, no snapshot, and
// joined the in-sync set with a copy missing what was applied in between:
// moved to it, the table lost acknowledged updates. Moves with ever longer
// deadlines, until one is abandoned with the copy made.
TEST_F(MoveTest, ANodeAnAbandonedMoveLeftWithACopyGetsASnapshotWhenMadeAReplicaAgain) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=1"}));
  std::unique_ptr<Producer> producer = Produce(absl::Microseconds(200));
  ASSERT_NE(producer, nullptr);
  const auto pause = [&] {
    absl::SleepFor(absl::Milliseconds(300));
    producer->stop = true;
    producer->thread.join();
    ASSERT_TRUE(producer->stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  };
  ASSERT_NO_FATAL_FAILURE(pause());
  std::string ghost;  // the node left with a copy
  int tries = 0;
  for (absl::Duration deadline = absl::Milliseconds(20); ghost.empty() && tries < 60; ++tries) {
    const Placement p = *Stored();
    std::string target;
    for (const std::string n : {"node-a", "node-b", "node-c"}) {
      if (n != p.primary && n != p.replicas[0]) target = n;
    }
    absl::StatusOr<v1::TableLocation> moved = Move(NameOf(p.primary), target, deadline);
    if (moved.ok()) continue;  // made: from the new placement, a little later
    ASSERT_TRUE(WaitPlacement([&](const Placement& q) { return q.replicas == p.replicas; }))
        << "the added replica is taken out again";
    for (int i = 0; i < 20 && ghost.empty(); ++i) {
      testing::Loaded t = testing::Load(Db(NameOf(target)));
      if (t.status.ok() && t.registry->GetTable(table_).ok()) ghost = target;
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
    }
    deadline += absl::Milliseconds(10);
  }
  ASSERT_FALSE(ghost.empty()) << "no abandoned move left a copy in " << tries << " tries";
  // Updates the copy misses.
  Resume(producer.get());
  ASSERT_NO_FATAL_FAILURE(pause());
  absl::StatusOr<v1::TableLocation> moved = Move(NameOf(Stored()->primary), ghost);
  ASSERT_TRUE(moved.ok()) << moved.status();
  EXPECT_EQ(moved->primary_node(), ghost);
  Finish(producer.get(), NameOf(ghost));
  std::printf("an abandoned move left a copy on %s after %d tries\n", ghost.c_str(), tries);
}

TEST_F(MoveTest, AMoveThatCannotBeMadeIsRefusedWithItsCodeAndChangesNothing) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=1"}));
  const Placement before = *Stored();
  const std::string other = before.replicas[0] == "node-b" ? "node-c" : "node-b";
  struct Case {
    std::string table, node;
    absl::StatusCode code;
  };
  const std::vector<Case> cases = {
      {"missing", "node-b", absl::StatusCode::kNotFound},
      {"Bad Name", "node-b", absl::StatusCode::kInvalidArgument},
      {"caf\xc3\xa9", "node-b", absl::StatusCode::kInvalidArgument},
      {table_, "", absl::StatusCode::kInvalidArgument},
      {table_, "a/b", absl::StatusCode::kInvalidArgument},
      {table_, std::string(65, 'n'), absl::StatusCode::kInvalidArgument},
      {table_, "node-z", absl::StatusCode::kFailedPrecondition},  // not live
  };
  for (const Case& c : cases) {
    absl::StatusOr<v1::TableLocation> moved =
        Client::Connect(Address("a"))->MoveTable(c.table, c.node);
    EXPECT_EQ(moved.status().code(), c.code)
        << c.table << " to " << c.node << ": " << moved.status();
  }
  // (Bytes that are not UTF-8: tests/faults/bad_input_test.cc.)
  // To its primary: nothing changes.
  absl::StatusOr<v1::TableLocation> same = Move("a", "node-a");
  ASSERT_TRUE(same.ok()) << same.status();
  EXPECT_EQ(same->epoch(), 1u);
  // A node that cannot catch up in time (stopped, not yet past its lease):
  // DEADLINE_EXCEEDED, and the replica added for the move is taken out.
  testing::DaemonProcess& target = *nodes_[other == "node-b" ? 1 : 2];
  target.Signal(SIGSTOP);
  absl::StatusOr<v1::TableLocation> late = Move("a", other, absl::Milliseconds(800));
  target.Signal(SIGCONT);
  EXPECT_EQ(late.status().code(), absl::StatusCode::kDeadlineExceeded) << late.status();
  EXPECT_TRUE(WaitPlacement([&](const Placement& p) { return p.replicas == before.replicas; }))
      << "the added replica is taken out again";
  // Nothing else changed: still served by node-a, at its epoch.
  const Placement after = *Stored();
  EXPECT_EQ(after.primary, "node-a");
  EXPECT_EQ(after.epoch, before.epoch);
  EXPECT_TRUE(Client::Connect(Address("a"))->GetTable(table_).ok());
  // The CLI: moved, and a node that is not there.
  const std::string cli = Cli(Address("b"), "move " + table_ + " " + other);
  EXPECT_NE(cli.find("table " + table_ + ": primary " + other + ", replicas " + before.replicas[0] +
                     ", epoch 2"),
            std::string::npos)
      << cli;
  const std::string refused = Cli(Address("b"), "move " + table_ + " node-z");
  EXPECT_NE(refused.find("node node-z is not live"), std::string::npos) << refused;
}

// While a move waits for its new node (stopped here, so that the move
// gives up after --replica_timeout), the table is served nowhere: a unary
// call about it waits and asks again (UNAVAILABLE with the moved trailer
// and no address) instead of failing at once, and is answered once the
// table is served again (the outsider's `ccbeta observe` during a move).
TEST_F(MoveTest, AUnaryCallDuringAMoveWaitsUntilTheTableIsServedAgain) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2"}));
  ASSERT_TRUE(WaitPlacement([](const Placement& p) { return p.in_sync.size() == 2; }));
  ASSERT_EQ(Stored()->primary, "node-a");
  std::unique_ptr<Client> learner = Learner();
  std::unique_ptr<UpdateStream> stream = Open(learner.get());
  ASSERT_NE(stream, nullptr);
  testing::DaemonProcess& b = *nodes_[1];
  b.Signal(SIGSTOP);
  Add(stream.get(), 64);  // applied at node-a; node-b acknowledges none of it
  ASSERT_TRUE(stream->Drain(absl::Seconds(10), /*durable=*/false).ok());
  absl::StatusOr<v1::TableLocation> moved;
  std::thread mover([&] { moved = Move("a", "node-b"); });
  absl::SleepFor(absl::Milliseconds(300));  // fenced by now, waiting for node-b
  Client::Options options;
  options.timeout = absl::Seconds(10);
  const absl::Time asked = absl::Now();
  absl::StatusOr<v1::Table> got = Client::Connect(Address("a"), options)->GetTable(table_);
  const absl::Duration waited = absl::Now() - asked;
  mover.join();
  b.Signal(SIGCONT);
  EXPECT_FALSE(moved.ok()) << "node-b, stopped, cannot take the table";
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_GT(waited, absl::Milliseconds(500)) << "answered while the table was fenced?";
  EXPECT_EQ(Stored()->primary, "node-a");
  std::printf("GetTable during a move that gave up (%s) answered after %s\n",
              moved.status().ToString().c_str(), absl::FormatDuration(waited).c_str());
  EXPECT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  stream->Close();
  EXPECT_EQ(failed_.load(), 0);
}

// The first table name PREFIX0, PREFIX1, ... whose placement over the
// three nodes has `primary` first.
std::string HashedTo(const std::string& primary, const std::string& prefix) {
  for (int i = 0;; ++i) {
    const std::string t = absl::StrCat(prefix, i);
    absl::StatusOr<Placement> p = ChoosePlacement(t, {"node-a", "node-b", "node-c"}, 1);
    if (p.ok() && p->primary == primary) return t;
  }
}

// Draining (docs/CLUSTER.md "Joining and draining nodes"): every table
// leaves the drained node, one move or replacement at a time on each primary, while a
// producer streams into one of them (each update applied once); new tables
// avoid it until the draining is undone.
TEST_F(MoveTest, ADrainedNodesTablesMoveAwayWhileAProducerStreamsAndNewTablesAvoidIt) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=1"}));
  std::unique_ptr<Client> admin = Client::Connect(Address("b"));
  std::vector<std::string> tables = {table_};
  for (int i = 0; i < 6; ++i) {
    tables.push_back(absl::StrCat("d", i));
    ASSERT_TRUE(admin->CreateTable(Spec(tables.back(), {kKeys})).ok());
  }
  int on_a = 0;
  for (const std::string& t : tables) {
    const Placement p = *StoredPlacement(t);
    on_a += p.primary == "node-a" || p.replicas[0] == "node-a";
  }
  std::unique_ptr<Producer> producer = Produce(absl::Microseconds(200));
  ASSERT_NE(producer, nullptr);
  absl::SleepFor(absl::Milliseconds(300));
  EXPECT_EQ(admin->DrainNode("no such id!").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(admin->DrainNode("caf\xc3\xa9").status().code(), absl::StatusCode::kInvalidArgument);
  const absl::Status unknown = admin->DrainNode("node-z").status();
  EXPECT_EQ(unknown.code(), absl::StatusCode::kFailedPrecondition) << unknown;
  const absl::Time asked = absl::Now();
  const std::string drained = Cli(Address("b"), "drain node-a --wait=60s");
  const absl::Duration took = absl::Now() - asked;
  EXPECT_NE(drained.find("node node-a holds no table now"), std::string::npos) << drained << "\n"
                                                                               << ReadLog("a");
  for (const std::string& t : tables) {
    const Placement p = *StoredPlacement(t);
    EXPECT_NE(p.primary, "node-a") << t;
    EXPECT_EQ(p.replicas.size(), 1u) << t << ": it keeps its replica";
    EXPECT_EQ(std::count(p.replicas.begin(), p.replicas.end(), "node-a"), 0) << t;
  }
  absl::StatusOr<v1::LocateResponse> located = admin->Locate();
  ASSERT_TRUE(located.ok()) << located.status();
  for (const v1::ClusterNode& n : located->nodes()) {
    EXPECT_EQ(n.draining(), n.node_id() == "node-a") << n.node_id();
  }
  const std::string status = Cli(Address("c"), "cluster status");
  EXPECT_NE(status.find("node-a (draining)"), std::string::npos) << status;
  // A new table that hashing would give node-a goes elsewhere.
  const std::string would = HashedTo("node-a", "n");
  ASSERT_TRUE(Client::Connect(Address("a"))->CreateTable(Spec(would, {kKeys})).ok());
  const Placement placed = *StoredPlacement(would);
  EXPECT_NE(placed.primary, "node-a");
  EXPECT_EQ(std::count(placed.replicas.begin(), placed.replicas.end(), "node-a"), 0);
  // The producer streamed on through its table's moves: each update once.
  Finish(producer.get(), NameOf(Stored()->primary));
  ASSERT_TRUE(WaitPlacement([](const Placement& q) { return q.in_sync.size() == 1; }));
  ExpectSameTable(NameOf(Stored()->primary), NameOf(Stored()->replicas[0]), table_);
  std::printf("node-a, in %d of %zu tables, drained in %s while a producer streamed\n", on_a,
              tables.size(), absl::FormatDuration(took).c_str());
  // Undone: it takes new tables again.
  const std::string undone = Cli(Address("c"), "drain --undo node-a");
  EXPECT_NE(undone.find("takes new tables again"), std::string::npos) << undone;
  const std::string again = HashedTo("node-a", "u");
  ASSERT_TRUE(Client::Connect(Address("b"))->CreateTable(Spec(again, {kKeys})).ok());
  EXPECT_EQ(StoredPlacement(again)->primary, "node-a");
}

// The outsider's findings on draining: a table left with a replica more
// than --replicas (a move abandoned while etcd did not answer) kept its
// drained replica for ever, waiting for a node to take its place; a table
// created while the other nodes were drained got no replica at all; a
// table could be moved to a drained node; a drained node's stale copies
// counted as replicas in its metrics; a waiting drain did not notice
// --undo.
TEST_F(MoveTest, DrainingKeepsTablesReplicatedAndEndsWhenUndone) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=1", "--metrics_listen=127.0.0.1:0"}));
  const Placement before = *Stored();
  const std::string replica = before.replicas[0];
  const std::string other = replica == "node-b" ? "node-c" : "node-b";
  // One replica too many, both in sync.
  Placement extra = before;
  extra.replicas.push_back(other);
  ASSERT_TRUE(client_->Put(TableKey("/ccbeta", table_), PlacementJson(extra)).ok());
  ASSERT_TRUE(WaitPlacement(
      [](const Placement& p) { return p.replicas.size() == 2 && p.in_sync == p.replicas; }));
  std::unique_ptr<Client> admin = Client::Connect(Address("a"));
  absl::StatusOr<bool> was = admin->DrainNode(other);
  ASSERT_TRUE(was.ok()) << was.status();
  EXPECT_FALSE(*was) << "not drained before";
  ASSERT_TRUE(WaitPlacement([&](const Placement& p) { return p.replicas == before.replicas; }))
      << "the drained replica leaves, with no replacement\n"
      << ReadLog("a");
  // No move to it.
  absl::StatusOr<v1::TableLocation> moved = Move("a", other);
  EXPECT_EQ(moved.status().code(), absl::StatusCode::kFailedPrecondition) << moved.status();
  // Its copy, left behind, is no replica's.
  const std::string metrics = testing::Scrape(PortIn(ReadLog(NameOf(other)), "metrics"));
  EXPECT_EQ(testing::Value(metrics, "ccbeta_cluster_replica_tables"), 0) << metrics;
  // Both others drained: a new table still gets its replica, on one of them.
  ASSERT_TRUE(admin->DrainNode(replica).ok());
  ASSERT_TRUE(admin->CreateTable(Spec("after", {kKeys})).ok());
  const Placement after = *StoredPlacement("after");
  EXPECT_EQ(after.primary, "node-a");
  EXPECT_EQ(after.replicas.size(), 1u);
  // `replica` cannot leave table_ (no node to take its place): a drain
  // that waits for it ends once it is undone.
  std::string waited;
  const absl::Time asked = absl::Now();
  std::thread drain([&] { waited = Cli(Address("b"), "drain " + replica + " --wait=60s"); });
  absl::SleepFor(absl::Seconds(1));
  const std::string undone = Cli(Address("c"), "drain --undo " + replica);
  drain.join();
  EXPECT_LT(absl::Now() - asked, absl::Seconds(10)) << waited;
  EXPECT_NE(waited.find("is no longer drained"), std::string::npos) << waited;
  EXPECT_NE(undone.find("takes new tables again"), std::string::npos) << undone;
  // Undone again, or drained again: said, and nothing changes.
  const std::string again = Cli(Address("c"), "drain --undo " + replica);
  EXPECT_NE(again.find("was not drained: nothing changed"), std::string::npos) << again;
  was = admin->DrainNode(other);
  ASSERT_TRUE(was.ok()) << was.status();
  EXPECT_TRUE(*was) << "drained before";
}

// The outsider's: under drain churn a producer stood still until its
// deadline, its session open on the old primary with every batch waiting
// for a durability the move had taken away. Here a stopped in-sync replica
// holds durability back (--replica_timeout=20s) when the table moves to the
// other one: the old primary ends the session at once (it no longer serves
// the table), and the producer takes its batches to the new primary, each
// applied once.
TEST_F(MoveTest, ASessionWaitingForDurabilityEndsWhenItsTableMovesAway) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2", "--replica_timeout=20s"}));
  std::unique_ptr<Client> client = Learner();
  std::unique_ptr<UpdateStream> stream = Open(client.get());
  ASSERT_NE(stream, nullptr);
  Add(stream.get(), 500);
  ASSERT_TRUE(stream->Drain(absl::Seconds(30), /*durable=*/true).ok());
  const Placement before = *Stored();
  const std::string stopped = NameOf(before.replicas[0]), taker = before.replicas[1];
  testing::DaemonProcess& held = *nodes_[stopped == "b" ? 1 : 2];
  held.Signal(SIGSTOP);
  Add(stream.get(), 200);
  absl::SleepFor(absl::Milliseconds(300));  // applied at node-a, durable nowhere
  absl::StatusOr<v1::TableLocation> moved = Move(NameOf(taker), taker);
  ASSERT_TRUE(moved.ok()) << moved.status() << "\n" << ReadLog("a");
  const absl::Time asked = absl::Now();
  const absl::Status drained = stream->Drain(absl::Seconds(8), /*durable=*/true);
  const absl::Duration took = absl::Now() - asked;
  held.Signal(SIGCONT);
  EXPECT_TRUE(drained.ok()) << drained << "\n" << ReadLog("a");
  stream->Close();
  EXPECT_EQ(failed_.load(), 0);
  std::printf("the batches that waited at node-a were durable at %s %s after the move\n",
              taker.c_str(), absl::FormatDuration(took).c_str());
  ExpectEachAppliedOnce(NameOf(taker));
}

// A clean stop (SIGTERM) hands each of the node's tables to an in-sync
// replica before the node leaves (docs/CLUSTER.md "Failover"): a
// switchover, not an election, so that with async replication too nothing
// acknowledged is lost, and the producer resumes on the new primary
// exactly once. With --handover_timeout=0, an election, as before.
TEST_F(MoveTest, ACleanStopHandsItsTablesToAnInSyncReplicaFirst) {
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=2", "--replication=async"}));
  std::unique_ptr<Producer> producer = Produce(absl::Microseconds(200));
  ASSERT_NE(producer, nullptr);
  absl::SleepFor(absl::Seconds(1));
  const absl::Time asked = absl::Now();
  EXPECT_EQ(nodes_[0]->Stop(), 0) << ReadLog("a");
  const absl::Duration took = absl::Now() - asked;
  const std::string log = ReadLog("a");
  EXPECT_NE(log.find("ccbetad: moved table " + table_ + " to node"), std::string::npos) << log;
  EXPECT_NE(log.find("1 tables handed over"), std::string::npos) << log;
  const Placement p = *Stored();
  EXPECT_NE(p.primary, "node-a");
  EXPECT_EQ(p.epoch, 2);
  EXPECT_EQ(ReadLog(NameOf(p.primary)).find("took table " + table_ + " over"), std::string::npos)
      << "handed over, not taken over";
  absl::SleepFor(absl::Milliseconds(500));  // streaming on, at the new primary
  Finish(producer.get(), NameOf(p.primary));
  std::printf(
      "node-a stopped in %s, its table handed to %s; the producer stood still %s at "
      "most\n",
      absl::FormatDuration(took).c_str(), p.primary.c_str(),
      absl::FormatDuration(producer->longest).c_str());
}

// Stray copies (docs/CLUSTER.md "Stray copies"): a drained replica's copy
// of its table stays on its disk for --stray_copy_grace, then goes, logged
// and counted; the copy a placement names, a table no placement names, and
// one placed nowhere and then elsewhere are kept however long.
TEST_F(MoveTest, ADrainedReplicasStrayCopyIsDeletedAfterTheGrace) {
  const absl::Duration grace = absl::Seconds(5);
  ASSERT_NO_FATAL_FAILURE(StartThree({"--replicas=1", "--metrics_listen=127.0.0.1:0",
                                      "--stray_copy_grace=" + absl::FormatDuration(grace)}));
  ASSERT_NO_FATAL_FAILURE(Stream("a", table_, 100));
  const std::string replica = NameOf(Stored()->replicas[0]);
  auto holds = [this](const std::string& node, const std::string& table) {
    testing::Loaded l = testing::Load(Db(node));
    return l.status.ok() && l.registry->GetTable(table).ok();
  };
  // A table `replica` serves, then placed nowhere (its key gone from etcd).
  const std::string loose = HashedTo("node-" + replica, "loose");
  ASSERT_TRUE(Client::Connect(Address("a"))->CreateTable(Spec(loose, {kKeys})).ok());
  ASSERT_NO_FATAL_FAILURE(Stream("a", loose, 10));
  ASSERT_TRUE(client_->Delete(TableKey("/ccbeta", loose)).ok());
  absl::SleepFor(grace + absl::Seconds(1));
  EXPECT_TRUE(holds(replica, table_)) << "a replica's copy is kept";
  EXPECT_TRUE(holds(replica, loose)) << "a table placed nowhere is kept";
  const int metrics = PortIn(ReadLog(replica), "metrics");
  EXPECT_EQ(testing::Value(testing::Scrape(metrics), "ccbeta_stray_copies_deleted_total"), 0);
  const std::string drained = Cli(Address("b"), "drain node-" + replica + " --wait=60s");
  const absl::Time out = absl::Now();
  ASSERT_NE(drained.find("holds no table now"), std::string::npos) << drained;
  EXPECT_TRUE(holds(replica, table_)) << "deleted within the grace";
  absl::Time gone = absl::InfiniteFuture();
  while (absl::Now() < out + grace + absl::Seconds(10) && gone == absl::InfiniteFuture()) {
    if (!holds(replica, table_)) gone = absl::Now();
    absl::SleepFor(absl::Milliseconds(100));
  }
  ASSERT_NE(gone, absl::InfiniteFuture()) << "the stray copy stayed\n" << ReadLog(replica);
  // (The drain is seen ended up to a poll, 500 ms, and the CLI's exit
  // after the placement changed: half the grace leaves a loaded machine
  // room.)
  EXPECT_GE(gone - out, grace / 2);
  std::printf("node-%s's stray copy of %s went %s after the drain ended (grace %s)\n",
              replica.c_str(), table_.c_str(), absl::FormatDuration(gone - out).c_str(),
              absl::FormatDuration(grace).c_str());
  EXPECT_NE(ReadLog(replica).find("deleted this node's copy of table " + table_ + ": placed on"),
            std::string::npos)
      << ReadLog(replica);
  EXPECT_EQ(testing::Value(testing::Scrape(metrics), "ccbeta_stray_copies_deleted_total"), 1);
  EXPECT_TRUE(holds(replica, loose)) << "a table placed nowhere is kept";
  // Placed nowhere, then elsewhere (as --adopt_tables on another node with
  // a table of that name would): not the cluster's copy, kept.
  Placement elsewhere;
  elsewhere.primary = replica == "a" ? "node-b" : "node-a";
  elsewhere.epoch = 1;
  ASSERT_TRUE(client_->Put(TableKey("/ccbeta", loose), PlacementJson(elsewhere)).ok());
  absl::SleepFor(grace + absl::Seconds(1));
  EXPECT_TRUE(holds(replica, loose)) << "a copy never placed here is kept\n" << ReadLog(replica);
  // The table itself is whole where it is placed.
  ASSERT_TRUE(WaitPlacement([](const Placement& q) { return q.in_sync.size() == 1; }));
  ExpectSameTable(NameOf(Stored()->primary), NameOf(Stored()->replicas[0]), table_);
}

TEST_F(MoveTest, WithReplicationOffATableCannotBeMoved) {
  for (const std::string name : {"a", "b"}) {
    ServingNode(name, "node-" + name, {"--replicas=1", "--replication=off"});
  }
  ASSERT_TRUE(AllSee({"a", "b"}, 2));
  PickTableOf("node-a");
  ASSERT_TRUE(Client::Connect(Address("a"))->CreateTable(Spec(table_, {kKeys})).ok());
  absl::StatusOr<v1::TableLocation> moved = Move("a", "node-b");
  EXPECT_EQ(moved.status().code(), absl::StatusCode::kFailedPrecondition) << moved.status();
  EXPECT_EQ(Stored()->epoch, 1);
  // Nor can a node be drained: its tables could not move.
  const absl::Status drained = Client::Connect(Address("a"))->DrainNode("node-b").status();
  EXPECT_EQ(drained.code(), absl::StatusCode::kFailedPrecondition) << drained;
}

}  // namespace
}  // namespace ccbeta::cluster
