#include "server/store/sqlite.h"

#include <sqlite3.h>

#include <sys/stat.h>

#include "absl/strings/str_cat.h"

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
  return BindResult(sqlite3_bind_blob64(stmt_, index + 1,
                                        value.empty() ? &kEmpty : value.data(), value.size(),
                                        SQLITE_TRANSIENT),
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

bool Statement::ColumnIsNumber(int index) const {
  const int type = sqlite3_column_type(stmt_, index);
  return type == SQLITE_INTEGER || type == SQLITE_FLOAT;
}

// --- Database ---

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
    return absl::PermissionDeniedError(absl::StrCat(
        path, " can only be read by this process (its permissions or attributes): the "
              "server must be able to write its database"));
  }
  sqlite3_extended_result_codes(db, 1);
  sqlite3_busy_timeout(db, options.busy_timeout_ms);
  return std::unique_ptr<Database>(new Database(db, path));
}

Database::~Database() { sqlite3_close_v2(db_); }

void Database::CheckpointOnClose(bool on) {
  sqlite3_db_config(db_, SQLITE_DBCONFIG_NO_CKPT_ON_CLOSE, on ? 0 : 1, nullptr);
}

void Database::CheckpointAfter(int pages) {
  checkpoint_pages_ = pages;
  sqlite3_wal_hook(db_, &Database::AfterCommit, this);
}

int Database::AfterCommit(void* self, sqlite3* db, const char* name, int pages) {
  Database* d = static_cast<Database*>(self);
  if (pages < d->checkpoint_pages_) return SQLITE_OK;
  const int rc = sqlite3_wal_checkpoint_v2(db, name, SQLITE_CHECKPOINT_PASSIVE, nullptr, nullptr);
  const int code = rc & 0xff;
  if (code != SQLITE_OK && code != SQLITE_BUSY && code != SQLITE_LOCKED && code != SQLITE_FULL &&
      d->checkpoint_error_.ok()) {
    d->checkpoint_error_ = FromSqlite(rc, db, "checkpointing the write-ahead log");
  }
  // An error returned here would fail the COMMIT that has already happened.
  return SQLITE_OK;
}

absl::Status Database::TakeCheckpointError() {
  absl::Status error = std::move(checkpoint_error_);
  checkpoint_error_ = absl::OkStatus();
  return error;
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
  int rc = sqlite3_open_v2(path.c_str(), &dest,
                           SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX,
                           nullptr);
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
  absl::Status status =
      db.Exec(mode == Mode::kImmediate ? "BEGIN IMMEDIATE" : "BEGIN DEFERRED");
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
