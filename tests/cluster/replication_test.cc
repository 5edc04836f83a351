// Replication (issue 21): a table's primary ships its commits to the
// table's replicas, with real ccbetad nodes and a real etcd member. Each
// replica's database, read back as the store loads it, equals its
// primary's bit for bit (entries, totals, producers' seqs); with sync
// replication a seq counts as durable only once the replicas have it, with
// async at once; a replica restarted catches up from a snapshot; a replica
// refuses commits from a node that is not the table's primary, for another
// epoch, or malformed, and changes nothing.

#include <grpcpp/grpcpp.h>
#include <signal.h>

#include <atomic>
#include <chrono>
#include <cstring>
#include <limits>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "ccbeta/replication/v1/replication.grpc.pb.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "client/client.h"
#include "core/registry.h"
#include "gtest/gtest.h"
#include "server/cluster/placement.h"
#include "server/store/estimator_store.h"
#include "tests/support/replicated_nodes.h"
#include "tests/support/table_spec.h"

namespace ccbeta::cluster {
namespace {

namespace rv1 = ::ccbeta::replication::v1;
using ::ccbeta::testing::Spec;

using ::ccbeta::testing::Load;
using ::ccbeta::testing::Loaded;

class ReplicationTest : public testing::ReplicatedNodesTest {};

TEST_F(ReplicationTest, EveryReplicaHoldsItsPrimarysTablesBitForBit) {
  for (const std::string name : {"a", "b", "c"}) ServingNode(name, "node-" + name);
  ASSERT_TRUE(AllSee({"a", "b", "c"}, 3));
  std::unique_ptr<Client> a = Client::Connect(Address("a"));
  const std::vector<std::string> tables = {"r0", "r1", "r2", "r3"};
  for (const std::string& t : tables) ASSERT_TRUE(a->CreateTable(Spec(t)).ok()) << t;
  std::vector<std::thread> streams;
  for (const std::string& t : tables) streams.emplace_back([this, t] { Stream("a", t, 3000); });
  for (std::thread& s : streams) s.join();
  std::map<std::string, int> primaries;
  for (const std::string& t : tables) {
    const Placement p = PlacementOver(t, {"node-a", "node-b", "node-c"}, 2);
    ++primaries[p.primary];
    ASSERT_EQ(p.replicas.size(), 2u);
    // Durable (sync): on every replica's disk already.
    for (const std::string& r : p.replicas) ExpectSameTable(NameOf(p.primary), NameOf(r), t);
  }
  EXPECT_GE(primaries.size(), 2u) << "the tables should spread over the nodes";
  // A replica's copy is not served: it names the primary.
  for (const std::string& t : tables) {
    const Placement p = PlacementOver(t, {"node-a", "node-b", "node-c"}, 2);
    Client::Options options;
    options.follow_moved = false;
    absl::StatusOr<v1::Table> got =
        Client::Connect(Address(NameOf(p.replicas[0])), options)->GetTable(t);
    EXPECT_TRUE(absl::IsFailedPrecondition(got.status())) << got.status();
  }
}

// Two nodes, one replica each: a table whose primary is node-a's peer.
class TwoNodesTest : public ReplicationTest {
 protected:
  void StartTwo(const std::vector<std::string>& extra) {
    std::vector<std::string> flags = {"--replicas=1"};
    flags.insert(flags.end(), extra.begin(), extra.end());
    primary_ = &ServingNode("p", "node-p", flags);
    replica_ = &ServingNode("r", "node-r", flags);
    ASSERT_TRUE(AllSee({"p", "r"}, 2));
    // A table whose rendezvous primary is node-p.
    for (int i = 0; table_.empty(); ++i) {
      const std::string t = absl::StrCat("t", i);
      if (PlacementOver(t, {"node-p", "node-r"}, 1).primary == "node-p") table_ = t;
    }
    ASSERT_TRUE(Client::Connect(Address("p"))->CreateTable(Spec(table_)).ok());
  }
  // A raw session of "robot/TABLE" on the primary, and its `opened` reply.
  // (Its channel goes with it: one kept past a test holds up the node's
  // stop for its grace period.)
  using Raw = grpc::ClientReaderWriter<v1::UpdateRequest, v1::UpdateResponse>;
  struct Session {
    grpc::ClientContext context;
    std::unique_ptr<v1::Estimators::Stub> stub;
    std::unique_ptr<Raw> stream;
    v1::UpdateResponse opened;
  };
  std::unique_ptr<Session> Open() {
    auto s = std::make_unique<Session>();
    s->context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(20));
    s->stub = v1::Estimators::NewStub(
        grpc::CreateChannel(Address("p"), grpc::InsecureChannelCredentials()));
    s->stream = s->stub->Update(&s->context);
    v1::UpdateRequest request;
    request.mutable_open()->set_producer_id("robot/" + table_);
    request.mutable_open()->set_table(table_);
    EXPECT_TRUE(s->stream->Write(request) && s->stream->Read(&s->opened) && s->opened.has_opened());
    return s;
  }
  // Sends batch `seq` (one update) on a raw session.
  void OneBatch(uint64_t seq) {
    std::unique_ptr<Session> s = Open();
    ASSERT_EQ(s->opened.opened().last_applied_seq(), seq - 1);
    Raw* stream = s->stream.get();
    v1::UpdateResponse reply;
    v1::UpdateRequest request;
    request.mutable_batch()->set_seq(seq);
    request.mutable_batch()->set_table(table_);
    request.mutable_batch()->add_keys(3);
    request.mutable_batch()->add_values(1.5);
    ASSERT_TRUE(stream->Write(request) && stream->Read(&reply));
    ASSERT_EQ(reply.result().error_code(), 0) << reply.result().error_message();
    stream->WritesDone();
    while (stream->Read(&reply)) {
    }
    EXPECT_TRUE(stream->Finish().ok());
  }
  // The durable seq the primary reports at an open (no waiting).
  uint64_t DurableAtOpen() {
    std::unique_ptr<Session> s = Open();
    s->context.TryCancel();
    s->stream->Finish();
    return s->opened.durable_seq();
  }
  testing::DaemonProcess* primary_ = nullptr;
  testing::DaemonProcess* replica_ = nullptr;
  std::string table_;
};

TEST_F(TwoNodesTest, WithSyncReplicationASeqIsDurableOnlyOnceTheReplicaHasIt) {
  StartTwo({});
  OneBatch(1);
  EXPECT_EQ(Synced("p", table_), 1u);
  replica_->Signal(SIGSTOP);  // for less than its lease: still a live node
  OneBatch(2);
  std::this_thread::sleep_for(std::chrono::milliseconds(800));
  const uint64_t while_stopped = DurableAtOpen();
  replica_->Signal(SIGCONT);
  EXPECT_EQ(while_stopped, 1u) << "durable before the replica had it";
  EXPECT_EQ(Synced("p", table_), 2u);
  EXPECT_EQ(DurableAtOpen(), 2u);
  ExpectSameTable("p", "r", table_);
}

TEST_F(TwoNodesTest, WithAsyncReplicationASeqIsDurableOnceThePrimaryHasIt) {
  StartTwo({"--replication=async"});
  OneBatch(1);
  replica_->Signal(SIGSTOP);
  OneBatch(2);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_EQ(Synced("p", table_), 2u);
  EXPECT_EQ(DurableAtOpen(), 2u);
  replica_->Signal(SIGCONT);
  // The replica catches up by itself.
  for (int i = 0; i < 100; ++i) {
    Loaded r = Load(Db("r"));
    if (r.status.ok() &&
        r.registry->LastApplied(TableProducerKey(table_, "robot/" + table_)) == 2) {
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ExpectSameTable("p", "r", table_);
}

TEST_F(TwoNodesTest, AReplicaRestartedCatchesUpFromASnapshot) {
  StartTwo({});
  Stream("p", table_, 500);
  ExpectSameTable("p", "r", table_);
  ASSERT_EQ(replica_->Stop(), 0);
  // The primary goes on applying; durable waits for the replica.
  std::thread more([this] { Stream("p", table_, 700); });
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  ASSERT_TRUE(replica_->Start());
  more.join();
  // Durable may not wait for the replica: back mid-stream, it left the
  // in-sync set until its snapshot had caught up (by design). It joins
  // again once it has.
  ASSERT_TRUE(WaitPlacement(table_, [](const Placement& p) { return p.InSync("node-r"); }))
      << ReadLog("p");
  ExpectSameTable("p", "r", table_);
  EXPECT_NE(ReadLog("p").find("replication to node node-r"), std::string::npos) << ReadLog("p");
}

// The outsider's finding: after a replica died, the primary's stream to it
// waited for something to send before it noticed, and a producer blocked
// on durability sent nothing: durability stalled until another commit.
TEST_F(TwoNodesTest, DurabilityResumesWhenAKilledReplicaIsBackWithNoNewCommit) {
  StartTwo({});
  OneBatch(1);
  EXPECT_EQ(Synced("p", table_), 1u);
  // Batch 2 is shipped to a replica that never acknowledges it, and dies:
  // no commit comes after.
  replica_->Signal(SIGSTOP);
  OneBatch(2);
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  replica_->Kill();
  replica_->Wait();
  ASSERT_TRUE(WaitGone("node-r", absl::Seconds(10)).has_value());  // its lease lapsed
  ASSERT_TRUE(replica_->Start());
  ASSERT_TRUE(replica_->WaitServing(Address("r"), absl::Seconds(30))) << ReadLog("r");
  Client::Options options;
  options.timeout = absl::Seconds(15);
  absl::StatusOr<uint64_t> synced =
      Client::Connect(Address("p"), options)->Sync("robot/" + table_, table_);
  EXPECT_EQ(synced.value_or(0), 2u) << synced.status() << ReadLog("p");
  // (Durable without it once it was out of the in-sync set, after
  // --replica_timeout: it catches up, and joins again.)
  ASSERT_TRUE(WaitPlacement(table_, [](const Placement& p) { return p.InSync("node-r"); }))
      << ReadLog("p");
  ExpectSameTable("p", "r", table_);
}

// The outsider's finding: a deleted table stayed, whole, on most of its
// replicas (the delete was not shipped when the view had lost the
// placement, deleted from etcd with the table, before the commit).
TEST_F(ReplicationTest, ADeletedTableIsDeletedOnEveryReplica) {
  for (const std::string name : {"a", "b", "c"}) ServingNode(name, "node-" + name);
  ASSERT_TRUE(AllSee({"a", "b", "c"}, 3));
  std::unique_ptr<Client> a = Client::Connect(Address("a"));
  std::vector<std::string> tables;
  for (int i = 0; i < 6; ++i) tables.push_back(absl::StrCat("d", i));
  for (const std::string& t : tables) {
    ASSERT_TRUE(a->CreateTable(Spec(t)).ok()) << t;
    Stream("a", t, 40);
    ASSERT_TRUE(WaitPlacement(t, [](const Placement& p) { return p.in_sync.size() == 2; }));
  }
  for (const std::string& t : tables) ASSERT_TRUE(a->DeleteTable(t).ok()) << t;
  // Each node's database, read back, holds none of them.
  int left = 0;
  for (int i = 0; i < 100; ++i) {
    left = 0;
    for (const std::string name : {"a", "b", "c"}) {
      Loaded db = Load(Db(name));
      ASSERT_TRUE(db.status.ok()) << db.status;
      for (const std::string& t : tables) left += db.registry->GetTable(t).ok() ? 1 : 0;
    }
    if (left == 0) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(left, 0) << "copies of deleted tables left";
}

// The outsider's finding: a table deleted while a replica was down came
// back, with its old data, when the replica started (it placed the copy it
// held on itself).
TEST_F(TwoNodesTest, ATableDeletedWhileAReplicaIsDownStaysDeleted) {
  StartTwo({});
  Stream("p", table_, 50);
  ASSERT_EQ(replica_->Stop(), 0);
  ASSERT_TRUE(Client::Connect(Address("p"))->DeleteTable(table_).ok());
  ASSERT_TRUE(replica_->Start());
  ASSERT_TRUE(replica_->WaitServing(Address("r"), absl::Seconds(30))) << ReadLog("r");
  for (int i = 0; i < 300 && ReadLog("r").find("registered in etcd") == std::string::npos; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  EXPECT_FALSE(client_->Get("/ccbeta/tables/" + table_)->has_value()) << ReadLog("r");
  for (const char* node : {"p", "r"}) {
    absl::StatusOr<v1::Table> got = Client::Connect(Address(node))->GetTable(table_);
    EXPECT_TRUE(absl::IsNotFound(got.status())) << node << ": " << got.status();
  }
}

// What a replica refuses ends the stream and changes nothing.
TEST_F(TwoNodesTest, AReplicaRefusesCommitsFromAnyoneButThePrimaryAndMalformedOnes) {
  StartTwo({});
  Stream("p", table_, 100);
  Loaded before = Load(Db("r"));
  ASSERT_TRUE(before.status.ok());
  auto stub = rv1::Replication::NewStub(
      grpc::CreateChannel(Address("r"), grpc::InsecureChannelCredentials()));
  struct Case {
    std::string name, primary;
    uint64_t epoch;
    std::string entries;
    grpc::StatusCode code;
  };
  std::string record(72, '\0');
  record[0] = 1;  // key 1, all-zero state but a count of 0: a valid state
  const std::string bad_state = [] {
    std::string r(72, '\0');
    const double nan = std::numeric_limits<double>::quiet_NaN();
    std::memcpy(r.data() + 8, &nan, sizeof nan);
    return r;
  }();
  std::string far_key(72, '\0');
  far_key[7] = 0x7f;  // a key far past the table's end
  const std::vector<Case> cases = {
      {"a node that is not the primary", "node-r", 1, record,
       grpc::StatusCode::FAILED_PRECONDITION},
      {"a node that is not in the cluster", "node-x", 1, record,
       grpc::StatusCode::FAILED_PRECONDITION},
      {"an older epoch", "node-p", 0, record, grpc::StatusCode::FAILED_PRECONDITION},
      {"a newer epoch", "node-p", 9, record, grpc::StatusCode::UNAVAILABLE},
      {"entries that are not whole records", "node-p", 1, record + "x",
       grpc::StatusCode::INVALID_ARGUMENT},
      {"a NaN estimate", "node-p", 1, bad_state, grpc::StatusCode::INVALID_ARGUMENT},
      {"a key past the table", "node-p", 1, far_key, grpc::StatusCode::OUT_OF_RANGE},
  };
  // One stream: a hello naming `primary`, then `commit`; how it ended.
  auto send = [&](const std::string& primary, const rv1::TableCommit& commit) {
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    auto stream = stub->Replicate(&context);
    rv1::ReplicaFeed feed;
    feed.mutable_hello()->set_primary_node(primary);
    stream->Write(feed);
    *feed.mutable_commit() = commit;
    stream->Write(feed);
    stream->WritesDone();
    rv1::ReplicaAck ack;
    EXPECT_FALSE(stream->Read(&ack)) << "acknowledged";
    return stream->Finish();
  };
  auto commit_of = [&](uint64_t epoch) {
    rv1::TableCommit c;
    c.set_table(table_);
    c.set_epoch(epoch);
    c.set_commit(1u << 30);
    c.set_complete(true);
    return c;
  };
  for (const Case& c : cases) {
    rv1::TableCommit commit = commit_of(c.epoch);
    commit.set_entries(c.entries);
    commit.set_total_updates(7);
    rv1::ProducerSeq* p = commit.add_producers();
    p->set_key(TableProducerKey(table_, "robot/" + table_));
    p->set_last_seq(1u << 20);
    grpc::Status status = send(c.primary, commit);
    EXPECT_EQ(status.error_code(), c.code) << c.name << ": " << status.error_message();
  }
  // A `created` commit of this table making another one (the outsider's:
  // it replaced a table the replica served).
  for (const std::string& other : {std::string("victim"), table_ + "x"}) {
    rv1::TableCommit commit = commit_of(1);
    commit.set_created(true);
    *commit.mutable_config() = Spec(other, {3});
    EXPECT_EQ(send("node-p", commit).error_code(), grpc::StatusCode::INVALID_ARGUMENT) << other;
  }
  // Producer keys with no producer_id, or of another table.
  for (const std::string& key : {table_ + "/", std::string("other/robot")}) {
    rv1::TableCommit commit = commit_of(1);
    commit.add_producers()->set_key(key);
    EXPECT_EQ(send("node-p", commit).error_code(), grpc::StatusCode::INVALID_ARGUMENT) << key;
  }
  // A producer's seq past 2^63 (the outsider's: 2^64 - 1 was applied).
  for (const uint64_t seq : {(uint64_t{1} << 63) + 1, std::numeric_limits<uint64_t>::max()}) {
    rv1::TableCommit commit = commit_of(1);
    rv1::ProducerSeq* p = commit.add_producers();
    p->set_key(TableProducerKey(table_, "robot/" + table_));
    p->set_last_seq(seq);
    EXPECT_EQ(send("node-p", commit).error_code(), grpc::StatusCode::INVALID_ARGUMENT) << seq;
  }
  // A commit's pieces holding more records than the table has entries
  // (64): in one piece, or piece by piece (the outsider sent them without
  // end). Each record is valid on its own.
  {
    std::string many;
    for (int i = 0; i < 65; ++i) many += record;
    rv1::TableCommit commit = commit_of(1);
    commit.set_entries(many);
    EXPECT_EQ(send("node-p", commit).error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(10));
    auto stream = stub->Replicate(&context);
    rv1::ReplicaFeed feed;
    feed.mutable_hello()->set_primary_node("node-p");
    stream->Write(feed);
    int pieces = 0;
    for (; pieces < 1000; ++pieces) {
      *feed.mutable_commit() = commit_of(1);
      feed.mutable_commit()->set_complete(false);
      feed.mutable_commit()->set_entries(record);
      if (!stream->Write(feed)) break;
    }
    stream->WritesDone();
    rv1::ReplicaAck ack;
    EXPECT_FALSE(stream->Read(&ack));
    EXPECT_EQ(stream->Finish().error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(100));  // (a commit interval)
  Loaded after = Load(Db("r"));
  ASSERT_TRUE(after.status.ok());
  absl::StatusOr<TableInfo> b = before.registry->GetTable(table_);
  absl::StatusOr<TableInfo> a = after.registry->GetTable(table_);
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->total_updates, b->total_updates);
  const std::string key = TableProducerKey(table_, "robot/" + table_);
  EXPECT_EQ(after.registry->LastApplied(key), before.registry->LastApplied(key));
  EXPECT_EQ(after.registry->LastApplied("other/robot"), 0u);
  EXPECT_EQ(after.registry->LastApplied(table_ + "/"), 0u);
  EXPECT_FALSE(after.registry->GetTable("victim").ok());
  EXPECT_FALSE(after.registry->GetTable(table_ + "x").ok());
  ExpectSameTable("p", "r", table_);
}

}  // namespace
}  // namespace ccbeta::cluster

namespace ccbeta::cluster {
namespace {

// At most 256 replication streams at once (each holds a commit's pieces);
// one more is refused with RESOURCE_EXHAUSTED, and once they end the
// primary's own stream is back and replication goes on.
TEST_F(TwoNodesTest, AReplicaTakesAtMost256StreamsAndReplicatesAgainOnceTheyEnd) {
  StartTwo({});
  Stream("p", table_, 100);
  // A connection each 50 (a node takes 100 streams a connection: the
  // --max_concurrent_streams default).
  std::vector<std::unique_ptr<rv1::Replication::Stub>> stubs;
  for (int i = 0; i < 6; ++i) {
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_USE_LOCAL_SUBCHANNEL_POOL, 1);
    stubs.push_back(rv1::Replication::NewStub(
        grpc::CreateCustomChannel(Address("r"), grpc::InsecureChannelCredentials(), args)));
  }
  struct Open {
    grpc::ClientContext context;
    std::unique_ptr<grpc::ClientReaderWriter<rv1::ReplicaFeed, rv1::ReplicaAck>> stream;
    grpc::Status status;
    std::thread reader;
  };
  constexpr int kStreams = 300;
  std::vector<std::unique_ptr<Open>> open;
  std::atomic<int> refused{0};
  for (int i = 0; i < kStreams; ++i) {
    auto o = std::make_unique<Open>();
    o->context.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
    o->stream = stubs[i / 50]->Replicate(&o->context);
    rv1::ReplicaFeed hello;
    hello.mutable_hello()->set_primary_node("node-p");
    o->stream->Write(hello);
    // Each ends only when refused (or cancelled below).
    o->reader = std::thread([o = o.get(), &refused] {
      rv1::ReplicaAck ack;
      while (o->stream->Read(&ack)) {
      }
      o->status = o->stream->Finish();
      if (o->status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED) ++refused;
    });
    open.push_back(std::move(o));
  }
  // The primary's own stream holds one slot (or is refused too while they
  // last: then it is one of those refused by the replica, not counted).
  for (int i = 0; i < 200 && refused.load() < kStreams - 256; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(200));  // no more than that
  EXPECT_GE(refused.load(), kStreams - 256);
  EXPECT_LE(refused.load(), kStreams - 255);
  for (auto& o : open) o->context.TryCancel();
  for (auto& o : open) o->reader.join();
  for (auto& o : open) {
    if (o->status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED) {
      EXPECT_NE(o->status.error_message().find("more than 256 replication streams"),
                std::string::npos)
          << o->status.error_message();
    }
  }
  open.clear();
  // Replication goes on: durable (sync) means on the replica.
  Stream("p", table_, 100);
  ExpectSameTable("p", "r", table_);
}

}  // namespace
}  // namespace ccbeta::cluster
