// Replicated cluster nodes for tests (issue 21): real ccbetad nodes beside
// a real etcd member (ClusterNodesTest), with what replication and
// failover tests check: databases read back as the store loads them,
// compared bit for bit; streams through the real client; Sync.

#ifndef CCBETA_TESTS_SUPPORT_REPLICATED_NODES_H_
#define CCBETA_TESTS_SUPPORT_REPLICATED_NODES_H_

#include <chrono>
#include <cstring>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "client/client.h"
#include "core/registry.h"
#include "core/table_config.h"
#include "gtest/gtest.h"
#include "server/cluster/placement.h"
#include "server/store/estimator_store.h"
#include "tests/support/cluster_nodes.h"

namespace ccbeta::testing {

// A database as the store loads it, read while its node runs.
struct Loaded {
  std::unique_ptr<EstimatorRegistry> registry;
  absl::Status status;
};
inline Loaded Load(const std::string& path) {
  Loaded out{std::make_unique<EstimatorRegistry>(EstimatorRegistry::Limits{}), absl::OkStatus()};
  store::EstimatorStore::Options options;
  options.path = path;
  options.read_only = true;
  absl::StatusOr<std::unique_ptr<store::EstimatorStore>> s = store::EstimatorStore::Open(options);
  out.status = s.ok() ? (*s)->LoadInto(*out.registry) : s.status();
  return out;
}

inline bool SameBits(const EntryState& a, const EntryState& b) {
  return std::memcmp(&a, &b, sizeof a) == 0;
}

class ReplicatedNodesTest : public ClusterNodesTest {
 protected:
  std::string Db(const std::string& name) const { return dir_ + "/" + name + ".db"; }
  static std::string NameOf(const std::string& id) { return id.substr(5); }
  static cluster::Placement PlacementOver(const std::string& table, std::vector<std::string> nodes,
                                          int replicas) {
    absl::StatusOr<cluster::Placement> p = cluster::ChoosePlacement(table, nodes, replicas);
    EXPECT_TRUE(p.ok());
    return *p;
  }
  // Until every node's Locate lists `n` live nodes.
  bool AllSee(const std::vector<std::string>& names, int n) {
    for (int i = 0; i < 200; ++i) {
      bool all = true;
      for (const std::string& name : names) {
        absl::StatusOr<v1::LocateResponse> r =
            Client::Connect(Address(name), client_options_)->Locate({});
        all = all && r.ok() && r->nodes_size() == n;
      }
      if (all) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return false;
  }
  // `updates` single updates of `table` through `via` (followed to the
  // primary), by producer "robot/TABLE", then durable.
  void Stream(const std::string& via, const std::string& table, int updates) {
    std::unique_ptr<Client> client = Client::Connect(Address(via), client_options_);
    UpdateStream::Options options;
    options.producer_id = "robot/" + table;
    options.table = table;
    options.max_batch_updates = 16;
    absl::StatusOr<std::unique_ptr<UpdateStream>> stream = UpdateStream::Open(
        client.get(), options,
        [](const UpdateStream::Result& r) { EXPECT_TRUE(r.status.ok()) << r.status; });
    ASSERT_TRUE(stream.ok()) << stream.status();
    for (int i = 0; i < updates; ++i) {
      ASSERT_TRUE((*stream)->Add(table, (i * 7) % 64, 0.01 * i).ok());
    }
    ASSERT_TRUE((*stream)->Drain(absl::Seconds(60), /*durable=*/true).ok());
    (*stream)->Close();
  }
  // Expects `replica`'s database to hold `table` exactly as `primary`'s.
  void ExpectSameTable(const std::string& primary, const std::string& replica,
                       const std::string& table) {
    Loaded p = Load(Db(primary)), r = Load(Db(replica));
    ASSERT_TRUE(p.status.ok()) << p.status;
    ASSERT_TRUE(r.status.ok()) << r.status;
    absl::StatusOr<TableInfo> pi = p.registry->GetTable(table), ri = r.registry->GetTable(table);
    ASSERT_TRUE(pi.ok()) << pi.status();
    ASSERT_TRUE(ri.ok()) << replica << " has no copy of " << table << ": " << ri.status();
    EXPECT_TRUE(SameConfig(pi->config, ri->config));
    EXPECT_EQ(pi->total_updates, ri->total_updates) << table;
    absl::StatusOr<std::vector<EntryState>> pe = p.registry->Read(table, 0, pi->entries);
    absl::StatusOr<std::vector<EntryState>> re = r.registry->Read(table, 0, ri->entries);
    ASSERT_TRUE(pe.ok() && re.ok());
    ASSERT_EQ(pe->size(), re->size());
    int differ = 0;
    for (size_t i = 0; i < pe->size(); ++i) differ += SameBits((*pe)[i], (*re)[i]) ? 0 : 1;
    EXPECT_EQ(differ, 0) << table << " on " << replica;
    const std::string key = TableProducerKey(table, "robot/" + table);
    EXPECT_GT(p.registry->LastApplied(key), 0u);
    EXPECT_EQ(p.registry->LastApplied(key), r.registry->LastApplied(key)) << table;
  }
  // `table`'s placement as etcd holds it.
  std::optional<cluster::Placement> StoredPlacement(const std::string& table) {
    auto kv = client_->Get(cluster::TableKey("/ccbeta", table));
    if (!kv.ok() || !kv->has_value()) return std::nullopt;
    absl::StatusOr<cluster::Placement> p = cluster::ParsePlacement((*kv)->value);
    if (!p.ok()) return std::nullopt;
    return *p;
  }
  // Waits, at most `seconds`, until `table`'s stored placement satisfies `want`.
  bool WaitPlacement(const std::string& table,
                     const std::function<bool(const cluster::Placement&)>& want, int seconds = 30) {
    for (int i = 0; i < seconds * 20; ++i) {
      std::optional<cluster::Placement> p = StoredPlacement(table);
      if (p.has_value() && want(*p)) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    return false;
  }
  // The durable seq of "robot/TABLE" that Sync reports through `via`.
  uint64_t Synced(const std::string& via, const std::string& table) {
    return Client::Connect(Address(via), client_options_)
        ->Sync("robot/" + table, table)
        .value_or(0);
  }
};

}  // namespace ccbeta::testing

#endif  // CCBETA_TESTS_SUPPORT_REPLICATED_NODES_H_
