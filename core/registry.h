// `EstimatorRegistry` is the service's whole in-memory state: named
// `EstimatorTable`s with their configurations, the producers' last applied
// sequence numbers, and what has changed since the last commit. It knows
// nothing of gRPC or SQLite; the service adapts it to the wire and the group
// committer persists the cuts it hands out.
//
// Exactly once: a batch from producer P with sequence number s is applied
// only if s == P.last_applied + 1, and P.last_applied becomes s in the same
// critical section that applies it. s <= last_applied is a duplicate (not
// applied); s > last_applied + 1 is a gap (OutOfRange). A batch that fails
// validation changes nothing, its seq included.
//
// Consistent cut: `TakeCut` copies every entry changed since the previous
// cut, every producer's last_applied and the table operations (create,
// delete, reset) in one exclusive critical section, while no batch is half
// applied. A cut therefore holds exactly the effects of the batches at or
// below each producer's last_applied, across all tables at once.
//
// Thread-safe. Locks, in acquisition order: `cut_gate_`, `cut_mu_` (shared by
// appliers and readers, exclusive for cuts, table operations and forgetting
// producers), `producers_mu_`, a producer's `mu`, a table's `mu`,
// `dirty_producers_mu_`. Appliers of different tables run in
// parallel; appliers of one table serialise on its `mu`.
//
// Example:
//
//   EstimatorRegistry registry({});
//   TableConfig config;
//   config.name = "q";
//   config.shape = {1024, 4};
//   registry.CreateTable(config);
//   registry.ApplyBatch("robot-1/q", 1, "q", keys, values, outputs);
//   EstimatorRegistry::Cut cut;
//   registry.TakeCut(cut);  // hand to the store, then MarkDurable(cut)

#ifndef CCBETA_CORE_REGISTRY_H_
#define CCBETA_CORE_REGISTRY_H_

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/container/flat_hash_map.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/synchronization/mutex.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "absl/types/span.h"
#include "core/estimator_table.h"
#include "core/table_config.h"

namespace ccbeta {

// Entries are persisted and tracked for changes in chunks of 64 (4 KiB).
inline constexpr uint32_t kChunkShift = 6;
// Table ids are below this: a store keys a table's chunks by (id << 32 |
// chunk). Ids are never reused, so a server that made 4 billion tables in
// its life makes no more.
inline constexpr uint64_t kTableIdLimit = uint64_t{1} << 32;
inline constexpr uint32_t kChunkEntries = 1u << kChunkShift;

struct TableInfo {
  TableConfig config;
  uint64_t id = 0;  // unique for the life of the database, never reused
  uint64_t entries = 0;
  uint64_t total_updates = 0;
  // Empty for a whole table. Otherwise why its stored state could not be
  // loaded as it is (a table loaded damaged, the others unharmed): updates
  // and restores are FailedPrecondition until it is reset (which repairs
  // it) or deleted; its entries stay readable as stored, unless `unreadable`
  // (its configuration itself could not be read: delete it).
  std::string damage;
  bool unreadable = false;
};

class EstimatorRegistry {
 public:
  struct Limits {
    // 64M entries is 4 GiB of memory.
    uint64_t max_entries_per_table = uint64_t{1} << 26;
    size_t max_tables = 4096;
    // All tables together (64 bytes each): CreateTable is ResourceExhausted
    // past it. Tables already in the database always load.
    uint64_t max_total_entries = uint64_t{1} << 28;
    // Dimensions of a new table's shape.
    size_t max_dimensions = 16;
    // Producers known at once (0.7-1 KB of memory each, and a row): a new
    // producer past it is ResourceExhausted.
    size_t max_producers = 100'000;
    // A producer with no open session whose last batch was committed this
    // long ago is forgotten (its row deleted): the exactly-once window.
    // InfiniteDuration: never.
    absl::Duration producer_ttl = absl::Hours(24 * 7);
  };

  enum class Disposition { kApplied, kDuplicate };

  // A table operation, in the order it happened.
  struct TableOp {
    enum class Kind { kCreate, kDelete, kReset };
    Kind kind;
    uint64_t table_id;
    TableConfig config;  // kCreate only
  };

  // Everything that changed between two cuts. Reused across commits: it
  // keeps its memory for the next (see `Trim`).
  struct Cut {
    struct Chunk {
      uint64_t table_id;
      uint32_t chunk;            // entries [chunk * kChunkEntries, + count)
      uint32_t count;            // kChunkEntries, or fewer for a table's last chunk
      const EntryState* states;  // the copied entries (below), owned by the cut
      // Which of them changed since the previous cut: bit i for entry
      // chunk * kChunkEntries + i.
      uint64_t changed;
      // In the cut's fold slice (FoldCursor): to be written whole.
      bool fold;
      // Copied whole, `count` entries (in the fold slice, or at least half
      // of them changed); else only the changed ones, in entry order: a
      // sparse change to a large table copies what changed, not 4 KiB.
      bool whole;

      // The copied state of entry i of the chunk; null if it was not copied.
      const EntryState* Find(uint32_t i) const {
        if (whole) return i < count ? &states[i] : nullptr;
        if (i >= kChunkEntries || ((changed >> i) & 1) == 0) return nullptr;
        return &states[__builtin_popcountll(changed & ((uint64_t{1} << i) - 1))];
      }
      // f(i, state) for each copied entry i of the chunk, in order.
      template <typename F>
      void ForEachCopied(F f) const {
        if (whole) {
          for (uint32_t i = 0; i < count; ++i) f(i, states[i]);
          return;
        }
        const EntryState* next = states;
        for (uint64_t bits = changed; bits != 0; bits &= bits - 1) {
          f(static_cast<uint32_t>(__builtin_ctzll(bits)), *next++);
        }
      }
    };
    uint64_t number = 0;  // cuts are numbered 1, 2, ...
    std::vector<TableOp> ops;
    std::vector<Chunk> chunks;
    std::vector<std::pair<uint64_t, uint64_t>> table_totals;  // (table id, total_updates)
    std::vector<std::pair<std::string, uint64_t>> producers;  // (producer id, last_applied)
    // Producers idle past the TTL: their rows go; they are forgotten once
    // this cut is durable (`MarkDurable`).
    std::vector<std::string> expired_producers;
    absl::Time time;  // when the cut was taken: the producers' last activity
    // The fold cursor passed the last table's last chunk in this cut: every
    // chunk of every table has been in a fold slice since the sweep began.
    bool fold_wrapped = false;
    // Chunks the fold cursor passed in this cut (a damaged table's passed
    // without being copied).
    uint32_t fold_passed = 0;
    bool empty() const {
      return ops.empty() && chunks.empty() && table_totals.empty() && producers.empty() &&
             expired_producers.empty();
    }
    // Empties the cut; its copy's memory stays for the next.
    void Clear();
    // Room for `count` (at most kChunkEntries) entries in the copy, not yet
    // written.
    EntryState* Append(uint32_t count);
    // Frees the copy's memory past `keep_entries` (never what this cut
    // uses).
    void Trim(size_t keep_entries);
    // Entries the copy can hold without allocating, and of those the room
    // this cut has taken.
    size_t capacity() const { return blocks_.size() * kBlockEntries; }
    size_t used() const { return used_blocks_ * kBlockEntries; }

   private:
    // The copy lives in fixed blocks of one huge page each, so growing it
    // never moves what is already copied, and a chunk never straddles two.
    // Blocks are raw memory: nothing is written to a block before its
    // chunks are copied in (a fresh page is not faulted in twice).
    static constexpr size_t kBlockEntries = kHugePageBytes / sizeof(EntryState);
    struct BlockFree {
      void operator()(EntryState* p) const {
        HugePageAllocator<EntryState>().deallocate(p, kBlockEntries);
      }
    };
    std::vector<std::unique_ptr<EntryState[], BlockFree>> blocks_;
    size_t used_blocks_ = 0;  // blocks_[used_blocks_ - 1] is being filled
    size_t block_fill_ = 0;   // entries used in it
  };

  // Entries of chunks changed since a version, for watchers.
  struct Changes {
    uint64_t table_id = 0;
    uint64_t version = 0;                                  // pass back as `since` next time
    std::vector<std::pair<uint64_t, EntryState>> entries;  // ascending keys
    // More than the caller's `max_entries` changed: `entries` is empty.
    bool too_many = false;
  };

  explicit EstimatorRegistry(const Limits& limits);
  EstimatorRegistry(const EstimatorRegistry&) = delete;
  EstimatorRegistry& operator=(const EstimatorRegistry&) = delete;

  const Limits& limits() const { return limits_; }

  // --- Tables ---

  struct Created {
    TableInfo info;
    bool created;  // false: an identical table already existed
  };
  // InvalidArgument for a bad config; AlreadyExists when the name is taken
  // by a different configuration; ResourceExhausted past a limit.
  // What CreateTable checks of `config` before it looks at the tables:
  // InvalidArgument for a bad name, shape or rule parameter, or too many
  // dimensions; ResourceExhausted past max_entries_per_table. (In a
  // cluster: checked before the table is placed.)
  absl::Status CheckNewTable(const TableConfig& config) const;
  absl::StatusOr<Created> CreateTable(const TableConfig& config) ABSL_LOCKS_EXCLUDED(cut_mu_);
  // NotFound for an unknown name.
  absl::StatusOr<TableInfo> GetTable(absl::string_view name) const ABSL_LOCKS_EXCLUDED(cut_mu_);
  // In name order.
  std::vector<TableInfo> ListTables() const ABSL_LOCKS_EXCLUDED(cut_mu_);
  absl::Status DeleteTable(absl::string_view name) ABSL_LOCKS_EXCLUDED(cut_mu_);
  absl::StatusOr<TableInfo> ResetTable(absl::string_view name) ABSL_LOCKS_EXCLUDED(cut_mu_);

  // --- Producers ---
  //
  // A producer is remembered while it has a session open and for
  // `Limits::producer_ttl` after the cut that recorded its last batch; then
  // the next cut deletes it, and once that cut is durable it is forgotten
  // (its next session starts at last_applied 0). Only a producer whose
  // every batch is durable expires. One that never applied a batch (its
  // first was refused) goes at the first scan after its session closes.

  // 0 for a producer never seen.
  uint64_t LastApplied(absl::string_view producer) const ABSL_LOCKS_EXCLUDED(cut_mu_);
  // The highest seq of `producer` in a cut that `MarkDurable` was told of.
  uint64_t DurableSeq(absl::string_view producer) const ABSL_LOCKS_EXCLUDED(cut_mu_);

  struct Session {
    uint64_t last_applied = 0;
    uint64_t durable = 0;
    bool pinned = false;  // a CloseSession is owed
  };
  // A session of `producer` opens: a known producer is pinned (never
  // expires) until the matching `CloseSession`. An unknown one is added and
  // pinned only with `add` (at its first batch: a session that sends
  // nothing holds no room); without, it stays unknown (last_applied 0).
  // InvalidArgument for a bad id, ResourceExhausted for a new producer past
  // `max_producers`.
  absl::StatusOr<Session> OpenSession(absl::string_view producer, bool add)
      ABSL_LOCKS_EXCLUDED(cut_mu_);
  void CloseSession(absl::string_view producer) ABSL_LOCKS_EXCLUDED(cut_mu_);
  // The last applied seq of each producer whose key is `table`'s
  // (`TableProducerKey`), in no order.
  std::vector<std::pair<std::string, uint64_t>> ProducersOf(absl::string_view table) const
      ABSL_LOCKS_EXCLUDED(cut_mu_);
  // Producers known now, and forgotten since the start.
  size_t producers() const ABSL_LOCKS_EXCLUDED(producers_mu_);
  uint64_t producers_expired() const { return producers_expired_.load(); }

  // --- Updates ---

  // Applies one batch (see the file comment for the sequence rules) and
  // fills `outputs` (sized like `keys`, or all empty). Errors, each leaving
  // everything unchanged: InvalidArgument (bad producer id, seq 0, lengths,
  // non-finite value), OutOfRange (gap, key), NotFound (table),
  // ResourceExhausted (a new producer past `max_producers`).
  absl::StatusOr<Disposition> ApplyBatch(absl::string_view producer, uint64_t seq,
                                         absl::string_view table, absl::Span<const uint64_t> keys,
                                         absl::Span<const double> values,
                                         const UpdateOutputs& outputs) ABSL_LOCKS_EXCLUDED(cut_mu_);

  // Overwrites entries with full states (an import). All checked first:
  // NotFound, OutOfRange for a key, InvalidArgument for a non-finite number.
  // The table's total_updates moves by the difference in counts.
  absl::Status RestoreEntries(absl::string_view table,
                              absl::Span<const std::pair<uint64_t, EntryState>> entries)
      ABSL_LOCKS_EXCLUDED(cut_mu_);

  // A replica's copy of a table another node serves (cluster replication,
  // server/cluster/replication.h): sets `entries` to the primary's states,
  // the table's total to `total_updates` (if given), and each producer's
  // last applied seq to the primary's (`producers`: registry keys), in one
  // step no cut splits, so that the copy's commits are consistent cuts of
  // the primary's. All checked first, as RestoreEntries; past
  // `max_producers` too (a replica holds what its primary holds). A seq
  // lower than one held is taken too (a copy is whatever its primary says),
  // and with `all_producers` (a snapshot's list: every producer of the
  // table) the table's producers not in the list are set to seq 0 (they
  // reached this copy from an older primary's commits the new one never
  // had, and their batches are to be applied again).
  absl::Status ApplyCopy(absl::string_view table,
                         absl::Span<const std::pair<uint64_t, EntryState>> entries,
                         std::optional<uint64_t> total_updates,
                         absl::Span<const std::pair<std::string, uint64_t>> producers,
                         bool all_producers = false) ABSL_LOCKS_EXCLUDED(cut_mu_);

  // --- Reads ---

  // The name of the table with `id`; empty if there is none.
  std::string TableNameOf(uint64_t id) const ABSL_LOCKS_EXCLUDED(cut_mu_);

  // One state per key, in order. NotFound, or OutOfRange for a bad key.
  absl::StatusOr<std::vector<EntryState>> Lookup(absl::string_view table,
                                                 absl::Span<const uint64_t> keys) const
      ABSL_LOCKS_EXCLUDED(cut_mu_);
  // Entries [first, first + count) clipped to the table. NotFound, or
  // OutOfRange when `first` is past the end.
  absl::StatusOr<std::vector<EntryState>> Read(absl::string_view table, uint64_t first,
                                               uint64_t count) const ABSL_LOCKS_EXCLUDED(cut_mu_);
  // Every entry (filtered to `keys` when not empty) of each chunk changed
  // after version `since`; `since` = 0 gives every entry. NotFound, or
  // OutOfRange for a bad key. Without `keys`, when more than `max_entries`
  // changed nothing is copied and `too_many` says so: the cost of the
  // answer is bounded, whatever the table's size.
  absl::StatusOr<Changes> ChangedSince(absl::string_view table, uint64_t since,
                                       absl::Span<const uint64_t> keys,
                                       uint64_t max_entries = UINT64_MAX) const
      ABSL_LOCKS_EXCLUDED(cut_mu_);

  // --- Commits ---

  // Where a store that keeps a log of changed entries folds it back into
  // whole chunks: a position in (table id, chunk) order, swept round.
  struct FoldCursor {
    uint64_t table_id = 0;
    uint32_t chunk = 0;
    // The sweep's order: by table id, then chunk.
    friend bool operator<(const FoldCursor& a, const FoldCursor& b) {
      return a.table_id < b.table_id || (a.table_id == b.table_id && a.chunk < b.chunk);
    }
    friend bool operator==(const FoldCursor& a, const FoldCursor& b) {
      return a.table_id == b.table_id && a.chunk == b.chunk;
    }
  };

  // Moves everything changed since the last cut into `cut` (cleared first),
  // and, every `producer_ttl` / 8 (at most a minute), the producers idle
  // past the TTL. `now` is the cut's time. With `fold`, the cut also holds
  // up to `fold_chunks` chunks from `*fold` on, of one table, whether they
  // changed or not, all as of the cut point (`Chunk::fold`); the cursor
  // moves past them, and back to the start (`Cut::fold_wrapped`) after the
  // last table's last chunk.
  //
  // `fold_per_change` adds that many fold chunks per entry the cut holds
  // changed in chunks it copies only in part (a store's log records), so
  // that the fold keeps pace with the cut itself, however large.
  void TakeCut(Cut& cut, absl::Time now = absl::Now(), FoldCursor* fold = nullptr,
               uint32_t fold_chunks = 0, double fold_per_change = 0) ABSL_LOCKS_EXCLUDED(cut_mu_);
  // The commit of `cut` failed: everything in it counts as changed again, so
  // the next cut carries it (with the entries' then current state). Its
  // fold slice is not folded: the caller puts its cursor back.
  void Uncut(const Cut& cut) ABSL_LOCKS_EXCLUDED(cut_mu_);
  // The commit of `cut` succeeded: its producers' seqs are durable, and
  // its expired producers are forgotten (unless one came back since).
  void MarkDurable(const Cut& cut) ABSL_LOCKS_EXCLUDED(cut_mu_);
  // Whether anything changed since the last cut, or producers are due to
  // be checked for expiry (a hint: a change racing with the call may be
  // missed, and is seen by the next one).
  bool HasChanges() const {
    return changed_.load(std::memory_order_relaxed) ||
           absl::GetCurrentTimeNanos() >= next_expiry_scan_ns_.load(std::memory_order_relaxed);
  }
  // Entries of every table together.
  uint64_t total_entries() const { return total_entries_.load(std::memory_order_relaxed); }
  // Number of the last cut taken (0 before the first).
  uint64_t cuts_taken() const ABSL_LOCKS_EXCLUDED(cut_mu_);

  // --- Loading persisted state (before serving) ---

  //
  // One bad table never keeps the others from loading: what does not fit
  // marks its own table damaged (`TableInfo::damage`) and loading goes on.
  // DataLoss only for what no table can be blamed for (one id or name
  // twice).

  // A table whose configuration no longer passes the limits (a lowered
  // --max_entries_per_table) loads all the same; one that is invalid
  // otherwise loads as an unreadable placeholder.
  absl::Status LoadTable(uint64_t id, const TableConfig& config, uint64_t total_updates)
      ABSL_LOCKS_EXCLUDED(cut_mu_);
  // A table whose stored configuration could not be read at all: `why`.
  absl::Status LoadUnreadableTable(uint64_t id, const std::string& name, const std::string& why)
      ABSL_LOCKS_EXCLUDED(cut_mu_);
  // A chunk that does not fit its table, or holds a state its rule cannot
  // produce (`CheckEntryState`), damages the table (the entries are kept as
  // stored); one of a table that does not exist is skipped.
  void LoadChunk(uint64_t table_id, uint32_t chunk, absl::Span<const EntryState> states)
      ABSL_LOCKS_EXCLUDED(cut_mu_);
  // Entries from a store's log of changed entries, replayed in the order
  // they were logged, over its chunks. Like `LoadChunk`: a key past the
  // table's end or a state its rule cannot produce damages the table (the
  // state is kept as stored); entries of a table that does not exist are
  // skipped.
  void LoadEntries(uint64_t table_id, absl::Span<const std::pair<uint64_t, EntryState>> entries)
      ABSL_LOCKS_EXCLUDED(cut_mu_);
  // Stored state of the table that cannot be read at all: damages it.
  void LoadDamage(uint64_t table_id, const std::string& why) ABSL_LOCKS_EXCLUDED(cut_mu_);
  // `last_active`: when its last batch was committed (InfinitePast if
  // unknown: counted from the load).
  void LoadProducer(absl::string_view producer, uint64_t last_seq, absl::Time last_active)
      ABSL_LOCKS_EXCLUDED(cut_mu_);
  // Table ids continue after this (the largest id ever used).
  void LoadNextTableId(uint64_t next_id) ABSL_LOCKS_EXCLUDED(cut_mu_);

 private:
  struct Producer {
    Producer(std::string id, absl::Time active) : id(std::move(id)), last_active(active) {}
    const std::string id;
    absl::Mutex mu;
    uint64_t last_applied ABSL_GUARDED_BY(mu) = 0;
    bool in_dirty_list ABSL_GUARDED_BY(mu) = false;
    int sessions ABSL_GUARDED_BY(mu) = 0;
    // In a cut's expired_producers, not yet durable: forgotten by
    // MarkDurable unless a session or batch clears it first.
    bool expiring ABSL_GUARDED_BY(mu) = false;
    absl::Time last_active ABSL_GUARDED_BY(mu);  // set by the cuts that record it
    std::atomic<uint64_t> durable{0};
  };

  struct NamedTable {
    NamedTable(uint64_t id, TableConfig config, EstimatorTable table);
    const uint64_t id;
    const uint64_t entries;  // table.size(), readable without `mu`
    const TableConfig config;
    mutable absl::Mutex mu;
    EstimatorTable table ABSL_GUARDED_BY(mu);
    std::string damage ABSL_GUARDED_BY(mu);  // TableInfo::damage
    bool unreadable = false;                 // set before serving, then constant
    // One bit per chunk, and the list of set bits, so a cut never scans the
    // bitmap of a large table to find a few changed chunks.
    std::vector<uint64_t> dirty_bits ABSL_GUARDED_BY(mu);
    std::vector<uint32_t> dirty_chunks ABSL_GUARDED_BY(mu);
    // Per chunk, which of its entries changed since the last cut (bit i:
    // entry i of the chunk); zero for a chunk that is not dirty.
    std::vector<uint64_t> entry_masks ABSL_GUARDED_BY(mu);
    // Copy-on-write for the cut being taken: the chunks it holds, those of
    // them not copied yet (a bit each), and where each is to be copied. A
    // cut claims its chunks under the exclusive lock and copies them after;
    // whatever changes one of them first copies it (`SaveForCut`).
    std::vector<uint32_t> cut_chunks ABSL_GUARDED_BY(mu);
    std::vector<uint64_t> cut_bits ABSL_GUARDED_BY(mu);
    std::vector<EntryState*> cut_slots ABSL_GUARDED_BY(mu);
    // Which entries each is to copy: kWhole, or a mask of changed ones.
    std::vector<uint64_t> cut_masks ABSL_GUARDED_BY(mu);
    static constexpr uint64_t kWhole = ~uint64_t{0};
    std::atomic<size_t> cut_owed{0};  // cut_chunks.size(), readable without `mu`
    bool totals_dirty ABSL_GUARDED_BY(mu) = false;
    // For watchers: the table version at each chunk's last change.
    std::vector<uint64_t> chunk_versions ABSL_GUARDED_BY(mu);
    // Starts at 1 so that `since` = 0 always means "everything".
    uint64_t version ABSL_GUARDED_BY(mu) = 1;

    // Entry `key` (of the table) changed: its bit, its chunk dirty.
    void MarkEntry(uint64_t key) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);
    // Before `chunk`'s entries change: copies them into the cut if it still
    // waits for them.
    void SaveForCut(uint32_t chunk) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);
    // Puts `chunk` in the cut being taken (copy-on-write: copied before it
    // next changes, or by the cut itself); where its copy goes.
    // `copy`: kWhole, or the mask of the entries to copy.
    EntryState* ClaimForCut(uint32_t chunk, uint64_t copy, Cut& cut)
        ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);
    // At a cut point: puts every changed chunk, and the fold slice's
    // chunks [fold_first, fold_end), in `cut` (copy-on-write) and clears
    // the marks. Whether the cut now waits for copies of this table.
    bool ClaimChanges(Cut& cut, uint32_t fold_first, uint32_t fold_end)
        ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);
    // Entries in `chunk`: kChunkEntries, or fewer for the last.
    uint64_t CountIn(uint32_t chunk) const {
      return std::min<uint64_t>(kChunkEntries, entries - (uint64_t{chunk} << kChunkShift));
    }
    // Whether a chunk of `count` entries, `changed` of them (a mask), goes
    // into a cut whole rather than as its changed entries: half or more.
    static bool MostlyChanged(uint64_t changed, uint64_t count) {
      return 2 * static_cast<uint64_t>(__builtin_popcountll(changed)) >= count;
    }
    // Copies up to `n` more of the chunks the cut still waits for.
    void SaveSomeForCut(size_t n) ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu);
  };

  using TableMap = std::map<std::string, std::unique_ptr<NamedTable>, std::less<>>;

  NamedTable* FindTable(absl::string_view name) const ABSL_SHARED_LOCKS_REQUIRED(cut_mu_);
  NamedTable* FindTableById(uint64_t id) const ABSL_SHARED_LOCKS_REQUIRED(cut_mu_);
  // The pointers stay valid while `cut_mu_` is held (shared is enough):
  // producers are erased only under it exclusively.
  Producer* FindProducer(absl::string_view producer) const ABSL_LOCKS_EXCLUDED(producers_mu_);
  // Nullptr past `max_producers`.
  Producer* FindOrAddProducer(absl::string_view producer) ABSL_LOCKS_EXCLUDED(producers_mu_);
  void MarkProducerDirty(Producer* p) ABSL_EXCLUSIVE_LOCKS_REQUIRED(p->mu);
  // TakeCut's fold slice: its table and chunks [*first, *end), moving
  // `*fold` past them (and setting `cut.fold_wrapped` when it went round);
  // null without one.
  NamedTable* FoldSlice(FoldCursor* fold, uint32_t n, Cut& cut, uint32_t* first,
                        uint32_t* end) const ABSL_SHARED_LOCKS_REQUIRED(cut_mu_);
  // At the cut point: the changed entries of chunks the cut will copy only
  // in part.
  uint64_t PartialChanges() const ABSL_EXCLUSIVE_LOCKS_REQUIRED(cut_mu_);
  // A producer in use again: no longer expiring (its row is written again).
  void ReviveProducer(Producer* p) ABSL_EXCLUSIVE_LOCKS_REQUIRED(p->mu);
  // Under the cut lock (shared: updates run meanwhile): puts producers idle
  // past the TTL in `cut.expired_producers`.
  void CollectExpiredProducers(Cut& cut) ABSL_SHARED_LOCKS_REQUIRED(cut_mu_);
  static TableInfo Info(const NamedTable& t) ABSL_SHARED_LOCKS_REQUIRED(t.mu);
  // RestoreEntries' and ApplyCopy's checks: the table whole, each key in
  // it, each state one its rule can produce.
  static absl::Status CheckStates(const NamedTable& t,
                                  absl::Span<const std::pair<uint64_t, EntryState>> entries)
      ABSL_SHARED_LOCKS_REQUIRED(t.mu);
  // Adds a loaded table; DataLoss when its name or id is taken.
  absl::Status AddLoaded(std::unique_ptr<NamedTable> table) ABSL_LOCKS_EXCLUDED(cut_mu_);
  // CreateTable of a name that exists: the table (not created) if `config`
  // is its configuration, ALREADY_EXISTS if not; nullopt if there is none.
  std::optional<absl::StatusOr<Created>> ExistingTable(const TableConfig& config) const
      ABSL_SHARED_LOCKS_REQUIRED(cut_mu_);
  // Validates `config` and allocates its entries.
  absl::StatusOr<EstimatorTable> MakeTable(const TableConfig& config) const;

  const Limits limits_;
  std::atomic<bool> changed_{false};
  std::atomic<uint64_t> total_entries_{0};  // of every table, for max_total_entries
  // Taken by a cut before `cut_mu_`, and passed (taken and released) by
  // updates and reads before they take `cut_mu_` shared: a steady stream of
  // them cannot keep a cut waiting for the exclusive lock.
  mutable absl::Mutex cut_gate_;
  void PassCutGate() const ABSL_LOCKS_EXCLUDED(cut_gate_, cut_mu_) {
    absl::MutexLock gate(&cut_gate_);
  }

  // The documented order, for clang to check (-Wthread-safety-beta): a
  // producer's and a table's `mu` come between `producers_mu_` and
  // `dirty_producers_mu_` (members of other structs, which the attributes
  // cannot name).
  mutable absl::Mutex cut_mu_ ABSL_ACQUIRED_AFTER(cut_gate_);
  TableMap tables_ ABSL_GUARDED_BY(cut_mu_);
  std::unordered_map<uint64_t, NamedTable*> tables_by_id_ ABSL_GUARDED_BY(cut_mu_);
  std::vector<TableOp> pending_ops_ ABSL_GUARDED_BY(cut_mu_);
  uint64_t next_table_id_ ABSL_GUARDED_BY(cut_mu_) = 1;
  uint64_t cuts_taken_ ABSL_GUARDED_BY(cut_mu_) = 0;

  mutable absl::Mutex producers_mu_ ABSL_ACQUIRED_AFTER(cut_mu_);
  // flat_hash_map looks up by string_view: no string is built per batch.
  absl::flat_hash_map<std::string, std::unique_ptr<Producer>> producers_
      ABSL_GUARDED_BY(producers_mu_);

  absl::Mutex dirty_producers_mu_ ABSL_ACQUIRED_AFTER(producers_mu_);
  std::vector<Producer*> dirty_producers_ ABSL_GUARDED_BY(dirty_producers_mu_);

  // When the next cut looks for expired producers (never without a TTL).
  std::atomic<int64_t> next_expiry_scan_ns_;
  std::atomic<uint64_t> producers_expired_{0};
};

}  // namespace ccbeta

#endif  // CCBETA_CORE_REGISTRY_H_
