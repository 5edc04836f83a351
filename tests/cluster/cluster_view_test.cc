// ClusterView against a real etcd member: it reads the cluster, follows
// every change, leaves out what is not a node or a placement without losing
// the rest, and recovers when its watch ends (etcd restarted: any end of
// the watch, a compacted revision's OutOfRange too, leads to the same fresh
// read; EtcdClientTest covers the watch's ends themselves).

#include "server/cluster/cluster_view.h"

#include <chrono>
#include <functional>
#include <set>
#include <string>
#include <thread>

#include "absl/time/clock.h"
#include "gtest/gtest.h"
#include "tests/support/etcd_process.h"

namespace ccbeta::cluster {
namespace {

class ClusterViewTest : public testing::EtcdTest {
 protected:
  // Waits, at most 10 s, until `done` holds.
  static bool Eventually(const std::function<bool()>& done) {
    for (const absl::Time end = absl::Now() + absl::Seconds(10); absl::Now() < end;) {
      if (done()) return true;
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    return done();
  }
  // A node's record as a node writes it: its id and address, under a lease.
  absl::StatusOr<int64_t> PutNode(const std::string& id, const std::string& advertise) {
    absl::StatusOr<int64_t> lease = client_->GrantLease(absl::Seconds(60));
    if (!lease.ok()) return lease.status();
    return client_->Put("/ccbeta/nodes/" + id,
                        R"({"node_id":")" + id + R"(","advertise":")" + advertise + R"("})",
                        *lease);
  }
};

TEST_F(ClusterViewTest, ItReadsTheClusterThenFollowsEveryChange) {
  ASSERT_TRUE(PutNode("a", "10.0.0.1:50051").ok());
  ASSERT_TRUE(client_->Put(TableKey("/ccbeta", "t1"), PlacementJson({"a", {}, {}, 1})).ok());
  ASSERT_TRUE(client_->Put("/ccbeta2/nodes/z", R"({"advertise":"10.0.0.9:1"})").ok());
  auto view = ClusterView::Start(client_.get(), "/ccbeta");
  ASSERT_TRUE(view.ok()) << view.status();
  ClusterView& v = **view;
  EXPECT_EQ(v.nodes(), (std::map<std::string, std::string>{{"a", "10.0.0.1:50051"}}))
      << "another cluster's prefix is not this one's";
  ASSERT_TRUE(v.PlacementOf("t1").has_value());
  EXPECT_EQ(v.PlacementOf("t1")->primary, "a");

  ASSERT_TRUE(PutNode("b", "10.0.0.2:50051").ok());
  absl::StatusOr<int64_t> placed =
      client_->Put(TableKey("/ccbeta", "t2"), PlacementJson({"b", {"a"}, {"a"}, 1}));
  ASSERT_TRUE(placed.ok());
  ASSERT_TRUE(v.WaitFor(*placed, absl::Seconds(10)));
  EXPECT_EQ(v.nodes().size(), 2u);
  ASSERT_TRUE(v.PlacementOf("t2").has_value());
  EXPECT_EQ(v.PlacementOf("t2")->replicas, std::vector<std::string>{"a"});
  ASSERT_TRUE(client_->Delete("/ccbeta/nodes/a").ok());
  EXPECT_TRUE(Eventually([&] { return v.nodes().count("a") == 0; }));
  EXPECT_GE(v.revision(), *placed);
}

TEST_F(ClusterViewTest, WhatIsNotANodeOrAPlacementIsLeftOutAndTheRestStays) {
  ASSERT_TRUE(PutNode("good", "10.0.0.1:50051").ok());
  ASSERT_TRUE(client_->Put("/ccbeta/nodes/bad id", R"({"advertise":"10.0.0.2:1"})").ok());
  ASSERT_TRUE(client_->Put("/ccbeta/nodes/nojson", "\xff\xfe").ok());
  ASSERT_TRUE(client_->Put("/ccbeta/nodes/noaddr", R"({"advertise":"0"})").ok());
  // Under no lease (by hand), another id in the record, a control
  // character or an overlong unix path: none is a live node.
  ASSERT_TRUE(
      client_->Put("/ccbeta/nodes/nolease", R"({"node_id":"nolease","advertise":"10.0.0.4:1"})")
          .ok());
  ASSERT_TRUE(PutNode("other", "10.0.0.5:1").ok());
  ASSERT_TRUE(client_
                  ->Put("/ccbeta/nodes/other", R"({"node_id":"good","advertise":"10.0.0.5:1"})",
                        client_->GrantLease(absl::Seconds(60)).value())
                  .ok());
  ASSERT_TRUE(PutNode("esc", "unix:/tmp/a\\u001b[2Jb").ok());
  ASSERT_TRUE(PutNode("long", "unix:/" + std::string(107, 'x')).ok());
  ASSERT_TRUE(PutNode("fits", "unix:/" + std::string(106, 'x')).ok());
  ASSERT_TRUE(client_->Put(TableKey("/ccbeta", "bad"), R"({"primary":"a"})").ok());
  ASSERT_TRUE(client_->Put(TableKey("/ccbeta", "good"), PlacementJson({"good", {}, {}, 3})).ok());
  // Drain marks: any value; a node id only.
  ASSERT_TRUE(client_->Put("/ccbeta/drain/gone", "\xff").ok());
  ASSERT_TRUE(client_->Put("/ccbeta/drain/bad id", "").ok());
  auto view = ClusterView::Start(client_.get(), "/ccbeta");
  ASSERT_TRUE(view.ok()) << view.status();
  ClusterView& v = **view;
  EXPECT_EQ(v.nodes(),
            (std::map<std::string, std::string>{{"fits", "unix:/" + std::string(106, 'x')},
                                                {"good", "10.0.0.1:50051"}}));
  EXPECT_FALSE(v.PlacementOf("bad").has_value());
  ASSERT_TRUE(v.PlacementOf("good").has_value());
  EXPECT_EQ(v.PlacementOf("good")->epoch, 3);
  const std::map<std::string, std::string> damaged = v.damaged();
  EXPECT_EQ(v.drained(), std::set<std::string>{"gone"});
  EXPECT_EQ(damaged.size(), 9u);
  EXPECT_EQ(damaged.count("/ccbeta/drain/bad id"), 1u);
  EXPECT_EQ(damaged.count("/ccbeta/nodes/bad id"), 1u);
  EXPECT_EQ(damaged.count("/ccbeta/nodes/nolease"), 1u);
  EXPECT_EQ(damaged.count("/ccbeta/nodes/other"), 1u);
  EXPECT_EQ(damaged.count("/ccbeta/nodes/esc"), 1u);
  EXPECT_EQ(damaged.count("/ccbeta/nodes/long"), 1u);
  EXPECT_EQ(damaged.count("/ccbeta/tables/bad"), 1u);

  // A good node's record overwritten with a bad one goes; repaired, it is back.
  ASSERT_TRUE(client_->Put("/ccbeta/nodes/good", "not json").ok());
  EXPECT_TRUE(Eventually([&] { return v.nodes().count("good") == 0; }));
  EXPECT_EQ(v.damaged().count("/ccbeta/nodes/good"), 1u);
  ASSERT_TRUE(PutNode("good", "10.0.0.3:50051").ok());
  EXPECT_TRUE(Eventually([&] { return v.nodes().count("good") == 1; }));
  EXPECT_EQ(v.nodes().at("good"), "10.0.0.3:50051");
  EXPECT_EQ(v.damaged().count("/ccbeta/nodes/good"), 0u);
  // A drain mark removed goes.
  ASSERT_TRUE(client_->Delete("/ccbeta/drain/gone").ok());
  EXPECT_TRUE(Eventually([&] { return v.drained().empty(); }));
}

TEST_F(ClusterViewTest, AfterEtcdRestartsTheViewReadsAgainAndFollowsOn) {
  ASSERT_TRUE(PutNode("a", "10.0.0.1:50051").ok());
  auto view = ClusterView::Start(client_.get(), "/ccbeta");
  ASSERT_TRUE(view.ok());
  ClusterView& v = **view;
  ASSERT_EQ(v.nodes().size(), 1u);
  etcd_->process().Kill();
  ASSERT_TRUE(etcd_->Start()) << etcd_->log();
  // Changed after the restart, while the view's watch was gone.
  absl::StatusOr<int64_t> later = absl::UnavailableError("");
  ASSERT_TRUE(Eventually([&] {
    later = PutNode("b", "10.0.0.2:50051");
    return later.ok();
  }));
  ASSERT_TRUE(client_->Delete("/ccbeta/nodes/a").ok());
  EXPECT_TRUE(Eventually([&] {
    const auto nodes = v.nodes();
    return nodes.size() == 1 && nodes.count("b") == 1;
  })) << "nodes: "
      << v.nodes().size();
}

}  // namespace
}  // namespace ccbeta::cluster
