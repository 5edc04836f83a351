// ccbetad's Prometheus metrics, scraped over real HTTP from a real server
// (in process, on loopback) while a producer streams.

#include <unistd.h>

#include <filesystem>
#include <string>

#include "client/client.h"
#include "gtest/gtest.h"
#include "server/ccbeta_server.h"
#include "tests/support/scrape.h"

namespace ccbeta {
namespace {

namespace fs = std::filesystem;
using testing::Scrape;
using testing::Value;

TEST(MetricsTest, TablesBatchesCommitsAndStreamsAreScrapable) {
  const fs::path dir = fs::path(::testing::TempDir()) / ("metrics_" + std::to_string(getpid()));
  fs::remove_all(dir);
  fs::create_directories(dir);
  ServerOptions options;
  options.listen = "unix:" + (dir / "sock").string();
  options.db = (dir / "db").string();
  options.metrics_listen = "127.0.0.1:0";
  absl::StatusOr<std::unique_ptr<CcbetaServer>> server = CcbetaServer::Start(options);
  ASSERT_TRUE(server.ok()) << server.status();
  const int port = (*server)->metrics_port();
  ASSERT_GT(port, 0);

  auto client = Client::Connect(options.listen);
  v1::Table spec;
  spec.set_name("q");
  spec.add_shape(64);
  ASSERT_TRUE(client->CreateTable(spec).ok());
  LockstepStream::Options o;
  o.producer_id = "p";
  auto stream = *LockstepStream::Open(client.get(), o);
  const uint64_t keys[] = {1, 2, 3}, far = 99;
  const double values[] = {0.5, 1.0, 1.5};
  for (int i = 0; i < 10; ++i) ASSERT_TRUE(stream->Apply("q", keys, values).ok());
  EXPECT_FALSE(stream->Apply("q", {&far, 1}, {values, 1}).ok());  // rejected
  ASSERT_TRUE(stream->Sync().ok());

  const std::string text = Scrape(port);
  ASSERT_FALSE(text.empty());
  EXPECT_EQ(Value(text, "ccbeta_tables"), 1) << text;
  EXPECT_EQ(Value(text, "ccbeta_table_entries{table=\"q\"}"), 64) << text;
  EXPECT_EQ(Value(text, "ccbeta_table_updates_total{table=\"q\"}"), 30) << text;
  EXPECT_EQ(Value(text, "ccbeta_batches_total{outcome=\"applied\"}"), 10) << text;
  EXPECT_EQ(Value(text, "ccbeta_batches_total{outcome=\"rejected\"}"), 1) << text;
  EXPECT_EQ(Value(text, "ccbeta_updates_total"), 30) << text;
  EXPECT_EQ(Value(text, "ccbeta_batch_apply_seconds_count"), 11) << text;
  EXPECT_EQ(Value(text, "ccbeta_update_streams"), 1) << text;
  EXPECT_GT(Value(text, "ccbeta_database_bytes"), 0) << text;
  EXPECT_GE(Value(text, "ccbeta_commit_seconds_count"), 1) << text;
  EXPECT_GE(Value(text, "ccbeta_durable_lag_seconds_count"), 1) << text;
  // Three of the chunk's 64 entries changed a commit: logged, not folded yet.
  EXPECT_GE(Value(text, "ccbeta_log_records"), 3) << text;
  EXPECT_GE(Value(text, "ccbeta_log_rows"), 1) << text;
  EXPECT_EQ(Value(text, "ccbeta_log_fold_sweeps"), 0) << text;
  EXPECT_EQ(Value(text, "ccbeta_log_folded_chunks"), 0) << text;
  stream.reset();
  client.reset();
  EXPECT_TRUE((*server)->Shutdown().ok());
  fs::remove_all(dir);
}

}  // namespace
}  // namespace ccbeta
