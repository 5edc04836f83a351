// ccbeta-bench: the service's speed beside its ceiling. Runs the same
// Update-stream workload against a ccbetad (--target) and against a bare
// gRPC echo service built in (the same messages, answered with result
// arrays of the same sizes and no work: the most any RPC service can do on
// this machine), and prints both with their ratio, as a table and as CSV.
//
//   ccbeta-bench --target=127.0.0.1:50051 [--csv=FILE] [--seconds=2]
//                [--batches=1,16,256,4096] [--streams=1,4,16,64] [--keys=uniform|skewed]
//
// Measured: single-update round trips on one stream (p50, p99, p99.9), and
// throughput (updates acknowledged per second) for each batch size on one
// stream and for each stream count with batches of 256, each stream keeping
// up to --window batches in flight; and, without RPC, the core's batch update
// in process and what a user would do with SQLite alone (read, ccBeta,
// UPSERT, a transaction a batch). bench/run_bench.sh starts the ccbetad.

#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <deque>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <hiredis/hiredis.h>

#include "CLI/CLI.hpp"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/synchronization/mutex.h"
#include "bench/latency_histogram.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "client/client.h"
#include "server/estimator/estimator_table.h"
#include "server/store/sqlite.h"

namespace ccbeta::bench {
namespace {

using Clock = std::chrono::steady_clock;

// --- The bare echo service -------------------------------------------------

// Answers `open` with `opened` and every batch with a result whose four
// per-key arrays have the batch's length: the reply ccbetad sends, without
// applying anything. Keeps reading while a write is in flight, as ccbetad's
// reactor does, so the comparison is like for like.
class EchoReactor final : public grpc::ServerBidiReactor<v1::UpdateRequest, v1::UpdateResponse> {
 public:
  EchoReactor() { StartRead(&request_); }

 private:
  void OnReadDone(bool ok) override {
    absl::MutexLock lock(&mu_);
    if (!ok) {
      reading_done_ = true;
      PumpLocked();
      return;
    }
    auto reply = std::make_unique<v1::UpdateResponse>();
    if (request_.has_open()) {
      reply->mutable_opened()->set_last_applied_seq(0);
    } else {
      const v1::UpdateBatch& b = request_.batch();
      v1::BatchResult* r = reply->mutable_result();
      r->set_seq(b.seq());
      const int n = b.keys_size();
      r->mutable_estimates()->Add(b.values().begin(), b.values().end());
      r->mutable_betas()->Resize(n, 0.0);
      r->mutable_ccs()->Resize(n, 0.0);
      r->mutable_counts()->Resize(n, 0);
      reply->set_durable_seq(b.seq());
    }
    queue_.push_back(std::move(reply));
    PumpLocked();
    StartRead(&request_);
  }
  void OnWriteDone(bool ok) override {
    absl::MutexLock lock(&mu_);
    in_flight_.reset();
    if (!ok) broken_ = true;
    PumpLocked();
  }
  void OnDone() override { delete this; }
  void PumpLocked() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) {
    if (in_flight_ != nullptr || finished_) return;
    if (!broken_ && !queue_.empty()) {
      in_flight_ = std::move(queue_.front());
      queue_.pop_front();
      StartWrite(in_flight_.get());
      return;
    }
    if (broken_ || reading_done_) {
      finished_ = true;
      Finish(grpc::Status::OK);
    }
  }

  v1::UpdateRequest request_;
  absl::Mutex mu_;
  std::deque<std::unique_ptr<v1::UpdateResponse>> queue_ ABSL_GUARDED_BY(mu_);
  std::unique_ptr<v1::UpdateResponse> in_flight_ ABSL_GUARDED_BY(mu_);
  bool reading_done_ ABSL_GUARDED_BY(mu_) = false;
  bool broken_ ABSL_GUARDED_BY(mu_) = false;
  bool finished_ ABSL_GUARDED_BY(mu_) = false;
};

class EchoService final : public v1::Estimators::CallbackService {
  grpc::ServerBidiReactor<v1::UpdateRequest, v1::UpdateResponse>* Update(
      grpc::CallbackServerContext*) override {
    return new EchoReactor();
  }
};

// --- The workload ----------------------------------------------------------

struct Workload {
  std::string table = "bench.q";
  uint64_t entries = 4096;
  bool skewed = false;
};

// Keys for one stream: uniform, or skewed (key = entries * u^4: the lowest
// 6% of keys get half the updates).
std::vector<uint64_t> Keys(const Workload& w, uint64_t seed, size_t n) {
  std::mt19937_64 rng(seed);
  std::vector<uint64_t> keys(n);
  for (uint64_t& k : keys) {
    const double u = static_cast<double>(rng() >> 11) * 0x1.0p-53;
    k = static_cast<uint64_t>(static_cast<double>(w.entries) * (w.skewed ? u * u * u * u : u));
    if (k >= w.entries) k = w.entries - 1;
  }
  return keys;
}

std::string ProducerId(const std::string& what) {
  return absl::StrCat("ccbeta-bench/", getpid(), "/", what);
}

using Stream = grpc::ClientReaderWriter<v1::UpdateRequest, v1::UpdateResponse>;

// Opens a session; returns the next seq, or 0 on failure.
uint64_t Open(Stream& s, const std::string& producer) {
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id(producer);
  v1::UpdateResponse r;
  if (!s.Write(open)) return 0;
  while (s.Read(&r)) {
    if (r.has_opened()) return r.opened().last_applied_seq() + 1;
  }
  return 0;
}

void FillBatch(v1::UpdateRequest& req, const Workload& w, uint64_t seq,
               const std::vector<uint64_t>& keys, size_t& cursor, int n) {
  v1::UpdateBatch* b = req.mutable_batch();
  b->set_seq(seq);
  b->set_table(w.table);
  b->clear_keys();
  b->clear_values();
  for (int i = 0; i < n; ++i) {
    b->add_keys(keys[cursor]);
    b->add_values(static_cast<double>(cursor & 1023) * (1.0 / 1024));
    cursor = (cursor + 1) % keys.size();
  }
}

// Single-update round trips: `count` after `count / 10` of warm-up.
LatencyHistogram RoundTrips(v1::Estimators::Stub* stub, const Workload& w, int count) {
  LatencyHistogram h;
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> s = stub->Update(&ctx);
  uint64_t seq = Open(*s, ProducerId("latency"));
  if (seq == 0) return h;
  const std::vector<uint64_t> keys = Keys(w, 7, 4096);
  size_t cursor = 0;
  v1::UpdateRequest req;
  v1::UpdateResponse r;
  for (int i = -count / 10; i < count; ++i) {
    FillBatch(req, w, seq++, keys, cursor, 1);
    const Clock::time_point t0 = Clock::now();
    if (!s->Write(req)) return h;
    do {
      if (!s->Read(&r)) return h;
    } while (!r.has_result());
    const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count();
    if (i >= 0) h.Record(static_cast<uint64_t>(ns));
  }
  s->WritesDone();
  while (s->Read(&r)) {
  }
  s->Finish().IgnoreError();
  return h;
}

// Updates acknowledged per second over `seconds` (after a short warm-up),
// with `streams` streams of batches of `batch`, up to `window` in flight each.
double Throughput(v1::Estimators::Stub* stub, const Workload& w, int streams, int batch,
                  int window, double seconds) {
  std::atomic<uint64_t> acked{0};
  std::atomic<bool> counting{false}, stop{false};
  std::vector<std::thread> threads;
  for (int t = 0; t < streams; ++t) {
    threads.emplace_back([&, t] {
      grpc::ClientContext ctx;
      std::unique_ptr<Stream> s = stub->Update(&ctx);
      uint64_t seq = Open(*s, ProducerId(absl::StrCat("throughput/", streams, "x", batch, "/", t)));
      if (seq == 0) return;
      const std::vector<uint64_t> keys = Keys(w, 100 + static_cast<uint64_t>(t), 1 << 16);
      absl::Mutex mu;
      int in_flight = 0;
      bool reader_done = false;
      std::thread reader([&] {
        v1::UpdateResponse r;
        while (s->Read(&r)) {
          if (!r.has_result()) continue;
          if (counting.load(std::memory_order_relaxed)) {
            acked.fetch_add(static_cast<uint64_t>(r.result().estimates_size()),
                            std::memory_order_relaxed);
          }
          absl::MutexLock lock(&mu);
          --in_flight;
        }
        absl::MutexLock lock(&mu);
        reader_done = true;
      });
      size_t cursor = 0;
      v1::UpdateRequest req;
      while (!stop.load(std::memory_order_relaxed)) {
        {
          absl::MutexLock lock(&mu);
          auto room = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
            return in_flight < window || reader_done;
          };
          mu.Await(absl::Condition(&room));
          if (reader_done) break;
          ++in_flight;
        }
        FillBatch(req, w, seq++, keys, cursor, batch);
        if (!s->Write(req)) break;
      }
      s->WritesDone();
      reader.join();
      s->Finish().IgnoreError();
    });
  }
  std::this_thread::sleep_for(std::chrono::milliseconds(300));  // warm-up
  counting = true;
  const Clock::time_point t0 = Clock::now();
  std::this_thread::sleep_for(std::chrono::duration<double>(seconds));
  counting = false;
  const double elapsed = std::chrono::duration<double>(Clock::now() - t0).count();
  const uint64_t done = acked.load();
  stop = true;
  for (std::thread& t : threads) t.join();
  return static_cast<double>(done) / elapsed;
}

// Durable throughput: updates per second that became durable (seen in
// `durable_seq`), and for each batch the time from sending it to seeing it
// durable. One stream, `window` batches in flight.
struct Durable {
  double updates_per_s = 0;
  LatencyHistogram lag;
};

Durable DurableRun(v1::Estimators::Stub* stub, const Workload& w, int batch, int window,
                   double seconds) {
  Durable out;
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> s = stub->Update(&ctx);
  const uint64_t first = Open(*s, ProducerId(absl::StrCat("durable/", batch)));
  if (first == 0) return out;
  const std::vector<uint64_t> keys = Keys(w, 5, 1 << 16);
  absl::Mutex mu;
  std::deque<std::pair<uint64_t, Clock::time_point>> sent;  // seq, when; not yet durable
  uint64_t next = first, applied = first - 1, durable_updates = 0;
  bool reader_done = false, counting = false;
  Clock::time_point t0;
  std::thread reader([&] {
    v1::UpdateResponse r;
    while (s->Read(&r)) {
      const Clock::time_point now = Clock::now();
      absl::MutexLock lock(&mu);
      if (r.has_result()) applied = std::max(applied, r.result().seq());
      while (!sent.empty() && sent.front().first <= r.durable_seq()) {
        if (counting) {
          out.lag.Record(static_cast<uint64_t>(
              std::chrono::duration_cast<std::chrono::nanoseconds>(now - sent.front().second)
                  .count()));
          durable_updates += static_cast<uint64_t>(batch);
        }
        sent.pop_front();
      }
    }
    absl::MutexLock lock(&mu);
    reader_done = true;
  });
  size_t cursor = 0;
  v1::UpdateRequest req;
  const Clock::time_point start = Clock::now();
  const auto warm = std::chrono::milliseconds(300);
  const auto total = warm + std::chrono::duration_cast<Clock::duration>(
                                std::chrono::duration<double>(seconds));
  while (Clock::now() - start < total) {
    {
      absl::MutexLock lock(&mu);
      auto room = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) {
        return next - 1 - applied < static_cast<uint64_t>(window) || reader_done;
      };
      mu.Await(absl::Condition(&room));
      if (reader_done) break;
      if (!counting && Clock::now() - start >= warm) {
        counting = true;
        t0 = Clock::now();
        sent.clear();  // batches sent in the warm-up are not timed
      }
      sent.emplace_back(next, Clock::now());
    }
    FillBatch(req, w, next, keys, cursor, batch);
    ++next;
    if (!s->Write(req)) break;
  }
  double elapsed;
  {
    absl::MutexLock lock(&mu);
    elapsed = std::chrono::duration<double>(Clock::now() - t0).count();
    out.updates_per_s = static_cast<double>(durable_updates) / elapsed;
  }
  s->WritesDone();
  reader.join();
  s->Finish().IgnoreError();
  return out;
}

// --- The baselines without RPC ----------------------------------------------

// The core's batch update in this process: what the service adds its RPC to.
double InProcess(const Workload& w, int batch, double seconds) {
  EstimatorTable table = *EstimatorTable::Create(w.entries, *CcBetaRule::Create({}), 0.0);
  const std::vector<uint64_t> keys = Keys(w, 3, 1 << 16);
  std::vector<double> values(keys.size());
  for (size_t i = 0; i < values.size(); ++i) values[i] = static_cast<double>(i & 1023) / 1024;
  uint64_t done = 0;
  size_t cursor = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end = t0 + std::chrono::duration_cast<Clock::duration>(
                                         std::chrono::duration<double>(seconds));
  while (Clock::now() < end) {
    for (int rep = 0; rep < 64; ++rep) {
      if (cursor + static_cast<size_t>(batch) > keys.size()) cursor = 0;
      const absl::Status s =
          table.Apply(absl::MakeConstSpan(keys).subspan(cursor, static_cast<size_t>(batch)),
                      absl::MakeConstSpan(values).subspan(cursor, static_cast<size_t>(batch)));
      if (!s.ok()) return 0;
      cursor += static_cast<size_t>(batch);
      done += static_cast<uint64_t>(batch);
    }
  }
  return static_cast<double>(done) / std::chrono::duration<double>(Clock::now() - t0).count();
}

// What a user without a server would write: the state in an SQLite table
// (WAL, synchronous=FULL), each update a read of the row, the same ccBeta
// step in C++, and an UPSERT, `batch` updates to a transaction.
double Sqlite(const Workload& w, int batch, double seconds, const std::string& path) {
  absl::StatusOr<std::unique_ptr<store::Database>> db = store::Database::Open(path, {});
  if (!db.ok()) return 0;
  store::Database& d = **db;
  if (!d.Exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL;"
              "CREATE TABLE IF NOT EXISTS q(key INTEGER PRIMARY KEY, estimate REAL, beta REAL, "
              "cc REAL, count INTEGER, s0 REAL, s1 REAL, s2 REAL)")
           .ok()) {
    return 0;
  }
  absl::StatusOr<store::Statement> read =
      d.Prepare("SELECT estimate, beta, cc, count, s0, s1, s2 FROM q WHERE key = ?");
  absl::StatusOr<store::Statement> write = d.Prepare(
      "INSERT INTO q VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(key) DO UPDATE SET "
      "estimate = excluded.estimate, beta = excluded.beta, cc = excluded.cc, "
      "count = excluded.count, s0 = excluded.s0, s1 = excluded.s1, s2 = excluded.s2");
  if (!read.ok() || !write.ok()) return 0;
  const CcBetaRule rule = *CcBetaRule::Create({});
  const std::vector<uint64_t> keys = Keys(w, 3, 1 << 16);
  size_t cursor = 0;
  uint64_t done = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end = t0 + std::chrono::duration_cast<Clock::duration>(
                                         std::chrono::duration<double>(seconds));
  while (Clock::now() < end) {
    absl::StatusOr<store::Transaction> tx = store::Transaction::Begin(d);
    if (!tx.ok()) return 0;
    for (int i = 0; i < batch; ++i, cursor = (cursor + 1) % keys.size()) {
      const int64_t key = static_cast<int64_t>(keys[cursor]);
      EntryState e;
      read->Reset();
      if (!read->BindInt(0, key).ok()) return 0;
      absl::StatusOr<bool> row = read->Step();
      if (!row.ok()) return 0;
      if (*row) {
        e.estimate = read->ColumnDouble(0);
        e.beta = read->ColumnDouble(1);
        e.cc = read->ColumnDouble(2);
        e.count = static_cast<uint64_t>(read->ColumnInt(3));
        for (int j = 0; j < 3; ++j) e.rule_state[j] = read->ColumnDouble(4 + j);
      }
      const double error = static_cast<double>(cursor & 1023) / 1024 - e.estimate;
      e.beta = rule.NextBeta(e, error);
      e.estimate += e.beta * error;
      ++e.count;
      write->Reset();
      if (!write->BindInt(0, key).ok() || !write->BindDouble(1, e.estimate).ok() ||
          !write->BindDouble(2, e.beta).ok() || !write->BindDouble(3, e.cc).ok() ||
          !write->BindInt(4, static_cast<int64_t>(e.count)).ok() ||
          !write->BindDouble(5, e.rule_state[0]).ok() ||
          !write->BindDouble(6, e.rule_state[1]).ok() ||
          !write->BindDouble(7, e.rule_state[2]).ok() || !write->Run().ok()) {
        return 0;
      }
    }
    if (!tx->Commit().ok()) return 0;
    done += static_cast<uint64_t>(batch);
  }
  return static_cast<double>(done) / std::chrono::duration<double>(Clock::now() - t0).count();
}

// --- Redis with a Lua ccBeta script -----------------------------------------

struct RedisReplyFree {
  void operator()(redisReply* r) const { freeReplyObject(r); }
};
using Reply = std::unique_ptr<redisReply, RedisReplyFree>;
struct RedisFree {
  void operator()(redisContext* c) const { redisFree(c); }
};
using Redis = std::unique_ptr<redisContext, RedisFree>;

Redis ConnectRedis(const std::string& host, int port) {
  Redis r(redisConnect(host.c_str(), port));
  if (r == nullptr || r->err) return nullptr;
  return r;
}

// The argv of one EVALSHA applying `n` pairs.
struct Call {
  std::vector<std::string> args;
  std::vector<const char*> argv;
  std::vector<size_t> lens;
  void Build(const std::string& sha, const std::string& table, const std::vector<uint64_t>& keys,
             size_t& cursor, int n) {
    args = {"EVALSHA", sha, "1", table};
    for (int i = 0; i < n; ++i) {
      args.push_back(std::to_string(keys[cursor]));
      args.push_back(absl::StrFormat("%.17g", static_cast<double>(cursor & 1023) / 1024));
      cursor = (cursor + 1) % keys.size();
    }
    argv.clear();
    lens.clear();
    for (const std::string& a : args) {
      argv.push_back(a.data());
      lens.push_back(a.size());
    }
  }
};

std::string LoadScript(redisContext* r, const std::string& path) {
  std::ifstream in(path);
  std::stringstream text;
  text << in.rdbuf();
  Reply reply(static_cast<redisReply*>(redisCommand(r, "SCRIPT LOAD %s", text.str().c_str())));
  if (!reply || reply->type != REDIS_REPLY_STRING) return "";
  return std::string(reply->str, reply->len);
}

LatencyHistogram RedisRoundTrips(redisContext* r, const std::string& sha, const Workload& w,
                                 int count) {
  LatencyHistogram h;
  const std::vector<uint64_t> keys = Keys(w, 7, 4096);
  size_t cursor = 0;
  Call call;
  for (int i = -count / 10; i < count; ++i) {
    call.Build(sha, "bench:rt", keys, cursor, 1);
    const Clock::time_point t0 = Clock::now();
    Reply reply(static_cast<redisReply*>(redisCommandArgv(
        r, static_cast<int>(call.argv.size()), call.argv.data(), call.lens.data())));
    if (!reply || reply->type != REDIS_REPLY_ARRAY) return h;
    const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count();
    if (i >= 0) h.Record(static_cast<uint64_t>(ns));
  }
  return h;
}

// Pipelined: `window` calls of `batch` pairs in flight on one connection.
double RedisThroughput(redisContext* r, const std::string& sha, const Workload& w, int batch,
                       int window, double seconds) {
  const std::vector<uint64_t> keys = Keys(w, 100, 1 << 16);
  size_t cursor = 0;
  Call call;
  auto send = [&] {
    call.Build(sha, "bench:tp", keys, cursor, batch);
    redisAppendCommandArgv(r, static_cast<int>(call.argv.size()), call.argv.data(),
                           call.lens.data());
  };
  for (int i = 0; i < window; ++i) send();
  uint64_t done = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end = t0 + std::chrono::duration_cast<Clock::duration>(
                                         std::chrono::duration<double>(seconds));
  int outstanding = window;
  while (outstanding > 0) {
    void* raw = nullptr;
    if (redisGetReply(r, &raw) != REDIS_OK) return 0;
    Reply reply(static_cast<redisReply*>(raw));
    --outstanding;
    if (reply->type == REDIS_REPLY_ARRAY) done += reply->elements;
    if (Clock::now() < end) {
      send();
      ++outstanding;
    }
  }
  return static_cast<double>(done) / std::chrono::duration<double>(Clock::now() - t0).count();
}

// The Lua script and the core agree: the same 2,000 pairs, the largest
// difference in the estimates they report.
double RedisAgreement(redisContext* r, const std::string& sha, const Workload& w) {
  EstimatorTable table = *EstimatorTable::Create(w.entries, *CcBetaRule::Create({}), 0.0);
  const std::vector<uint64_t> keys = Keys(w, 11, 2000);
  size_t cursor = 0;
  Call call;
  call.Build(sha, "bench:check", keys, cursor, 2000);
  Reply del(static_cast<redisReply*>(redisCommand(r, "DEL bench:check")));
  Reply reply(static_cast<redisReply*>(redisCommandArgv(
      r, static_cast<int>(call.argv.size()), call.argv.data(), call.lens.data())));
  if (!reply || reply->type != REDIS_REPLY_ARRAY || reply->elements != keys.size()) return -1;
  std::vector<double> values(keys.size()), estimates(keys.size()), betas(keys.size()),
      ccs(keys.size());
  std::vector<uint64_t> counts(keys.size());
  for (size_t i = 0; i < keys.size(); ++i) values[i] = static_cast<double>(i & 1023) / 1024;
  if (!table
           .Apply(keys, values,
                  {absl::MakeSpan(estimates), absl::MakeSpan(betas), absl::MakeSpan(ccs),
                   absl::MakeSpan(counts)})
           .ok()) {
    return -1;
  }
  double worst = 0;
  for (size_t i = 0; i < keys.size(); ++i) {
    worst = std::max(worst, std::abs(std::stod(reply->element[i]->str) - estimates[i]));
  }
  return worst;
}

std::vector<int> ParseList(const std::string& s) {
  std::vector<int> out;
  size_t start = 0;
  while (start <= s.size()) {
    const size_t comma = s.find(',', start);
    out.push_back(std::stoi(s.substr(start, comma - start)));
    if (comma == std::string::npos) break;
    start = comma + 1;
  }
  return out;
}

}  // namespace
}  // namespace ccbeta::bench

int main(int argc, char** argv) {
  using namespace ccbeta;  // NOLINT: a program's main file
  using namespace ccbeta::bench;  // NOLINT
  CLI::App app{"ccbeta-bench: ccbetad's Update stream beside a bare gRPC echo of the same messages"};
  std::string target, csv, batches = "1,16,256,4096", streams = "1,4,16,64", keys = "uniform";
  std::string redis, redis_script = "bench/ccbeta.lua", target_normal;
  double seconds = 2.0;
  int count = 20000, window = 16;
  app.add_option("--target", target, "the ccbetad to measure (host:port or unix:PATH)")->required();
  app.add_option("--csv", csv, "also write the rows to this CSV file");
  app.add_option("--seconds", seconds, "per throughput point")->capture_default_str();
  app.add_option("--count", count, "round trips measured")->capture_default_str();
  app.add_option("--window", window, "batches in flight per stream")->capture_default_str();
  app.add_option("--batches", batches, "batch sizes on one stream")->capture_default_str();
  app.add_option("--streams", streams, "stream counts, batches of 256")->capture_default_str();
  app.add_option("--redis", redis, "also a Redis with the Lua script: host:port");
  app.add_option("--target_normal", target_normal,
                 "a second ccbetad, run with --synchronous=normal, for the durable figures");
  app.add_option("--redis_script", redis_script, "the Lua ccBeta script")->capture_default_str();
  app.add_option("--keys", keys, "uniform or skewed")
      ->check(CLI::IsMember({"uniform", "skewed"}))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  Workload w;
  w.skewed = keys == "skewed";

  // The echo service, in this process, on loopback TCP.
  EchoService echo;
  grpc::ServerBuilder builder;
  int echo_port = 0;
  builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &echo_port);
  builder.RegisterService(&echo);
  builder.SetMaxReceiveMessageSize(16 << 20);
  std::unique_ptr<grpc::Server> echo_server = builder.BuildAndStart();
  if (echo_server == nullptr) {
    std::fprintf(stderr, "ccbeta-bench: cannot start the echo service\n");
    return 1;
  }
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(-1);
  // Separate channels per target (a channel is one HTTP/2 connection).
  auto echo_stub = v1::Estimators::NewStub(grpc::CreateCustomChannel(
      absl::StrCat("127.0.0.1:", echo_port), grpc::InsecureChannelCredentials(), args));
  auto server_stub = v1::Estimators::NewStub(
      grpc::CreateCustomChannel(target, grpc::InsecureChannelCredentials(), args));

  auto client = Client::Connect(target);
  v1::Table spec;
  spec.set_name(w.table);
  spec.add_shape(1024);
  spec.add_shape(4);
  spec.set_description("ccbeta-bench");
  if (absl::StatusOr<v1::Table> t = client->CreateTable(spec); !t.ok()) {
    std::fprintf(stderr, "ccbeta-bench: %s: %s\n", target.c_str(), t.status().ToString().c_str());
    return 1;
  }

  std::string rows = "target,test,streams,batch,updates_per_s,p50_us,p99_us,p999_us\n";
  auto row = [&rows](const std::string& who, const std::string& test, int s, int b, double ups,
                     const LatencyHistogram* h) {
    absl::StrAppendFormat(&rows, "%s,%s,%d,%d,%.0f,%s,%s,%s\n", who, test, s, b, ups,
                          h ? absl::StrFormat("%.1f", h->Quantile(0.5) / 1e3) : "",
                          h ? absl::StrFormat("%.1f", h->Quantile(0.99) / 1e3) : "",
                          h ? absl::StrFormat("%.1f", h->Quantile(0.999) / 1e3) : "");
  };

  std::printf("ccbeta-bench: ccbetad at %s against a bare gRPC echo (same messages), [1024, 4] "
              "ccBeta table, %s keys\n\n",
              target.c_str(), keys.c_str());
  std::printf("single-update round trip, one stream, %d trips (us)\n", count);
  std::printf("%-10s %9s %9s %9s %9s\n", "", "p50", "p99", "p99.9", "mean");
  const LatencyHistogram le = RoundTrips(echo_stub.get(), w, count);
  const LatencyHistogram ls = RoundTrips(server_stub.get(), w, count);
  for (const auto& [who, h] : {std::pair{"echo", &le}, std::pair{"ccbetad", &ls}}) {
    std::printf("%-10s %9.1f %9.1f %9.1f %9.1f\n", who, h->Quantile(0.5) / 1e3,
                h->Quantile(0.99) / 1e3, h->Quantile(0.999) / 1e3, h->mean() / 1e3);
    row(who, "round_trip", 1, 1, 0, h);
  }
  std::printf("%-10s %8.2fx %8.2fx %8.2fx   (targets: p50 <= 1.2x, p99 <= 1.5x)\n\n",
              "ratio", static_cast<double>(ls.Quantile(0.5)) / le.Quantile(0.5),
              static_cast<double>(ls.Quantile(0.99)) / le.Quantile(0.99),
              static_cast<double>(ls.Quantile(0.999)) / le.Quantile(0.999));

  std::printf("throughput, updates/s (%.1f s a point, %d batches in flight a stream)\n", seconds,
              window);
  std::printf("%8s %7s %14s %14s %8s\n", "streams", "batch", "echo", "ccbetad", "ratio");
  auto point = [&](int s, int b) {
    const double e = Throughput(echo_stub.get(), w, s, b, window, seconds);
    const double c = Throughput(server_stub.get(), w, s, b, window, seconds);
    std::printf("%8d %7d %14.0f %14.0f %7.2f\n", s, b, e, c, c / e);
    std::fflush(stdout);
    row("echo", "throughput", s, b, e, nullptr);
    row("ccbetad", "throughput", s, b, c, nullptr);
  };
  for (int b : ParseList(batches)) point(1, b);
  for (int s : ParseList(streams)) {
    if (s != 1) point(s, 256);
  }
  // Durable: --target is taken to run with synchronous=full (the default).
  std::printf("\ndurable, one stream, batches of 256, %d in flight: updates/s made durable, "
              "and send-to-durable_seq lag (ms)\n", window);
  std::printf("  %-22s %14s %9s %9s %9s\n", "", "updates/s", "p50", "p99", "p99.9");
  std::vector<std::pair<std::string, std::string>> durable_targets = {{"synchronous=full", target}};
  if (!target_normal.empty()) durable_targets.push_back({"synchronous=normal", target_normal});
  for (const auto& [label, where] : durable_targets) {
    auto stub = v1::Estimators::NewStub(
        grpc::CreateCustomChannel(where, grpc::InsecureChannelCredentials(), args));
    if (where != target) {
      auto other = Client::Connect(where);
      if (!other->CreateTable(spec).ok()) {
        std::fprintf(stderr, "ccbeta-bench: %s: cannot create the table\n", where.c_str());
        return 1;
      }
    }
    const Durable d = DurableRun(stub.get(), w, 256, window, seconds);
    std::printf("  %-22s %14.0f %9.2f %9.2f %9.2f\n", label.c_str(), d.updates_per_s,
                d.lag.Quantile(0.5) / 1e6, d.lag.Quantile(0.99) / 1e6, d.lag.Quantile(0.999) / 1e6);
    absl::StrAppendFormat(&rows, "ccbetad %s,durable,1,256,%.0f,%.1f,%.1f,%.1f\n", label,
                          d.updates_per_s, d.lag.Quantile(0.5) / 1e3, d.lag.Quantile(0.99) / 1e3,
                          d.lag.Quantile(0.999) / 1e3);
  }
  std::printf("  (targets: synchronous=full >= 1M updates/s, lag p99 < 20 ms)\n");

  if (!redis.empty()) {
    const size_t colon = redis.rfind(':');
    Redis r = ConnectRedis(redis.substr(0, colon), std::stoi(redis.substr(colon + 1)));
    const std::string sha = r ? LoadScript(r.get(), redis_script) : "";
    if (sha.empty()) {
      std::fprintf(stderr, "ccbeta-bench: cannot reach Redis at %s or load %s\n", redis.c_str(),
                   redis_script.c_str());
      return 1;
    }
    const double worst = RedisAgreement(r.get(), sha, w);
    const LatencyHistogram lr = RedisRoundTrips(r.get(), sha, w, count);
    row("redis_lua", "round_trip", 1, 1, 0, &lr);
    std::printf("\nRedis %s with %s (the Lua ccBeta; its estimates within %.1e of the core's)\n",
                redis.c_str(), redis_script.c_str(), worst);
    std::printf("  round trip (us): p50 %.1f, p99 %.1f, p99.9 %.1f; ccbetad/Redis p50 %.2fx, "
                "p99 %.2fx (target: <= 1)\n",
                lr.Quantile(0.5) / 1e3, lr.Quantile(0.99) / 1e3, lr.Quantile(0.999) / 1e3,
                static_cast<double>(ls.Quantile(0.5)) / lr.Quantile(0.5),
                static_cast<double>(ls.Quantile(0.99)) / lr.Quantile(0.99));
    std::printf("  pipelined, %d calls in flight (updates/s):\n", window);
    for (int b : ParseList(batches)) {
      const double t = RedisThroughput(r.get(), sha, w, b, window, seconds);
      std::printf("  %7d %14.0f\n", b, t);
      row("redis_lua", "throughput", 1, b, t, nullptr);
    }
  }

  // The baselines without RPC, batches of 256.
  char dir[] = "/tmp/ccbeta-bench-XXXXXX";
  const bool have_dir = mkdtemp(dir) != nullptr;
  const double core = InProcess(w, 256, seconds);
  const double sqlite = have_dir ? Sqlite(w, 256, seconds, std::string(dir) + "/q.db") : 0;
  if (have_dir) std::filesystem::remove_all(dir);
  std::printf("\nwithout RPC, batches of 256 (updates/s)\n");
  std::printf("  %-30s %14.0f\n", "in process (the core)", core);
  std::printf("  %-30s %14.0f   (read, ccBeta, UPSERT; WAL, synchronous=full, a transaction a "
              "batch)\n", "SQLite directly", sqlite);
  row("in_process", "throughput", 1, 256, core, nullptr);
  row("sqlite", "throughput", 1, 256, sqlite, nullptr);
  std::printf("\ntargets: one stream, batches of 256: >= 2M updates/s and >= 0.70 of echo\n");
  if (!csv.empty()) {
    std::ofstream(csv) << rows;
    std::printf("wrote %s\n", csv.c_str());
  }
  echo_server->Shutdown();
  return 0;
}
