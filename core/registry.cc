#include "core/registry.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <thread>

#include "absl/container/flat_hash_set.h"
#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"

namespace ccbeta {
namespace {

uint32_t ChunkCount(uint64_t entries) {
  return static_cast<uint32_t>((entries + kChunkEntries - 1) >> kChunkShift);
}

absl::Status Damaged(absl::string_view name, const std::string& damage, bool unreadable) {
  return absl::FailedPreconditionError(absl::StrCat(
      "table \"", name, "\" is damaged (", damage,
      "): ", unreadable ? "delete it" : "reset it (to its initial entries) or delete it"));
}

absl::Status NoTable(absl::string_view name) {
  // A name no table can have is not echoed: 8,000 bytes of it made a status
  // too large for gRPC's metadata limit, and it could carry escapes.
  if (absl::Status invalid = ValidateTableName(name); !invalid.ok()) {
    return absl::NotFoundError(absl::StrCat("no table has that name: ", invalid.message()));
  }
  return absl::NotFoundError(absl::StrCat("no table named \"", name, "\""));
}

}  // namespace

EstimatorRegistry::NamedTable::NamedTable(uint64_t id, TableConfig config, EstimatorTable table)
    : id(id), entries(table.size()), config(std::move(config)), table(std::move(table)) {
  const uint32_t chunks = ChunkCount(this->table.size());
  dirty_bits.assign((chunks + 63) / 64, 0);
  dirty_chunks.reserve(chunks);  // marking never allocates (nor after a swap with cut_chunks)
  entry_masks.assign(chunks, 0);
  cut_chunks.reserve(chunks);
  cut_bits.assign(dirty_bits.size(), 0);
  cut_slots.assign(chunks, nullptr);
  cut_masks.assign(chunks, kWhole);
  chunk_versions.assign(chunks, 0);
}

// Chunks copied for a cut per hold of a table's lock (1 MiB).
constexpr size_t kCutCopySlice = 256;

void EstimatorRegistry::NamedTable::SaveForCut(uint32_t chunk) {
  uint64_t& word = cut_bits[chunk >> 6];
  const uint64_t bit = uint64_t{1} << (chunk & 63);
  if ((word & bit) == 0) return;
  word &= ~bit;
  const uint64_t first = uint64_t{chunk} << kChunkShift;
  const uint64_t copy = cut_masks[chunk];
  if (copy == kWhole) {
    std::memcpy(static_cast<void*>(cut_slots[chunk]), &table.entry(first),
                CountIn(chunk) * sizeof(EntryState));
    return;
  }
  EntryState* slot = cut_slots[chunk];
  for (uint64_t bits = copy; bits != 0; bits &= bits - 1) {
    *slot++ = table.entry(first + __builtin_ctzll(bits));
  }
}

EntryState* EstimatorRegistry::NamedTable::ClaimForCut(uint32_t chunk, uint64_t copy, Cut& cut) {
  const uint64_t n = copy == kWhole ? CountIn(chunk) : __builtin_popcountll(copy);
  EntryState* slot = cut.Append(static_cast<uint32_t>(n));
  cut_slots[chunk] = slot;
  cut_masks[chunk] = copy;
  cut_bits[chunk >> 6] |= uint64_t{1} << (chunk & 63);
  return slot;
}

bool EstimatorRegistry::NamedTable::ClaimChanges(Cut& cut, uint32_t fold_first, uint32_t fold_end) {
  for (uint32_t chunk : dirty_chunks) {
    const bool in_fold = chunk >= fold_first && chunk < fold_end;
    const uint64_t changed = entry_masks[chunk];
    const uint32_t count = static_cast<uint32_t>(CountIn(chunk));
    const bool whole = in_fold || MostlyChanged(changed, count);
    EntryState* slot = ClaimForCut(chunk, whole ? kWhole : changed, cut);
    cut.chunks.push_back({id, chunk, count, slot, changed, in_fold, whole});
    entry_masks[chunk] = 0;
    // Every set bit of this word belongs to a chunk in the list, so
    // clearing whole words clears exactly the list, without a scan.
    dirty_bits[chunk >> 6] = 0;
  }
  cut_chunks.swap(dirty_chunks);  // both keep their capacity
  dirty_chunks.clear();
  // The fold slice's chunks that did not change, copied as they are.
  for (uint32_t chunk = fold_first; chunk < fold_end; ++chunk) {
    if (cut_bits[chunk >> 6] & (uint64_t{1} << (chunk & 63))) continue;
    EntryState* slot = ClaimForCut(chunk, kWhole, cut);
    cut.chunks.push_back({id, chunk, static_cast<uint32_t>(CountIn(chunk)), slot, 0, true, true});
    cut_chunks.push_back(chunk);
  }
  cut_owed.store(cut_chunks.size(), std::memory_order_release);
  return !cut_chunks.empty();
}

void EstimatorRegistry::NamedTable::SaveSomeForCut(size_t n) {
  const size_t left = cut_chunks.size() > n ? cut_chunks.size() - n : 0;
  for (size_t i = cut_chunks.size(); i > left; --i) SaveForCut(cut_chunks[i - 1]);
  cut_chunks.resize(left);
  cut_owed.store(left, std::memory_order_release);
}

void EstimatorRegistry::NamedTable::MarkEntry(uint64_t key) {
  const uint32_t chunk = static_cast<uint32_t>(key >> kChunkShift);
  entry_masks[chunk] |= uint64_t{1} << (key & (kChunkEntries - 1));
  uint64_t& word = dirty_bits[chunk >> 6];
  const uint64_t bit = uint64_t{1} << (chunk & 63);
  if ((word & bit) == 0) {
    word |= bit;
    dirty_chunks.push_back(chunk);
  }
  chunk_versions[chunk] = version;
}

namespace {

// How often the cuts look for producers idle past `ttl`: often enough that
// one outlives its TTL by at most an eighth of it (and a minute).
absl::Duration ExpiryScanInterval(absl::Duration ttl) {
  return std::min(ttl / 8, absl::Minutes(1));
}

int64_t NextScanNanos(absl::Time now, absl::Duration ttl) {
  if (ttl == absl::InfiniteDuration()) return INT64_MAX;
  return absl::ToUnixNanos(now + ExpiryScanInterval(ttl));
}

absl::Status TooManyProducers(size_t max) {
  return absl::ResourceExhaustedError(
      absl::StrCat("the server already knows ", max,
                   " producers (--max_producers); idle ones are forgotten after --producer_ttl"));
}

}  // namespace

EstimatorRegistry::EstimatorRegistry(const Limits& limits)
    : limits_(limits), next_expiry_scan_ns_(NextScanNanos(absl::Now(), limits.producer_ttl)) {}

EstimatorRegistry::NamedTable* EstimatorRegistry::FindTable(absl::string_view name) const {
  auto it = tables_.find(name);
  return it == tables_.end() ? nullptr : it->second.get();
}

EstimatorRegistry::NamedTable* EstimatorRegistry::FindTableById(uint64_t id) const {
  auto it = tables_by_id_.find(id);
  return it == tables_by_id_.end() ? nullptr : it->second;
}

EstimatorRegistry::Producer* EstimatorRegistry::FindProducer(absl::string_view producer) const {
  absl::ReaderMutexLock lock(&producers_mu_);
  auto it = producers_.find(producer);
  return it == producers_.end() ? nullptr : it->second.get();
}

EstimatorRegistry::Producer* EstimatorRegistry::FindOrAddProducer(absl::string_view producer) {
  if (Producer* p = FindProducer(producer)) return p;
  absl::MutexLock lock(&producers_mu_);
  if (auto it = producers_.find(producer); it != producers_.end()) return it->second.get();
  if (producers_.size() >= limits_.max_producers) return nullptr;
  std::unique_ptr<Producer>& slot = producers_[producer];
  slot = std::make_unique<Producer>(std::string(producer), absl::Now());
  return slot.get();
}

void EstimatorRegistry::MarkProducerDirty(Producer* p) {
  if (p->in_dirty_list) return;
  p->in_dirty_list = true;
  absl::MutexLock lock(&dirty_producers_mu_);
  dirty_producers_.push_back(p);
}

void EstimatorRegistry::ReviveProducer(Producer* p) {
  if (!p->expiring) return;
  p->expiring = false;
  // The expiring cut may delete its row: the next one writes it again.
  MarkProducerDirty(p);
  changed_.store(true, std::memory_order_relaxed);
}

TableInfo EstimatorRegistry::Info(const NamedTable& t) {
  TableInfo info;
  info.config = t.config;
  info.id = t.id;
  info.entries = t.table.size();
  info.total_updates = t.table.total_updates();
  info.damage = t.damage;
  info.unreadable = t.unreadable;
  return info;
}

absl::StatusOr<EstimatorTable> EstimatorRegistry::MakeTable(const TableConfig& config) const {
  if (absl::Status s = ValidateTableConfig(config, limits_.max_entries_per_table); !s.ok()) {
    return s;
  }
  const uint64_t entries = *ShapeEntries(config.shape, limits_.max_entries_per_table);
  return EstimatorTable::Create(entries, config.rule, config.initial_estimate);
}

// --- Tables ---

std::optional<absl::StatusOr<EstimatorRegistry::Created>> EstimatorRegistry::ExistingTable(
    const TableConfig& config) const {
  NamedTable* existing = FindTable(config.name);
  if (existing == nullptr) return std::nullopt;
  if (std::string differs = ConfigDifference(existing->config, config); !differs.empty()) {
    return absl::AlreadyExistsError(absl::StrCat(
        "a table named \"", config.name, "\" exists with a different configuration: ", differs));
  }
  absl::ReaderMutexLock table_lock(&existing->mu);
  return Created{Info(*existing), false};
}

absl::Status EstimatorRegistry::CheckNewTable(const TableConfig& config) const {
  if (absl::Status s = ValidateTableConfig(config, limits_.max_entries_per_table); !s.ok()) {
    return s;
  }
  if (config.shape.size() > limits_.max_dimensions) {
    return absl::InvalidArgumentError(absl::StrCat("a table has at most ", limits_.max_dimensions,
                                                   " dimensions; this shape has ",
                                                   config.shape.size()));
  }
  return absl::OkStatus();
}

absl::StatusOr<EstimatorRegistry::Created> EstimatorRegistry::CreateTable(
    const TableConfig& config) {
  if (absl::Status s = CheckNewTable(config); !s.ok()) return s;
  {
    absl::ReaderMutexLock lock(&cut_mu_);
    if (std::optional<absl::StatusOr<Created>> e = ExistingTable(config)) return *std::move(e);
  }
  // The memory budget, reserved before the allocation so that concurrent
  // creates cannot together pass it; given back on every way out but one.
  const uint64_t entries = *ShapeEntries(config.shape, limits_.max_entries_per_table);
  uint64_t held = total_entries_.load();
  do {
    if (held + entries > limits_.max_total_entries) {
      return absl::ResourceExhaustedError(absl::StrCat(
          "the server's tables may hold at most ", limits_.max_total_entries, " entries (",
          limits_.max_total_entries * sizeof(EntryState) >> 20, " MiB, --max_table_bytes); ", held,
          " are taken and this table needs ", entries));
    }
  } while (!total_entries_.compare_exchange_weak(held, held + entries));
  bool keep = false;
  struct GiveBack {
    std::atomic<uint64_t>& total;
    uint64_t entries;
    const bool& keep;
    ~GiveBack() {
      if (!keep) total -= entries;
    }
  } give_back{total_entries_, entries, keep};
  // Allocate (and zero) the entries outside the exclusive lock: a large
  // table takes a while and appliers must not wait for it.
  absl::StatusOr<EstimatorTable> made = MakeTable(config);
  if (!made.ok()) return made.status();

  absl::WriterMutexLock lock(&cut_mu_);
  // Created meanwhile?
  if (std::optional<absl::StatusOr<Created>> e = ExistingTable(config)) return *std::move(e);
  if (tables_.size() >= limits_.max_tables) {
    return absl::ResourceExhaustedError(
        absl::StrCat("this server holds at most ", limits_.max_tables, " tables"));
  }
  if (next_table_id_ >= kTableIdLimit) {
    return absl::ResourceExhaustedError(
        "this database has used every table id (2^32 - 1; ids are never reused)");
  }
  keep = true;
  const uint64_t id = next_table_id_++;
  auto table = std::make_unique<NamedTable>(id, config, std::move(*made));
  NamedTable* raw = table.get();
  tables_by_id_[id] = raw;
  tables_[config.name] = std::move(table);
  pending_ops_.push_back({TableOp::Kind::kCreate, id, config});
  changed_.store(true, std::memory_order_relaxed);
  absl::ReaderMutexLock table_lock(&raw->mu);
  return Created{Info(*raw), true};
}

absl::StatusOr<TableInfo> EstimatorRegistry::GetTable(absl::string_view name) const {
  PassCutGate();
  absl::ReaderMutexLock lock(&cut_mu_);
  NamedTable* t = FindTable(name);
  if (t == nullptr) return NoTable(name);
  absl::ReaderMutexLock table_lock(&t->mu);
  return Info(*t);
}

std::vector<TableInfo> EstimatorRegistry::ListTables() const {
  PassCutGate();
  absl::ReaderMutexLock lock(&cut_mu_);
  std::vector<TableInfo> out;
  out.reserve(tables_.size());
  for (const auto& [name, t] : tables_) {
    absl::ReaderMutexLock table_lock(&t->mu);
    out.push_back(Info(*t));
  }
  return out;
}

absl::Status EstimatorRegistry::DeleteTable(absl::string_view name) {
  std::unique_ptr<NamedTable> doomed;  // freed after the lock is released
  absl::WriterMutexLock lock(&cut_mu_);
  auto it = tables_.find(name);
  if (it == tables_.end()) return NoTable(name);
  doomed = std::move(it->second);
  total_entries_ -= doomed->entries;
  {
    absl::MutexLock table_lock(&doomed->mu);
    doomed->SaveSomeForCut(SIZE_MAX);  // a cut being copied still gets its state
  }
  tables_.erase(it);
  tables_by_id_.erase(doomed->id);
  pending_ops_.push_back({TableOp::Kind::kDelete, doomed->id, {}});
  changed_.store(true, std::memory_order_relaxed);
  return absl::OkStatus();
}

absl::StatusOr<TableInfo> EstimatorRegistry::ResetTable(absl::string_view name) {
  absl::WriterMutexLock lock(&cut_mu_);
  NamedTable* t = FindTable(name);
  if (t == nullptr) return NoTable(name);
  absl::MutexLock table_lock(&t->mu);
  if (t->unreadable) return Damaged(name, t->damage, true);
  t->SaveSomeForCut(SIZE_MAX);
  t->table.Reset();
  t->damage.clear();  // a reset writes every entry anew: the repair
  // The store drops every persisted chunk on reset (an absent chunk is an
  // initial one), so nothing is dirty any more; watchers see every chunk.
  std::fill(t->dirty_bits.begin(), t->dirty_bits.end(), 0);
  t->dirty_chunks.clear();
  std::fill(t->entry_masks.begin(), t->entry_masks.end(), 0);
  t->totals_dirty = true;
  ++t->version;
  std::fill(t->chunk_versions.begin(), t->chunk_versions.end(), t->version);
  pending_ops_.push_back({TableOp::Kind::kReset, t->id, {}});
  changed_.store(true, std::memory_order_relaxed);
  return Info(*t);
}

// --- Producers ---

uint64_t EstimatorRegistry::LastApplied(absl::string_view producer) const {
  // Held while `p` is used: producers are erased under it exclusively.
  absl::ReaderMutexLock lock(&producers_mu_);
  auto it = producers_.find(producer);
  if (it == producers_.end()) return 0;
  absl::MutexLock producer_lock(&it->second->mu);
  return it->second->last_applied;
}

uint64_t EstimatorRegistry::DurableSeq(absl::string_view producer) const {
  absl::ReaderMutexLock lock(&producers_mu_);
  auto it = producers_.find(producer);
  return it == producers_.end() ? 0 : it->second->durable.load(std::memory_order_acquire);
}

absl::StatusOr<EstimatorRegistry::Session> EstimatorRegistry::OpenSession(
    absl::string_view producer, bool add) {
  if (absl::Status s = ValidateProducerKey(producer); !s.ok()) return s;
  PassCutGate();
  absl::ReaderMutexLock cut_lock(&cut_mu_);
  Producer* p = add ? FindOrAddProducer(producer) : FindProducer(producer);
  if (p == nullptr) {
    if (!add) return Session{};
    return TooManyProducers(limits_.max_producers);
  }
  absl::MutexLock producer_lock(&p->mu);
  ++p->sessions;
  ReviveProducer(p);
  return Session{p->last_applied, p->durable.load(std::memory_order_acquire), true};
}

void EstimatorRegistry::CloseSession(absl::string_view producer) {
  PassCutGate();
  absl::ReaderMutexLock cut_lock(&cut_mu_);
  Producer* p = FindProducer(producer);
  if (p == nullptr) return;
  absl::MutexLock producer_lock(&p->mu);
  if (p->sessions > 0) --p->sessions;
}

size_t EstimatorRegistry::producers() const {
  absl::ReaderMutexLock lock(&producers_mu_);
  return producers_.size();
}

void EstimatorRegistry::CollectExpiredProducers(Cut& cut) {
  if (absl::ToUnixNanos(cut.time) < next_expiry_scan_ns_.load(std::memory_order_relaxed)) return;
  next_expiry_scan_ns_.store(NextScanNanos(cut.time, limits_.producer_ttl),
                             std::memory_order_relaxed);
  const absl::Time idle_since = cut.time - limits_.producer_ttl;
  absl::ReaderMutexLock lock(&producers_mu_);
  for (const auto& [id, p] : producers_) {
    absl::MutexLock producer_lock(&p->mu);
    // One that never applied a batch (its first was refused) has no
    // exactly-once state to keep: it goes at the first scan after its
    // stream closes, not after the TTL, so that refused batches do not hold
    // places of --max_producers for days.
    const bool idle = p->last_active <= idle_since || p->last_applied == 0;
    if (p->sessions > 0 || p->in_dirty_list || p->expiring || !idle ||
        p->durable.load(std::memory_order_relaxed) < p->last_applied) {
      continue;
    }
    p->expiring = true;
    cut.expired_producers.push_back(id);
  }
}

// --- Updates ---

absl::StatusOr<EstimatorRegistry::Disposition> EstimatorRegistry::ApplyBatch(
    absl::string_view producer, uint64_t seq, absl::string_view table,
    absl::Span<const uint64_t> keys, absl::Span<const double> values,
    const UpdateOutputs& outputs) {
  if (absl::Status s = ValidateProducerKey(producer); !s.ok()) return s;
  if (seq == 0) return absl::InvalidArgumentError("seq must be >= 1");

  PassCutGate();
  absl::ReaderMutexLock cut_lock(&cut_mu_);
  Producer* p = FindOrAddProducer(producer);
  if (p == nullptr) return TooManyProducers(limits_.max_producers);
  absl::MutexLock producer_lock(&p->mu);
  if (seq <= p->last_applied) return Disposition::kDuplicate;
  if (seq != p->last_applied + 1) {
    return absl::OutOfRangeError(
        absl::StrCat("seq ", seq, " leaves a gap: expected seq ", p->last_applied + 1));
  }
  NamedTable* t = FindTable(table);
  if (t == nullptr) return NoTable(table);
  // Would use a seq for nothing: a client bug, said so rather than hidden.
  if (keys.empty()) return absl::InvalidArgumentError("a batch must hold at least one update");
  {
    absl::MutexLock table_lock(&t->mu);
    if (!t->damage.empty()) return Damaged(table, t->damage, t->unreadable);
    if (!t->cut_chunks.empty()) {
      for (uint64_t key : keys) {
        if (key < t->table.size()) t->SaveForCut(static_cast<uint32_t>(key >> kChunkShift));
      }
      // And helps: the copy finishes even while updates keep the lock busy.
      t->SaveSomeForCut(kCutCopySlice);
    }
    if (absl::Status s = t->table.Apply(keys, values, outputs); !s.ok()) return s;
    ++t->version;
    for (uint64_t key : keys) t->MarkEntry(key);
    t->totals_dirty = true;
  }
  p->last_applied = seq;
  ReviveProducer(p);
  MarkProducerDirty(p);
  changed_.store(true, std::memory_order_relaxed);
  return Disposition::kApplied;
}

absl::Status EstimatorRegistry::CheckStates(
    const NamedTable& t, absl::Span<const std::pair<uint64_t, EntryState>> entries) {
  if (!t.damage.empty()) return Damaged(t.config.name, t.damage, t.unreadable);
  for (size_t i = 0; i < entries.size(); ++i) {
    const auto& [key, s] = entries[i];
    if (key >= t.table.size()) return KeyOutOfRangeError(key, i, t.table.size());
    if (absl::Status bad = CheckEntryState(t.table.rule(), s); !bad.ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("entry for key ", key, " at index ", i, ": ", bad.message()));
    }
  }
  return absl::OkStatus();
}

absl::Status EstimatorRegistry::RestoreEntries(
    absl::string_view table, absl::Span<const std::pair<uint64_t, EntryState>> entries) {
  PassCutGate();
  absl::ReaderMutexLock cut_lock(&cut_mu_);
  NamedTable* t = FindTable(table);
  if (t == nullptr) return NoTable(table);
  absl::MutexLock table_lock(&t->mu);
  if (absl::Status bad = CheckStates(*t, entries); !bad.ok()) return bad;
  // The table's total moves by the difference in counts; it must not wrap.
  // A key given twice replaces its own first restore (the last wins).
  {
    __int128 total = t->table.total_updates();
    absl::flat_hash_map<uint64_t, uint64_t> restored;  // key -> count it will have
    for (const auto& [key, state] : entries) {
      auto [it, first] = restored.try_emplace(key, t->table.entry(key).count);
      total += static_cast<__int128>(state.count) - static_cast<__int128>(it->second);
      it->second = state.count;
    }
    if (total > (__int128){1} << 63) {
      return absl::InvalidArgumentError(
          "these counts would take the table's total updates past 2^63");
    }
  }
  ++t->version;
  uint64_t total = t->table.total_updates();
  for (const auto& [key, state] : entries) t->SaveForCut(static_cast<uint32_t>(key >> kChunkShift));
  for (const auto& [key, state] : entries) {
    total = total - t->table.entry(key).count + state.count;
    // Checked in full above: Restore cannot fail here.
    t->table.Restore(key, state, /*trusted=*/true).IgnoreError();
    t->MarkEntry(key);
  }
  t->table.set_total_updates(total);
  t->totals_dirty = true;
  changed_.store(true, std::memory_order_relaxed);
  return absl::OkStatus();
}

absl::Status EstimatorRegistry::ApplyCopy(
    absl::string_view table, absl::Span<const std::pair<uint64_t, EntryState>> entries,
    std::optional<uint64_t> total_updates,
    absl::Span<const std::pair<std::string, uint64_t>> producers, bool all_producers) {
  for (const auto& [key, seq] : producers) {
    if (absl::Status s = ValidateProducerKey(key); !s.ok()) return s;
    if (TableOfProducerKey(key) != table ||
        !ValidateProducerId(key.substr(table.size() + 1)).ok()) {
      return absl::InvalidArgumentError(
          absl::StrCat("producer key \"", absl::CEscape(key), "\" is not of table ", table));
    }
  }
  if (total_updates.has_value() && *total_updates > uint64_t{1} << 63) {
    return absl::InvalidArgumentError("a total of updates past 2^63");
  }
  for (const auto& [key, seq] : producers) {
    // No producer numbers that far (one a second would take 292 billion
    // years); a copy that says so would leave the producer unable to
    // write again if its replica took the table over.
    if (seq > uint64_t{1} << 63) {
      return absl::InvalidArgumentError(
          absl::StrCat("producer key \"", absl::CEscape(key), "\": a seq past 2^63"));
    }
  }
  PassCutGate();
  absl::ReaderMutexLock cut_lock(&cut_mu_);
  NamedTable* t = FindTable(table);
  if (t == nullptr) return NoTable(table);
  {
    absl::ReaderMutexLock table_lock(&t->mu);
    if (absl::Status bad = CheckStates(*t, entries); !bad.ok()) return bad;
  }
  // Producers first (their lock comes before the table's), then the
  // entries: the cut lock, held shared throughout, keeps a cut from
  // falling between the two.
  std::vector<std::pair<std::string, uint64_t>> copied(producers.begin(), producers.end());
  if (all_producers) {
    absl::flat_hash_set<absl::string_view> listed;
    for (const auto& [key, seq] : producers) listed.insert(key);
    absl::MutexLock lock(&producers_mu_);
    for (const auto& [key, p] : producers_) {
      if (TableOfProducerKey(key) == table && !listed.contains(key)) copied.emplace_back(key, 0);
    }
  }
  for (const auto& [key, seq] : copied) {
    Producer* p;
    {
      absl::MutexLock lock(&producers_mu_);
      std::unique_ptr<Producer>& slot = producers_[key];
      if (slot == nullptr) slot = std::make_unique<Producer>(key, absl::Now());
      p = slot.get();
    }
    absl::MutexLock producer_lock(&p->mu);
    ReviveProducer(p);
    p->last_applied = seq;
    // Durable here as far as this copy's commits say: one lower than held
    // is whatever the primary has (and the next commit records it).
    if (p->durable.load(std::memory_order_relaxed) > seq) {
      p->durable.store(seq, std::memory_order_release);
    }
    MarkProducerDirty(p);
  }
  absl::MutexLock table_lock(&t->mu);
  ++t->version;
  for (const auto& [key, state] : entries) t->SaveForCut(static_cast<uint32_t>(key >> kChunkShift));
  for (const auto& [key, state] : entries) {
    t->table.Restore(key, state, /*trusted=*/true).IgnoreError();  // checked above
    t->MarkEntry(key);
  }
  if (total_updates.has_value()) t->table.set_total_updates(*total_updates);
  t->totals_dirty = true;
  changed_.store(true, std::memory_order_relaxed);
  return absl::OkStatus();
}

// --- Reads ---

std::vector<std::pair<std::string, uint64_t>> EstimatorRegistry::ProducersOf(
    absl::string_view table) const {
  std::vector<std::pair<std::string, uint64_t>> out;
  absl::ReaderMutexLock cut_lock(&cut_mu_);
  absl::ReaderMutexLock lock(&producers_mu_);
  for (const auto& [key, p] : producers_) {
    if (TableOfProducerKey(key) != table) continue;
    absl::MutexLock producer_lock(&p->mu);
    out.emplace_back(key, p->last_applied);
  }
  return out;
}

std::string EstimatorRegistry::TableNameOf(uint64_t id) const {
  absl::ReaderMutexLock lock(&cut_mu_);
  NamedTable* t = FindTableById(id);
  return t == nullptr ? std::string() : t->config.name;
}

absl::StatusOr<std::vector<EntryState>> EstimatorRegistry::Lookup(
    absl::string_view table, absl::Span<const uint64_t> keys) const {
  PassCutGate();
  absl::ReaderMutexLock lock(&cut_mu_);
  NamedTable* t = FindTable(table);
  if (t == nullptr) return NoTable(table);
  absl::ReaderMutexLock table_lock(&t->mu);
  if (t->unreadable) return Damaged(table, t->damage, true);
  std::vector<EntryState> out;
  out.reserve(keys.size());
  for (size_t i = 0; i < keys.size(); ++i) {
    if (keys[i] >= t->table.size()) {
      return KeyOutOfRangeError(keys[i], i, t->table.size());
    }
    out.push_back(t->table.entry(keys[i]));
  }
  return out;
}

absl::StatusOr<std::vector<EntryState>> EstimatorRegistry::Read(absl::string_view table,
                                                                uint64_t first,
                                                                uint64_t count) const {
  PassCutGate();
  absl::ReaderMutexLock lock(&cut_mu_);
  NamedTable* t = FindTable(table);
  if (t == nullptr) return NoTable(table);
  absl::ReaderMutexLock table_lock(&t->mu);
  if (t->unreadable) return Damaged(table, t->damage, true);
  const uint64_t size = t->table.size();
  if (first >= size) {
    return absl::OutOfRangeError(
        absl::StrCat("start key ", first, " is past the last entry (", size - 1, ")"));
  }
  const uint64_t n = std::min(count, size - first);
  absl::Span<const EntryState> all = t->table.entries();
  return std::vector<EntryState>(all.begin() + first, all.begin() + first + n);
}

absl::StatusOr<EstimatorRegistry::Changes> EstimatorRegistry::ChangedSince(
    absl::string_view table, uint64_t since, absl::Span<const uint64_t> keys,
    uint64_t max_entries) const {
  PassCutGate();
  absl::ReaderMutexLock lock(&cut_mu_);
  NamedTable* t = FindTable(table);
  if (t == nullptr) return NoTable(table);
  absl::ReaderMutexLock table_lock(&t->mu);
  if (t->unreadable) return Damaged(table, t->damage, true);
  Changes changes;
  changes.table_id = t->id;
  changes.version = t->version;
  const uint64_t size = t->table.size();
  if (keys.empty()) {
    // Counted first (a compare per chunk), copied only if within the cap.
    uint64_t changed = 0;
    for (uint32_t c = 0; c < t->chunk_versions.size(); ++c) {
      if (since == 0 || t->chunk_versions[c] > since) {
        changed += std::min<uint64_t>(kChunkEntries, size - (uint64_t{c} << kChunkShift));
      }
    }
    if (changed > max_entries) {
      changes.too_many = true;
      return changes;
    }
    changes.entries.reserve(changed);  // no growth: a whole table is large
    for (uint32_t c = 0; c < t->chunk_versions.size(); ++c) {
      if (since != 0 && t->chunk_versions[c] <= since) continue;
      const uint64_t first = uint64_t{c} << kChunkShift;
      const uint64_t last = std::min<uint64_t>(first + kChunkEntries, size);
      for (uint64_t k = first; k < last; ++k) changes.entries.emplace_back(k, t->table.entry(k));
    }
    return changes;
  }
  changes.entries.reserve(since == 0 ? keys.size() : 0);
  for (size_t i = 0; i < keys.size(); ++i) {
    if (keys[i] >= size) {
      return KeyOutOfRangeError(keys[i], i, size);
    }
    if (since == 0 || t->chunk_versions[keys[i] >> kChunkShift] > since) {
      changes.entries.emplace_back(keys[i], t->table.entry(keys[i]));
    }
  }
  std::sort(changes.entries.begin(), changes.entries.end(),
            [](const auto& a, const auto& b) { return a.first < b.first; });
  changes.entries.erase(
      std::unique(changes.entries.begin(), changes.entries.end(),
                  [](const auto& a, const auto& b) { return a.first == b.first; }),
      changes.entries.end());
  return changes;
}

// --- Commits ---

void EstimatorRegistry::Cut::Clear() {
  ops.clear();
  chunks.clear();
  table_totals.clear();
  producers.clear();
  expired_producers.clear();
  fold_wrapped = false;
  used_blocks_ = 0;
  block_fill_ = 0;
}

EntryState* EstimatorRegistry::Cut::Append(uint32_t count) {
  static_assert(kBlockEntries % kChunkEntries == 0, "chunks must not straddle blocks");
  if (used_blocks_ == 0 || block_fill_ + count > kBlockEntries) {
    if (used_blocks_ == blocks_.size()) {
      blocks_.emplace_back(HugePageAllocator<EntryState>().allocate(kBlockEntries));
    }
    ++used_blocks_;
    block_fill_ = 0;
  }
  EntryState* room = blocks_[used_blocks_ - 1].get() + block_fill_;
  block_fill_ += count;
  return room;
}

void EstimatorRegistry::Cut::Trim(size_t keep_entries) {
  const size_t keep = std::max(used_blocks_, (keep_entries + kBlockEntries - 1) / kBlockEntries);
  if (blocks_.size() > keep) blocks_.resize(keep);
}

EstimatorRegistry::NamedTable* EstimatorRegistry::FoldSlice(FoldCursor* fold, uint32_t n, Cut& cut,
                                                            uint32_t* first, uint32_t* end) const {
  if (fold == nullptr || n == 0) return nullptr;
  // The table with the smallest id from the cursor on; past the last, the
  // sweep is done and the next begins.
  auto from = [this](uint64_t id) ABSL_SHARED_LOCKS_REQUIRED(cut_mu_) {
    NamedTable* found = nullptr;
    for (const auto& [table_id, t] : tables_by_id_) {
      if (table_id >= id && (found == nullptr || table_id < found->id)) found = t;
    }
    return found;
  };
  NamedTable* t = from(fold->table_id);
  if (t == nullptr) {
    cut.fold_wrapped = true;
    *fold = {};
    t = from(0);
    if (t == nullptr) return nullptr;
  }
  const uint32_t chunks = ChunkCount(t->entries);
  *first = fold->table_id == t->id ? std::min(fold->chunk, chunks) : 0;
  *end = *first + std::min(n, chunks - *first);
  *fold = *end < chunks ? FoldCursor{t->id, *end} : FoldCursor{t->id + 1, 0};
  return t;
}

void EstimatorRegistry::TakeCut(Cut& cut, absl::Time now, FoldCursor* fold, uint32_t fold_chunks,
                                double fold_per_change) {
  cut.Clear();
  cut.time = now;
  std::vector<uint64_t> owed;  // ids of the tables whose chunks are still to copy
  {
    // The cut point: updates wait only while the cut claims its chunks.
    // Holding the gate first keeps new updates out, so that a stream of
    // them cannot starve the cut of the exclusive lock.
    absl::MutexLock gate(&cut_gate_);
    absl::WriterMutexLock lock(&cut_mu_);
    changed_.store(false, std::memory_order_relaxed);
    cut.number = ++cuts_taken_;
    cut.ops.swap(pending_ops_);
    if (fold != nullptr && fold_per_change > 0) {
      const double more = std::floor(static_cast<double>(PartialChanges()) * fold_per_change);
      fold_chunks = static_cast<uint32_t>(std::min<double>(UINT32_MAX, fold_chunks + more));
    }
    uint32_t fold_first = 0, fold_end = 0;
    const NamedTable* fold_table = FoldSlice(fold, fold_chunks, cut, &fold_first, &fold_end);
    cut.fold_passed = fold_end - fold_first;
    for (const auto& [name, t] : tables_) {
      absl::MutexLock table_lock(&t->mu);
      if (t->totals_dirty) {
        cut.table_totals.emplace_back(t->id, t->table.total_updates());
        t->totals_dirty = false;
      }
      // A damaged table is never folded: its stored state stays as it was
      // until it is reset or deleted (the store keeps its log too).
      const bool folding = t.get() == fold_table && !t->unreadable && t->damage.empty();
      if (t->dirty_chunks.empty() && !folding) continue;
      if (t->ClaimChanges(cut, folding ? fold_first : 0, folding ? fold_end : 0)) {
        owed.push_back(t->id);
      }
    }
    std::vector<Producer*> producers;
    {
      absl::MutexLock dirty_lock(&dirty_producers_mu_);
      producers.swap(dirty_producers_);
    }
    for (Producer* p : producers) {
      absl::MutexLock producer_lock(&p->mu);
      cut.producers.emplace_back(p->id, p->last_applied);
      p->in_dirty_list = false;
      p->last_active = now;
    }
  }
  // The copy, with updates running: a table's lock is held for a slice of
  // chunks at a time; an update copies the chunks it is about to change
  // first, and one more slice. A table deleted or reset in between was
  // copied by that.
  absl::ReaderMutexLock lock(&cut_mu_);
  // The expiry scan too (a lock per producer, up to --max_producers of
  // them: not while updates wait). A producer that gets a session or a batch
  // after the cut point is in use or dirty: it is skipped, or revived as
  // before, and its row written again.
  CollectExpiredProducers(cut);
  for (uint64_t id : owed) {
    NamedTable* t = FindTableById(id);
    if (t == nullptr) continue;
    // Updates holding the lock copy too (a slice each), so a busy table
    // finishes its copy without this thread ever getting the lock.
    while (t->cut_owed.load(std::memory_order_acquire) > 0) {
      if (t->mu.TryLock()) {
        t->SaveSomeForCut(kCutCopySlice);
        t->mu.Unlock();
      } else {
        std::this_thread::yield();
      }
    }
  }
}

uint64_t EstimatorRegistry::PartialChanges() const {
  uint64_t n = 0;
  for (const auto& [name, t] : tables_) {
    absl::MutexLock table_lock(&t->mu);
    for (uint32_t chunk : t->dirty_chunks) {
      const uint64_t changed = t->entry_masks[chunk];
      if (!NamedTable::MostlyChanged(changed, t->CountIn(chunk)))
        n += __builtin_popcountll(changed);
    }
  }
  return n;
}

void EstimatorRegistry::Uncut(const Cut& cut) {
  absl::WriterMutexLock lock(&cut_mu_);
  changed_.store(true, std::memory_order_relaxed);
  // The failed cut's operations happened before any now pending.
  std::vector<TableOp> ops = cut.ops;
  ops.insert(ops.end(), pending_ops_.begin(), pending_ops_.end());
  pending_ops_.swap(ops);
  for (const Cut::Chunk& c : cut.chunks) {
    // A chunk only in the fold slice did not change (the store that asked
    // for the slice moves its cursor back).
    if (c.changed == 0) continue;
    NamedTable* t = FindTableById(c.table_id);
    if (t == nullptr) continue;  // deleted since; its delete op is pending
    absl::MutexLock table_lock(&t->mu);
    t->entry_masks[c.chunk] |= c.changed;
    const uint64_t bit = uint64_t{1} << (c.chunk & 63);
    if ((t->dirty_bits[c.chunk >> 6] & bit) == 0) {
      t->dirty_bits[c.chunk >> 6] |= bit;
      t->dirty_chunks.push_back(c.chunk);
    }
  }
  for (const auto& [id, total] : cut.table_totals) {
    if (NamedTable* t = FindTableById(id)) {
      absl::MutexLock table_lock(&t->mu);
      t->totals_dirty = true;
    }
  }
  for (const auto& [id, seq] : cut.producers) {
    Producer* p = FindProducer(id);
    if (p == nullptr) continue;
    absl::MutexLock producer_lock(&p->mu);
    MarkProducerDirty(p);
  }
  // Their rows were not deleted: they may be chosen again by a later scan.
  for (const std::string& id : cut.expired_producers) {
    if (Producer* p = FindProducer(id)) {
      absl::MutexLock producer_lock(&p->mu);
      p->expiring = false;
    }
  }
}

void EstimatorRegistry::MarkDurable(const Cut& cut) {
  // Only this (the committer's) thread erases producers, so the pointers
  // of this cut's producers stay valid here without the cut lock.
  for (const auto& [id, seq] : cut.producers) {
    Producer* p = FindProducer(id);
    if (p == nullptr) continue;
    uint64_t current = p->durable.load(std::memory_order_relaxed);
    while (current < seq &&
           !p->durable.compare_exchange_weak(current, seq, std::memory_order_release)) {
    }
  }
  if (cut.expired_producers.empty()) return;
  // Their rows are gone for good: forget them, unless one came back since
  // (a session or a batch revived it and its row is to be written again).
  // Exclusive: no update or session holds a producer pointer meanwhile.
  absl::MutexLock gate(&cut_gate_);
  absl::WriterMutexLock lock(&cut_mu_);
  absl::MutexLock producers_lock(&producers_mu_);
  for (const std::string& id : cut.expired_producers) {
    auto it = producers_.find(id);
    if (it == producers_.end()) continue;
    bool forget;
    {
      absl::MutexLock producer_lock(&it->second->mu);
      forget = it->second->expiring && it->second->sessions == 0 && !it->second->in_dirty_list;
    }
    if (forget) {
      producers_.erase(it);
      producers_expired_.fetch_add(1, std::memory_order_relaxed);
    }
  }
}

uint64_t EstimatorRegistry::cuts_taken() const {
  absl::ReaderMutexLock lock(&cut_mu_);
  return cuts_taken_;
}

// --- Loading ---

absl::Status EstimatorRegistry::LoadTable(uint64_t id, const TableConfig& config,
                                          uint64_t total_updates) {
  absl::StatusOr<EstimatorTable> made = MakeTable(config);
  if (!made.ok() && ValidateTableConfig(config, UINT64_MAX).ok()) {
    // Valid but for today's limit: a lowered limit binds new tables only.
    made = EstimatorTable::Create(*ShapeEntries(config.shape, UINT64_MAX), config.rule,
                                  config.initial_estimate);
  }
  if (!made.ok()) {
    return LoadUnreadableTable(
        id, config.name, absl::StrCat("its configuration is invalid: ", made.status().message()));
  }
  made->set_total_updates(total_updates);
  return AddLoaded(std::make_unique<NamedTable>(id, config, *std::move(made)));
}

absl::Status EstimatorRegistry::LoadUnreadableTable(uint64_t id, const std::string& name,
                                                    const std::string& why) {
  // A placeholder of one entry holds the name (so that it is listed, and
  // cannot be created over) until it is deleted.
  TableConfig config;
  config.name = name;
  config.shape = {1};
  config.rule = *FixedRule::Create(1.0);
  auto table =
      std::make_unique<NamedTable>(id, config, *EstimatorTable::Create(1, config.rule, 0.0));
  table->unreadable = true;
  {
    absl::MutexLock table_lock(&table->mu);
    table->damage = why;
  }
  return AddLoaded(std::move(table));
}

absl::Status EstimatorRegistry::AddLoaded(std::unique_ptr<NamedTable> table) {
  absl::WriterMutexLock lock(&cut_mu_);
  const std::string name = table->config.name;
  if (FindTable(name) != nullptr || FindTableById(table->id) != nullptr) {
    return absl::DataLossError(absl::StrCat("stored table \"", name, "\" appears twice"));
  }
  next_table_id_ = std::max(next_table_id_, table->id + 1);
  // Loaded tables count against the budget but are never refused by it.
  total_entries_ += table->entries;
  tables_by_id_[table->id] = table.get();
  tables_[name] = std::move(table);
  return absl::OkStatus();
}

void EstimatorRegistry::LoadChunk(uint64_t table_id, uint32_t chunk,
                                  absl::Span<const EntryState> states) {
  absl::ReaderMutexLock lock(&cut_mu_);
  NamedTable* t = FindTableById(table_id);
  // Left behind by nothing this program does (a delete removes its
  // chunks, and ids are never reused): harmless, skipped.
  if (t == nullptr || t->unreadable) return;
  absl::MutexLock table_lock(&t->mu);
  const uint64_t first = uint64_t{chunk} << kChunkShift;
  if (first >= t->table.size() ||
      states.size() != std::min<uint64_t>(kChunkEntries, t->table.size() - first)) {
    if (t->damage.empty()) {
      t->damage = absl::StrCat("stored chunk ", chunk, " does not fit the table");
    }
    return;
  }
  for (size_t i = 0; i < states.size(); ++i) {
    if (absl::Status s = t->table.Restore(first + i, states[i], /*trusted=*/true); !s.ok()) {
      if (t->damage.empty()) t->damage = std::string(s.message());
      t->table.LoadDamaged(first + i, states[i]);
    }
  }
}

void EstimatorRegistry::LoadEntries(uint64_t table_id,
                                    absl::Span<const std::pair<uint64_t, EntryState>> entries) {
  absl::ReaderMutexLock lock(&cut_mu_);
  NamedTable* t = FindTableById(table_id);
  if (t == nullptr || t->unreadable) return;
  absl::MutexLock table_lock(&t->mu);
  for (const auto& [key, state] : entries) {
    if (key >= t->table.size()) {
      if (t->damage.empty()) {
        t->damage = absl::StrCat("a logged entry ", key, " is past the table's end");
      }
      continue;
    }
    if (absl::Status s = t->table.Restore(key, state, /*trusted=*/true); !s.ok()) {
      if (t->damage.empty()) t->damage = std::string(s.message());
      t->table.LoadDamaged(key, state);
    }
  }
}

void EstimatorRegistry::LoadDamage(uint64_t table_id, const std::string& why) {
  absl::ReaderMutexLock lock(&cut_mu_);
  NamedTable* t = FindTableById(table_id);
  if (t == nullptr) return;
  absl::MutexLock table_lock(&t->mu);
  if (t->damage.empty()) t->damage = why;
}

void EstimatorRegistry::LoadProducer(absl::string_view producer, uint64_t last_seq,
                                     absl::Time last_active) {
  // Every stored producer loads, past `max_producers` too.
  // Unknown, or in the future (a clock set back): counted from now.
  const absl::Time now = absl::Now();
  if (last_active == absl::InfinitePast() || last_active > now) last_active = now;
  absl::MutexLock lock(&producers_mu_);
  std::unique_ptr<Producer>& p = producers_[producer];
  if (p == nullptr) p = std::make_unique<Producer>(std::string(producer), last_active);
  absl::MutexLock producer_lock(&p->mu);
  p->last_applied = last_seq;
  p->durable.store(last_seq, std::memory_order_release);
}

void EstimatorRegistry::LoadNextTableId(uint64_t next_id) {
  absl::WriterMutexLock lock(&cut_mu_);
  next_table_id_ = std::max(next_table_id_, next_id);
}

}  // namespace ccbeta
