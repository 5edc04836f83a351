#include "core/registry.h"

#include <atomic>
#include <chrono>
#include <cmath>
#include <limits>
#include <cstring>
#include <map>
#include <thread>
#include <tuple>

#include "gtest/gtest.h"

namespace ccbeta {
namespace {

TableConfig Config(const std::string& name, std::vector<uint32_t> shape = {16, 4}) {
  TableConfig c;
  c.name = name;
  c.shape = std::move(shape);
  return c;
}

bool SameBytes(const EntryState& a, const EntryState& b) {
  return std::memcmp(&a, &b, sizeof a) == 0;
}

TEST(RegistryTest, CreateIsIdempotentForIdenticalConfig) {
  EstimatorRegistry r({});
  absl::StatusOr<EstimatorRegistry::Created> first = r.CreateTable(Config("q"));
  ASSERT_TRUE(first.ok()) << first.status();
  EXPECT_TRUE(first->created);
  EXPECT_EQ(first->info.entries, 64u);
  absl::StatusOr<EstimatorRegistry::Created> again = r.CreateTable(Config("q"));
  ASSERT_TRUE(again.ok());
  EXPECT_FALSE(again->created);
  EXPECT_EQ(again->info.id, first->info.id);

  // Each refusal names what differs (issue 19: it named only the rule).
  auto refusal = [&r](const TableConfig& c) {
    absl::StatusOr<EstimatorRegistry::Created> c2 = r.CreateTable(c);
    EXPECT_EQ(c2.status().code(), absl::StatusCode::kAlreadyExists);
    return std::string(c2.status().message());
  };
  TableConfig different = Config("q");
  different.rule = *FixedRule::Create(0.1);
  std::string why = refusal(different);
  EXPECT_NE(why.find("its rule is ccbeta("), std::string::npos) << why;
  EXPECT_NE(why.find(", not fixed("), std::string::npos) << why;
  EXPECT_EQ(why.find("shape"), std::string::npos) << why;
  different = Config("q", {16, 5});
  why = refusal(different);
  EXPECT_NE(why.find("its shape is 16x4, not 16x5"), std::string::npos) << why;
  EXPECT_EQ(why.find("rule"), std::string::npos) << why;
  different = Config("q");
  different.description = "other";
  different.initial_estimate = 0.5;
  why = refusal(different);
  EXPECT_NE(why.find("its initial_estimate is 0, not 0.5; its description differs"),
            std::string::npos)
      << why;
}

TEST(RegistryTest, CreateRejectsBadConfigs) {
  EstimatorRegistry::Limits limits;
  limits.max_entries_per_table = 1000;
  limits.max_tables = 2;
  EstimatorRegistry r(limits);
  for (const char* bad : {"", "Q", "1q", "q q", "q;drop", "q\xc3\xa9",
                          "a123456789012345678901234567890123456789012345678901234567890123"}) {
    EXPECT_EQ(r.CreateTable(Config(bad)).status().code(), absl::StatusCode::kInvalidArgument)
        << bad;
  }
  EXPECT_TRUE(r.CreateTable(Config("a.b-c_9")).ok());
  EXPECT_EQ(r.CreateTable(Config("e", {})).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(r.CreateTable(Config("z", {4, 0})).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(r.CreateTable(Config("big", {1001})).status().code(),
            absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(r.CreateTable(Config("huge", {4294967295u, 4294967295u, 4294967295u})).status().code(),
            absl::StatusCode::kResourceExhausted);
  TableConfig nan = Config("n");
  nan.initial_estimate = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(r.CreateTable(nan).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(r.CreateTable(Config("second")).ok());
  EXPECT_EQ(r.CreateTable(Config("third")).status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_EQ(r.ListTables().size(), 2u);
}

TEST(RegistryTest, ListGetDeleteReset) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("b")).ok());
  ASSERT_TRUE(r.CreateTable(Config("a")).ok());
  std::vector<TableInfo> list = r.ListTables();
  ASSERT_EQ(list.size(), 2u);
  EXPECT_EQ(list[0].config.name, "a");
  EXPECT_EQ(list[1].config.name, "b");

  const std::vector<uint64_t> keys = {1, 2};
  const std::vector<double> values = {0.5, 0.25};
  ASSERT_TRUE(r.ApplyBatch("p", 1, "a", keys, values, {}).ok());
  EXPECT_EQ(r.GetTable("a")->total_updates, 2u);
  absl::StatusOr<TableInfo> reset = r.ResetTable("a");
  ASSERT_TRUE(reset.ok());
  EXPECT_EQ(reset->total_updates, 0u);
  EXPECT_EQ(r.Lookup("a", keys)->at(0).count, 0u);
  EXPECT_EQ(r.LastApplied("p"), 1u);  // a reset does not touch producers

  EXPECT_TRUE(r.DeleteTable("a").ok());
  EXPECT_EQ(r.GetTable("a").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(r.DeleteTable("a").code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(r.ResetTable("a").status().code(), absl::StatusCode::kNotFound);
  // A recreated name gets a new id.
  absl::StatusOr<EstimatorRegistry::Created> again = r.CreateTable(Config("a"));
  EXPECT_NE(again->info.id, list[0].id);
}

TEST(RegistryTest, SequenceRules) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  const std::vector<uint64_t> keys = {3};
  const std::vector<double> values = {1.0};
  EXPECT_EQ(r.LastApplied("p"), 0u);
  EXPECT_EQ(*r.ApplyBatch("p", 1, "q", keys, values, {}), EstimatorRegistry::Disposition::kApplied);
  EXPECT_EQ(*r.ApplyBatch("p", 1, "q", keys, values, {}),
            EstimatorRegistry::Disposition::kDuplicate);
  absl::StatusOr<EstimatorRegistry::Disposition> gap = r.ApplyBatch("p", 3, "q", keys, values, {});
  EXPECT_EQ(gap.status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_NE(gap.status().message().find("expected seq 2"), absl::string_view::npos);
  EXPECT_EQ(r.ApplyBatch("p", 0, "q", keys, values, {}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(r.ApplyBatch("", 2, "q", keys, values, {}).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(r.Lookup("q", keys)->at(0).count, 1u);  // the duplicate was not applied
  // Producers are independent.
  EXPECT_EQ(*r.ApplyBatch("other", 1, "q", keys, values, {}),
            EstimatorRegistry::Disposition::kApplied);
  EXPECT_EQ(r.LastApplied("p"), 1u);
  EXPECT_EQ(r.LastApplied("other"), 1u);
}

TEST(RegistryTest, RejectedBatchChangesNothingAndKeepsItsSeq) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  const std::vector<uint64_t> keys = {0, 1, 2, 3};
  ASSERT_TRUE(r.ApplyBatch("p", 1, "q", keys, std::vector<double>{1, 2, 3, 4}, {}).ok());
  const std::vector<EntryState> before = *r.Lookup("q", keys);

  const std::vector<double> nan = {1, std::numeric_limits<double>::quiet_NaN(), 3, 4};
  EXPECT_EQ(r.ApplyBatch("p", 2, "q", keys, nan, {}).status().code(),
            absl::StatusCode::kInvalidArgument);
  const std::vector<uint64_t> far = {0, 64};
  EXPECT_EQ(r.ApplyBatch("p", 2, "q", far, std::vector<double>{1, 2}, {}).status().code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(r.ApplyBatch("p", 2, "nope", keys, std::vector<double>{1, 2, 3, 4}, {}).status().code(),
            absl::StatusCode::kNotFound);
  EXPECT_EQ(r.LastApplied("p"), 1u);
  const std::vector<EntryState> after = *r.Lookup("q", keys);
  for (size_t i = 0; i < keys.size(); ++i) EXPECT_TRUE(SameBytes(before[i], after[i]));
  EXPECT_EQ(r.GetTable("q")->total_updates, 4u);
  // The seq was not consumed: a corrected batch 2 applies.
  EXPECT_EQ(*r.ApplyBatch("p", 2, "q", keys, std::vector<double>{1, 2, 3, 4}, {}),
            EstimatorRegistry::Disposition::kApplied);
}

TEST(RegistryTest, CutCarriesChangedChunksOnceAndCoalesces) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("q", {200})).ok());  // chunks 0..3, the last of 8
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut);
  ASSERT_EQ(cut.ops.size(), 1u);
  EXPECT_EQ(cut.ops[0].kind, EstimatorRegistry::TableOp::Kind::kCreate);
  EXPECT_TRUE(cut.chunks.empty());

  // 100 updates of key 5 and one of key 199: two chunks, written once each.
  std::vector<uint64_t> keys(100, 5);
  keys.push_back(199);
  const std::vector<double> values(101, 1.0);
  ASSERT_TRUE(r.ApplyBatch("p", 1, "q", keys, values, {}).ok());
  r.TakeCut(cut);
  EXPECT_EQ(cut.number, 2u);
  ASSERT_EQ(cut.chunks.size(), 2u);
  EXPECT_EQ(cut.chunks[0].chunk, 0u);
  EXPECT_EQ(cut.chunks[0].count, 64u);
  EXPECT_EQ(cut.chunks[1].chunk, 3u);
  EXPECT_EQ(cut.chunks[1].count, 8u);
  // One entry changed of each: copied alone.
  EXPECT_FALSE(cut.chunks[0].whole);
  EXPECT_EQ(cut.chunks[0].Find(5)->count, 100u);
  EXPECT_EQ(cut.chunks[0].Find(6), nullptr);
  EXPECT_EQ(cut.chunks[1].Find(199 - 192)->count, 1u);
  ASSERT_EQ(cut.producers.size(), 1u);
  EXPECT_EQ(cut.producers[0], std::make_pair(std::string("p"), uint64_t{1}));
  ASSERT_EQ(cut.table_totals.size(), 1u);
  EXPECT_EQ(cut.table_totals[0].second, 101u);

  EXPECT_EQ(r.DurableSeq("p"), 0u);
  r.MarkDurable(cut);
  EXPECT_EQ(r.DurableSeq("p"), 1u);
  r.TakeCut(cut);
  EXPECT_TRUE(cut.empty());
}

TEST(RegistryTest, UncutPutsAFailedCommitBack) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  ASSERT_TRUE(r.ApplyBatch("p", 1, "q", std::vector<uint64_t>{1}, std::vector<double>{1}, {}).ok());
  EstimatorRegistry::Cut failed;
  r.TakeCut(failed);
  r.Uncut(failed);  // e.g. the disk was full
  ASSERT_TRUE(r.ApplyBatch("p", 2, "q", std::vector<uint64_t>{2}, std::vector<double>{1}, {}).ok());
  EstimatorRegistry::Cut retry;
  r.TakeCut(retry);
  // The create again; chunk 0 once, in its current state; the producer at 2.
  ASSERT_EQ(retry.ops.size(), 1u);
  EXPECT_EQ(retry.ops[0].kind, EstimatorRegistry::TableOp::Kind::kCreate);
  ASSERT_EQ(retry.chunks.size(), 1u);
  EXPECT_EQ(retry.chunks[0].Find(1)->count, 1u);
  EXPECT_EQ(retry.chunks[0].Find(2)->count, 1u);
  ASSERT_EQ(retry.producers.size(), 1u);
  EXPECT_EQ(retry.producers[0].second, 2u);
  EXPECT_EQ(r.DurableSeq("p"), 0u);  // nothing was marked durable

  // A failed cut, then a reset: the reset follows the create, and wipes the
  // dirty chunks (the store drops every stored chunk of a reset table).
  r.Uncut(retry);
  ASSERT_TRUE(r.ResetTable("q").ok());
  r.TakeCut(retry);
  ASSERT_EQ(retry.ops.size(), 2u);
  EXPECT_EQ(retry.ops[1].kind, EstimatorRegistry::TableOp::Kind::kReset);
  EXPECT_TRUE(retry.chunks.empty());
}

// A cut says which entries of each chunk changed since the previous one
// (a commit can write those alone); a failed cut's marks come back with the
// chunk, added to those of later updates.
TEST(RegistryTest, ACutNamesTheEntriesThatChanged) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("q", {200})).ok());  // chunks 0..3, the last of 8
  const std::vector<uint64_t> keys = {1, 1, 63, 64, 130, 199};
  ASSERT_TRUE(r.ApplyBatch("p", 1, "q", keys, std::vector<double>(keys.size(), 1.0), {}).ok());
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut);
  std::map<uint32_t, uint64_t> changed;
  for (const auto& c : cut.chunks) changed[c.chunk] = c.changed;
  EXPECT_EQ(changed, (std::map<uint32_t, uint64_t>{{0, (uint64_t{1} << 1) | (uint64_t{1} << 63)},
                                                    {1, 1},
                                                    {2, uint64_t{1} << 2},
                                                    {3, uint64_t{1} << 7}}));

  // The next cut: only what changed since. It fails, and comes back with a
  // later change of the same chunk.
  ASSERT_TRUE(r.ApplyBatch("p", 2, "q", std::vector<uint64_t>{65}, std::vector<double>{1}, {}).ok());
  r.TakeCut(cut);
  ASSERT_EQ(cut.chunks.size(), 1u);
  EXPECT_EQ(cut.chunks[0].changed, uint64_t{1} << 1);
  r.Uncut(cut);
  ASSERT_TRUE(r.ApplyBatch("p", 3, "q", std::vector<uint64_t>{66}, std::vector<double>{1}, {}).ok());
  const EntryState initial = (*r.Lookup("q", std::vector<uint64_t>{10}))[0];
  ASSERT_TRUE(r.RestoreEntries("q", {{10, initial}}).ok());
  r.TakeCut(cut);
  changed.clear();
  for (const auto& c : cut.chunks) changed[c.chunk] = c.changed;
  EXPECT_EQ(changed, (std::map<uint32_t, uint64_t>{{0, uint64_t{1} << 10}, {1, 0b110}}));

  // A reset leaves nothing marked (the store drops the table's chunks).
  ASSERT_TRUE(r.ApplyBatch("p", 4, "q", std::vector<uint64_t>{5}, std::vector<double>{1}, {}).ok());
  ASSERT_TRUE(r.ResetTable("q").ok());
  ASSERT_TRUE(r.ApplyBatch("p", 5, "q", std::vector<uint64_t>{6}, std::vector<double>{1}, {}).ok());
  r.TakeCut(cut);
  ASSERT_EQ(cut.chunks.size(), 1u);
  EXPECT_EQ(cut.chunks[0].changed, uint64_t{1} << 6);
}

// The fold slice: a cursor swept round every table's chunks, a slice a cut,
// each chunk whole and as of the cut point, changed or not; a changed chunk
// in the slice is listed once, with its marks.
TEST(RegistryTest, CutsCarryAFoldSliceSweptRoundEveryTable) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("a", {3 * kChunkEntries})).ok());
  ASSERT_TRUE(r.CreateTable(Config("b", {10})).ok());
  ASSERT_TRUE(r.CreateTable(Config("c", {4 * kChunkEntries + 1})).ok());
  const uint64_t a = r.GetTable("a")->id, b = r.GetTable("b")->id, c = r.GetTable("c")->id;
  ASSERT_TRUE(a < b && b < c);
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut);  // the creates
  ASSERT_TRUE(r.ApplyBatch("p", 1, "a", std::vector<uint64_t>{kChunkEntries + 2},
                           std::vector<double>{2.0}, {})
                  .ok());
  EstimatorRegistry::FoldCursor fold;
  // (table, chunk, changed, fold) of a cut, in its order.
  auto take = [&] {
    r.TakeCut(cut, absl::Now(), &fold, 2);
    std::vector<std::tuple<uint64_t, uint32_t, uint64_t, bool>> got;
    for (const auto& ch : cut.chunks) got.emplace_back(ch.table_id, ch.chunk, ch.changed, ch.fold);
    return got;
  };
  using Got = std::vector<std::tuple<uint64_t, uint32_t, uint64_t, bool>>;
  EXPECT_EQ(take(), (Got{{a, 1, uint64_t{1} << 2, true}, {a, 0, 0, true}}));
  EXPECT_TRUE(cut.chunks[0].whole);
  EXPECT_EQ(cut.chunks[0].Find(2)->estimate, 2.0);  // whole, as of the cut
  EXPECT_FALSE(cut.fold_wrapped);
  EXPECT_EQ(take(), (Got{{a, 2, 0, true}}));
  EXPECT_EQ(take(), (Got{{b, 0, 0, true}}));
  EXPECT_EQ(cut.chunks[0].count, 10u);
  EXPECT_EQ(take(), (Got{{c, 0, 0, true}, {c, 1, 0, true}}));
  ASSERT_TRUE(r.ApplyBatch("p", 2, "a", std::vector<uint64_t>{0}, std::vector<double>{1.0}, {})
                  .ok());
  EXPECT_EQ(take(), (Got{{a, 0, 1, false}, {c, 2, 0, true}, {c, 3, 0, true}}));
  EXPECT_EQ(take(), (Got{{c, 4, 0, true}}));
  EXPECT_EQ(cut.chunks[0].count, 1u);
  EXPECT_FALSE(cut.fold_wrapped);
  // Past the last table: the sweep is done, and the next begins.
  EXPECT_EQ(take(), (Got{{a, 0, 0, true}, {a, 1, 0, true}}));
  EXPECT_TRUE(cut.fold_wrapped);
  // A failed cut's fold-only chunks are not marked changed again.
  r.Uncut(cut);
  r.TakeCut(cut);
  EXPECT_TRUE(cut.chunks.empty());
  // A table deleted under the cursor: the sweep goes on with the next one.
  fold = {b, 0};
  ASSERT_TRUE(r.DeleteTable("b").ok());
  EXPECT_EQ(take(), (Got{{c, 0, 0, true}, {c, 1, 0, true}}));
}

TEST(RegistryTest, CutsAreConsistentUnderConcurrentAppliers) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("a", {128})).ok());
  ASSERT_TRUE(r.CreateTable(Config("b", {128})).ok());
  const uint64_t id_a = r.GetTable("a")->id;
  constexpr int kBatches = 3000;
  // Producer i writes batch s to table (s odd ? a : b), key (s * 7 + i) % 128.
  auto batch_table = [](uint64_t s) { return s % 2 ? "a" : "b"; };
  auto batch_key = [](int producer, uint64_t s) { return (s * 7 + producer) % 128; };
  std::vector<std::thread> writers;
  for (int i = 0; i < 2; ++i) {
    writers.emplace_back([&, i] {
      const std::string id = "p" + std::to_string(i);
      for (uint64_t s = 1; s <= kBatches; ++s) {
        const std::vector<uint64_t> keys = {batch_key(i, s)};
        const std::vector<double> values = {static_cast<double>(s % 13)};
        ASSERT_TRUE(r.ApplyBatch(id, s, batch_table(s), keys, values, {}).ok());
        // Pauses, so that cuts land while both writers are mid-stream.
        if (s % 250 == 0) std::this_thread::sleep_for(std::chrono::milliseconds(1));
      }
    });
  }
  std::map<std::pair<uint64_t, uint64_t>, EntryState> disk;  // (table id, key)
  std::map<std::string, uint64_t> disk_seq;
  int checked = 0;
  auto check = [&] {
    // Replay producers' batches up to their cut seq into a fresh registry.
    EstimatorRegistry replay({});
    ASSERT_TRUE(replay.CreateTable(Config("a", {128})).ok());
    ASSERT_TRUE(replay.CreateTable(Config("b", {128})).ok());
    for (int i = 0; i < 2; ++i) {
      const std::string id = "p" + std::to_string(i);
      for (uint64_t s = 1; s <= disk_seq[id]; ++s) {
        ASSERT_TRUE(replay
                        .ApplyBatch(id, s, batch_table(s), std::vector<uint64_t>{batch_key(i, s)},
                                    std::vector<double>{static_cast<double>(s % 13)}, {})
                        .ok());
      }
    }
    // Producers touch disjoint keys, so the interleaving does not matter.
    for (const auto& [where, state] : disk) {
      const EntryState expected =
          replay.Lookup(where.first == id_a ? "a" : "b", std::vector<uint64_t>{where.second})
              ->at(0);
      ASSERT_TRUE(SameBytes(state, expected)) << "table " << where.first << " key " << where.second;
    }
    ++checked;
  };
  EstimatorRegistry::Cut cut;
  bool done = false;
  int mid_stream_cuts = 0;
  while (!done) {
    done = r.LastApplied("p0") == kBatches && r.LastApplied("p1") == kBatches;
    r.TakeCut(cut);
    for (const auto& c : cut.chunks) {
      c.ForEachCopied([&](uint32_t j, const EntryState& state) {
        disk[{c.table_id, uint64_t{c.chunk} * kChunkEntries + j}] = state;
      });
    }
    for (const auto& [id, seq] : cut.producers) disk_seq[id] = seq;
    const bool mid_stream = !done && !cut.producers.empty();
    if ((mid_stream && checked < 25) || done) check();
    if (mid_stream) ++mid_stream_cuts;
  }
  for (std::thread& t : writers) t.join();
  EXPECT_EQ(disk_seq["p0"], static_cast<uint64_t>(kBatches));
  EXPECT_GE(mid_stream_cuts, 2) << "the writers finished before the cuts could race them";
  EXPECT_GE(checked, 2);
}

TEST(RegistryTest, ChangedSinceReportsChunksChangedAfterAVersion) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("q", {256})).ok());
  absl::StatusOr<EstimatorRegistry::Changes> all = r.ChangedSince("q", 0, {});
  ASSERT_TRUE(all.ok());
  EXPECT_EQ(all->entries.size(), 256u);
  ASSERT_TRUE(
      r.ApplyBatch("p", 1, "q", std::vector<uint64_t>{130}, std::vector<double>{1}, {}).ok());
  absl::StatusOr<EstimatorRegistry::Changes> changed = r.ChangedSince("q", all->version, {});
  ASSERT_EQ(changed->entries.size(), 64u);  // chunk 2
  EXPECT_EQ(changed->entries.front().first, 128u);
  EXPECT_EQ(changed->entries[2].second.count, 1u);
  const std::vector<uint64_t> watched = {5, 130, 130};
  absl::StatusOr<EstimatorRegistry::Changes> filtered = r.ChangedSince("q", all->version, watched);
  ASSERT_EQ(filtered->entries.size(), 1u);
  EXPECT_EQ(filtered->entries[0].first, 130u);
  EXPECT_TRUE(r.ChangedSince("q", changed->version, {})->entries.empty());
  EXPECT_EQ(r.ChangedSince("q", 0, std::vector<uint64_t>{256}).status().code(),
            absl::StatusCode::kOutOfRange);
}

TEST(RegistryTest, LoadRestoresTablesChunksAndProducers) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.LoadTable(7, Config("q", {100}), 42).ok());
  std::vector<EntryState> chunk(36);
  chunk[3].estimate = 2.5;
  chunk[3].count = 9;
  r.LoadChunk(7, 1, chunk);
  r.LoadChunk(8, 1, chunk);  // no such table: skipped
  EXPECT_EQ(r.GetTable("q")->damage, "");
  r.LoadProducer("p", 11, absl::InfinitePast());
  EXPECT_EQ(r.LastApplied("p"), 11u);
  EXPECT_EQ(r.DurableSeq("p"), 11u);
  EXPECT_EQ(r.Lookup("q", std::vector<uint64_t>{67})->at(0).estimate, 2.5);
  EXPECT_EQ(r.GetTable("q")->total_updates, 42u);
  ASSERT_TRUE(r.CreateTable(Config("z")).ok());
  EXPECT_EQ(r.GetTable("z")->id, 8u);  // ids continue after the loaded ones
  EXPECT_EQ(*r.ApplyBatch("p", 11, "q", std::vector<uint64_t>{0}, std::vector<double>{1}, {}),
            EstimatorRegistry::Disposition::kDuplicate);
}

// Issue 17: one bad table in a file made ccbetad exit 2, every other table
// with it. Now what does not fit damages its own table only.
TEST(RegistryTest, WhatDoesNotLoadDamagesItsOwnTableOnly) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.LoadTable(1, Config("short", {100}), 0).ok());
  ASSERT_TRUE(r.LoadTable(2, Config("nan", {100}), 9).ok());
  ASSERT_TRUE(r.LoadTable(3, Config("whole", {100}), 0).ok());
  ASSERT_TRUE(r.LoadUnreadableTable(4, "garbled", "its rule is \"nonsense\"").ok());
  r.LoadChunk(1, 0, std::vector<EntryState>(36));  // 36 entries where 64 belong
  std::vector<EntryState> chunk(36);
  chunk[5].estimate = std::numeric_limits<double>::quiet_NaN();
  chunk[5].count = 9;
  chunk[6].estimate = 1.5;
  r.LoadChunk(2, 1, chunk);
  r.LoadChunk(3, 1, std::vector<EntryState>(36));
  EXPECT_EQ(r.GetTable("short")->damage, "stored chunk 0 does not fit the table");
  EXPECT_NE(r.GetTable("nan")->damage.find("not finite"), std::string::npos)
      << r.GetTable("nan")->damage;
  EXPECT_EQ(r.GetTable("whole")->damage, "");
  EXPECT_TRUE(r.GetTable("garbled")->unreadable);
  // Updates and restores of a damaged table are refused; its entries read
  // as stored; the others serve as before.
  const std::vector<uint64_t> key = {0};
  const std::vector<double> one = {1.0};
  EXPECT_EQ(r.ApplyBatch("p", 1, "nan", key, one, {}).status().code(),
            absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(r.LastApplied("p"), 0u);  // the seq unused
  EXPECT_EQ(r.RestoreEntries("nan", {}).code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(std::isnan(r.Lookup("nan", std::vector<uint64_t>{69})->at(0).estimate));
  EXPECT_EQ(r.Lookup("nan", std::vector<uint64_t>{70})->at(0).estimate, 1.5);
  EXPECT_EQ(r.Lookup("garbled", key).status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(r.ApplyBatch("p", 1, "whole", key, one, {}).ok());
  // A reset repairs; an unreadable table can only be deleted.
  ASSERT_TRUE(r.ResetTable("nan").ok());
  EXPECT_EQ(r.GetTable("nan")->damage, "");
  EXPECT_TRUE(r.ApplyBatch("p", 2, "nan", key, one, {}).ok());
  EXPECT_EQ(r.ResetTable("garbled").status().code(), absl::StatusCode::kFailedPrecondition);
  EXPECT_TRUE(r.DeleteTable("garbled").ok());
  // What no single table can be blamed for is still DataLoss.
  EXPECT_EQ(r.LoadTable(3, Config("again", {4}), 0).code(), absl::StatusCode::kDataLoss);
}

// Issue 17, finding 8: tables could be created until the machine ran out
// of memory, and shapes of millions of dimensions made ListTables too big.
// Issue 17, finding 8: changes since 0 of a large table copied every entry
// per request, even when the answer would only say "too many".
TEST(RegistryTest, ChangedSinceBeyondItsCapCopiesNothing) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("q", {1000})).ok());
  absl::StatusOr<EstimatorRegistry::Changes> capped = r.ChangedSince("q", 0, {}, 999);
  ASSERT_TRUE(capped.ok());
  EXPECT_TRUE(capped->too_many);
  EXPECT_TRUE(capped->entries.empty());
  absl::StatusOr<EstimatorRegistry::Changes> exact = r.ChangedSince("q", 0, {}, 1000);
  EXPECT_FALSE(exact->too_many);
  EXPECT_EQ(exact->entries.size(), 1000u);  // the last chunk is partial: counted exactly
}

TEST(RegistryTest, AllTablesTogetherStayWithinTheBudget) {
  EstimatorRegistry::Limits limits;
  limits.max_total_entries = 100;
  EstimatorRegistry r(limits);
  ASSERT_TRUE(r.CreateTable(Config("a", {64})).ok());
  EXPECT_EQ(r.CreateTable(Config("b", {64})).status().code(),
            absl::StatusCode::kResourceExhausted);
  EXPECT_TRUE(r.CreateTable(Config("c", {36})).ok());  // exactly to the budget
  EXPECT_TRUE(r.CreateTable(Config("a", {64})).ok());  // the same table again takes nothing
  ASSERT_TRUE(r.DeleteTable("a").ok());
  EXPECT_TRUE(r.CreateTable(Config("b", {64})).ok());  // what a delete frees is free
  // Tables loaded from a file are never refused by it.
  ASSERT_TRUE(r.LoadTable(99, Config("big", {1000}), 0).ok());
  EXPECT_EQ(r.CreateTable(Config("d", {1})).status().code(),
            absl::StatusCode::kResourceExhausted);
  std::vector<uint32_t> wide(17, 1);
  EXPECT_EQ(EstimatorRegistry({}).CreateTable(Config("w", wide)).status().code(),
            absl::StatusCode::kInvalidArgument);
  wide.pop_back();
  EXPECT_TRUE(EstimatorRegistry({}).CreateTable(Config("w", wide)).ok());
}

TEST(RegistryTest, ACutLargerThanOneBlockCopiesEveryChunkAndTrimsToWhatItUsed) {
  EstimatorRegistry r({});
  TableConfig config = Config("big");
  config.shape = {1000 * kChunkEntries + 3};  // 1,001 chunks: more than one 2 MiB block
  ASSERT_TRUE(r.CreateTable(config).ok());
  std::vector<uint64_t> keys;
  // Half of each chunk's entries: copied whole.
  for (uint64_t k = 0; k < config.shape[0]; k += 2) keys.push_back(k);  // the last one too
  const std::vector<double> values(keys.size(), 2.0);
  ASSERT_TRUE(r.ApplyBatch("p", 1, "big", keys, values, {}).ok());
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut);
  ASSERT_EQ(cut.chunks.size(), 1001u);
  for (const EstimatorRegistry::Cut::Chunk& c : cut.chunks) {
    const uint64_t first = uint64_t{c.chunk} * kChunkEntries;
    ASSERT_EQ(c.count, c.chunk == 1000 ? 3u : kChunkEntries);
    uint32_t copied = 0;
    c.ForEachCopied([&](uint32_t j, const EntryState& state) {
      const uint64_t key = first + j;
      const bool updated = key % 2 == 0 || key == config.shape[0] - 1;
      EXPECT_EQ(state.count, updated ? 1u : 0u) << key;
      EXPECT_EQ(state.estimate, updated ? 2.0 : 0.0) << key;
      ++copied;
    });
    EXPECT_TRUE(c.whole);
    EXPECT_EQ(copied, c.count) << c.chunk;
  }
  const size_t used = cut.capacity();
  EXPECT_GE(used, 1001u * kChunkEntries);
  cut.Trim(0);
  EXPECT_EQ(cut.capacity(), used);  // in use: kept
  cut.Clear();
  cut.Trim(0);
  EXPECT_EQ(cut.capacity(), 0u);  // no longer needed: freed
}

// Copy-on-write cuts: a producer rewrites every entry of a 600-chunk table
// with each batch while cuts are taken (their copying runs alongside the
// updates, 256 chunks at a time). Every cut must hold the table exactly as
// it was at its cut point: every entry's count equal to the producer's seq
// in that cut. (The producer runs batches back to back; before cuts passed
// a gate, it kept the cut from the exclusive lock for seconds.)
TEST(RegistryTest, CutsAreConsistentWhileUpdatesRunDuringTheirCopy) {
  EstimatorRegistry r({});
  TableConfig config = Config("cow");
  config.shape = {600 * kChunkEntries};
  ASSERT_TRUE(r.CreateTable(config).ok());
  std::vector<uint64_t> keys(config.shape[0]);
  for (uint64_t k = 0; k < keys.size(); ++k) keys[k] = k;
  const std::vector<double> values(keys.size(), 1.0);
  std::atomic<bool> stop{false};
  std::thread producer([&] {
    for (uint64_t seq = 1; !stop.load() && seq < 100000; ++seq) {
      ASSERT_TRUE(r.ApplyBatch("p", seq, "cow", keys, values, {}).ok());
    }
  });
  EstimatorRegistry::Cut cut;
  int checked = 0;
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (checked < 20 && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));  // as the committer waits
    r.TakeCut(cut);
    if (cut.producers.empty()) continue;
    const uint64_t seq = cut.producers[0].second;
    ASSERT_EQ(cut.chunks.size(), 600u);
    for (const EstimatorRegistry::Cut::Chunk& c : cut.chunks) {
      c.ForEachCopied([&](uint32_t, const EntryState& e) { EXPECT_EQ(e.count, seq) << c.chunk; });
    }
    ++checked;
  }
  stop = true;
  producer.join();
  EXPECT_GE(checked, 20);
}

// The fold slice is copy-on-write too. The producer updates the first half
// of a 3,000-chunk table with odd seqs and the second half with even ones, so
// a cut often finds one half unchanged (its chunks only in the fold slice,
// which is the whole table) and the next batch rewrites that half while the
// cut copies. Every chunk must still be as of the cut point: an entry of the
// first half counted (seq + 1) / 2 times, of the second seq / 2.
TEST(RegistryTest, AFoldSliceIsAsOfTheCutPointWhileUpdatesRunDuringItsCopy) {
  // Large enough that the slices an update copies first (256 chunks) do
  // not cover the half it is about to change.
  constexpr uint32_t kChunks = 3000;
  EstimatorRegistry r({});
  TableConfig config = Config("fold");
  config.shape = {kChunks * kChunkEntries};
  ASSERT_TRUE(r.CreateTable(config).ok());
  const uint64_t half = kChunks / 2 * kChunkEntries;
  std::vector<uint64_t> first(half), second(half);
  for (uint64_t k = 0; k < half; ++k) {
    first[k] = k;
    second[k] = half + k;
  }
  const std::vector<double> values(half, 1.0);
  std::atomic<bool> stop{false};
  std::thread producer([&] {
    for (uint64_t seq = 1; !stop.load() && seq < 100000; ++seq) {
      ASSERT_TRUE(r.ApplyBatch("p", seq, "fold", seq % 2 ? first : second, values, {}).ok());
    }
  });
  EstimatorRegistry::Cut cut;
  EstimatorRegistry::FoldCursor fold;
  int checked = 0;
  uint32_t unchanged = 0;
  uint64_t seq = 0;  // the producer's seq at the cut point
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while ((checked < 20 || unchanged < kChunks / 2) && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
    r.TakeCut(cut, absl::Now(), &fold, kChunks);
    if (!cut.producers.empty()) seq = cut.producers[0].second;
    ASSERT_EQ(cut.chunks.size(), kChunks);
    for (const EstimatorRegistry::Cut::Chunk& c : cut.chunks) {
      ASSERT_TRUE(c.fold);
      unchanged += c.changed == 0 ? 1 : 0;
      const uint64_t want = c.chunk < kChunks / 2 ? (seq + 1) / 2 : seq / 2;
      ASSERT_TRUE(c.whole);
      c.ForEachCopied([&](uint32_t, const EntryState& e) { EXPECT_EQ(e.count, want) << c.chunk; });
    }
    ++checked;
  }
  stop = true;
  producer.join();
  EXPECT_GE(checked, 20);
  EXPECT_GE(unchanged, kChunks / 2);  // at least one cut folded a half it had not seen change
}

// A sparse change copies only the entries that changed, copy-on-write as
// well. Batch b updates entry b % 8 of every chunk of a 3,000-chunk table,
// so a cut holds up to 8 of a chunk's 64 entries (copied alone), while the
// next batches change them and their neighbours during the copy. Every
// copied entry must be as of the cut point: entry j counted once for each
// b <= seq with b % 8 == j; the others not copied at all.
TEST(RegistryTest, ASparseCutCopiesOnlyWhatChangedAsOfTheCutPoint) {
  constexpr uint32_t kChunks = 3000;
  EstimatorRegistry r({});
  TableConfig config = Config("sparse");
  config.shape = {kChunks * kChunkEntries};
  ASSERT_TRUE(r.CreateTable(config).ok());
  std::atomic<bool> stop{false};
  std::thread producer([&] {
    std::vector<uint64_t> keys(kChunks);
    const std::vector<double> values(kChunks, 1.0);
    for (uint64_t seq = 1; !stop.load() && seq < 1000000; ++seq) {
      for (uint32_t c = 0; c < kChunks; ++c) keys[c] = uint64_t{c} * kChunkEntries + seq % 8;
      ASSERT_TRUE(r.ApplyBatch("p", seq, "sparse", keys, values, {}).ok());
    }
  });
  auto want = [](uint64_t seq, uint32_t j) -> uint64_t {
    if (j >= 8) return 0;
    return j == 0 ? seq / 8 : (seq >= j ? (seq - j) / 8 + 1 : 0);
  };
  EstimatorRegistry::Cut cut;
  int checked = 0, compact = 0;
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(30);
  while (checked < 20 && std::chrono::steady_clock::now() < give_up) {
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
    r.TakeCut(cut);
    if (cut.producers.empty()) continue;
    const uint64_t seq = cut.producers[0].second;
    for (const EstimatorRegistry::Cut::Chunk& c : cut.chunks) {
      ASSERT_FALSE(c.whole) << c.chunk;
      ASSERT_NE(c.changed, 0u);
      ASSERT_EQ(c.changed & ~uint64_t{0xff}, 0u);
      ++compact;
      c.ForEachCopied([&](uint32_t j, const EntryState& e) {
        EXPECT_EQ(e.count, want(seq, j)) << "chunk " << c.chunk << " entry " << j;
      });
    }
    ++checked;
  }
  stop = true;
  producer.join();
  EXPECT_GE(checked, 20);
  EXPECT_GE(compact, 20 * 1000);
  EXPECT_LE(cut.used(), size_t{2} * kChunks * 8);  // 8 entries a chunk at most, not 64
}

// A key restored twice counts once in the table's total (the last state
// wins); the first version subtracted its old count twice, and refused a
// valid restore as wrapping past 2^63.
TEST(RegistryTest, AKeyRestoredTwiceCountsOnceInTheTotal) {
  EstimatorRegistry r({});
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  for (uint64_t seq = 1; seq <= 3; ++seq) {
    ASSERT_TRUE(
        r.ApplyBatch("p", seq, "q", std::vector<uint64_t>{1}, std::vector<double>{1.0}, {}).ok());
  }
  const EntryState fresh = r.Lookup("q", std::vector<uint64_t>{2})->at(0);  // count 0
  const EntryState three = r.Lookup("q", std::vector<uint64_t>{1})->at(0);  // count 3
  ASSERT_EQ(three.count, 3u);
  ASSERT_TRUE(r.RestoreEntries("q", {{1, fresh}, {1, fresh}}).ok());
  EXPECT_EQ(r.GetTable("q")->total_updates, 0u);
  ASSERT_TRUE(r.RestoreEntries("q", {{5, three}, {5, three}, {6, three}}).ok());
  EXPECT_EQ(r.GetTable("q")->total_updates, 6u);
}

// A replica's copy (cluster replication): the primary's states, total and
// producers' seqs, in one step; what it refuses changes nothing.
TEST(RegistryTest, ApplyCopySetsEntriesTotalAndTheTablesProducersInOneCut) {
  EstimatorRegistry primary({}), replica({});
  ASSERT_TRUE(primary.CreateTable(Config("q")).ok());
  ASSERT_TRUE(replica.CreateTable(Config("q")).ok());
  const std::string key = TableProducerKey("q", "robot");
  for (uint64_t seq = 1; seq <= 4; ++seq) {
    ASSERT_TRUE(primary
                    .ApplyBatch(key, seq, "q", std::vector<uint64_t>{seq % 2, 9},
                                std::vector<double>{0.5 * seq, 2.0}, {})
                    .ok());
  }
  EstimatorRegistry::Cut taken, copied;
  replica.TakeCut(copied);  // the create
  primary.TakeCut(taken);
  std::vector<std::pair<uint64_t, EntryState>> entries;
  for (const EstimatorRegistry::Cut::Chunk& c : taken.chunks) {
    c.ForEachCopied([&](uint32_t i, const EntryState& state) {
      entries.emplace_back((uint64_t{c.chunk} << kChunkShift) + i, state);
    });
  }
  ASSERT_TRUE(replica.ApplyCopy("q", entries, 8, taken.producers).ok());
  EXPECT_EQ(replica.LastApplied(key), 4u);
  EXPECT_EQ(replica.GetTable("q")->total_updates, 8u);
  for (uint64_t k : {0, 1, 9}) {
    const EntryState a = primary.Lookup("q", std::vector<uint64_t>{k})->at(0);
    const EntryState b = replica.Lookup("q", std::vector<uint64_t>{k})->at(0);
    EXPECT_EQ(std::memcmp(&a, &b, sizeof a), 0) << k;
  }
  // The copy's own cut holds the entries and the producer together.
  replica.TakeCut(copied);
  EXPECT_FALSE(copied.chunks.empty());
  ASSERT_EQ(copied.producers.size(), 1u);
  EXPECT_EQ(copied.producers[0], std::make_pair(key, uint64_t{4}));
  EXPECT_EQ(replica.ProducersOf("q"), copied.producers);

  // Refused, changing nothing: another table's producer, a bad state, a
  // key past the end, a total past 2^63, an unknown table.
  EntryState nan = entries[0].second;
  nan.estimate = std::nan("");
  const std::vector<std::pair<std::string, uint64_t>> other = {{"p/robot", 9}};
  EXPECT_TRUE(absl::IsInvalidArgument(replica.ApplyCopy("q", {}, std::nullopt, other)));
  EXPECT_TRUE(absl::IsInvalidArgument(replica.ApplyCopy("q", {{0, nan}}, std::nullopt, {})));
  EXPECT_TRUE(absl::IsOutOfRange(replica.ApplyCopy("q", {{64, nan}}, std::nullopt, {})));
  EXPECT_TRUE(absl::IsInvalidArgument(replica.ApplyCopy("q", {}, (uint64_t{1} << 63) + 1, {})));
  EXPECT_TRUE(absl::IsNotFound(replica.ApplyCopy("z", {}, std::nullopt, {})));
  EXPECT_EQ(replica.LastApplied("p/robot"), 0u);
  EXPECT_EQ(replica.GetTable("q")->total_updates, 8u);
  replica.TakeCut(copied);
  EXPECT_TRUE(copied.chunks.empty());
  EXPECT_TRUE(copied.producers.empty());
}

// --- producers' expiry (issue 17: every producer id was kept for ever) ---

absl::Status Apply(EstimatorRegistry& r, const std::string& producer, uint64_t seq) {
  absl::StatusOr<EstimatorRegistry::Disposition> d =
      r.ApplyBatch(producer, seq, "q", std::vector<uint64_t>{1}, std::vector<double>{1.0}, {});
  if (!d.ok()) return d.status();
  return *d == EstimatorRegistry::Disposition::kApplied ? absl::OkStatus()
                                                        : absl::AlreadyExistsError("duplicate");
}

EstimatorRegistry::Limits WithTtl(absl::Duration ttl, size_t max_producers = 1000) {
  EstimatorRegistry::Limits limits;
  limits.producer_ttl = ttl;
  limits.max_producers = max_producers;
  return limits;
}

TEST(RegistryTest, AProducerIdlePastItsTtlIsForgottenOnceItsDeleteIsDurable) {
  EstimatorRegistry r(WithTtl(absl::Hours(1)));
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  const absl::Time t0 = absl::Now();
  ASSERT_TRUE(Apply(r, "p", 1).ok());
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut, t0);
  ASSERT_EQ(cut.producers.size(), 1u);
  r.MarkDurable(cut);
  r.TakeCut(cut, t0 + absl::Minutes(30));  // idle, but within the TTL
  EXPECT_TRUE(cut.expired_producers.empty());
  r.TakeCut(cut, t0 + absl::Hours(2));
  ASSERT_EQ(cut.expired_producers, std::vector<std::string>{"p"});
  EXPECT_FALSE(cut.empty()) << "a cut with only a delete is still written";
  // Until its delete is durable it is remembered: a failed commit keeps it.
  EXPECT_EQ(r.LastApplied("p"), 1u);
  r.Uncut(cut);
  EXPECT_EQ(r.producers(), 1u);
  r.TakeCut(cut, t0 + absl::Hours(3));
  ASSERT_EQ(cut.expired_producers, std::vector<std::string>{"p"});
  r.MarkDurable(cut);
  EXPECT_EQ(r.producers(), 0u);
  EXPECT_EQ(r.producers_expired(), 1u);
  EXPECT_EQ(r.LastApplied("p"), 0u);
  EXPECT_EQ(r.DurableSeq("p"), 0u);
  // The same id starts again from seq 1.
  EXPECT_TRUE(Apply(r, "p", 1).ok());
}

TEST(RegistryTest, OpenSessionsAndBatchesNotYetDurableKeepAProducer) {
  EstimatorRegistry r(WithTtl(absl::Hours(1)));
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  const absl::Time t0 = absl::Now();
  absl::StatusOr<EstimatorRegistry::Session> session = r.OpenSession("pinned", /*add=*/true);
  ASSERT_TRUE(session.ok());
  EXPECT_EQ(session->last_applied, 0u);
  ASSERT_TRUE(Apply(r, "pinned", 1).ok());
  ASSERT_TRUE(Apply(r, "unsaved", 1).ok());
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut, t0);
  // Only "pinned"'s cut is durable; "unsaved"'s commit failed and, not
  // being retried here, leaves its batch not durable.
  EstimatorRegistry::Cut pinned_only;
  pinned_only.producers = {{"pinned", 1}};
  r.MarkDurable(pinned_only);
  EXPECT_EQ(r.DurableSeq("unsaved"), 0u);
  r.TakeCut(cut, t0 + absl::Hours(2));
  EXPECT_TRUE(cut.expired_producers.empty()) << cut.expired_producers[0];
  r.CloseSession("pinned");
  r.TakeCut(cut, t0 + absl::Hours(3));
  EXPECT_EQ(cut.expired_producers, std::vector<std::string>{"pinned"});
  r.MarkDurable(cut);
  EXPECT_EQ(r.LastApplied("pinned"), 0u);
  EXPECT_EQ(r.LastApplied("unsaved"), 1u);
}

TEST(RegistryTest, AProducerBackBeforeItsDeleteIsDurableIsKeptAndWrittenAgain) {
  EstimatorRegistry r(WithTtl(absl::Hours(1)));
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  const absl::Time t0 = absl::Now();
  ASSERT_TRUE(Apply(r, "a", 1).ok());
  ASSERT_TRUE(Apply(r, "b", 1).ok());
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut, t0);
  r.MarkDurable(cut);
  r.TakeCut(cut, t0 + absl::Hours(2));
  ASSERT_EQ(cut.expired_producers.size(), 2u);
  // Between the cut and its commit: "a" opens a session, "b" sends a batch.
  absl::StatusOr<EstimatorRegistry::Session> a = r.OpenSession("a", /*add=*/false);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->last_applied, 1u);
  EXPECT_EQ(a->durable, 1u);
  ASSERT_TRUE(Apply(r, "b", 2).ok());
  r.MarkDurable(cut);
  EXPECT_EQ(r.producers_expired(), 0u);
  EXPECT_EQ(r.LastApplied("a"), 1u);
  EXPECT_EQ(r.LastApplied("b"), 2u);
  // Their rows were deleted with that cut: the next one writes both again.
  r.TakeCut(cut, t0 + absl::Hours(2) + absl::Seconds(1));
  std::map<std::string, uint64_t> written(cut.producers.begin(), cut.producers.end());
  EXPECT_EQ(written, (std::map<std::string, uint64_t>{{"a", 1}, {"b", 2}}));
  EXPECT_TRUE(cut.expired_producers.empty());
}

TEST(RegistryTest, NewProducersPastTheCapAreRefusedUntilOthersExpire) {
  EstimatorRegistry r(WithTtl(absl::Hours(1), /*max_producers=*/2));
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  const absl::Time t0 = absl::Now();
  ASSERT_TRUE(Apply(r, "one", 1).ok());
  ASSERT_TRUE(r.OpenSession("two", /*add=*/true).ok());
  EXPECT_EQ(Apply(r, "three", 1).code(), absl::StatusCode::kResourceExhausted);
  absl::StatusOr<EstimatorRegistry::Session> refused = r.OpenSession("three", /*add=*/true);
  ASSERT_EQ(refused.status().code(), absl::StatusCode::kResourceExhausted);
  EXPECT_NE(refused.status().message().find("--max_producers"), absl::string_view::npos);
  // A session that only opens adds nothing (found by the outsider review:
  // open-only sessions filled the cap for the whole TTL).
  absl::StatusOr<EstimatorRegistry::Session> looking = r.OpenSession("four", /*add=*/false);
  ASSERT_TRUE(looking.ok());
  EXPECT_FALSE(looking->pinned);
  EXPECT_EQ(r.producers(), 2u);
  EXPECT_TRUE(Apply(r, "one", 2).ok()) << "known producers go on";
  // Loading ignores the cap: every stored producer comes back.
  r.LoadProducer("stored", 5, absl::InfinitePast());
  EXPECT_EQ(r.producers(), 3u);
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut, t0);
  r.MarkDurable(cut);
  r.TakeCut(cut, t0 + absl::Hours(2));
  r.MarkDurable(cut);
  EXPECT_EQ(r.producers(), 1u);  // "two" has its session
  EXPECT_TRUE(Apply(r, "three", 1).ok());
}

// The outsider review: producers whose first batch was refused (an unknown
// table, a bad key) held places of --max_producers for the whole TTL. With
// nothing applied there is nothing to remember: they go at the first scan
// after their session closes.
TEST(RegistryTest, AProducerThatNeverAppliedABatchGoesAtTheNextScan) {
  EstimatorRegistry r(WithTtl(absl::Hours(1), /*max_producers=*/2));
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  const absl::Time t0 = absl::Now();
  ASSERT_TRUE(Apply(r, "good", 1).ok());
  ASSERT_TRUE(r.OpenSession("refused", /*add=*/true).ok());
  absl::StatusOr<EstimatorRegistry::Disposition> d = r.ApplyBatch(
      "refused", 1, "nope", std::vector<uint64_t>{1}, std::vector<double>{1.0}, {});
  ASSERT_EQ(d.status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(Apply(r, "third", 1).code(), absl::StatusCode::kResourceExhausted);
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut, t0 + absl::Minutes(2));
  EXPECT_TRUE(cut.expired_producers.empty()) << "its session is open";
  r.MarkDurable(cut);
  r.CloseSession("refused");
  r.TakeCut(cut, t0 + absl::Minutes(4));  // well within the TTL
  EXPECT_EQ(cut.expired_producers, std::vector<std::string>{"refused"});
  r.MarkDurable(cut);
  EXPECT_EQ(r.producers(), 1u);
  EXPECT_EQ(r.LastApplied("good"), 1u);
  EXPECT_TRUE(Apply(r, "third", 1).ok());
}

TEST(RegistryTest, WithoutATtlProducersAreKeptForEver) {
  EstimatorRegistry r(WithTtl(absl::InfiniteDuration()));
  ASSERT_TRUE(r.CreateTable(Config("q")).ok());
  ASSERT_TRUE(Apply(r, "p", 1).ok());
  EstimatorRegistry::Cut cut;
  r.TakeCut(cut, absl::Now());
  r.MarkDurable(cut);
  r.TakeCut(cut, absl::Now() + absl::Hours(24 * 365 * 100));
  EXPECT_TRUE(cut.expired_producers.empty());
  EXPECT_FALSE(r.HasChanges());
}

}  // namespace
}  // namespace ccbeta
