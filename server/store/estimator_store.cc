#include "server/store/estimator_store.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>
#include <map>
#include <string>
#include <vector>

#include "absl/container/flat_hash_map.h"
#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "base/status_macros.h"
#include "base/utf8.h"

namespace ccbeta::store {
namespace {

static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__,
              "chunks are stored as the in-memory bytes of EntryState: little-endian only");

constexpr int64_t kApplicationId = 0x63634254;  // "ccBT"

constexpr const char* kSchemaV1 = R"sql(
CREATE TABLE tables(
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  name TEXT NOT NULL UNIQUE,
  shape TEXT NOT NULL,
  rule TEXT NOT NULL,
  k REAL, min_beta REAL, max_beta REAL, normalisation TEXT, weighting TEXT,
  beta REAL,
  initial_estimate REAL NOT NULL,
  description TEXT NOT NULL,
  total_updates INTEGER NOT NULL
);
CREATE TABLE chunks(key INTEGER PRIMARY KEY, data BLOB NOT NULL);
CREATE TABLE producers(producer_id TEXT PRIMARY KEY, last_seq INTEGER NOT NULL) WITHOUT ROWID;
)sql";

// Version 2: the parameters of the rules other than ccbeta, fixed and
// reducing, as "name=value;..." with every value printed to round-trip.
constexpr const char* kSchemaV2 = "ALTER TABLE tables ADD COLUMN params TEXT;";

// Version 3: when each producer's last batch was committed (Unix seconds;
// NULL in rows older than the column: counted from the load), for the
// producers' expiry.
constexpr const char* kSchemaV3 = "ALTER TABLE producers ADD COLUMN last_active INTEGER;";

// Version 4: the entry log (see the header).
constexpr const char* kSchemaV4 = R"sql(
CREATE TABLE log(id INTEGER PRIMARY KEY AUTOINCREMENT, table_id INTEGER NOT NULL,
                 data BLOB NOT NULL);
CREATE TABLE fold(id INTEGER PRIMARY KEY CHECK(id = 0), table_id INTEGER NOT NULL,
                  chunk INTEGER NOT NULL);
ALTER TABLE tables ADD COLUMN log_from INTEGER NOT NULL DEFAULT 0;
ALTER TABLE chunks ADD COLUMN log_from INTEGER NOT NULL DEFAULT 0;
)sql";

// A log record: an entry's key (8 bytes) and state (64), unpadded.
constexpr size_t kLogRecordBytes = sizeof(uint64_t) + sizeof(EntryState);
static_assert(kLogRecordBytes == 72, "log records are 72 bytes");
using LogRecord = std::pair<uint64_t, EntryState>;

// Records per log row (1.1 MiB): a commit writes few rows, and a row stays
// far below SQLite's blob limit.
constexpr size_t kLogRowRecords = 16384;
// Each cut folds its own records' share (`fold_per_change`); beyond that, a
// debt (a burst past the log's bound) is paid at most this many chunks a
// commit (4 MiB), idle commits too (`upkeep_owed`), so that no commit waits
// long for it. A debt-only pace, a cap of twice the last commit's share,
// made a large commit fold a large slice and the next commit larger still:
// lag p50 1.8 s at 1M updates/s into 16M entries; a fixed cap let the log
// grow without bound under a load faster than the disk (3.2 times the
// entries after 25 s).
constexpr uint32_t kMaxFoldChunks = 1024;
// Records of old rows deleted per commit at least (else twice what it logs).
constexpr uint64_t kMinTrimRecords = 65536;
// No log id or log_from ccbetad writes comes near this (2^62 rows, at a
// million commits a second, would take 146,000 years): a file holding one
// was altered, and ids counted on from it would run past int64's end.
constexpr int64_t kMaxLogId = int64_t{1} << 62;
// A writer that loads a log with ids past this renumbers it (`RenumberLog`),
// so that no file it accepted makes it count on to ids it would refuse.
constexpr int64_t kRenumberLogFrom = int64_t{1} << 61;

// The log's rows renumbered 1, 2, ... in order, every log_from to the new id
// of the first row at or after it (past the last: the next id), and the
// sequence to the last: the same records apply to every chunk.
constexpr const char* kRenumberLog = R"sql(
CREATE TEMP TABLE renumber(old INTEGER PRIMARY KEY, new INTEGER NOT NULL);
INSERT INTO renumber SELECT id, row_number() OVER (ORDER BY id) FROM log;
UPDATE tables SET log_from = coalesce(
    (SELECT new FROM renumber WHERE old >= tables.log_from ORDER BY old LIMIT 1),
    (SELECT count(*) FROM renumber) + 1);
UPDATE chunks SET log_from = coalesce(
    (SELECT new FROM renumber WHERE old >= chunks.log_from ORDER BY old LIMIT 1),
    (SELECT count(*) FROM renumber) + 1);
UPDATE log SET id = -(SELECT new FROM renumber WHERE old = log.id);
UPDATE log SET id = -id;
UPDATE sqlite_sequence SET seq = (SELECT count(*) FROM renumber) WHERE name = 'log';
DROP TABLE renumber;
)sql";

// What loading learns of a table for the log's replay: per chunk, the
// smallest log id that applies to it.
struct LoadedTable {
  int64_t log_from = 0;
  std::vector<int64_t> chunk_from;
  bool readable = false;
};
struct LoadedTables {
  absl::flat_hash_map<uint64_t, LoadedTable> tables;
  // The largest log_from stored. Above the next log id (only in an altered
  // file: the sequence set back, a log_from raised) it would have new
  // records skipped at the next load, so it is stored as the next id.
  int64_t max_from = 0;
};

// A stored log_from as it applies: one below every id (negative: only an
// altered file has one) applies to every record, like 0; `max_from` takes
// it.
int64_t LogFrom(int64_t from, LoadedTables& loaded) {
  from = std::max<int64_t>(from, 0);
  loaded.max_from = std::max(loaded.max_from, from);
  return from;
}

std::string FormatParams(const NamedParams& params) {
  return absl::StrJoin(params, ";", [](std::string* out, const auto& p) {
    absl::StrAppend(out, p.first, "=", absl::StrFormat("%.17g", p.second));
  });
}

absl::StatusOr<NamedParams> ParseParams(absl::string_view text) {
  NamedParams params;
  if (text.empty()) return params;
  for (absl::string_view item : absl::StrSplit(text, ';')) {
    std::pair<absl::string_view, absl::string_view> kv =
        absl::StrSplit(item, absl::MaxSplits('=', 1));
    double value = 0;
    if (kv.first.empty() || !absl::SimpleAtod(kv.second, &value)) {
      return absl::DataLossError(absl::StrCat("bad rule parameter \"", item, "\""));
    }
    params.emplace_back(std::string(kv.first), value);
  }
  return params;
}

int64_t ChunkKey(uint64_t table_id, uint32_t chunk) {
  return static_cast<int64_t>((table_id << 32) | chunk);
}

absl::Status Refuse(const std::string& path, absl::string_view why) {
  return absl::FailedPreconditionError(
      absl::StrCat("refusing to use ", path, ": ", why, " (the file was not changed)"));
}

// SQLite's quick_check of the file at `path`, as a refusal.
absl::Status QuickCheck(Database& db, const std::string& path) {
  absl::StatusOr<std::string> check = db.QueryText("PRAGMA quick_check");
  if (absl::IsDataLoss(check.status())) {
    return Refuse(path, absl::StrCat("it is corrupt: ", check.status().message()));
  }
  // Not the file's fault, and not to be called so. A link or a folder at
  // the name of its log or index beside it: refused (exit 2).
  if (absl::IsNotFound(check.status()) || absl::IsPermissionDenied(check.status())) {
    return Refuse(path, absl::StrCat("it could not be opened with its write-ahead log and index "
                                     "beside it: ",
                                     check.status().message()));
  }
  // A full disk (SQLite's shared-memory index takes a block) or a failing
  // one: room may come back, so this start fails as one a restart may mend
  // (exit 1, which systemd restarts).
  if (!check.ok()) {
    return absl::InternalError(absl::StrCat("cannot read ", path, ": ", check.status().message(),
                                            " (a full or failing disk?); the file was not changed"));
  }
  if (*check != "ok") return Refuse(path, absl::StrCat("quick_check says: ", *check));
  return absl::OkStatus();
}

// The first 16 bytes of every SQLite 3 database.
bool LooksLikeSqlite(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  char header[16] = {};
  in.read(header, sizeof header);
  return in.gcount() == sizeof header && std::memcmp(header, "SQLite format 3", 16) == 0;
}

absl::Status BindRule(Statement& s, const StepSizeRule& rule) {
  CCBETA_RETURN_IF_ERROR(s.BindText(3, RuleName(rule)));
  if (const auto* cc = std::get_if<CcBetaRule>(&rule)) {
    const CcBetaRule::Params& p = cc->params();
    CCBETA_RETURN_IF_ERROR(s.BindDouble(4, p.k));
    CCBETA_RETURN_IF_ERROR(s.BindDouble(5, p.min_beta));
    CCBETA_RETURN_IF_ERROR(s.BindDouble(6, p.max_beta));
    CCBETA_RETURN_IF_ERROR(
        s.BindText(7, p.normalisation == CcBetaRule::Normalisation::kSign ? "sign" : "raw"));
    CCBETA_RETURN_IF_ERROR(s.BindText(8, p.weighting == CcBetaRule::Weighting::kCc ? "cc" : "cc2"));
  } else if (const auto* fixed = std::get_if<FixedRule>(&rule)) {
    CCBETA_RETURN_IF_ERROR(s.BindDouble(9, fixed->beta()));
  } else if (!std::holds_alternative<ReducingRule>(rule)) {
    CCBETA_RETURN_IF_ERROR(s.BindText(12, FormatParams(RuleParams(rule))));
  }
  return absl::OkStatus();
}

// Columns as in `SELECT id, name, shape, rule, k, min_beta, max_beta,
// normalisation, weighting, beta, initial_estimate, description, total_updates,
// params`.
absl::StatusOr<TableConfig> ReadConfig(const Statement& row) {
  TableConfig config;
  config.name = std::string(row.ColumnText(1));
  for (absl::string_view dim : absl::StrSplit(row.ColumnText(2), ',')) {
    uint32_t d = 0;
    if (!absl::SimpleAtoi(dim, &d)) {
      return absl::DataLossError(absl::StrCat("table \"", config.name, "\" has a bad shape"));
    }
    config.shape.push_back(d);
  }
  const absl::string_view rule = row.ColumnText(3);
  // A parameter stored as text or NULL read as 0: another rule than the
  // table's (the outsider's k = NULL made k = 0).
  auto numbers = [&row, &config](std::initializer_list<int> columns) -> absl::Status {
    for (int c : columns) {
      if (!row.ColumnIsNumber(c)) {
        return absl::DataLossError(
            absl::StrCat("table \"", config.name, "\" has a parameter that is not a number"));
      }
    }
    return absl::OkStatus();
  };
  CCBETA_RETURN_IF_ERROR(numbers({10}));
  if (rule == CcBetaRule::kName) {
    CCBETA_RETURN_IF_ERROR(numbers({4, 5, 6}));
    const absl::string_view normalisation = row.ColumnText(7), weighting = row.ColumnText(8);
    if ((normalisation != "raw" && normalisation != "sign") ||
        (weighting != "cc" && weighting != "cc2")) {
      return absl::DataLossError(
          absl::StrCat("table \"", config.name, "\" has a bad normalisation or weighting"));
    }
    CcBetaRule::Params p;
    p.k = row.ColumnDouble(4);
    p.min_beta = row.ColumnDouble(5);
    p.max_beta = row.ColumnDouble(6);
    p.normalisation = row.ColumnText(7) == "raw" ? CcBetaRule::Normalisation::kRaw
                                                 : CcBetaRule::Normalisation::kSign;
    p.weighting =
        row.ColumnText(8) == "cc2" ? CcBetaRule::Weighting::kCc2 : CcBetaRule::Weighting::kCc;
    absl::StatusOr<CcBetaRule> r = CcBetaRule::Create(p);
    if (!r.ok()) return absl::DataLossError(r.status().message());
    config.rule = *r;
  } else if (rule == FixedRule::kName) {
    CCBETA_RETURN_IF_ERROR(numbers({9}));
    absl::StatusOr<FixedRule> r = FixedRule::Create(row.ColumnDouble(9));
    if (!r.ok()) return absl::DataLossError(r.status().message());
    config.rule = *r;
  } else if (rule == ReducingRule::kName) {
    config.rule = *ReducingRule::Create();
  } else {
    absl::StatusOr<NamedParams> params = ParseParams(row.ColumnText(13));
    absl::StatusOr<StepSizeRule> r = params.ok() ? MakeParamRule(rule, *params) : params.status();
    if (!r.ok()) {
      return absl::DataLossError(
          absl::StrCat("table \"", config.name, "\": ", r.status().message()));
    }
    config.rule = *r;
  }
  config.initial_estimate = row.ColumnDouble(10);
  config.description = std::string(row.ColumnText(11));
  return config;
}

// Migrations, one transaction each, from the stored version up to `target`.
absl::Status Migrate(Database& db, int64_t version, int64_t target) {
  const char* const steps[] = {kSchemaV1, kSchemaV2, kSchemaV3, kSchemaV4};
  static_assert(std::size(steps) == kSchemaVersion, "a migration to every version");
  for (int64_t to = version + 1; to <= target; ++to) {
    CCBETA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(db));
    CCBETA_RETURN_IF_ERROR(db.Exec(steps[to - 1]));
    if (to == 1) {
      CCBETA_RETURN_IF_ERROR(db.Exec(absl::StrCat("PRAGMA application_id=", kApplicationId)));
    }
    CCBETA_RETURN_IF_ERROR(db.Exec(absl::StrCat("PRAGMA user_version=", to)));
    CCBETA_RETURN_IF_ERROR(tx.Commit());
  }
  return absl::OkStatus();
}

// Every column ("table.column") of `db`'s tables named in `names` (empty:
// every table), and every
// index and trigger on them ("index NAME", "trigger NAME"): sorted, in lower
// case (SQLite's names are not case-sensitive).
absl::StatusOr<std::vector<std::string>> TableColumns(Database& db,
                                                      const std::vector<std::string>& names) {
  CCBETA_ASSIGN_OR_RETURN(
      Statement columns,
      db.Prepare("SELECT lower(m.name), lower(m.name) || '.' || lower(p.name) "
                 "FROM sqlite_schema AS m, pragma_table_info(m.name) AS p WHERE m.type = 'table' "
                 "UNION ALL SELECT lower(tbl_name), type || ' ' || lower(name) FROM sqlite_schema "
                 "WHERE type IN ('index', 'trigger')"));
  std::vector<std::string> found;
  while (true) {
    CCBETA_ASSIGN_OR_RETURN(bool row, columns.Step());
    if (!row) break;
    const std::string table(columns.ColumnText(0));
    if (!names.empty() && std::find(names.begin(), names.end(), table) == names.end()) continue;
    found.emplace_back(columns.ColumnText(1));
  }
  std::sort(found.begin(), found.end());
  return found;
}

bool WordChar(char c) { return absl::ascii_isalnum(static_cast<unsigned char>(c)) || c == '_'; }

// The statement each table of `db` was made by, as SQLite keeps it (ALTER
// TABLE ADD COLUMN edits it), by name: in lower case, white space between
// two words one space and elsewhere none, as neither changes what it means
// here (there is no string literal in them). White space between words
// stays: "INTEGER PRIMARY KEY" made "INTEGERPRIMARY KEY" is a column type,
// and no key.
absl::StatusOr<std::map<std::string, std::string>> TableSql(Database& db) {
  CCBETA_ASSIGN_OR_RETURN(
      Statement tables,
      db.Prepare("SELECT lower(name), lower(sql) FROM sqlite_schema WHERE type = 'table'"));
  std::map<std::string, std::string> sql;
  while (true) {
    CCBETA_ASSIGN_OR_RETURN(bool row, tables.Step());
    if (!row) break;
    std::string text;
    bool space = false;
    for (char c : tables.ColumnText(1)) {
      if (c == ' ' || c == '\t' || c == '\n' || c == '\r') {
        space = true;
        continue;
      }
      if (space && !text.empty() && WordChar(text.back()) && WordChar(c)) text += ' ';
      space = false;
      text += c;
    }
    sql.emplace(tables.ColumnText(0), std::move(text));
  }
  return sql;
}

// Whether the file's ccbeta tables, their columns, indexes and triggers are
// exactly those of schema `version` (tables and views of its own are the
// file's business), checked against the migrations run in memory. A trigger
// could change what a commit writes (one deleting each log row lost
// acknowledged updates), an index make commits fail (UNIQUE on a log
// column: exit 3 at every restart). A file whose version was set back
// or whose tables were dropped or altered failed later, in a migration or
// at the first commit, as an unexpected error (exit 1, then a restart loop).
// Each table's statement must be the migrations' too, word for word (their
// text has not changed since version 1): a constraint written into it
// (with writable_schema) that a commit breaks made every commit fail, exit 3.
absl::Status CheckSchema(Database& db, int64_t version) {
  // One model, migrated to `version` (what the file must have), then on to
  // the newest (every table name ccbeta uses).
  CCBETA_ASSIGN_OR_RETURN(std::unique_ptr<Database> model, Database::Open(":memory:", {}));
  CCBETA_RETURN_IF_ERROR(Migrate(*model, 0, version));
  CCBETA_ASSIGN_OR_RETURN(std::vector<std::string> want, TableColumns(*model, {}));
  CCBETA_ASSIGN_OR_RETURN(const auto want_sql, TableSql(*model));
  CCBETA_RETURN_IF_ERROR(Migrate(*model, version, kSchemaVersion));
  std::vector<std::string> names;
  {
    CCBETA_ASSIGN_OR_RETURN(
        Statement tables,
        model->Prepare("SELECT lower(name) FROM sqlite_schema WHERE type = 'table' ORDER BY 1"));
    while (true) {
      CCBETA_ASSIGN_OR_RETURN(bool row, tables.Step());
      if (!row) break;
      names.emplace_back(tables.ColumnText(0));
    }
  }
  CCBETA_ASSIGN_OR_RETURN(const std::vector<std::string> have, TableColumns(db, names));
  if (have == want) {
    CCBETA_ASSIGN_OR_RETURN(const auto have_sql, TableSql(db));
    std::vector<std::string> changed;
    for (const auto& [name, sql] : want_sql) {
      const auto it = have_sql.find(name);
      if (it == have_sql.end() || it->second != sql) changed.push_back(name);
    }
    if (changed.empty()) return absl::OkStatus();
    return absl::FailedPreconditionError(
        absl::StrCat("the definition of its table", changed.size() > 1 ? "s " : " ",
                     absl::StrJoin(changed, ", "), " is not that of its schema version ", version,
                     " (a constraint added?); it was altered"));
  }
  std::vector<std::string> missing, extra;
  std::set_difference(want.begin(), want.end(), have.begin(), have.end(),
                      std::back_inserter(missing));
  std::set_difference(have.begin(), have.end(), want.begin(), want.end(),
                      std::back_inserter(extra));
  return absl::FailedPreconditionError(
      absl::StrCat("its tables are not those of its schema version ", version,
                   missing.empty() ? "" : absl::StrCat(": lacking ", absl::StrJoin(missing, ", ")),
                   extra.empty() ? "" : absl::StrCat(": with ", absl::StrJoin(extra, ", "), " too"),
                   "; it was altered"));
}

// Whether the ids that key the file's rows are in range: table ids (a
// chunk's key is id << 32 | chunk, so one of 2^32 would be another table's)
// and log ids (counted on from the largest; near int64's end they wrapped).
absl::Status CheckIds(Database& db, int64_t version) {
  if (version < 1) return absl::OkStatus();
  auto range = [&db](absl::string_view what, absl::string_view sql, int64_t low,
                     int64_t high) -> absl::Status {
    CCBETA_ASSIGN_OR_RETURN(Statement s, db.Prepare(sql));
    CCBETA_ASSIGN_OR_RETURN(bool row, s.Step());
    for (int i = 0; row && i < 2; ++i) {
      if (s.ColumnIsNull(i)) continue;
      const int64_t v = s.ColumnInt(i);
      if (v < low || v > high) {
        return absl::FailedPreconditionError(absl::StrCat(what, " ", v, " is out of range (", low,
                                                          " to ", high, "): it was altered"));
      }
    }
    return absl::OkStatus();
  };
  const int64_t last_table = static_cast<int64_t>(kTableIdLimit) - 1;
  CCBETA_RETURN_IF_ERROR(
      range("its table id", "SELECT min(id), max(id) FROM tables", 1, last_table));
  CCBETA_RETURN_IF_ERROR(range("its tables' id sequence",
                               "SELECT seq, seq FROM sqlite_sequence WHERE name = 'tables'", 0,
                               last_table));
  if (version < 4) return absl::OkStatus();
  CCBETA_RETURN_IF_ERROR(
      range("its entry log's row id", "SELECT min(id), max(id) FROM log", 1, kMaxLogId - 1));
  return range("its entry log's sequence",
               "SELECT seq, seq FROM sqlite_sequence WHERE name = 'log'", 0, kMaxLogId - 1);
}

}  // namespace

void EstimatorStore::RemoveFiles(const std::string& path) {
  for (const char* suffix : {"", "-wal", "-shm", ".lock"}) ::unlink((path + suffix).c_str());
}

absl::StatusOr<EstimatorStore::Synchronous> EstimatorStore::ParseSynchronous(
    absl::string_view name) {
  if (name == "off") return Synchronous::kOff;
  if (name == "normal") return Synchronous::kNormal;
  if (name == "full") return Synchronous::kFull;
  return absl::InvalidArgumentError(
      absl::StrCat("synchronous must be off, normal or full, got \"", name, "\""));
}

absl::StatusOr<std::string> EstimatorStore::SynchronousMode() {
  CCBETA_ASSIGN_OR_RETURN(int64_t mode, db_->QueryInt("PRAGMA synchronous"));
  switch (mode) {
    case 0:
      return std::string("off");
    case 1:
      return std::string("normal");
    case 2:
      return std::string("full");
    case 3:
      return std::string("extra");
  }
  return absl::InternalError(absl::StrCat("SQLite reports synchronous mode ", mode));
}

absl::StatusOr<std::unique_ptr<EstimatorStore>> EstimatorStore::Open(const Options& options) {
  const std::string& path = options.path;
  struct stat st;
  const bool exists = ::stat(path.c_str(), &st) == 0;
  if (exists && st.st_size > 0 && !LooksLikeSqlite(path)) {
    return Refuse(path, "it is not an SQLite database");
  }
  if (options.read_only && !exists) {
    return absl::NotFoundError(absl::StrCat("no database at ", path));
  }
  // Before SQLite opens the file: a second writer must not even create it.
  std::unique_ptr<DatabaseLock> lock;
  if (!options.read_only) {
    CCBETA_ASSIGN_OR_RETURN(lock, DatabaseLock::Acquire(path));
  }
  Database::Options db_options;
  db_options.read_only = options.read_only;
  db_options.create = !options.read_only;
  // Read-only with no write-ahead log present (no server running, or it
  // stopped cleanly): open immutable, so not even a -shm file appears. With a
  // log present its content is needed, and SQLite reads it.
  struct stat wal;
  db_options.immutable = options.read_only && ::stat((path + "-wal").c_str(), &wal) != 0;
  CCBETA_ASSIGN_OR_RETURN(std::unique_ptr<Database> db, Database::Open(path, db_options));

  // Read-only checks first: nothing is written to a file we end up refusing,
  // not even its write-ahead log copied in at close (until it has loaded).
  db->CheckpointOnClose(false);
  if (exists && st.st_size > 0) {
    CCBETA_RETURN_IF_ERROR(QuickCheck(*db, path));
  }
  CCBETA_ASSIGN_OR_RETURN(int64_t app_id, db->QueryInt("PRAGMA application_id"));
  CCBETA_ASSIGN_OR_RETURN(int64_t version, db->QueryInt("PRAGMA user_version"));
  CCBETA_ASSIGN_OR_RETURN(int64_t objects, db->QueryInt("SELECT count(*) FROM sqlite_schema"));
  if (app_id != kApplicationId && (app_id != 0 || objects != 0)) {
    return Refuse(path, "it is an SQLite database, but not a ccbeta one");
  }
  if (version > kSchemaVersion) {
    return Refuse(path, absl::StrCat("its schema version ", version,
                                     " is newer than this ccbetad's (", kSchemaVersion, ")"));
  }

  if (absl::Status schema = CheckSchema(*db, version); !schema.ok()) {
    return Refuse(path, schema.message());
  }
  if (absl::Status ids = CheckIds(*db, version); !ids.ok()) return Refuse(path, ids.message());

  if (options.read_only) {
    if (version != kSchemaVersion) {
      return Refuse(path, absl::StrCat("its schema version is ", version, ", not ", kSchemaVersion,
                                       "; open it once with this ccbetad to migrate it"));
    }
    return std::unique_ptr<EstimatorStore>(
        new EstimatorStore(nullptr, std::move(db), options.min_log_records));
  }
  if (!exists || st.st_size == 0) {
    // Before the first table is written: the page size is the file's for good.
    CCBETA_RETURN_IF_ERROR(db->Exec(absl::StrCat("PRAGMA page_size=", options.page_size)));
  }
  CCBETA_RETURN_IF_ERROR(db->Exec("PRAGMA journal_mode=WAL"));
  const char* sync = options.synchronous == Synchronous::kFull     ? "FULL"
                     : options.synchronous == Synchronous::kNormal ? "NORMAL"
                                                                   : "OFF";
  CCBETA_RETURN_IF_ERROR(db->Exec(absl::StrCat("PRAGMA synchronous=", sync)));

  CCBETA_RETURN_IF_ERROR(Migrate(*db, version, kSchemaVersion));

  std::unique_ptr<EstimatorStore> store(new EstimatorStore(
      std::move(lock), std::move(db), std::max<uint64_t>(1, options.min_log_records)));
  CCBETA_RETURN_IF_ERROR(store->Prepare());
  return store;
}

absl::Status EstimatorStore::Prepare() {
  auto prepare = [this](std::optional<Statement>& slot, absl::string_view sql) -> absl::Status {
    CCBETA_ASSIGN_OR_RETURN(Statement s, db_->Prepare(sql));
    slot.emplace(std::move(s));
    return absl::OkStatus();
  };
  CCBETA_RETURN_IF_ERROR(
      prepare(insert_table_,
              "INSERT INTO tables(id, name, shape, rule, k, min_beta, max_beta, normalisation, "
              "weighting, beta, initial_estimate, description, total_updates, params, log_from) "
              "VALUES(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, 0, ?, ?)"));
  CCBETA_RETURN_IF_ERROR(prepare(delete_table_, "DELETE FROM tables WHERE id = ?"));
  CCBETA_RETURN_IF_ERROR(prepare(delete_chunks_, "DELETE FROM chunks WHERE key BETWEEN ? AND ?"));
  CCBETA_RETURN_IF_ERROR(
      prepare(reset_totals_, "UPDATE tables SET total_updates = 0, log_from = ? WHERE id = ?"));
  // An upsert, not INSERT OR REPLACE: a chunk already stored is overwritten
  // in place (same size), without freeing and reallocating its overflow
  // page; a full rewrite of 65,536 chunks took 1.8 s instead of 2.5 s.
  CCBETA_RETURN_IF_ERROR(prepare(put_chunk_,
                                 "INSERT INTO chunks(key, data, log_from) VALUES(?, ?, ?) "
                                 "ON CONFLICT(key) DO UPDATE SET data = excluded.data, "
                                 "log_from = excluded.log_from"));
  CCBETA_RETURN_IF_ERROR(prepare(set_totals_, "UPDATE tables SET total_updates = ? WHERE id = ?"));
  CCBETA_RETURN_IF_ERROR(
      prepare(put_producer_,
              "INSERT INTO producers(producer_id, last_seq, last_active) "
              "VALUES(?, ?, ?) ON CONFLICT(producer_id) DO UPDATE SET "
              "last_seq = excluded.last_seq, last_active = excluded.last_active"));
  CCBETA_RETURN_IF_ERROR(prepare(delete_producer_, "DELETE FROM producers WHERE producer_id = ?"));
  CCBETA_RETURN_IF_ERROR(prepare(put_log_, "INSERT INTO log(id, table_id, data) VALUES(?, ?, ?)"));
  CCBETA_RETURN_IF_ERROR(prepare(delete_log_, "DELETE FROM log WHERE id BETWEEN ? AND ?"));
  CCBETA_RETURN_IF_ERROR(prepare(put_fold_,
                                 "INSERT INTO fold(id, table_id, chunk) VALUES(0, ?, ?) "
                                 "ON CONFLICT(id) DO UPDATE SET table_id = excluded.table_id, "
                                 "chunk = excluded.chunk"));
  return LoadLogState();
}

absl::Status EstimatorStore::LoadLogState() {
  // AUTOINCREMENT: ids are never reused, the deleted rows' neither.
  CCBETA_ASSIGN_OR_RETURN(Statement seq,
                          db_->Prepare("SELECT seq FROM sqlite_sequence WHERE name = 'log'"));
  CCBETA_ASSIGN_OR_RETURN(bool row, seq.Step());
  // In range: `CheckIds` refused the file otherwise.
  next_log_id_ = (row ? seq.ColumnInt(0) : 0) + 1;
  // length() of a blob reads no overflow page: this is quick for any log.
  CCBETA_ASSIGN_OR_RETURN(Statement rows,
                          db_->Prepare("SELECT id, table_id, length(data) FROM log ORDER BY id"));
  log_rows_.clear();
  log_records_ = 0;
  while (true) {
    CCBETA_ASSIGN_OR_RETURN(bool more, rows.Step());
    if (!more) break;
    const int64_t id = rows.ColumnInt(0);
    const uint64_t records = static_cast<uint64_t>(rows.ColumnInt(2)) / kLogRecordBytes;
    log_rows_.push_back({id, static_cast<uint64_t>(rows.ColumnInt(1)), records});
    log_records_ += records;
    next_log_id_ = std::max(next_log_id_, id + 1);
  }
  CCBETA_ASSIGN_OR_RETURN(Statement fold,
                          db_->Prepare("SELECT table_id, chunk FROM fold WHERE id = 0"));
  CCBETA_ASSIGN_OR_RETURN(bool has_fold, fold.Step());
  if (has_fold) {
    fold_ = {static_cast<uint64_t>(fold.ColumnInt(0)), static_cast<uint32_t>(fold.ColumnInt(1))};
  }
  next_fold_ = fold_;
  // Until a sweep from here goes round, no chunk is known to hold more than
  // LoadInto finds.
  marks_.assign(1, {sweep_, fold_, next_log_id_ - 1});
  return absl::OkStatus();
}

namespace {

absl::Status LoadTables(Database& db, EstimatorRegistry& registry, LoadedTables& loaded) {
  CCBETA_ASSIGN_OR_RETURN(
      Statement tables,
      db.Prepare("SELECT id, name, shape, rule, k, min_beta, max_beta, normalisation, "
                 "weighting, beta, initial_estimate, description, total_updates, params, "
                 "log_from FROM tables ORDER BY id"));
  while (true) {
    CCBETA_ASSIGN_OR_RETURN(bool row, tables.Step());
    if (!row) break;
    // In range (1 to 2^32 - 1): `CheckIds` refused the file otherwise.
    const uint64_t id = static_cast<uint64_t>(tables.ColumnInt(0));
    LoadedTable& t = loaded.tables[id];
    t.log_from = tables.ColumnInt(14);
    if (const absl::string_view name = tables.ColumnText(1); !IsUtf8(name)) {
      // Listed, it failed every listing (a protobuf string is UTF-8).
      CCBETA_RETURN_IF_ERROR(registry.LoadUnreadableTable(
          id, absl::CHexEscape(name), "its stored name is not UTF-8: it was altered"));
      continue;
    }
    absl::StatusOr<TableConfig> config = ReadConfig(tables);
    if (!config.ok()) {
      // One table's row never keeps the others from loading.
      CCBETA_RETURN_IF_ERROR(registry.LoadUnreadableTable(
          id, std::string(tables.ColumnText(1)),
          absl::StrCat("its stored configuration cannot be read: ", config.status().message())));
      continue;
    }
    const int64_t total = tables.ColumnInt(12);
    CCBETA_RETURN_IF_ERROR(
        registry.LoadTable(id, *config, static_cast<uint64_t>(std::max(total, int64_t{0}))));
    if (total < 0 || total > kMaxLogId || !tables.ColumnIsInteger(12)) {
      // Counted on from there, it would wrap at the next updates.
      registry.LoadDamage(id, absl::StrCat("its total_updates ", tables.ColumnText(12),
                                           " is not an integer from 0 to 2^62: it was altered"));
    }
    if (!tables.ColumnIsInteger(14)) {
      // Text reads as 0: which records apply is not known.
      registry.LoadDamage(id, "its log_from is not an integer: it was altered");
      continue;
    }
    t.log_from = LogFrom(t.log_from, loaded);
    if (absl::StatusOr<uint64_t> entries = ShapeEntries(config->shape, UINT64_MAX); entries.ok()) {
      t.readable = true;
      t.chunk_from.assign((*entries + kChunkEntries - 1) >> kChunkShift, t.log_from);
    }
  }
  // AUTOINCREMENT remembers the largest id ever used, deleted tables too.
  CCBETA_ASSIGN_OR_RETURN(Statement seq,
                          db.Prepare("SELECT seq FROM sqlite_sequence WHERE name = 'tables'"));
  CCBETA_ASSIGN_OR_RETURN(bool row, seq.Step());
  if (row) registry.LoadNextTableId(static_cast<uint64_t>(seq.ColumnInt(0)) + 1);
  return absl::OkStatus();
}

absl::Status LoadChunks(Database& db, EstimatorRegistry& registry, LoadedTables& loaded) {
  CCBETA_ASSIGN_OR_RETURN(Statement chunks, db.Prepare("SELECT key, data, log_from FROM chunks"));
  std::vector<EntryState> states;
  while (true) {
    CCBETA_ASSIGN_OR_RETURN(bool row, chunks.Step());
    if (!row) break;
    const uint64_t key = static_cast<uint64_t>(chunks.ColumnInt(0));
    const uint32_t chunk = static_cast<uint32_t>(key & 0xffffffffu);
    absl::Span<const uint8_t> blob = chunks.ColumnBlob(1);
    // A blob of a size no chunk has loads as an empty chunk, which damages
    // its table (it fits no table).
    states.resize(blob.size() % sizeof(EntryState) == 0 ? blob.size() / sizeof(EntryState) : 0);
    if (!states.empty()) std::memcpy(states.data(), blob.data(), blob.size());
    registry.LoadChunk(key >> 32, chunk, states);
    auto t = loaded.tables.find(key >> 32);
    if (t == loaded.tables.end() || chunk >= t->second.chunk_from.size()) continue;
    if (!chunks.ColumnIsInteger(2)) {
      // Text read as 0 replayed older records over the chunk.
      registry.LoadDamage(key >> 32, absl::StrCat("its chunk ", chunk,
                                                  "'s log_from is not an integer: it was altered"));
      t->second.readable = false;
      continue;
    }
    t->second.chunk_from[chunk] = LogFrom(chunks.ColumnInt(2), loaded);
  }
  return absl::OkStatus();
}

// The log in id order over the chunks: each record that is not older than
// its chunk's (or table's) log_from.
absl::Status ReplayLog(Database& db, EstimatorRegistry& registry, const LoadedTables& loaded) {
  CCBETA_ASSIGN_OR_RETURN(Statement log,
                          db.Prepare("SELECT id, table_id, data FROM log ORDER BY id"));
  std::vector<LogRecord> records;
  while (true) {
    CCBETA_ASSIGN_OR_RETURN(bool row, log.Step());
    if (!row) break;
    const int64_t id = log.ColumnInt(0);
    if (!log.ColumnIsInteger(1)) {
      // Text read as a number ('2abc' as 2) replayed one table's records
      // into another; whose they are cannot be known.
      return absl::DataLossError(
          absl::StrCat("its log row ", id, "'s table id is not an integer: the file was altered"));
    }
    const uint64_t table_id = static_cast<uint64_t>(log.ColumnInt(1));
    auto t = loaded.tables.find(table_id);
    // A deleted table's rows wait for their turn to be deleted.
    if (t == loaded.tables.end() || !t->second.readable || id < t->second.log_from) continue;
    absl::Span<const uint8_t> blob = log.ColumnBlob(2);
    // ccbetad writes none empty: a row of none (or NULL, or text of a
    // record's size) is an altered file's, and a record may be missing.
    if (!log.ColumnIsBlob(2) || blob.empty() || blob.size() % kLogRecordBytes != 0) {
      registry.LoadDamage(table_id, absl::StrCat("its log row ", id, " has a bad size or type"));
      continue;
    }
    const std::vector<int64_t>& from = t->second.chunk_from;
    records.clear();
    for (size_t at = 0; at < blob.size(); at += kLogRecordBytes) {
      uint64_t key;
      std::memcpy(&key, blob.data() + at, sizeof key);
      const uint64_t chunk = key >> kChunkShift;
      if (chunk < from.size() && id < from[chunk]) continue;  // in its chunk already
      records.emplace_back(key, EntryState{});
      std::memcpy(static_cast<void*>(&records.back().second), blob.data() + at + sizeof key,
                  sizeof(EntryState));
    }
    registry.LoadEntries(table_id, records);
  }
  return absl::OkStatus();
}

// Tables, chunks, the log and producers into `registry`, in one read
// transaction: a consistent snapshot while a server writes.
absl::Status LoadSnapshot(Database& db, EstimatorRegistry& registry, LoadedTables& loaded) {
  CCBETA_ASSIGN_OR_RETURN(Transaction snapshot,
                          Transaction::Begin(db, Transaction::Mode::kDeferred));
  CCBETA_RETURN_IF_ERROR(LoadTables(db, registry, loaded));
  CCBETA_RETURN_IF_ERROR(LoadChunks(db, registry, loaded));
  CCBETA_RETURN_IF_ERROR(ReplayLog(db, registry, loaded));
  CCBETA_ASSIGN_OR_RETURN(Statement producers,
                          db.Prepare("SELECT producer_id, last_seq, last_active FROM producers"));
  while (true) {
    CCBETA_ASSIGN_OR_RETURN(bool row, producers.Step());
    if (!row) break;
    if (!producers.ColumnIsInteger(1)) {
      // Read as 0, the producer's earlier batches would be applied again.
      return absl::DataLossError(
          absl::StrCat("producer \"", absl::CHexEscape(producers.ColumnText(0)),
                       "\"'s last_seq is not an integer: the file was altered"));
    }
    registry.LoadProducer(producers.ColumnText(0), static_cast<uint64_t>(producers.ColumnInt(1)),
                          producers.ColumnIsNull(2)
                              ? absl::InfinitePast()
                              : absl::FromUnixSeconds(producers.ColumnInt(2)));
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status EstimatorStore::LoadInto(EstimatorRegistry& registry) {
  // Log ids near their end (only an altered file has them: ccbetad writes a
  // few a commit, 2^61 in 73,000 years at a thousand a second) would be
  // counted on to ids the next start refuses.
  if (next_log_id_ > kRenumberLogFrom && insert_table_.has_value()) {
    CCBETA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*db_));
    CCBETA_RETURN_IF_ERROR(db_->Exec(kRenumberLog));
    CCBETA_RETURN_IF_ERROR(tx.Commit());
    CCBETA_RETURN_IF_ERROR(LoadLogState());
  }
  LoadedTables loaded;
  CCBETA_RETURN_IF_ERROR(LoadSnapshot(*db_, registry, loaded));
  // A log_from above every log id applies to no record the log holds, and
  // neither does the next id: stored as the next id it means the same for
  // every record there is, and new records are never older than it.
  // (Raising the next id to it instead counted on from an altered 2^62 - 10
  // to ids the next start refused.)
  if (loaded.max_from > next_log_id_ && insert_table_.has_value()) {
    CCBETA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*db_));
    for (const char* sql : {"UPDATE tables SET log_from = ?1 WHERE log_from > ?1",
                            "UPDATE chunks SET log_from = ?1 WHERE log_from > ?1"}) {
      CCBETA_ASSIGN_OR_RETURN(Statement clamp, db_->Prepare(sql));
      CCBETA_RETURN_IF_ERROR(clamp.BindInt(0, next_log_id_));
      CCBETA_RETURN_IF_ERROR(clamp.Run());
    }
    CCBETA_RETURN_IF_ERROR(tx.Commit());
  }
  // Rows older than every chunk of every whole table are dead; a damaged
  // table's are kept.
  kept_tables_.clear();
  for (const TableInfo& info : registry.ListTables()) {
    if (!info.damage.empty()) kept_tables_.insert(info.id);
  }
  int64_t oldest = next_log_id_;
  for (const auto& [id, t] : loaded.tables) {
    if (kept_tables_.contains(id)) continue;
    for (int64_t from : t.chunk_from) oldest = std::min(oldest, from);
  }
  trim_to_ = std::max(trim_to_, oldest - 1);
  if (!insert_table_.has_value()) return absl::OkStatus();
  // Loaded whole: the write-ahead log may be copied in again, on closing
  // and off the commits' thread.
  db_->CheckpointOnClose(true);
  CCBETA_RETURN_IF_ERROR(db_->CheckpointInBackground(kLogBytes));
  PreallocateLogFor(registry.total_entries());
  return absl::OkStatus();
}

void EstimatorStore::PreallocateLogFor(uint64_t total_entries) {
  // Tables smaller than the log's file never fill it fast.
  if (log_preallocated_ || total_entries * sizeof(EntryState) < 2 * kLogBytes) return;
  log_preallocated_ = true;  // once a process: the file keeps its length
  // Not a reason to stop: the log grows as commits need it, as before.
  if (absl::Status log = db_->PreallocateLog(); !log.ok()) {
    std::fprintf(stderr, "ccbetad: %s; commits will make the log longer as they go\n",
                 std::string(log.message()).c_str());
  }
}

absl::Status EstimatorStore::Write(const EstimatorRegistry::Cut& cut) {
  if (!insert_table_.has_value()) {
    return absl::FailedPreconditionError("the store was opened read-only");
  }
  CCBETA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*db_));
  LogWrite w;
  w.first_id = w.next_id = next_log_id_;
  CCBETA_RETURN_IF_ERROR(WriteOps(cut, w));
  CCBETA_RETURN_IF_ERROR(WriteChunks(cut, w));
  CCBETA_RETURN_IF_ERROR(WriteTotalsAndProducers(cut));
  CCBETA_RETURN_IF_ERROR(TrimLog(w));
  if (w.folded > 0 || cut.fold_wrapped) {
    put_fold_->Reset();
    CCBETA_RETURN_IF_ERROR(put_fold_->BindInt(0, static_cast<int64_t>(next_fold_.table_id)));
    CCBETA_RETURN_IF_ERROR(put_fold_->BindInt(1, next_fold_.chunk));
    CCBETA_RETURN_IF_ERROR(put_fold_->Run());
  }
  CCBETA_RETURN_IF_ERROR(tx.Commit());
  // Between commits, on the writer's thread: a table created large.
  if (!cut.ops.empty()) PreallocateLogFor(total_entries_);
  Committed(cut, w);
  return absl::OkStatus();
}

absl::Status EstimatorStore::WriteOps(const EstimatorRegistry::Cut& cut, const LogWrite& w) {
  using Kind = EstimatorRegistry::TableOp::Kind;
  for (const EstimatorRegistry::TableOp& op : cut.ops) {
    const int64_t id = static_cast<int64_t>(op.table_id);
    if (op.kind == Kind::kCreate) {
      Statement& s = *insert_table_;
      s.Reset();
      CCBETA_RETURN_IF_ERROR(s.BindInt(0, id));
      CCBETA_RETURN_IF_ERROR(s.BindText(1, op.config.name));
      CCBETA_RETURN_IF_ERROR(s.BindText(2, absl::StrJoin(op.config.shape, ",")));
      CCBETA_RETURN_IF_ERROR(BindRule(s, op.config.rule));
      CCBETA_RETURN_IF_ERROR(s.BindDouble(10, op.config.initial_estimate));
      CCBETA_RETURN_IF_ERROR(s.BindText(11, op.config.description));
      CCBETA_RETURN_IF_ERROR(s.BindInt(13, w.first_id));
      CCBETA_RETURN_IF_ERROR(s.Run());
    }
    // A new table's too: chunk rows under its id that no table had (an
    // altered file) were taken for its own at the next load.
    delete_chunks_->Reset();
    CCBETA_RETURN_IF_ERROR(delete_chunks_->BindInt(0, ChunkKey(op.table_id, 0)));
    CCBETA_RETURN_IF_ERROR(delete_chunks_->BindInt(1, ChunkKey(op.table_id, 0xffffffffu)));
    CCBETA_RETURN_IF_ERROR(delete_chunks_->Run());
    if (op.kind == Kind::kCreate) continue;
    if (op.kind == Kind::kDelete) {
      delete_table_->Reset();
      CCBETA_RETURN_IF_ERROR(delete_table_->BindInt(0, id));
      CCBETA_RETURN_IF_ERROR(delete_table_->Run());
    } else {
      // Its log rows so far are older than the reset: never replayed.
      reset_totals_->Reset();
      CCBETA_RETURN_IF_ERROR(reset_totals_->BindInt(0, w.first_id));
      CCBETA_RETURN_IF_ERROR(reset_totals_->BindInt(1, id));
      CCBETA_RETURN_IF_ERROR(reset_totals_->Run());
    }
  }
  return absl::OkStatus();
}

absl::Status EstimatorStore::PutChunk(const EstimatorRegistry::Cut::Chunk& c, int64_t log_from) {
  put_chunk_->Reset();
  CCBETA_RETURN_IF_ERROR(put_chunk_->BindInt(0, ChunkKey(c.table_id, c.chunk)));
  CCBETA_RETURN_IF_ERROR(
      put_chunk_->BindBlob(1, absl::Span<const uint8_t>(reinterpret_cast<const uint8_t*>(c.states),
                                                        c.count * sizeof(EntryState))));
  CCBETA_RETURN_IF_ERROR(put_chunk_->BindInt(2, log_from));
  return put_chunk_->Run();
}

absl::Status EstimatorStore::FlushLog(uint64_t table_id, LogWrite& w) {
  if (log_buffer_.empty()) return absl::OkStatus();
  put_log_->Reset();
  CCBETA_RETURN_IF_ERROR(put_log_->BindInt(0, w.next_id));
  CCBETA_RETURN_IF_ERROR(put_log_->BindInt(1, static_cast<int64_t>(table_id)));
  CCBETA_RETURN_IF_ERROR(put_log_->BindBlob(2, log_buffer_));
  CCBETA_RETURN_IF_ERROR(put_log_->Run());
  const uint64_t records = log_buffer_.size() / kLogRecordBytes;
  w.rows.push_back({w.next_id++, table_id, records});
  w.records += records;
  log_buffer_.clear();
  return absl::OkStatus();
}

absl::Status EstimatorStore::WriteChunks(const EstimatorRegistry::Cut& cut, LogWrite& w) {
  // In key order: a cut lists chunks as they became dirty (random for
  // random keys), and in that order a large cut visits the b-tree's pages
  // at random, reading each back from the WAL it spilled to.
  std::vector<const EstimatorRegistry::Cut::Chunk*> in_order;
  in_order.reserve(cut.chunks.size());
  for (const EstimatorRegistry::Cut::Chunk& c : cut.chunks) in_order.push_back(&c);
  std::sort(in_order.begin(), in_order.end(), [](const auto* a, const auto* b) {
    return ChunkKey(a->table_id, a->chunk) < ChunkKey(b->table_id, b->chunk);
  });
  log_buffer_.clear();
  uint64_t table = 0;
  for (const EstimatorRegistry::Cut::Chunk* chunk : in_order) {
    const EstimatorRegistry::Cut::Chunk& c = *chunk;
    if (c.table_id != table) {
      CCBETA_RETURN_IF_ERROR(FlushLog(table, w));
      table = c.table_id;
    }
    // Copied whole by the cut: in the fold slice, or half of it changed
    // (its 4 KiB are then fewer bytes than its records).
    if (c.whole) {
      // Every older record of its entries is in it: log_from skips them.
      CCBETA_RETURN_IF_ERROR(PutChunk(c, w.first_id));
      if (c.fold) ++w.folded;
      continue;
    }
    const uint64_t first = uint64_t{c.chunk} << kChunkShift;
    const EntryState* state = c.states;  // the changed entries, in order
    for (uint64_t bits = c.changed; bits != 0; bits &= bits - 1) {
      const uint64_t key = first + __builtin_ctzll(bits);
      const size_t at = log_buffer_.size();
      log_buffer_.resize(at + kLogRecordBytes);
      std::memcpy(log_buffer_.data() + at, &key, sizeof key);
      std::memcpy(log_buffer_.data() + at + sizeof key, state++, sizeof(EntryState));
      if (log_buffer_.size() == kLogRowRecords * kLogRecordBytes) {
        CCBETA_RETURN_IF_ERROR(FlushLog(table, w));
      }
    }
  }
  return FlushLog(table, w);
}

absl::Status EstimatorStore::WriteTotalsAndProducers(const EstimatorRegistry::Cut& cut) {
  for (const auto& [id, total] : cut.table_totals) {
    set_totals_->Reset();
    CCBETA_RETURN_IF_ERROR(set_totals_->BindInt(0, static_cast<int64_t>(total)));
    CCBETA_RETURN_IF_ERROR(set_totals_->BindInt(1, static_cast<int64_t>(id)));
    CCBETA_RETURN_IF_ERROR(set_totals_->Run());
  }
  // Deletes first: a producer is never in both lists of one cut, but one
  // forgotten and back is written by a later cut.
  for (const std::string& producer : cut.expired_producers) {
    delete_producer_->Reset();
    CCBETA_RETURN_IF_ERROR(delete_producer_->BindText(0, producer));
    CCBETA_RETURN_IF_ERROR(delete_producer_->Run());
  }
  const int64_t active = absl::ToUnixSeconds(cut.time);
  for (const auto& [producer, seq] : cut.producers) {
    put_producer_->Reset();
    CCBETA_RETURN_IF_ERROR(put_producer_->BindText(0, producer));
    CCBETA_RETURN_IF_ERROR(put_producer_->BindInt(1, static_cast<int64_t>(seq)));
    CCBETA_RETURN_IF_ERROR(put_producer_->BindInt(2, active));
    CCBETA_RETURN_IF_ERROR(put_producer_->Run());
  }
  return absl::OkStatus();
}

absl::Status EstimatorStore::TrimLog(LogWrite& w) {
  auto delete_range = [this](int64_t from, int64_t to) -> absl::Status {
    delete_log_->Reset();
    CCBETA_RETURN_IF_ERROR(delete_log_->BindInt(0, from));
    CCBETA_RETURN_IF_ERROR(delete_log_->BindInt(1, to));
    return delete_log_->Run();
  };
  // Rows of tables reset or deleted since they were kept.
  for (const LogRow& row : kept_rows_) {
    if (kept_tables_.contains(row.table_id)) continue;
    CCBETA_RETURN_IF_ERROR(delete_range(row.id, row.id));
    w.unkept = true;
  }
  // A slice: about twice what this commit logs, so the deletions keep up.
  const uint64_t budget = std::max(kMinTrimRecords, 2 * w.records);
  uint64_t records = 0;
  int64_t run_from = -1, run_to = -1;
  for (const LogRow& row : log_rows_) {
    if (row.id > trim_to_ || records >= budget) break;
    ++w.trimmed;
    if (kept_tables_.contains(row.table_id)) {
      if (run_from >= 0) CCBETA_RETURN_IF_ERROR(delete_range(run_from, run_to));
      run_from = -1;
      continue;
    }
    records += row.records;
    if (run_from < 0) run_from = row.id;
    run_to = row.id;
  }
  if (run_from >= 0) CCBETA_RETURN_IF_ERROR(delete_range(run_from, run_to));
  return absl::OkStatus();
}

void EstimatorStore::Committed(const EstimatorRegistry::Cut& cut, const LogWrite& w) {
  using Kind = EstimatorRegistry::TableOp::Kind;
  for (const EstimatorRegistry::TableOp& op : cut.ops) {
    if (op.kind != Kind::kCreate) kept_tables_.erase(op.table_id);
  }
  if (w.unkept) {
    auto gone = std::remove_if(kept_rows_.begin(), kept_rows_.end(), [this](const LogRow& row) {
      return !kept_tables_.contains(row.table_id);
    });
    for (auto it = gone; it != kept_rows_.end(); ++it) {
      log_records_ -= it->records;
      kept_records_ -= it->records;
    }
    kept_rows_.erase(gone, kept_rows_.end());
  }
  for (size_t i = 0; i < w.trimmed; ++i) {
    const LogRow& row = log_rows_.front();
    if (kept_tables_.contains(row.table_id)) {
      kept_rows_.push_back(row);
      kept_records_ += row.records;
    } else {
      log_records_ -= row.records;
    }
    log_rows_.pop_front();
  }
  next_log_id_ = w.next_id;
  log_rows_.insert(log_rows_.end(), w.rows.begin(), w.rows.end());
  log_records_ += w.records;
  fold_ = next_fold_;
  if (cut.fold_wrapped) ++sweep_;
  if (!marks_.empty() && marks_.back().sweep == sweep_ && marks_.back().cursor == fold_) {
    marks_.back().last_id = next_log_id_ - 1;
  } else {
    marks_.push_back({sweep_, fold_, next_log_id_ - 1});
  }
  // Since a mark, the fold has been round back to its cursor: every chunk
  // was rewritten after its rows.
  while (!marks_.empty() &&
         (sweep_ >= marks_.front().sweep + 2 ||
          (sweep_ == marks_.front().sweep + 1 && !(fold_ < marks_.front().cursor)))) {
    trim_to_ = std::max(trim_to_, marks_.front().last_id);
    marks_.pop_front();
  }
  // Paid by the chunks the cursor passed (a damaged table's are passed
  // without being written).
  pending_records_ = std::max(0.0, pending_records_ + static_cast<double>(w.records) -
                                       cut.fold_passed * records_per_chunk_);
  folded_ += w.folded;
}

EstimatorRegistry::FoldCursor* EstimatorStore::fold_cursor() {
  next_fold_ = fold_;  // a failed commit's slice is taken again
  return &next_fold_;
}

uint32_t EstimatorStore::fold_chunks(uint64_t total_entries) {
  total_entries_ = total_entries;
  const double chunks = std::max<double>(1, (total_entries + kChunkEntries - 1) >> kChunkShift);
  budget_ = std::max<double>(min_log_records_, kLogFraction * static_cast<double>(total_entries));
  records_per_chunk_ = budget_ / chunks;
  if (total_entries == 0) pending_records_ = 0;  // nothing left to fold
  // The debt only, in whole chunks (the cut adds its own share, rounded
  // down: `fold_per_change`): a commit of a few records folds nothing.
  const double owed = std::max(std::floor(pending_records_ / records_per_chunk_),
                               over_budget() ? double{kMaxFoldChunks} : 0.0);
  return static_cast<uint32_t>(std::min<double>(kMaxFoldChunks, owed));
}

EstimatorStore::LogStats EstimatorStore::log_stats() const {
  return {log_rows_.size() + kept_rows_.size(), log_records_, sweep_, folded_};
}

absl::StatusOr<uint64_t> EstimatorStore::Backup(const std::string& path) {
  return db_->BackupTo(path);
}

}  // namespace ccbeta::store
