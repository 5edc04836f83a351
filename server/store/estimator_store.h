// `EstimatorStore` persists an `EstimatorRegistry` in one SQLite database:
// it loads the whole registry at start-up and writes each cut of the group
// committer in one transaction.
//
// Schema (version 4, in `PRAGMA user_version`; `PRAGMA application_id` is
// 0x63634254, "ccBT", so a foreign SQLite file is never mistaken for ours;
// older versions are migrated on opening):
//
//   tables(id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT UNIQUE, shape TEXT,
//          rule TEXT, k, min_beta, max_beta, normalisation, weighting, beta,
//          initial_estimate REAL, description TEXT, total_updates INTEGER,
//          params TEXT, log_from INTEGER)
//          k..weighting: ccbeta's parameters; beta: fixed's; params (version
//          2): every other rule's, "name=value;..." with values printed to
//          round-trip. log_from (version 4): log rows of this table with a
//          smaller id are older than its creation or last reset.
//   chunks(key INTEGER PRIMARY KEY, data BLOB, log_from INTEGER)
//          key = table_id << 32 | chunk; data = the chunk's entries as
//          `EntryState`s, 64 bytes each: estimate, beta, cc, variance (IEEE
//          754 binary64), count (uint64), rule_state[0..2] (binary64), all
//          little-endian, so doubles round-trip bit for bit. A chunk that is
//          absent holds initial entries (a reset deletes a table's chunks).
//          log_from (version 4): the chunk holds every log record of its
//          entries with a smaller id.
//   log(id INTEGER PRIMARY KEY AUTOINCREMENT, table_id INTEGER, data BLOB)
//          (version 4) The entry log: records of 72 bytes, an entry's key
//          (uint64) and its `EntryState`, little-endian, each the entry's
//          state as of the commit that wrote the row. A commit logs the
//          entries it changed, except in chunks it writes whole: those most
//          of whose entries changed, and its fold slice (a few chunks, in
//          (table, chunk) order round all tables, so that every chunk is
//          rewritten once per sweep). Rows older than every chunk's last
//          rewrite are deleted, a few per commit: the log holds about 0.7
//          times as many records as the tables have entries (`kLogFraction`).
//          Loading reads the chunks, then replays the log in id order,
//          skipping records older than their chunk's or table's log_from.
//   fold(id INTEGER PRIMARY KEY (0), table_id, chunk)  (version 4) where
//          the sweep goes on after a restart.
//   producers(producer_id TEXT PRIMARY KEY, last_seq INTEGER,
//             last_active INTEGER)  Unix seconds of the commit that recorded
//             last_seq (NULL before schema version 3); rows of producers
//             idle past the TTL are deleted.
//
// A damaged table (`TableInfo::damage`) is never folded and its log rows are
// never deleted, until it is reset or deleted: what is stored stays as it
// was, readable.
//
// Opening refuses, with FailedPrecondition naming the file and never writing
// to it: a file that is not SQLite, a database that fails
// `PRAGMA quick_check`, a SQLite database that is not a ccbeta one, a
// schema newer than this program knows, a database whose ccbeta tables,
// columns, indexes and triggers are not exactly its version's (a version
// set back, a table dropped, a trigger added), log ids past 2^62 - 1 or
// below 1 (counting on from there would wrap), and table ids past 2^32 - 1
// (chunk keys would collide); and, unless read-only, a database another
// process has open for writing (`DatabaseLock`). A refused file is left as
// it was, its write-ahead log too. A total out of range damages that table
// only. Log ids and log_from values altered within range load as what they
// mean, and a writer stores them so (log ids past 2^61 renumbered, a
// log_from above every id set to the next), so that it never counts on to
// an id its next start would refuse, nor writes a record older than the
// chunk it updates.
//
// Thread-compatible: the group committer's thread is its only user once the
// server runs.

#ifndef CCBETA_SERVER_STORE_ESTIMATOR_STORE_H_
#define CCBETA_SERVER_STORE_ESTIMATOR_STORE_H_

#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/container/flat_hash_set.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/registry.h"
#include "server/store/database_lock.h"
#include "server/store/sqlite.h"

namespace ccbeta::store {

inline constexpr int kSchemaVersion = 4;

// The fold's pace: a sweep round every table's chunks takes as many logged
// records as this fraction of their entries (and at least kMinLogRecords),
// so the log holds about that many records at most. Measured (16M entries,
// 1M updates/s offered, 4 KiB pages, docs/PERFORMANCE.md): 0.5 folds 128 B
// of chunks per 72-byte record and the disk fell behind (lag p50 0.85 s);
// 0.7 folds 91 B (p50 0.15 s) and keeps the database under 128 B an entry.
inline constexpr double kLogFraction = 0.7;
inline constexpr uint64_t kMinLogRecords = 65536;
// SQLite's write-ahead log starts over at this length, checkpointed in the
// background (`Database::CheckpointInBackground`): 1,000 pages of 64 KiB,
// SQLite's autocheckpoint size; 1,000 pages of 4 KiB were less than one
// commit of a large table's cut at 1M updates/s.
inline constexpr int64_t kLogBytes = int64_t{64} << 20;

class EstimatorStore {
 public:
  enum class Synchronous { kOff, kNormal, kFull };

  struct Options {
    std::string path;
    Synchronous synchronous = Synchronous::kFull;
    // Only read: no pragma that writes, no migration (a schema other than
    // this program's is FailedPrecondition); `Write` fails.
    bool read_only = false;
    // The entry log's bound for small tables: a fold sweep takes the
    // larger of this and kLogFraction of the entries in records.
    uint64_t min_log_records = kMinLogRecords;
    // SQLite's page size for a database this creates (a power of two, 512
    // to 65536); one that exists keeps its own. 4096 writes the least per
    // small commit (about 6 pages each); 65536 writes tables of millions of
    // entries in far fewer system calls (docs/PERFORMANCE.md).
    int page_size = 4096;
  };

  // Opens or creates the database (WAL mode, the chosen synchronous mode),
  // checking and migrating it as the file comment says.
  static absl::StatusOr<std::unique_ptr<EstimatorStore>> Open(const Options& options);

  // Loads every table, chunk and producer into `registry` (which must be
  // empty). DataLoss for stored state that does not fit together.
  absl::Status LoadInto(EstimatorRegistry& registry);

  // Writes `cut` in one transaction: its table operations in order, then its
  // chunks and log records, table totals, producers, and a slice of the
  // log's deletions. On error nothing of it is written.
  absl::Status Write(const EstimatorRegistry::Cut& cut);

  // For the committer's `EstimatorRegistry::TakeCut`: where the next cut's
  // fold slice starts (the last committed position) and how many chunks it
  // takes, for tables of `total_entries` entries in all.
  EstimatorRegistry::FoldCursor* fold_cursor();
  uint32_t fold_chunks(uint64_t total_entries);
  // And per changed entry the cut logs (its own share of folding), set by
  // `fold_chunks`.
  double fold_per_change() const { return 1 / records_per_chunk_; }
  // Whether the log's upkeep is behind: records logged faster than the fold
  // kept pace with, or dead rows not yet deleted (paid while idle too).
  bool upkeep_owed() const {
    return pending_records_ >= records_per_chunk_ || over_budget() ||
           (!log_rows_.empty() && log_rows_.front().id <= trim_to_);
  }

  // The first checkpoint of the write-ahead log that failed on I/O
  // (`Database::CheckpointInBackground`), kept; OK if none. Thread-safe.
  absl::Status checkpoint_error() const { return db_->checkpoint_error(); }

  // The entry log as committed.
  struct LogStats {
    uint64_t rows = 0;
    uint64_t records = 0;
    uint64_t sweeps = 0;  // fold sweeps completed since opening
    uint64_t folded = 0;  // chunks written by fold slices since opening
  };
  LogStats log_stats() const;

  // An online, consistent copy of the database at `path` (which must not
  // exist). Returns its size in bytes.
  absl::StatusOr<uint64_t> Backup(const std::string& path);

  // From any thread, while the committer writes: store/backup.h.

  // Removes the files of the database at `path` (it, its -wal and -shm, and
  // its .lock): for a database that a start created and then gave up on,
  // once its store is closed. Files that are not there are no error.
  static void RemoveFiles(const std::string& path);

  // Parses the synchronous mode names "off", "normal", "full".
  static absl::StatusOr<Synchronous> ParseSynchronous(absl::string_view name);

  // The synchronous mode the database connection runs with, read back from
  // SQLite ("off", "normal", "full"; "extra" if set outside). Not while the
  // committer writes: before it starts.
  absl::StatusOr<std::string> SynchronousMode();

 private:
  EstimatorStore(std::unique_ptr<DatabaseLock> lock, std::unique_ptr<Database> db,
                 uint64_t min_log_records)
      : lock_(std::move(lock)), db_(std::move(db)), min_log_records_(min_log_records) {}
  absl::Status Prepare();
  // Reads what the log's upkeep needs: the next id, the rows, the cursor.
  absl::Status LoadLogState();

  struct LogRow {
    int64_t id;
    uint64_t table_id;
    uint64_t records;
  };
  // What one commit does to the log, taken on when it commits.
  struct LogWrite {
    int64_t first_id = 0;  // of this commit's rows: the log_from of what it writes whole
    int64_t next_id = 0;   // past its rows
    std::vector<LogRow> rows;  // appended
    uint64_t records = 0;
    uint32_t folded = 0;     // fold-slice chunks written
    size_t trimmed = 0;      // rows of log_rows_ past, from the front
    bool unkept = false;     // kept_rows_ of tables no longer kept deleted
  };
  absl::Status WriteOps(const EstimatorRegistry::Cut& cut, const LogWrite& w);
  absl::Status WriteChunks(const EstimatorRegistry::Cut& cut, LogWrite& w);
  absl::Status PutChunk(const EstimatorRegistry::Cut::Chunk& c, int64_t log_from);
  absl::Status FlushLog(uint64_t table_id, LogWrite& w);
  absl::Status WriteTotalsAndProducers(const EstimatorRegistry::Cut& cut);
  absl::Status TrimLog(LogWrite& w);
  void Committed(const EstimatorRegistry::Cut& cut, const LogWrite& w);
  // Once tables of `total_entries` are larger than twice kLogBytes (2M
  // entries), writes the write-ahead log's file ahead of the log, once a
  // process (`Database::PreallocateLog`: 80 MiB): smaller ones rarely fill
  // it fast, and a test's or a robot's database is not given 80 MiB at its
  // start. Between commits.
  void PreallocateLogFor(uint64_t total_entries);

  std::unique_ptr<DatabaseLock> lock_;  // null when read-only; released after `db_` closes
  std::unique_ptr<Database> db_;
  const uint64_t min_log_records_;
  // Prepared once, reused by every commit.
  std::optional<Statement> insert_table_, delete_table_, delete_chunks_, reset_totals_,
      put_chunk_, set_totals_, put_producer_, delete_producer_, put_log_, delete_log_,
      put_fold_;

  // The log's upkeep (committer thread). A sweep mark says: once the fold
  // has gone round from `cursor` (of sweep `sweep`) back to it, every chunk
  // holds the log up to `last_id`.
  struct SweepMark {
    uint64_t sweep;
    EstimatorRegistry::FoldCursor cursor;
    int64_t last_id;
  };
  int64_t next_log_id_ = 1;
  std::deque<LogRow> log_rows_;       // live, ascending ids
  uint64_t log_records_ = 0;          // in them
  int64_t trim_to_ = 0;               // rows up to this id are dead
  std::deque<SweepMark> marks_;
  EstimatorRegistry::FoldCursor fold_;       // committed
  EstimatorRegistry::FoldCursor next_fold_;  // given to the cut being written
  uint64_t sweep_ = 0;
  uint64_t folded_ = 0;
  double pending_records_ = 0;    // logged, not yet paid for by folding
  double records_per_chunk_ = 1;  // the pace: kLogFraction's records per chunk
  double budget_ = 0;             // kLogFraction of the entries, in records
  uint64_t kept_records_ = 0;     // in kept_rows_
  // More records than one sweep's (a burst logged faster than it was
  // folded): the fold goes on, idle or not, until trimming catches up.
  bool over_budget() const {
    return static_cast<double>(log_records_ - kept_records_) > budget_;
  }
  uint64_t total_entries_ = 0;     // the tables', at the last `fold_chunks`
  bool log_preallocated_ = false;  // tried, this process
  absl::flat_hash_set<uint64_t> kept_tables_;  // damaged: rows never deleted
  std::vector<LogRow> kept_rows_;              // theirs, past trim_to_
  std::vector<uint8_t> log_buffer_;  // records of the row being filled
};

}  // namespace ccbeta::store

#endif  // CCBETA_SERVER_STORE_ESTIMATOR_STORE_H_
