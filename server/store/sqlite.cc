#include "server/store/sqlite.h"

#include <fcntl.h>
#include <pthread.h>
#include <sqlite3.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <thread>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"
#include "base/status_macros.h"

namespace ccbeta::store {
namespace {

absl::Status FromSqlite(int rc, sqlite3* db, absl::string_view what) {
  const std::string message =
      absl::StrCat(what, ": ", db != nullptr ? sqlite3_errmsg(db) : sqlite3_errstr(rc));
  switch (rc & 0xff) {
    case SQLITE_OK:
    case SQLITE_ROW:
    case SQLITE_DONE:
      return absl::OkStatus();
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
      return absl::UnavailableError(message);
    case SQLITE_FULL:
      return absl::ResourceExhaustedError(message);
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
      return absl::DataLossError(message);
    case SQLITE_CONSTRAINT:
      return absl::FailedPreconditionError(message);
    case SQLITE_CANTOPEN:
      return absl::NotFoundError(message);
    case SQLITE_PERM:
    case SQLITE_READONLY:
    case SQLITE_AUTH:
      return absl::PermissionDeniedError(message);
    default:
      return absl::InternalError(message);
  }
}

}  // namespace

// --- Statement ---

Statement::Statement(Statement&& other) noexcept : db_(other.db_), stmt_(other.stmt_) {
  other.stmt_ = nullptr;
}

Statement& Statement::operator=(Statement&& other) noexcept {
  if (this != &other) {
    sqlite3_finalize(stmt_);
    db_ = other.db_;
    stmt_ = other.stmt_;
    other.stmt_ = nullptr;
  }
  return *this;
}

Statement::~Statement() { sqlite3_finalize(stmt_); }

absl::Status Statement::BindResult(int rc, int index) {
  if (rc == SQLITE_OK) return absl::OkStatus();
  return FromSqlite(rc, db_, absl::StrCat("bind parameter ", index, " of ", sqlite3_sql(stmt_)));
}

absl::Status Statement::BindInt(int index, int64_t value) {
  return BindResult(sqlite3_bind_int64(stmt_, index + 1, value), index);
}

absl::Status Statement::BindDouble(int index, double value) {
  return BindResult(sqlite3_bind_double(stmt_, index + 1, value), index);
}

absl::Status Statement::BindText(int index, absl::string_view value) {
  return BindResult(sqlite3_bind_text64(stmt_, index + 1, value.data(), value.size(),
                                        SQLITE_TRANSIENT, SQLITE_UTF8),
                    index);
}

absl::Status Statement::BindBlob(int index, absl::Span<const uint8_t> value) {
  // A zero-length blob still binds as a blob, not NULL.
  static const uint8_t kEmpty = 0;
  return BindResult(sqlite3_bind_blob64(stmt_, index + 1, value.empty() ? &kEmpty : value.data(),
                                        value.size(), SQLITE_TRANSIENT),
                    index);
}

absl::StatusOr<bool> Statement::Step() {
  const int rc = sqlite3_step(stmt_);
  if (rc == SQLITE_ROW) return true;
  if (rc == SQLITE_DONE) return false;
  absl::Status status = FromSqlite(rc, db_, sqlite3_sql(stmt_));
  sqlite3_reset(stmt_);
  return status;
}

absl::Status Statement::Run() {
  while (true) {
    absl::StatusOr<bool> row = Step();
    if (!row.ok()) return row.status();
    if (!*row) break;
  }
  sqlite3_reset(stmt_);
  return absl::OkStatus();
}

void Statement::Reset() {
  sqlite3_reset(stmt_);
  sqlite3_clear_bindings(stmt_);
}

int64_t Statement::ColumnInt(int index) const { return sqlite3_column_int64(stmt_, index); }

double Statement::ColumnDouble(int index) const { return sqlite3_column_double(stmt_, index); }

absl::string_view Statement::ColumnText(int index) const {
  const unsigned char* text = sqlite3_column_text(stmt_, index);
  if (text == nullptr) return {};
  return absl::string_view(reinterpret_cast<const char*>(text),
                           static_cast<size_t>(sqlite3_column_bytes(stmt_, index)));
}

absl::Span<const uint8_t> Statement::ColumnBlob(int index) const {
  const void* blob = sqlite3_column_blob(stmt_, index);
  if (blob == nullptr) return {};
  return absl::Span<const uint8_t>(static_cast<const uint8_t*>(blob),
                                   static_cast<size_t>(sqlite3_column_bytes(stmt_, index)));
}

bool Statement::ColumnIsNull(int index) const {
  return sqlite3_column_type(stmt_, index) == SQLITE_NULL;
}

bool Statement::ColumnIsInteger(int index) const {
  return sqlite3_column_type(stmt_, index) == SQLITE_INTEGER;
}

bool Statement::ColumnIsBlob(int index) const {
  return sqlite3_column_type(stmt_, index) == SQLITE_BLOB;
}

bool Statement::ColumnIsNumber(int index) const {
  const int type = sqlite3_column_type(stmt_, index);
  return type == SQLITE_INTEGER || type == SQLITE_FLOAT;
}

// --- Database ---

namespace {

// The write-ahead log and its index beside the database file `path`, as
// SQLite will open them at the first read. One that is there must be a
// regular file of one name (a FIFO, or a link to a device, took the frames
// of a commit or hung it; a log hard-linked from another database was read
// as this one's) that this process can open for writing without appending
// (SQLite opens one it cannot write for reading, without a word, and an
// append-only one refuses its writes: the first commit then failed and
// stopped the server, again at every restart, as for the database itself
// below). And an empty database must have no log with frames beside it:
// SQLite deletes such a log, which is then another file's (the session 18
// outsider moved a live database away and started a second server on its
// name: it deleted the first's log, and what that one had acknowledged).
absl::Status CheckCompanions(const std::string& path) {
  for (const char* suffix : {"-wal", "-shm"}) {
    const std::string file = path + suffix;
    struct stat st;
    if (::lstat(file.c_str(), &st) != 0) continue;  // made when needed
    auto refuse = [&file](absl::string_view why) {
      return absl::PermissionDeniedError(
          absl::StrCat(file, " ", why,
                       ": SQLite keeps its write-ahead log and its index there, beside the "
                       "database, and needs them as files of its own"));
    };
    if (S_ISLNK(st.st_mode)) return refuse("is a symbolic link, not a regular file");
    if (!S_ISREG(st.st_mode)) return refuse("is not a regular file");
    if (st.st_nlink > 1) return refuse(absl::StrCat("has ", st.st_nlink, " names (hard links)"));
    const int fd = ::open(file.c_str(), O_RDWR | O_NONBLOCK | O_NOCTTY | O_CLOEXEC);
    if (fd < 0) {
      return absl::PermissionDeniedError(absl::StrCat(
          file, " cannot be opened for writing by this process (its permissions or attributes: ",
          std::strerror(errno), "): the server must be able to write it"));
    }
    ::close(fd);  // SQLite has not opened it yet: no lock of its goes with it
    const bool log = absl::string_view(suffix) == "-wal";
    struct stat db;
    if (log && st.st_size > 0 && ::stat(path.c_str(), &db) == 0 && db.st_size == 0) {
      return absl::FailedPreconditionError(absl::StrCat(
          path, " is empty, but ", file,
          " beside it holds a write-ahead log: another file's "
          "(a database moved, replaced or deleted while its server ran?), which SQLite would "
          "delete. Move it away, or put its database back"));
    }
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<std::unique_ptr<Database>> Database::Open(const std::string& path,
                                                         const Options& options) {
  int flags = SQLITE_OPEN_NOMUTEX;  // one thread per connection: see the header
  flags |= options.read_only ? SQLITE_OPEN_READONLY : SQLITE_OPEN_READWRITE;
  if (options.create && !options.read_only) flags |= SQLITE_OPEN_CREATE;
  std::string name = path;
  if (options.read_only && options.immutable) {
    // A URI filename: percent-encode what a URI path cannot hold as is.
    name = "file:";
    for (char c : path) {
      if (c == '%' || c == '?' || c == '#') {
        absl::StrAppend(&name, "%", absl::Hex(static_cast<unsigned char>(c), absl::kZeroPad2));
      } else {
        name += c;
      }
    }
    name += "?immutable=1";
    flags |= SQLITE_OPEN_URI;
  }
  sqlite3* db = nullptr;
  const int rc = sqlite3_open_v2(name.c_str(), &db, flags, nullptr);
  if (rc != SQLITE_OK) {
    absl::Status status = FromSqlite(rc, db, absl::StrCat("cannot open ", path));
    sqlite3_close_v2(db);
    return status;
  }
  // SQLite falls back to reading a file it may not write (its mode, an
  // immutable file, another user's) without a word; the first commit then
  // failed and stopped the server, again at every restart.
  if (!options.read_only && sqlite3_db_readonly(db, "main") == 1) {
    sqlite3_close_v2(db);
    return absl::PermissionDeniedError(
        absl::StrCat(path,
                     " can only be read by this process (its permissions or attributes): the "
                     "server must be able to write its database"));
  }
  // Before the first read opens them; by the name SQLite resolved (through
  // symbolic links), which they are named after.
  if (!options.read_only) {
    if (absl::Status companions = CheckCompanions(sqlite3_db_filename(db, "main"));
        !companions.ok()) {
      sqlite3_close_v2(db);
      return companions;
    }
  }
  sqlite3_extended_result_codes(db, 1);
  sqlite3_busy_timeout(db, options.busy_timeout_ms);
  return std::unique_ptr<Database>(new Database(db, path));
}

// --- Database::Checkpointer ---

namespace {

// A checkpoint's result that means the disk is failing: not one kept from
// finishing by a reader (BUSY, LOCKED) or by a full disk (FULL), which the
// next retries.
bool CheckpointFailed(int rc) {
  const int code = rc & 0xff;
  return code != SQLITE_OK && code != SQLITE_BUSY && code != SQLITE_LOCKED && code != SQLITE_FULL;
}

}  // namespace

// The background checkpoint: a connection used by its thread only. The
// writer's hook decides, after each commit, who copies what: the thread a
// slice at a time, the writer the rest once the log is long enough to start
// over. One checkpoint runs at a time (`checkpoint_mu_`: SQLite's own lock
// would make the other fail with BUSY, and the writer's copy at twice the
// size must not fail so).
class Database::Checkpointer {
 public:
  // Starts the log over at `restart` frames; a pass each `slice` frames.
  // Frames of `frame_bytes` (a page and its 24-byte header).
  Checkpointer(sqlite3* db, int restart, int slice, int64_t frame_bytes)
      : db_(db), restart_(restart), slice_(slice), frame_bytes_(frame_bytes) {
    thread_ = std::thread([this] { Run(); });
  }
  ~Checkpointer() {
    {
      absl::MutexLock lock(&mu_);
      stop_ = true;
    }
    thread_.join();
    sqlite3_close_v2(db_);
  }

  // After a commit on the writer's connection `writer` that left the log
  // `frames` frames long. Writer's thread only.
  void AfterCommit(sqlite3* writer, const char* name, int frames) {
    if (frames < frames_) signalled_at_ = 0;  // the log started over
    frames_ = frames;
    if (copied_all_) {
      // This commit started the log over (unless a reader of another
      // process held on to it): the thread may copy again.
      copied_all_ = false;
      absl::MutexLock lock(&mu_);
      held_ = false;
    }
    if (frames >= restart_) {
      // Unless the thread is copying: then it starts no more passes, and
      // the next commit finds it idle. What is left is what was committed
      // since its last pass began, a slice and a few commits while it keeps
      // up. Fully copied, the log starts over at the next commit. At twice
      // the size (the thread cannot keep up, or its disk stalls) the
      // writer waits for its pass instead, as SQLite's autocheckpoint
      // would wait for the copy.
      if (!LockCheckpoints(frames >= 2 * restart_)) {
        absl::MutexLock lock(&mu_);
        held_ = true;
        return;
      }
      {
        // Not even a pass with nothing to copy until the next commit: its
        // read lock would keep that commit from starting the log over.
        absl::MutexLock lock(&mu_);
        held_ = true;
      }
      Checkpoint(writer, name);
      checkpoint_mu_.Unlock();
      copied_all_ = true;
      return;
    }
    if (frames - signalled_at_ >= slice_) {
      signalled_at_ = frames;
      absl::MutexLock lock(&mu_);
      wanted_ = true;
    }
  }

  int restart() const { return restart_; }
  int64_t frame_bytes() const { return frame_bytes_; }

  absl::Status error() const ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    return error_;
  }

 private:
  void Run() ABSL_LOCKS_EXCLUDED(mu_, checkpoint_mu_) {
    pthread_setname_np(pthread_self(), "ccbeta-ckpt");  // for top -H, /proc
    while (true) {
      {
        absl::MutexLock lock(&mu_);
        auto woken = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
          return (wanted_ && !held_) || stop_;
        };
        mu_.Await(absl::Condition(&woken));
        if (stop_) return;
        wanted_ = false;
      }
      absl::MutexLock lock(&checkpoint_mu_);
      // Asked before the writer copied the rest: its pass would now only
      // keep the next commit from starting the log over.
      if (held()) continue;
      Checkpoint(db_, "main");
    }
  }

  // Waits for `checkpoint_mu_`, or tries it.
  bool LockCheckpoints(bool wait) ABSL_EXCLUSIVE_TRYLOCK_FUNCTION(true, checkpoint_mu_) {
    if (!wait) return checkpoint_mu_.TryLock();
    checkpoint_mu_.Lock();
    return true;
  }

  bool held() const ABSL_LOCKS_EXCLUDED(mu_) {
    absl::MutexLock lock(&mu_);
    return held_;
  }

  // Copies what the log has that the database has not, unless a checkpoint
  // failed before: then nothing checkpoints again. Keeps the first failure.
  void Checkpoint(sqlite3* db, const char* name) ABSL_EXCLUSIVE_LOCKS_REQUIRED(checkpoint_mu_)
      ABSL_LOCKS_EXCLUDED(mu_) {
    if (!error().ok()) return;
    const int rc = sqlite3_wal_checkpoint_v2(db, name, SQLITE_CHECKPOINT_PASSIVE, nullptr, nullptr);
    if (!CheckpointFailed(rc)) return;
    absl::MutexLock lock(&mu_);
    error_ = FromSqlite(rc, db, "checkpointing the write-ahead log");
  }

  sqlite3* const db_;
  const int restart_;
  const int slice_;
  const int64_t frame_bytes_;
  absl::Mutex checkpoint_mu_ ABSL_ACQUIRED_BEFORE(mu_);
  mutable absl::Mutex mu_;
  bool stop_ ABSL_GUARDED_BY(mu_) = false;
  bool wanted_ ABSL_GUARDED_BY(mu_) = false;
  bool held_ ABSL_GUARDED_BY(mu_) = false;  // for the writer, which copies the rest
  absl::Status error_ ABSL_GUARDED_BY(mu_);
  // The writer's thread only: the log's length after the last commit, when
  // the thread was last asked for a pass, and whether the writer copied.
  int frames_ = 0;
  int signalled_at_ = 0;
  bool copied_all_ = false;  // by the last commit
  std::thread thread_;
};

Database::Database(sqlite3* db, std::string path) : db_(db), path_(std::move(path)) {}

Database::~Database() {
  if (checkpointer_ != nullptr && !checkpointer_->error().ok()) CheckpointOnClose(false);
  checkpointer_.reset();  // its connection first: this one is the last
  sqlite3_close_v2(db_);
}

void Database::CheckpointOnClose(bool on) {
  sqlite3_db_config(db_, SQLITE_DBCONFIG_NO_CKPT_ON_CLOSE, on ? 0 : 1, nullptr);
}

absl::Status Database::CheckpointInBackground(int64_t log_bytes) {
  if (checkpointer_ != nullptr) return absl::FailedPreconditionError("already checkpointing");
  CCBETA_ASSIGN_OR_RETURN(std::string mode, QueryText("PRAGMA journal_mode"));
  if (mode != "wal") {
    return absl::FailedPreconditionError(absl::StrCat(path_, " is not in WAL mode but ", mode));
  }
  CCBETA_ASSIGN_OR_RETURN(int64_t page_size, QueryInt("PRAGMA page_size"));
  // A frame is a page and its 24-byte header.
  const int64_t restart = std::clamp<int64_t>(log_bytes / (page_size + 24), 64, 1 << 24);
  CCBETA_ASSIGN_OR_RETURN(int64_t synchronous, QueryInt("PRAGMA synchronous"));
  // A reader of another process holding an old snapshot keeps the log from
  // starting over, and it grows as long as it does; SQLite keeps a log file
  // at its largest. Past four times its size it is cut back when it starts
  // over again.
  CCBETA_RETURN_IF_ERROR(Exec(absl::StrCat("PRAGMA journal_size_limit=", 4 * log_bytes)));
  sqlite3* db = nullptr;
  int rc =
      sqlite3_open_v2(path_.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_NOMUTEX, nullptr);
  if (rc == SQLITE_OK) {
    sqlite3_extended_result_codes(db, 1);
    sqlite3_db_config(db, SQLITE_DBCONFIG_NO_CKPT_ON_CLOSE, 1, nullptr);
    // Fsyncs as the writer's would; the read opens the write-ahead log.
    const std::string setup =
        absl::StrCat("PRAGMA synchronous=", synchronous, "; SELECT count(*) FROM sqlite_schema");
    rc = sqlite3_exec(db, setup.c_str(), nullptr, nullptr, nullptr);
  }
  if (rc != SQLITE_OK) {
    absl::Status status = FromSqlite(rc, db, absl::StrCat("opening ", path_, " to checkpoint"));
    sqlite3_close_v2(db);
    return status;
  }
  checkpointer_ = std::make_unique<Checkpointer>(db, static_cast<int>(restart),
                                                 static_cast<int>(restart / 32), page_size + 24);
  sqlite3_wal_hook(db_, &Database::AfterCommit, this);
  return absl::OkStatus();
}

int Database::AfterCommit(void* self, sqlite3* db, const char* name, int pages) {
  static_cast<Database*>(self)->checkpointer_->AfterCommit(db, name, pages);
  // An error returned here would fail the COMMIT that has already happened.
  return SQLITE_OK;
}

absl::Status Database::PreallocateLog() {
  if (checkpointer_ == nullptr) {
    return absl::FailedPreconditionError("the log is not checkpointed in the background");
  }
  // SQLite's log: a 32-byte header, then its frames. It starts over at
  // `restart` frames while the checkpoints keep up (at 1M updates/s into
  // 16M entries, 64 KiB pages: at 1,023-1,040 frames of 1,023, and 1,231
  // after a stall of the disk).
  const int64_t frames = checkpointer_->restart() + checkpointer_->restart() / 4;
  const off_t want = 32 + frames * checkpointer_->frame_bytes();
  const std::string log = path_ + "-wal";
  // Not blocking: a FIFO put there must not hold the start up.
  const int fd = ::open(log.c_str(), O_WRONLY | O_CLOEXEC | O_NONBLOCK);
  if (fd < 0) {
    // SQLite makes the log when the file is first read in WAL mode.
    return absl::FailedPreconditionError(absl::StrCat(log, ": ", std::strerror(errno)));
  }
  absl::Status status;
  struct stat st;
  if (::fstat(fd, &st) != 0) {
    status = absl::InternalError(absl::StrCat(log, ": ", std::strerror(errno)));
  } else if (!S_ISREG(st.st_mode)) {
    status = absl::FailedPreconditionError(absl::StrCat(log, " is not a regular file"));
  } else if (st.st_size < want) {
    const std::vector<char> zeros(1 << 20, 0);
    for (off_t at = st.st_size; at < want && status.ok();) {
      const size_t n = static_cast<size_t>(std::min<off_t>(want - at, zeros.size()));
      const ssize_t wrote = ::pwrite(fd, zeros.data(), n, at);
      if (wrote > 0) {
        at += wrote;
      } else if (wrote == 0 || errno != EINTR) {
        status = absl::ResourceExhaustedError(
            absl::StrCat("preallocating ", log, ": ", std::strerror(wrote == 0 ? EIO : errno)));
      }
    }
    if (status.ok() && ::fdatasync(fd) != 0) {
      status = absl::InternalError(absl::StrCat("preallocating ", log, ": ", std::strerror(errno)));
    }
    // Space the log could not have in full is left to the database.
    if (!status.ok() && ::ftruncate(fd, st.st_size) != 0) {
      status = absl::InternalError(
          absl::StrCat(status.message(), "; cutting it back: ", std::strerror(errno)));
    }
  }
  ::close(fd);
  return status;
}

absl::Status Database::checkpoint_error() const {
  return checkpointer_ == nullptr ? absl::OkStatus() : checkpointer_->error();
}

absl::Status Database::Exec(absl::string_view sql) {
  const std::string text(sql);
  char* error = nullptr;
  const int rc = sqlite3_exec(db_, text.c_str(), nullptr, nullptr, &error);
  sqlite3_free(error);  // the same text as sqlite3_errmsg, which FromSqlite reports
  if (rc != SQLITE_OK) return FromSqlite(rc, db_, text);
  return absl::OkStatus();
}

absl::StatusOr<Statement> Database::Prepare(absl::string_view sql) {
  sqlite3_stmt* stmt = nullptr;
  const int rc = sqlite3_prepare_v3(db_, sql.data(), static_cast<int>(sql.size()),
                                    SQLITE_PREPARE_PERSISTENT, &stmt, nullptr);
  if (rc != SQLITE_OK) return FromSqlite(rc, db_, sql);
  if (stmt == nullptr) return absl::InvalidArgumentError(absl::StrCat("empty SQL: ", sql));
  return Statement(db_, stmt);
}

absl::StatusOr<int64_t> Database::QueryInt(absl::string_view sql) {
  absl::StatusOr<Statement> stmt = Prepare(sql);
  if (!stmt.ok()) return stmt.status();
  absl::StatusOr<bool> row = stmt->Step();
  if (!row.ok()) return row.status();
  if (!*row) return absl::NotFoundError(absl::StrCat("no row: ", sql));
  return stmt->ColumnInt(0);
}

absl::StatusOr<std::string> Database::QueryText(absl::string_view sql) {
  absl::StatusOr<Statement> stmt = Prepare(sql);
  if (!stmt.ok()) return stmt.status();
  absl::StatusOr<bool> row = stmt->Step();
  if (!row.ok()) return row.status();
  if (!*row) return absl::NotFoundError(absl::StrCat("no row: ", sql));
  return std::string(stmt->ColumnText(0));
}

absl::StatusOr<uint64_t> Database::BackupTo(const std::string& path) {
  sqlite3* dest = nullptr;
  int rc =
      sqlite3_open_v2(path.c_str(), &dest,
                      SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX, nullptr);
  if (rc != SQLITE_OK) {
    absl::Status status = FromSqlite(rc, dest, absl::StrCat("cannot create backup ", path));
    sqlite3_close_v2(dest);
    return status;
  }
  sqlite3_backup* backup = sqlite3_backup_init(dest, "main", db_, "main");
  if (backup == nullptr) {
    absl::Status status = FromSqlite(sqlite3_errcode(dest), dest, "backup init");
    sqlite3_close_v2(dest);
    return status;
  }
  // -1: every page in one step, so the copy is one consistent snapshot.
  rc = sqlite3_backup_step(backup, -1);
  const int finish = sqlite3_backup_finish(backup);
  if (rc != SQLITE_DONE) {
    absl::Status status = FromSqlite(rc, dest, absl::StrCat("backup to ", path));
    sqlite3_close_v2(dest);
    return status;
  }
  if (finish != SQLITE_OK) {
    absl::Status status = FromSqlite(finish, dest, absl::StrCat("backup to ", path));
    sqlite3_close_v2(dest);
    return status;
  }
  rc = sqlite3_close(dest);
  if (rc != SQLITE_OK) return FromSqlite(rc, nullptr, absl::StrCat("closing backup ", path));
  struct stat st;
  if (::stat(path.c_str(), &st) != 0) {
    return absl::InternalError(absl::StrCat("backup written but cannot stat ", path));
  }
  return static_cast<uint64_t>(st.st_size);
}

// --- Transaction ---

absl::StatusOr<Transaction> Transaction::Begin(Database& db, Mode mode) {
  absl::Status status = db.Exec(mode == Mode::kImmediate ? "BEGIN IMMEDIATE" : "BEGIN DEFERRED");
  if (!status.ok()) return status;
  return Transaction(&db);
}

Transaction::~Transaction() {
  if (db_ != nullptr) db_->Exec("ROLLBACK").IgnoreError();
}

absl::Status Transaction::Commit() {
  Database* db = db_;
  db_ = nullptr;
  absl::Status status = db->Exec("COMMIT");
  if (!status.ok()) {
    // A failed COMMIT can leave the transaction open (SQLITE_BUSY) or roll
    // it back itself (SQLITE_FULL, IOERR); ROLLBACK is right in both cases
    // and harmlessly fails in the second.
    db->Exec("ROLLBACK").IgnoreError();
  }
  return status;
}

}  // namespace ccbeta::store
