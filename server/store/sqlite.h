// The one wrapper around SQLite: every `sqlite3_*` call in ccbeta is in
// sqlite.cc, and nothing else includes <sqlite3.h>.
//
//  - `Database` owns a connection (closed in its destructor).
//  - `Statement` owns a prepared statement (finalized in its destructor);
//    typed Bind/Column methods with 0-based parameter and column indices.
//  - `Transaction` is BEGIN ... COMMIT that rolls back in its destructor
//    unless `Commit` succeeded.
//
// Errors become `absl::Status` carrying SQLite's message and the SQL or
// operation: SQLITE_BUSY/LOCKED -> Unavailable, SQLITE_FULL ->
// ResourceExhausted, SQLITE_CORRUPT/NOTADB -> DataLoss, SQLITE_CONSTRAINT ->
// FailedPrecondition, SQLITE_CANTOPEN/PERM/READONLY -> PermissionDenied or
// NotFound, SQLITE_IOERR and the rest -> Internal.
//
// Thread-compatible: one connection is used by one thread at a time (the
// server gives the writer thread its own connection, and the background
// checkpoint a second one on its own thread). SQLite itself is built
// threadsafe on Debian.
//
// Example:
//
//   CCBETA_ASSIGN_OR_RETURN(std::unique_ptr<Database> db, Database::Open(path, {}));
//   CCBETA_RETURN_IF_ERROR(db->Exec("CREATE TABLE t(k INTEGER PRIMARY KEY, v REAL)"));
//   CCBETA_ASSIGN_OR_RETURN(Statement insert, db->Prepare("INSERT INTO t VALUES(?, ?)"));
//   CCBETA_RETURN_IF_ERROR(insert.BindInt(0, 7));
//   CCBETA_RETURN_IF_ERROR(insert.BindDouble(1, 0.5));
//   CCBETA_RETURN_IF_ERROR(insert.Run());

#ifndef CCBETA_SERVER_STORE_SQLITE_H_
#define CCBETA_SERVER_STORE_SQLITE_H_

#include <cstdint>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "absl/types/span.h"

struct sqlite3;
struct sqlite3_stmt;

namespace ccbeta::store {

class Statement {
 public:
  Statement(Statement&&) noexcept;
  Statement& operator=(Statement&&) noexcept;
  ~Statement();

  absl::Status BindInt(int index, int64_t value);
  absl::Status BindDouble(int index, double value);
  absl::Status BindText(int index, absl::string_view value);
  // The bytes are copied by SQLite (SQLITE_TRANSIENT): `value` need not
  // outlive the call.
  absl::Status BindBlob(int index, absl::Span<const uint8_t> value);

  // Steps once. true: a row is available through the Column methods;
  // false: the statement is done.
  absl::StatusOr<bool> Step();
  // Steps to completion, ignoring rows (for INSERT/UPDATE/DELETE), then
  // resets the statement for the next use.
  absl::Status Run();
  // Makes the statement ready to run again and clears its bindings.
  void Reset();

  int64_t ColumnInt(int index) const;
  double ColumnDouble(int index) const;
  // Valid until the next Step, Reset or destruction.
  absl::string_view ColumnText(int index) const;
  absl::Span<const uint8_t> ColumnBlob(int index) const;
  bool ColumnIsNull(int index) const;
  // Whether the value is stored as an integer, or as a number (integer or
  // real): SQLite converts text or a blob to 0 without a word.
  bool ColumnIsInteger(int index) const;
  bool ColumnIsNumber(int index) const;
  // Whether the value is stored as a blob (text reads as its bytes).
  bool ColumnIsBlob(int index) const;

 private:
  friend class Database;
  Statement(sqlite3* db, sqlite3_stmt* stmt) : db_(db), stmt_(stmt) {}
  absl::Status BindResult(int rc, int index);

  sqlite3* db_;
  sqlite3_stmt* stmt_;
};

class Database {
 public:
  struct Options {
    bool create = true;  // create the file if it does not exist
    bool read_only = false;
    // With read_only: the file cannot change while open (no other writer),
    // so SQLite takes no locks and creates no -wal or -shm file beside it.
    bool immutable = false;
    int busy_timeout_ms = 5000;
  };

  // Opens (or creates) the database file at `path`. Does not read it: a file
  // that is not a database fails on the first statement, with DataLoss.
  static absl::StatusOr<std::unique_ptr<Database>> Open(const std::string& path,
                                                        const Options& options);
  ~Database();
  Database(const Database&) = delete;
  Database& operator=(const Database&) = delete;

  // Runs one or more statements that return no rows.
  absl::Status Exec(absl::string_view sql);
  absl::StatusOr<Statement> Prepare(absl::string_view sql);
  // The first column of the first row of `sql` (a PRAGMA, a COUNT).
  absl::StatusOr<int64_t> QueryInt(absl::string_view sql);
  absl::StatusOr<std::string> QueryText(absl::string_view sql);

  // An online copy of the whole database into a new file at `path`, with
  // SQLite's backup API, in one step (a consistent snapshot). The caller
  // makes sure `path` does not exist. Returns the bytes written.
  absl::StatusOr<uint64_t> BackupTo(const std::string& path);

  const std::string& path() const { return path_; }

  // Whether closing the last connection copies the write-ahead log into the
  // database and deletes it (SQLite's default: yes). Off while a file is
  // checked, so that one refused is left as it was found, log and all.
  void CheckpointOnClose(bool on);

  // Checkpoints the write-ahead log into the database on a connection and a
  // thread of its own, so that commits do not wait for it: in the commit's
  // path a checkpoint of 64 MiB stalled the commits behind it for 55-65 ms
  // (issue 20). The thread copies each time a slice (1/32 of `log_bytes`)
  // has been committed; when it catches up between commits, the next
  // commit starts the log over. Once the log is `log_bytes` long, the
  // commit that finds the thread idle copies the rest itself (what came
  // since the thread's last pass), and the next starts the log over; at
  // twice that the commit waits for the thread's pass, which bounds the log
  // when the thread cannot keep up. Call once, from the connection's
  // thread, after the file is in WAL mode and its synchronous mode is set
  // (the thread's connection fsyncs the database as this one would).
  //
  // Unlike SQLite's autocheckpoint this keeps the result: a checkpoint that
  // fails on I/O (the database file's fsync) means a failing disk as surely
  // as a commit that does. After one, nothing checkpoints again, not even
  // closing (a retried fsync may report success for writes the kernel
  // dropped); the log keeps what was not copied.
  absl::Status CheckpointInBackground(int64_t log_bytes);
  // The first checkpoint error, kept; OK if none. A checkpoint kept from
  // finishing by a reader (BUSY) or by a full disk (FULL: the next commit
  // meets it too) is not one: the next retries. Thread-safe.
  absl::Status checkpoint_error() const;

  // Writes zeros to the write-ahead log's file, if it is shorter, up to a
  // quarter past where the background checkpoint starts the log over
  // (`log_bytes`, in whole frames): all the log uses unless the checkpoints
  // fall behind. Leaves the file as it was when that fails (a full disk).
  // A commit whose frames make the file longer is slow to make durable: its
  // fdatasync also commits the filesystem's journal (the new size and
  // blocks). At 1M updates/s into 16M entries the first 0.8 s of commits
  // took 3-10 times as long a record, and each time the log grew past its
  // longest so far a run of slow commits followed (issue 20). PostgreSQL
  // fills its new log segments with zeros for the same reason. SQLite
  // reads no frame past the last one it wrote (a frame carries the log
  // header's salt and a running checksum), so zeros there are no frame.
  // Call after `CheckpointInBackground`, between this connection's
  // transactions, on its thread: then nothing writes the log (the
  // checkpoint's thread only reads it, and a writer of another process is
  // what the caller's lock on the database rules out).
  absl::Status PreallocateLog();

 private:
  class Checkpointer;
  Database(sqlite3* db, std::string path);
  static int AfterCommit(void* self, sqlite3* db, const char* name, int pages);
  sqlite3* db_;
  std::string path_;
  std::unique_ptr<Checkpointer> checkpointer_;
};

class Transaction {
 public:
  enum class Mode { kDeferred, kImmediate };

  // BEGIN (IMMEDIATE takes the write lock at once).
  static absl::StatusOr<Transaction> Begin(Database& db, Mode mode = Mode::kImmediate);
  Transaction(Transaction&& other) noexcept : db_(other.db_) { other.db_ = nullptr; }
  Transaction& operator=(Transaction&&) = delete;
  // Rolls back unless committed.
  ~Transaction();

  // COMMIT. On failure the transaction is rolled back and nothing of it is
  // in the database.
  absl::Status Commit();

 private:
  explicit Transaction(Database* db) : db_(db) {}
  Database* db_;  // null once committed or rolled back
};

}  // namespace ccbeta::store

#endif  // CCBETA_SERVER_STORE_SQLITE_H_
