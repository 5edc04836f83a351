// Placements: rendezvous hashing's choices and their stability, the stored
// form and what is refused of it, and concurrent creators against a real
// etcd agreeing on one placement.

#include "server/cluster/placement.h"

#include <map>
#include <string>
#include <thread>
#include <vector>

#include "absl/strings/str_cat.h"
#include "gtest/gtest.h"
#include "tests/support/etcd_process.h"

namespace ccbeta::cluster {
namespace {

std::vector<std::string> Nodes(int n) {
  std::vector<std::string> nodes;
  for (int i = 0; i < n; ++i) nodes.push_back(absl::StrCat("node-", i));
  return nodes;
}

Placement Choose(const std::string& table, const std::vector<std::string>& nodes, int replicas) {
  absl::StatusOr<Placement> p = ChoosePlacement(table, nodes, replicas);
  EXPECT_TRUE(p.ok()) << p.status();
  return p.ok() ? *p : Placement();
}

TEST(PlacementTest, AChoiceIsTheSameWhateverTheNodesOrderAndHasDistinctNodes) {
  const std::vector<std::string> nodes = Nodes(5);
  std::vector<std::string> reversed(nodes.rbegin(), nodes.rend());
  reversed.push_back(nodes[2]);  // a repeat changes nothing
  for (int t = 0; t < 200; ++t) {
    const std::string table = absl::StrCat("table-", t);
    const Placement p = Choose(table, nodes, 2);
    EXPECT_EQ(Choose(table, reversed, 2), p);
    ASSERT_EQ(p.replicas.size(), 2u);
    EXPECT_NE(p.primary, p.replicas[0]);
    EXPECT_NE(p.primary, p.replicas[1]);
    EXPECT_NE(p.replicas[0], p.replicas[1]);
    EXPECT_EQ(p.epoch, 1);
  }
  // Fewer other nodes than replicas asked for: as many as there are.
  EXPECT_EQ(Choose("t", Nodes(2), 5).replicas.size(), 1u);
  EXPECT_TRUE(Choose("t", Nodes(1), 2).replicas.empty());
  EXPECT_EQ(ChoosePlacement("t", {}, 1).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ChoosePlacement("t", Nodes(3), -1).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(PlacementTest, ANodeJoiningOrLeavingMovesOnlyTheTablesItWinsOrHeld) {
  const std::vector<std::string> three = Nodes(3), four = Nodes(4);
  int moved_on_join = 0, moved_on_leave = 0;
  constexpr int kTables = 3000;
  for (int t = 0; t < kTables; ++t) {
    const std::string table = absl::StrCat("table-", t);
    const std::string before = Choose(table, three, 0).primary;
    const std::string after = Choose(table, four, 0).primary;
    if (after != before) {
      ++moved_on_join;
      EXPECT_EQ(after, "node-3") << table << " moved between old nodes";
    }
    // node-1 leaves: only its tables move.
    const std::vector<std::string> without = {"node-0", "node-2"};
    const std::string left = Choose(table, without, 0).primary;
    if (left != before) {
      ++moved_on_leave;
      EXPECT_EQ(before, "node-1") << table << " moved though its node stayed";
    }
  }
  // A quarter of the tables go to the fourth node, a third leave with node-1:
  // binomial, 3000 draws, 5 standard deviations (about 120 and 130).
  EXPECT_NEAR(moved_on_join, kTables / 4, 120);
  EXPECT_NEAR(moved_on_leave, kTables / 3, 130);
}

TEST(PlacementTest, TablesSpreadEvenlyOverTheNodes) {
  std::map<std::string, int> primaries;
  constexpr int kTables = 3000;
  for (int t = 0; t < kTables; ++t) ++primaries[Choose(absl::StrCat("t", t), Nodes(3), 1).primary];
  ASSERT_EQ(primaries.size(), 3u);
  // 1000 expected each; binomial sd 25.8; 5 sd.
  for (const auto& [node, count] : primaries) EXPECT_NEAR(count, 1000, 130) << node;
}

TEST(PlacementTest, TheStoredFormRoundTripsAndAnythingElseIsRefused) {
  const Placement p{"node-a", {"node-b", "node-c"}, {"node-c"}, 7};
  absl::StatusOr<Placement> back = ParsePlacement(PlacementJson(p));
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(*back, p);
  const Placement alone{"n", {}, {}, 1};
  ASSERT_TRUE(ParsePlacement(PlacementJson(alone)).ok());
  for (const std::string& bad : std::vector<std::string>{
           std::string(""),
           std::string("null"),
           std::string("[]"),
           std::string("{"),
           std::string(R"({"primary":"a","replicas":[],"epoch":0})"),
           std::string(R"({"primary":"a","replicas":[],"epoch":-3})"),
           std::string(R"({"primary":"a","replicas":[],"epoch":1.5})"),
           std::string(R"({"primary":"a","replicas":[],"epoch":18446744073709551615})"),
           std::string(R"({"primary":"a","replicas":[],"epoch":"1"})"),
           std::string(R"({"primary":"","replicas":[],"epoch":1})"),
           std::string(R"({"primary":"a/b","replicas":[],"epoch":1})"),
           std::string(R"({"primary":"a","replicas":["a"],"epoch":1})"),
           std::string(R"({"primary":"a","replicas":["b","b"],"epoch":1})"),
           std::string(R"({"primary":"a","replicas":[1],"epoch":1})"),
           std::string(R"({"primary":"a","replicas":"b","epoch":1})"),
           std::string(R"({"primary":"a","epoch":1})"),
           std::string(R"({"primary":"a","replicas":[],"epoch":1,"more":1})"),
           std::string(R"({"primary":"a","replicas":[],"in_sync":[],"epoch":1,"more":1})"),
           std::string(R"({"primary":"a","replicas":["b"],"in_sync":["c"],"epoch":1})"),
           std::string(R"({"primary":"a","replicas":["b"],"in_sync":["a"],"epoch":1})"),
           std::string(R"({"primary":"a","replicas":["b"],"in_sync":["b","b"],"epoch":1})"),
           std::string(R"({"primary":"a","replicas":["b","c"],"in_sync":["c","b"],"epoch":1})"),
           std::string(R"({"primary":"a","replicas":["b"],"in_sync":"b","epoch":1})"),
           std::string(R"({"primary":"a","replicas":["b"],"in_sync":[7],"epoch":1})"),
           std::string("{\"primary\":\"\xff\",\"replicas\":[],\"epoch\":1}"),
           std::string(R"({"primary":")") + std::string(65, 'a') + R"(","replicas":[],"epoch":1})",
           std::string(100000, '['),
       }) {
    absl::StatusOr<Placement> parsed = ParsePlacement(bad);
    EXPECT_EQ(parsed.status().code(), absl::StatusCode::kDataLoss) << bad.substr(0, 80);
  }
}

TEST(PlacementTest, APlacementStoredBeforeInSyncHasEveryReplicaInSync) {
  absl::StatusOr<Placement> old =
      ParsePlacement(R"({"primary":"a","replicas":["b","c"],"epoch":4})");
  ASSERT_TRUE(old.ok()) << old.status();
  EXPECT_EQ(old->in_sync, (std::vector<std::string>{"b", "c"}));
  absl::StatusOr<Placement> none =
      ParsePlacement(R"({"primary":"a","replicas":["b","c"],"in_sync":[],"epoch":4})");
  ASSERT_TRUE(none.ok()) << none.status();
  EXPECT_TRUE(none->in_sync.empty());
}

TEST(PlacementTest, ASuccessorTakesThePrimarysPlaceWithNoReplicaInSyncAndTheNextEpoch) {
  const Placement from{"a", {"b", "c"}, {"b", "c"}, 6};
  const Placement to = Succession(from, "c");
  EXPECT_EQ(to.primary, "c");
  EXPECT_EQ(to.replicas, (std::vector<std::string>{"b", "a"}));
  EXPECT_TRUE(to.in_sync.empty());
  EXPECT_EQ(to.epoch, 7);
  EXPECT_TRUE(ParsePlacement(PlacementJson(to)).ok());
}

class PlaceTableTest : public testing::EtcdTest {};

TEST_F(PlaceTableTest, ConcurrentCreatorsOfATableAgreeOnTheFirstsPlacement) {
  // Eight creators, each with a different choice (as nodes with different
  // views of who is live would have), at once.
  constexpr int kCreators = 8;
  std::vector<absl::StatusOr<Placement>> got(kCreators, absl::UnknownError(""));
  std::vector<std::thread> creators;
  for (int i = 0; i < kCreators; ++i) {
    creators.emplace_back([&, i] {
      std::unique_ptr<EtcdClient> own = Connect({etcd_->endpoint()});
      const Placement mine{absl::StrCat("node-", i), {}, {}, 1};
      got[i] = PlaceTable(*own, "/ccbeta", "shared", mine);
    });
  }
  for (std::thread& t : creators) t.join();
  ASSERT_TRUE(got[0].ok()) << got[0].status();
  for (int i = 1; i < kCreators; ++i) {
    ASSERT_TRUE(got[i].ok()) << got[i].status();
    EXPECT_EQ(*got[i], *got[0]) << "creator " << i;
  }
  auto stored = client_->Get(TableKey("/ccbeta", "shared"));
  ASSERT_TRUE(stored.ok() && stored->has_value());
  EXPECT_EQ(ParsePlacement((*stored)->value).value(), *got[0]);
}

TEST_F(PlaceTableTest, AStoredPlacementThatIsNotOneIsDataLossAndLeftAsItIs) {
  const std::string key = TableKey("/ccbeta", "damaged");
  ASSERT_TRUE(client_->Put(key, R"({"primary":"a","replicas":["a"],"epoch":1})").ok());
  absl::StatusOr<Placement> p = PlaceTable(*client_, "/ccbeta", "damaged", {"node-0", {}, {}, 1});
  EXPECT_EQ(p.status().code(), absl::StatusCode::kDataLoss) << p.status();
  EXPECT_NE(p.status().message().find(key), std::string::npos) << p.status();
  auto stored = client_->Get(key);
  ASSERT_TRUE(stored.ok() && stored->has_value());
  EXPECT_EQ((*stored)->value, R"({"primary":"a","replicas":["a"],"epoch":1})");
}

}  // namespace
}  // namespace ccbeta::cluster
