#include "server/store/estimator_store.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>

#include <cstring>
#include <fstream>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "base/status_macros.h"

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

std::string FormatParams(const NamedParams& params) {
  return absl::StrJoin(params, ";", [](std::string* out, const auto& p) {
    absl::StrAppend(out, p.first, "=", absl::StrFormat("%.17g", p.second));
  });
}

absl::StatusOr<NamedParams> ParseParams(absl::string_view text) {
  NamedParams params;
  if (text.empty()) return params;
  for (absl::string_view item : absl::StrSplit(text, ';')) {
    std::pair<absl::string_view, absl::string_view> kv = absl::StrSplit(item, absl::MaxSplits('=', 1));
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
    CCBETA_RETURN_IF_ERROR(
        s.BindText(8, p.weighting == CcBetaRule::Weighting::kCc ? "cc" : "cc2"));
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
  if (rule == CcBetaRule::kName) {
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
    absl::StatusOr<FixedRule> r = FixedRule::Create(row.ColumnDouble(9));
    if (!r.ok()) return absl::DataLossError(r.status().message());
    config.rule = *r;
  } else if (rule == ReducingRule::kName) {
    config.rule = *ReducingRule::Create();
  } else {
    absl::StatusOr<NamedParams> params = ParseParams(row.ColumnText(13));
    absl::StatusOr<StepSizeRule> r =
        params.ok() ? MakeParamRule(rule, *params) : params.status();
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
    case 0: return std::string("off");
    case 1: return std::string("normal");
    case 2: return std::string("full");
    case 3: return std::string("extra");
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

  // Read-only checks first: nothing is written to a file we end up refusing.
  if (exists && st.st_size > 0) {
    absl::StatusOr<std::string> check = db->QueryText("PRAGMA quick_check");
    if (!check.ok()) return Refuse(path, absl::StrCat("it is corrupt: ", check.status().message()));
    if (*check != "ok") return Refuse(path, absl::StrCat("quick_check says: ", *check));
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

  if (options.read_only) {
    if (version != kSchemaVersion) {
      return Refuse(path, absl::StrCat("its schema version is ", version, ", not ", kSchemaVersion,
                                       "; open it once with this ccbetad to migrate it"));
    }
    return std::unique_ptr<EstimatorStore>(new EstimatorStore(nullptr, std::move(db)));
  }
  CCBETA_RETURN_IF_ERROR(db->Exec("PRAGMA journal_mode=WAL"));
  const char* sync = options.synchronous == Synchronous::kFull     ? "FULL"
                     : options.synchronous == Synchronous::kNormal ? "NORMAL"
                                                                   : "OFF";
  CCBETA_RETURN_IF_ERROR(db->Exec(absl::StrCat("PRAGMA synchronous=", sync)));

  // Migrations, one transaction each, from the stored version up.
  if (version < 1) {
    CCBETA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*db));
    CCBETA_RETURN_IF_ERROR(db->Exec(kSchemaV1));
    CCBETA_RETURN_IF_ERROR(db->Exec(absl::StrCat("PRAGMA application_id=", kApplicationId)));
    CCBETA_RETURN_IF_ERROR(db->Exec("PRAGMA user_version=1"));
    CCBETA_RETURN_IF_ERROR(tx.Commit());
  }
  if (version < 2) {
    CCBETA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*db));
    CCBETA_RETURN_IF_ERROR(db->Exec(kSchemaV2));
    CCBETA_RETURN_IF_ERROR(db->Exec("PRAGMA user_version=2"));
    CCBETA_RETURN_IF_ERROR(tx.Commit());
  }
  if (version < 3) {
    CCBETA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*db));
    CCBETA_RETURN_IF_ERROR(db->Exec(kSchemaV3));
    CCBETA_RETURN_IF_ERROR(db->Exec("PRAGMA user_version=3"));
    CCBETA_RETURN_IF_ERROR(tx.Commit());
  }

  std::unique_ptr<EstimatorStore> store(new EstimatorStore(std::move(lock), std::move(db)));
  CCBETA_RETURN_IF_ERROR(store->Prepare());
  return store;
}

absl::Status EstimatorStore::Prepare() {
  auto prepare = [this](std::optional<Statement>& slot, absl::string_view sql) -> absl::Status {
    CCBETA_ASSIGN_OR_RETURN(Statement s, db_->Prepare(sql));
    slot.emplace(std::move(s));
    return absl::OkStatus();
  };
  CCBETA_RETURN_IF_ERROR(prepare(
      insert_table_,
      "INSERT INTO tables(id, name, shape, rule, k, min_beta, max_beta, normalisation, "
      "weighting, beta, initial_estimate, description, total_updates, params) "
      "VALUES(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, 0, ?)"));
  CCBETA_RETURN_IF_ERROR(prepare(delete_table_, "DELETE FROM tables WHERE id = ?"));
  CCBETA_RETURN_IF_ERROR(prepare(delete_chunks_, "DELETE FROM chunks WHERE key BETWEEN ? AND ?"));
  CCBETA_RETURN_IF_ERROR(
      prepare(reset_totals_, "UPDATE tables SET total_updates = 0 WHERE id = ?"));
  // An upsert, not INSERT OR REPLACE: a chunk already stored is overwritten
  // in place (same size), without freeing and reallocating its overflow
  // page; a full rewrite of 65,536 chunks took 1.8 s instead of 2.5 s.
  CCBETA_RETURN_IF_ERROR(prepare(put_chunk_,
                                 "INSERT INTO chunks(key, data) VALUES(?, ?) "
                                 "ON CONFLICT(key) DO UPDATE SET data = excluded.data"));
  CCBETA_RETURN_IF_ERROR(prepare(set_totals_, "UPDATE tables SET total_updates = ? WHERE id = ?"));
  CCBETA_RETURN_IF_ERROR(prepare(put_producer_,
                                 "INSERT INTO producers(producer_id, last_seq, last_active) "
                                 "VALUES(?, ?, ?) ON CONFLICT(producer_id) DO UPDATE SET "
                                 "last_seq = excluded.last_seq, last_active = excluded.last_active"));
  CCBETA_RETURN_IF_ERROR(
      prepare(delete_producer_, "DELETE FROM producers WHERE producer_id = ?"));
  return absl::OkStatus();
}

absl::Status EstimatorStore::LoadInto(EstimatorRegistry& registry) {
  {
    CCBETA_ASSIGN_OR_RETURN(
        Statement tables,
        db_->Prepare("SELECT id, name, shape, rule, k, min_beta, max_beta, normalisation, "
                     "weighting, beta, initial_estimate, description, total_updates, params "
                     "FROM tables ORDER BY id"));
    while (true) {
      CCBETA_ASSIGN_OR_RETURN(bool row, tables.Step());
      if (!row) break;
      const uint64_t id = static_cast<uint64_t>(tables.ColumnInt(0));
      absl::StatusOr<TableConfig> config = ReadConfig(tables);
      if (!config.ok()) {
        // One table's row never keeps the others from loading.
        CCBETA_RETURN_IF_ERROR(registry.LoadUnreadableTable(
            id, std::string(tables.ColumnText(1)),
            absl::StrCat("its stored configuration cannot be read: ", config.status().message())));
        continue;
      }
      CCBETA_RETURN_IF_ERROR(
          registry.LoadTable(id, *config, static_cast<uint64_t>(tables.ColumnInt(12))));
    }
  }
  {
    // AUTOINCREMENT remembers the largest id ever used, deleted tables too.
    CCBETA_ASSIGN_OR_RETURN(
        Statement seq, db_->Prepare("SELECT seq FROM sqlite_sequence WHERE name = 'tables'"));
    CCBETA_ASSIGN_OR_RETURN(bool row, seq.Step());
    if (row) registry.LoadNextTableId(static_cast<uint64_t>(seq.ColumnInt(0)) + 1);
  }
  {
    CCBETA_ASSIGN_OR_RETURN(Statement chunks, db_->Prepare("SELECT key, data FROM chunks"));
    std::vector<EntryState> states;
    while (true) {
      CCBETA_ASSIGN_OR_RETURN(bool row, chunks.Step());
      if (!row) break;
      const uint64_t key = static_cast<uint64_t>(chunks.ColumnInt(0));
      absl::Span<const uint8_t> blob = chunks.ColumnBlob(1);
      // A blob of a size no chunk has loads as an empty chunk, which damages
      // its table (it fits no table).
      states.resize(blob.size() % sizeof(EntryState) == 0 ? blob.size() / sizeof(EntryState) : 0);
      if (!states.empty()) std::memcpy(states.data(), blob.data(), blob.size());
      registry.LoadChunk(key >> 32, static_cast<uint32_t>(key & 0xffffffffu), states);
    }
  }
  CCBETA_ASSIGN_OR_RETURN(Statement producers,
                          db_->Prepare("SELECT producer_id, last_seq, last_active FROM producers"));
  while (true) {
    CCBETA_ASSIGN_OR_RETURN(bool row, producers.Step());
    if (!row) break;
    registry.LoadProducer(producers.ColumnText(0), static_cast<uint64_t>(producers.ColumnInt(1)),
                          producers.ColumnIsNull(2) ? absl::InfinitePast()
                                                    : absl::FromUnixSeconds(producers.ColumnInt(2)));
  }
  return absl::OkStatus();
}

absl::Status EstimatorStore::Write(const EstimatorRegistry::Cut& cut) {
  if (!insert_table_.has_value()) {
    return absl::FailedPreconditionError("the store was opened read-only");
  }
  CCBETA_ASSIGN_OR_RETURN(Transaction tx, Transaction::Begin(*db_));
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
      CCBETA_RETURN_IF_ERROR(s.Run());
      continue;
    }
    delete_chunks_->Reset();
    CCBETA_RETURN_IF_ERROR(delete_chunks_->BindInt(0, ChunkKey(op.table_id, 0)));
    CCBETA_RETURN_IF_ERROR(delete_chunks_->BindInt(1, ChunkKey(op.table_id, 0xffffffffu)));
    CCBETA_RETURN_IF_ERROR(delete_chunks_->Run());
    Statement& s = op.kind == Kind::kDelete ? *delete_table_ : *reset_totals_;
    s.Reset();
    CCBETA_RETURN_IF_ERROR(s.BindInt(0, id));
    CCBETA_RETURN_IF_ERROR(s.Run());
  }
  // In key order: a cut lists chunks as they became dirty (random for
  // random keys), and in that order a large cut visits the b-tree's pages
  // at random, reading each back from the WAL it spilled to.
  std::vector<const EstimatorRegistry::Cut::Chunk*> in_order;
  in_order.reserve(cut.chunks.size());
  for (const EstimatorRegistry::Cut::Chunk& c : cut.chunks) in_order.push_back(&c);
  std::sort(in_order.begin(), in_order.end(), [](const auto* a, const auto* b) {
    return ChunkKey(a->table_id, a->chunk) < ChunkKey(b->table_id, b->chunk);
  });
  for (const EstimatorRegistry::Cut::Chunk* chunk : in_order) {
    const EstimatorRegistry::Cut::Chunk& c = *chunk;
    put_chunk_->Reset();
    CCBETA_RETURN_IF_ERROR(put_chunk_->BindInt(0, ChunkKey(c.table_id, c.chunk)));
    CCBETA_RETURN_IF_ERROR(put_chunk_->BindBlob(
        1, absl::Span<const uint8_t>(reinterpret_cast<const uint8_t*>(c.states),
                                     c.count * sizeof(EntryState))));
    CCBETA_RETURN_IF_ERROR(put_chunk_->Run());
  }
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
  return tx.Commit();
}

absl::StatusOr<uint64_t> EstimatorStore::Backup(const std::string& path) {
  return db_->BackupTo(path);
}

}  // namespace ccbeta::store
