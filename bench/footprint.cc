#include "bench/footprint.h"

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <memory>
#include <thread>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"
#include "absl/types/span.h"
#include "base/child_process.h"
#include "bench/workload.h"
#include "client/client.h"
#include "server/store/sqlite.h"

namespace ccbeta::bench {
namespace {

// Resident set of a process, bytes (VmRSS), or 0.
uint64_t ResidentBytes(pid_t pid) {
  const double mib = ResidentMiB(pid);
  return mib < 0 ? 0 : static_cast<uint64_t>(mib * 1024 * 1024);
}

uint64_t FileBytes(const std::string& path) {
  std::error_code ec;
  const uintmax_t n = std::filesystem::file_size(path, ec);
  return ec ? 0 : n;
}

// Starts `daemon` and waits, up to `wait`, until it serves on `target`.
bool StartServing(ChildProcess& daemon, const std::string& target, absl::Duration wait) {
  return daemon.Start() &&
         WaitUntilServing(target, wait, {}, [&] { return daemon.Exited(); }).ok();
}

// Every entry of `table` once, in key order, batches of 4,096, then Sync:
// the whole table is then in the database.
absl::Status WriteEveryEntry(Client* client, const std::string& table, uint64_t entries) {
  LockstepStream::Options so;
  so.producer_id = ProducerId("footprint");
  auto stream = LockstepStream::Open(client, so);
  if (!stream.ok()) return stream.status();
  std::vector<uint64_t> keys;
  std::vector<double> values;
  for (uint64_t first = 0; first < entries; first += 4096) {
    keys.clear();
    values.clear();
    for (uint64_t k = first; k < std::min<uint64_t>(entries, first + 4096); ++k) {
      keys.push_back(k);
      values.push_back(static_cast<double>(k & 1023) / 1024);
    }
    if (auto r = (*stream)->Apply(table, keys, values); !r.ok()) return r.status();
  }
  return (*stream)->Sync();
}

// `count` updates at uniformly random keys of `table`, batches of 4,096,
// then Sync.
absl::Status WriteScattered(Client* client, const std::string& table, uint64_t entries,
                            uint64_t count) {
  LockstepStream::Options so;
  so.producer_id = ProducerId("footprint-scattered");
  auto stream = LockstepStream::Open(client, so);
  if (!stream.ok()) return stream.status();
  Workload w;
  w.entries = entries;
  KeyGen keys(w, 11);
  std::vector<uint64_t> batch;
  std::vector<double> values(4096, 0.25);
  for (uint64_t done = 0; done < count; done += 4096) {
    batch.clear();
    for (int i = 0; i < 4096; ++i) batch.push_back(keys.Next());
    if (auto r = (*stream)->Apply(table, batch, values); !r.ok()) return r.status();
  }
  return (*stream)->Sync();
}

uint64_t LogRecords(const std::string& db) {
  store::Database::Options o;
  o.read_only = true;
  o.create = false;
  absl::StatusOr<std::unique_ptr<store::Database>> d = store::Database::Open(db, o);
  if (!d.ok()) return 0;
  return static_cast<uint64_t>(
      (*d)->QueryInt("SELECT coalesce(sum(length(data)), 0) / 72 FROM log").value_or(0));
}

// The end of ccbetad's log at `path`, for a failure's message: a failure
// here once came from CI with no more than the client's UNAVAILABLE to go by.
std::string LogTail(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  std::string log(std::istreambuf_iterator<char>(in), {});
  if (log.size() > 600) log = "..." + log.substr(log.size() - 600);
  return log.empty() ? "(empty)" : log;
}

}  // namespace

Footprint MeasureFootprint(const std::string& binary, const std::string& dir, uint64_t entries) {
  Footprint f;
  f.entries = entries;
  const std::string socket = dir + "/footprint.sock", db = dir + "/footprint.db";
  const std::string target = "unix:" + socket, log = dir + "/footprint.log";
  ChildProcess daemon(binary, {"--listen=" + target, "--db=" + db,
                               absl::StrCat("--max_entries_per_table=", entries)});
  daemon.set_output(log);
  auto fail = [&](const std::string& why) {
    f.error = absl::StrCat(why, "; ccbetad's log: ", LogTail(log));
    return f;
  };
  if (!StartServing(daemon, target, absl::Seconds(30))) return fail("ccbetad did not start");
  f.rss_empty = ResidentBytes(daemon.pid());
  Client::Options options;
  options.timeout = absl::Minutes(5);
  auto client = Client::Connect(target, options);
  v1::Table spec;
  spec.set_name("bench.footprint");
  spec.add_shape(static_cast<uint32_t>(entries));
  Clock::time_point t0 = Clock::now();
  if (absl::StatusOr<v1::Table> created = client->CreateTable(spec); !created.ok()) {
    return fail(created.status().ToString());
  }
  f.create_s = SecondsSince(t0);
  f.rss_created = ResidentBytes(daemon.pid());
  t0 = Clock::now();
  if (absl::Status s = WriteEveryEntry(client.get(), spec.name(), entries); !s.ok()) {
    return fail(s.ToString());
  }
  f.write_s = SecondsSince(t0);
  f.rss_written = ResidentBytes(daemon.pid());
  // Idle, the committer gives back the copy its last large commits used.
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  f.rss_idle = ResidentBytes(daemon.pid());
  client.reset();
  if (const int code = daemon.Stop(); code != 0) return fail(absl::StrCat("ccbetad exited ", code));
  f.db_bytes = FileBytes(db) + FileBytes(db + "-wal");
  t0 = Clock::now();
  if (!StartServing(daemon, target, absl::Minutes(5))) {
    return fail("ccbetad did not start again on its database");
  }
  f.start_s = SecondsSince(t0);
  f.rss_restarted = ResidentBytes(daemon.pid());
  // It really has them: the last entry has its one update.
  auto again = Client::Connect(target, options);
  const uint64_t last = entries - 1;
  absl::StatusOr<std::vector<v1::Entry>> e =
      again->Lookup(spec.name(), absl::MakeConstSpan(&last, 1));
  if (!e.ok() || e->size() != 1 || (*e)[0].count() != 1) {
    return fail("the restarted ccbetad does not have the entries written");
  }
  t0 = Clock::now();
  if (absl::Status s = WriteScattered(again.get(), spec.name(), entries, entries); !s.ok()) {
    return fail(s.ToString());
  }
  f.scatter_s = SecondsSince(t0);
  again.reset();
  // The log, logged faster than it was folded, goes back to its bound with
  // the server idle: until it stops shrinking (5 s: a sweep round a 16M
  // table must pass before rows can go), at most two minutes.
  uint64_t before = LogRecords(db), steady = 0;
  for (int i = 0; i < 240 && steady < 10; ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
    const uint64_t now = LogRecords(db);
    steady = now == before ? steady + 1 : 0;
    before = now;
  }
  if (const int code = daemon.Stop(); code != 0) return fail(absl::StrCat("ccbetad exited ", code));
  f.full_db_bytes = FileBytes(db) + FileBytes(db + "-wal");
  f.log_records = LogRecords(db);
  t0 = Clock::now();
  if (!StartServing(daemon, target, absl::Minutes(5))) {
    return fail("ccbetad did not start on its database with a full log");
  }
  f.full_start_s = SecondsSince(t0);
  daemon.Stop();
  f.ok = true;
  return f;
}

}  // namespace ccbeta::bench
