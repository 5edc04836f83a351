// `EstimatorStore` persists an `EstimatorRegistry` in one SQLite database:
// it loads the whole registry at start-up and writes each cut of the group
// committer in one transaction.
//
// Schema (version 2, in `PRAGMA user_version`; `PRAGMA application_id` is
// 0x63634254, "ccBT", so a foreign SQLite file is never mistaken for ours):
//
//   tables(id INTEGER PRIMARY KEY AUTOINCREMENT, name TEXT UNIQUE, shape TEXT,
//          rule TEXT, k, min_beta, max_beta, normalisation, weighting, beta,
//          initial_estimate REAL, description TEXT, total_updates INTEGER,
//          params TEXT)
//          k..weighting: ccbeta's parameters; beta: fixed's; params (added
//          in version 2; a version 1 file is migrated on opening): every
//          other rule's, "name=value;..." with values printed to round-trip.
//   chunks(key INTEGER PRIMARY KEY, data BLOB)
//          key = table_id << 32 | chunk; data = the chunk's entries as
//          `EntryState`s, 64 bytes each: estimate, beta, cc, variance (IEEE
//          754 binary64), count (uint64), rule_state[0..2] (binary64), all
//          little-endian, so doubles round-trip bit for bit. A chunk that is
//          absent holds initial entries (a reset deletes a table's chunks).
//   producers(producer_id TEXT PRIMARY KEY, last_seq INTEGER,
//             last_active INTEGER)  Unix seconds of the commit that recorded
//             last_seq (NULL before schema version 3); rows of producers
//             idle past the TTL are deleted.
//
// Opening refuses, with FailedPrecondition naming the file and never writing
// to it: a file that is not SQLite, a database that fails
// `PRAGMA quick_check`, a SQLite database that is not a ccbeta one, and a
// schema newer than this program knows; and, unless read-only, a database
// another process has open for writing (`DatabaseLock`).
//
// Thread-compatible: the group committer's thread is its only user once the
// server runs.

#ifndef CCBETA_SERVER_STORE_ESTIMATOR_STORE_H_
#define CCBETA_SERVER_STORE_ESTIMATOR_STORE_H_

#include <memory>
#include <optional>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "core/registry.h"
#include "server/store/database_lock.h"
#include "server/store/sqlite.h"

namespace ccbeta::store {

inline constexpr int kSchemaVersion = 3;

class EstimatorStore {
 public:
  enum class Synchronous { kOff, kNormal, kFull };

  struct Options {
    std::string path;
    Synchronous synchronous = Synchronous::kFull;
    // Only read: no pragma that writes, no migration (a schema other than
    // this program's is FailedPrecondition); `Write` fails.
    bool read_only = false;
  };

  // Opens or creates the database (WAL mode, the chosen synchronous mode),
  // checking and migrating it as the file comment says.
  static absl::StatusOr<std::unique_ptr<EstimatorStore>> Open(const Options& options);

  // Loads every table, chunk and producer into `registry` (which must be
  // empty). DataLoss for stored state that does not fit together.
  absl::Status LoadInto(EstimatorRegistry& registry);

  // Writes `cut` in one transaction: its table operations in order, then its
  // chunks, table totals and producers. On error nothing of it is written.
  absl::Status Write(const EstimatorRegistry::Cut& cut);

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
  EstimatorStore(std::unique_ptr<DatabaseLock> lock, std::unique_ptr<Database> db)
      : lock_(std::move(lock)), db_(std::move(db)) {}
  absl::Status Prepare();

  std::unique_ptr<DatabaseLock> lock_;  // null when read-only; released after `db_` closes
  std::unique_ptr<Database> db_;
  // Prepared once, reused by every commit.
  std::optional<Statement> insert_table_, delete_table_, delete_chunks_, reset_totals_,
      put_chunk_, set_totals_, put_producer_, delete_producer_;
};

}  // namespace ccbeta::store

#endif  // CCBETA_SERVER_STORE_ESTIMATOR_STORE_H_
