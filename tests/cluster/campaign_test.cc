// The fault campaign (issue 21, Jepsen-style, bounded): a 3-member etcd and
// three ccbetad nodes (sync replication, two replicas a table), four
// producers streaming through the real client into tables spread over the
// nodes, and faults injected while they stream, in rounds: SIGKILL of a
// table's primary (restarted on its own disk once its lease lapsed),
// SIGSTOP of a primary past its lease and SIGCONT after the takeover,
// SIGKILL of one etcd member, of two (no quorum: writes stop), and of a
// replica node, and a table moved mid-stream (MoveTable). After the last
// round: every update the producers were told is durable is applied exactly
// once (each entry's count equals the updates sent to it), and every
// replica, once in sync, equals its primary bit for bit. Prints the counts.

#include <signal.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <map>
#include <memory>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "client/client.h"
#include "gtest/gtest.h"
#include "server/cluster/placement.h"
#include "tests/support/replicated_nodes.h"
#include "tests/support/table_spec.h"

namespace ccbeta::cluster {
namespace {

using ::ccbeta::testing::Spec;

constexpr int kKeys = 32;
constexpr int kTables = 4;

class CampaignTest : public testing::ReplicatedNodesTest {
 protected:
  int EtcdMembers() const override { return 3; }

  // One producer: streams into its table until told to stop, then drains.
  struct Producer {
    std::string table;
    std::vector<uint64_t> sent = std::vector<uint64_t>(kKeys, 0);
    std::atomic<bool> stop{false};
    std::atomic<uint64_t> added{0}, failed{0};
    absl::Status drained;
    std::thread thread;
  };
  void Run(Producer* p) {
    Client::Options options;
    options.seeds = {Address("a"), Address("b"), Address("c")};
    options.keepalive_time = absl::Seconds(1);
    options.keepalive_timeout = absl::Seconds(1);
    std::unique_ptr<Client> client = Client::Connect(Address("a"), options);
    UpdateStream::Options stream_options;
    stream_options.producer_id = "robot/" + p->table;
    stream_options.table = p->table;
    stream_options.max_batch_updates = 16;
    absl::StatusOr<std::unique_ptr<UpdateStream>> stream =
        UpdateStream::Open(client.get(), stream_options, [p](const UpdateStream::Result& r) {
          if (!r.status.ok()) p->failed.fetch_add(1);
        });
    if (!stream.ok()) {
      p->drained = stream.status();
      return;
    }
    for (uint64_t i = 0; !p->stop.load(); ++i) {
      const int key = static_cast<int>(i % kKeys);
      if (absl::Status s = (*stream)->Add(p->table, key, 1.0); !s.ok()) {
        p->drained = s;
        return;
      }
      ++p->sent[key];
      p->added.fetch_add(1);
      if (i % 16 == 15) std::this_thread::sleep_for(std::chrono::milliseconds(4));
    }
    p->drained = (*stream)->Drain(absl::Seconds(120), /*durable=*/true);
    (*stream)->Close();
  }

  // The node serving `table` now, by name ("a"...), from etcd.
  std::string PrimaryOf(const std::string& table) {
    std::optional<Placement> p = StoredPlacement(table);
    return p.has_value() ? NameOf(p->primary) : "";
  }
  testing::DaemonProcess& NodeNamed(const std::string& name) {
    for (size_t i = 0; i < names_.size(); ++i) {
      if (names_[i] == name) return *nodes_[i];
    }
    ADD_FAILURE() << "no node " << name;
    return *nodes_[0];
  }
  // Waits until every table's replicas are all in sync (the cluster has
  // recovered); false after 60 s.
  bool AllInSync(const std::vector<std::string>& tables) {
    for (const std::string& t : tables) {
      for (int i = 0; i < 1200; ++i) {
        std::optional<Placement> p = StoredPlacement(t);
        if (p.has_value() && p->in_sync.size() == p->replicas.size()) break;
        if (i == 1199) return false;
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
    }
    return true;
  }
  void Restart(const std::string& name) {
    testing::DaemonProcess& node = NodeNamed(name);
    ASSERT_TRUE(WaitGone("node-" + name, absl::Seconds(30)).has_value());
    ASSERT_TRUE(node.Start());
    ASSERT_TRUE(node.WaitServing(Address(name), absl::Seconds(60))) << ReadLog(name);
  }
};

TEST_F(CampaignTest, FaultsWhileProducersStreamLoseNothingAcknowledgedAndApplyNothingTwice) {
  for (const std::string name : {"a", "b", "c"}) {
    ServingNode(name, "node-" + name, {"--replicas=2"});
  }
  ASSERT_TRUE(AllSee({"a", "b", "c"}, 3));
  std::vector<std::string> tables;
  for (int i = 0; i < kTables; ++i) tables.push_back(absl::StrCat("j", i));
  std::unique_ptr<Client> admin = Client::Connect(Address("a"));
  for (const std::string& t : tables) ASSERT_TRUE(admin->CreateTable(Spec(t, {kKeys})).ok());
  ASSERT_TRUE(AllInSync(tables));

  std::vector<std::unique_ptr<Producer>> producers;
  for (const std::string& t : tables) {
    producers.push_back(std::make_unique<Producer>());
    producers.back()->table = t;
  }
  for (auto& p : producers) p->thread = std::thread([this, q = p.get()] { Run(q); });
  std::map<std::string, int> faults;
  auto settle = [&] {
    std::this_thread::sleep_for(std::chrono::seconds(1));
    ASSERT_TRUE(AllInSync(tables)) << ReadLog("a") << ReadLog("b") << ReadLog("c");
  };
  std::this_thread::sleep_for(std::chrono::seconds(1));

  // 1. A primary killed, then restarted on its own disk.
  const std::string killed = PrimaryOf(tables[0]);
  NodeNamed(killed).Kill();
  ++faults["SIGKILL of a primary"];
  Restart(killed);
  ++faults["node restarted on its disk"];
  settle();

  // 2. A primary stopped past its lease, woken after the takeover.
  const std::string stopped = PrimaryOf(tables[1]);
  NodeNamed(stopped).Signal(SIGSTOP);
  ++faults["SIGSTOP of a primary past its lease"];
  ASSERT_TRUE(
      WaitPlacement(tables[1], [&](const Placement& p) { return NameOf(p.primary) != stopped; }));
  NodeNamed(stopped).Signal(SIGCONT);
  settle();

  // 3. One etcd member killed, then back.
  more_etcd_[0]->process().Kill();
  ++faults["SIGKILL of one etcd member"];
  std::this_thread::sleep_for(std::chrono::seconds(3));
  ASSERT_TRUE(more_etcd_[0]->Start()) << more_etcd_[0]->log();
  settle();

  // 4. Two etcd members killed: no quorum, writes stop; then back.
  more_etcd_[0]->process().Kill();
  more_etcd_[1]->process().Kill();
  ++faults["SIGKILL of two etcd members (no quorum)"];
  std::this_thread::sleep_for(std::chrono::seconds(4));
  ASSERT_TRUE(more_etcd_[0]->Launch() && more_etcd_[1]->Launch());
  ASSERT_TRUE(more_etcd_[0]->WaitReady() && more_etcd_[1]->WaitReady());
  settle();

  // 5. A node that is only a replica of some tables killed, restarted.
  std::string replica_only;
  for (const std::string name : {"a", "b", "c"}) {
    if (PrimaryOf(tables[2]) != name && PrimaryOf(tables[3]) != name) replica_only = name;
  }
  if (replica_only.empty()) replica_only = PrimaryOf(tables[2]) == "a" ? "b" : "a";
  NodeNamed(replica_only).Kill();
  ++faults["SIGKILL of a node"];
  Restart(replica_only);
  ++faults["node restarted on its disk"];
  settle();

  // 6. A table moved mid-stream to one of its replicas (with three nodes
  // and two replicas a table, every other node is one).
  {
    const Placement p = *StoredPlacement(tables[3]);
    Client::Options options;
    options.timeout = absl::Seconds(30);
    absl::StatusOr<v1::TableLocation> moved =
        Client::Connect(Address(NameOf(p.primary)), options)->MoveTable(tables[3], p.replicas[0]);
    ASSERT_TRUE(moved.ok()) << moved.status();
    EXPECT_EQ(moved->primary_node(), p.replicas[0]);
    EXPECT_EQ(moved->epoch(), static_cast<uint64_t>(p.epoch + 1));
    ++faults["a table moved mid-stream"];
  }
  settle();

  for (auto& p : producers) p->stop.store(true);
  for (auto& p : producers) p->thread.join();
  uint64_t acknowledged = 0, lost = 0, twice = 0;
  for (auto& p : producers) {
    ASSERT_TRUE(p->drained.ok()) << p->table << ": " << p->drained;
    EXPECT_EQ(p->failed.load(), 0u) << p->table;
    acknowledged += p->added.load();
    std::vector<uint64_t> keys;
    for (int k = 0; k < kKeys; ++k) keys.push_back(k);
    absl::StatusOr<std::vector<v1::Entry>> entries = admin->Lookup(p->table, keys);
    ASSERT_TRUE(entries.ok()) << entries.status();
    for (const v1::Entry& e : *entries) {
      const uint64_t sent = p->sent[e.key()];
      if (e.count() < sent) lost += sent - e.count();
      if (e.count() > sent) twice += e.count() - sent;
    }
  }
  EXPECT_EQ(lost, 0u);
  EXPECT_EQ(twice, 0u);
  ASSERT_TRUE(AllInSync(tables));
  for (const std::string& t : tables) {
    const Placement p = *StoredPlacement(t);
    for (const std::string& r : p.replicas) ExpectSameTable(NameOf(p.primary), NameOf(r), t);
  }
  std::printf("campaign: 6 rounds;");
  for (const auto& [kind, n] : faults) std::printf(" %s: %d;", kind.c_str(), n);
  std::printf(" updates acknowledged durable: %llu, lost: %llu, applied twice: %llu\n",
              static_cast<unsigned long long>(acknowledged), static_cast<unsigned long long>(lost),
              static_cast<unsigned long long>(twice));
}

}  // namespace
}  // namespace ccbeta::cluster
