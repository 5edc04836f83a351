// ccbeta-bench: the service's speed beside its ceiling and its alternatives.
// Runs the same Update-stream workload, in one run on one machine, against
//  - a ccbetad (--target; --target_normal one with synchronous=normal,
//    --target_metrics one with --metrics_listen);
//  - a bare gRPC echo service built in (the same messages, answered with
//    result arrays of the same sizes and no work: the most any RPC service
//    can do on this machine);
//  - Redis with the Lua ccBeta script (--redis), ping-pong and pipelined;
//  - the core's batch update in process, and SQLite alone (read, ccBeta,
//    UPSERT, a transaction a batch): what a user without a server would do;
// for each workload: a small ([1024, 4]) and a big (--big_entries, 16M)
// ccBeta table, with uniform and skewed keys. Measured: single-update round
// trips (p50, p99, p99.9), throughput for each batch size on one stream and
// for each stream count with batches of 256 (--window batches in flight a
// stream), durable throughput and send-to-durable_seq lag; and with
// --ccbetad, a ccbetad of its own: memory and database bytes per entry and
// the start-up time on a --footprint_entries database. Prints tables, and
// every figure as a CSV row (--csv). bench/run_bench.sh starts the servers.
//
//   ccbeta-bench --target=127.0.0.1:50051 [--csv=FILE] [--seconds=2]
//                [--batches=1,16,256,4096] [--streams=1,4,16,64]
//                [--tables=small,big] [--keys=uniform,skewed] ...

#include <grpcpp/grpcpp.h>
#include <hiredis/hiredis.h>
#include <pthread.h>
#include <signal.h>
#include <unistd.h>

#include <algorithm>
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

#include "CLI/CLI.hpp"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/synchronization/mutex.h"
#include "bench/latency_histogram.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "base/child_process.h"
#include "client/client.h"
#include "core/estimator_table.h"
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

// Starts the echo service on `listen`; sets `*where` to its address.
std::unique_ptr<grpc::Server> StartEcho(EchoService* echo, const std::string& listen,
                                        std::string* where) {
  grpc::ServerBuilder builder;
  int port = 0;
  builder.AddListeningPort(listen, grpc::InsecureServerCredentials(), &port);
  builder.RegisterService(echo);
  builder.SetMaxReceiveMessageSize(16 << 20);
  std::unique_ptr<grpc::Server> server = builder.BuildAndStart();
  if (server == nullptr || port == 0) {
    std::fprintf(stderr, "ccbeta-bench: cannot serve the echo on %s\n", listen.c_str());
    return nullptr;
  }
  *where = absl::StrCat(listen.substr(0, listen.rfind(':')), ":", port);
  return server;
}

// --serve_echo: the echo alone, until SIGTERM or SIGINT.
int ServeEcho(const std::string& listen) {
  sigset_t stop;
  sigemptyset(&stop);
  sigaddset(&stop, SIGTERM);
  sigaddset(&stop, SIGINT);
  pthread_sigmask(SIG_BLOCK, &stop, nullptr);  // before gRPC starts its threads
  EchoService echo;
  std::string where;
  std::unique_ptr<grpc::Server> server = StartEcho(&echo, listen, &where);
  if (server == nullptr) return 1;
  std::fprintf(stderr, "ccbeta-bench: echo serving on %s\n", where.c_str());
  int signal = 0;
  sigwait(&stop, &signal);
  server->Shutdown();
  return 0;
}

// --- The workload ----------------------------------------------------------

struct Workload {
  std::string name;  // "small/uniform": the table and the keys
  std::string table;
  uint64_t entries = 4096;
  bool skewed = false;
};

// A workload's keys, drawn as they are sent (a big table's keys spread over
// all of it, not a few cached ones): uniform, or skewed (key = entries *
// u^4: the lowest 6% of keys get half the updates). And the returns: a
// sawtooth in [0, 1) by the pair's index.
class KeyGen {
 public:
  KeyGen(const Workload& w, uint64_t seed)
      : entries_(w.entries), skewed_(w.skewed), state_(seed * 0x9e3779b97f4a7c15u + 1) {}
  uint64_t Next() {
    ++index_;
    // splitmix64
    uint64_t z = (state_ += 0x9e3779b97f4a7c15u);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9u;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebu;
    z ^= z >> 31;
    const double u = static_cast<double>(z >> 11) * 0x1.0p-53;
    const uint64_t k =
        static_cast<uint64_t>(static_cast<double>(entries_) * (skewed_ ? u * u * u * u : u));
    return k < entries_ ? k : entries_ - 1;
  }
  // The return paired with the key Next() gave last.
  double Value() const { return static_cast<double>(index_ & 1023) * (1.0 / 1024); }

 private:
  uint64_t entries_;
  bool skewed_;
  uint64_t state_;
  uint64_t index_ = 0;
};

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

void FillBatch(v1::UpdateRequest& req, const Workload& w, uint64_t seq, KeyGen& keys, int n) {
  v1::UpdateBatch* b = req.mutable_batch();
  b->set_seq(seq);
  b->set_table(w.table);
  b->clear_keys();
  b->clear_values();
  for (int i = 0; i < n; ++i) {
    b->add_keys(keys.Next());
    b->add_values(keys.Value());
  }
}

// Single-update round trips: `count` after `count / 10` of warm-up.
LatencyHistogram RoundTrips(v1::Estimators::Stub* stub, const Workload& w, int count) {
  LatencyHistogram h;
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> s = stub->Update(&ctx);
  uint64_t seq = Open(*s, ProducerId("latency"));
  if (seq == 0) return h;
  KeyGen keys(w, 7);
  v1::UpdateRequest req;
  v1::UpdateResponse r;
  for (int i = -count / 10; i < count; ++i) {
    FillBatch(req, w, seq++, keys, 1);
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
double Throughput(v1::Estimators::Stub* stub, const Workload& w, int streams, int batch, int window,
                  double seconds) {
  std::atomic<uint64_t> acked{0};
  std::atomic<bool> counting{false}, stop{false};
  std::vector<std::thread> threads;
  for (int t = 0; t < streams; ++t) {
    threads.emplace_back([&, t] {
      grpc::ClientContext ctx;
      std::unique_ptr<Stream> s = stub->Update(&ctx);
      uint64_t seq = Open(*s, ProducerId(absl::StrCat("throughput/", streams, "x", batch, "/", t)));
      if (seq == 0) return;
      KeyGen keys(w, 100 + static_cast<uint64_t>(t));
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
        FillBatch(req, w, seq++, keys, batch);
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

// Durable throughput and lag, one stream, `window` batches in flight:
// batches are sent for `seconds` (after a warm-up), then the stream waits,
// up to `drain` more, for all of them to show in `durable_seq`. Each timed
// batch's lag is from sending it to seeing it durable; the throughput is
// the timed updates over the time until the last of them was durable.
// `undrained` counts timed batches still not durable at the end.
struct Durable {
  double updates_per_s = 0;
  LatencyHistogram lag;
  uint64_t undrained = 0;
};

Durable DurableRun(v1::Estimators::Stub* stub, const Workload& w, int batch, int window,
                   double seconds, double drain) {
  Durable out;
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> s = stub->Update(&ctx);
  const uint64_t first = Open(*s, ProducerId(absl::StrCat("durable/", w.name, "/", batch)));
  if (first == 0) return out;
  KeyGen keys(w, 5);
  absl::Mutex mu;
  std::deque<std::pair<uint64_t, Clock::time_point>> sent;  // seq, when; not yet durable
  uint64_t next = first, applied = first - 1, durable_updates = 0;
  bool reader_done = false, counting = false;
  Clock::time_point t0, last_durable;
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
          last_durable = now;
        }
        sent.pop_front();
      }
    }
    absl::MutexLock lock(&mu);
    reader_done = true;
  });
  v1::UpdateRequest req;
  const Clock::time_point start = Clock::now();
  const auto warm = std::chrono::milliseconds(300);
  const auto total =
      warm + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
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
    FillBatch(req, w, next, keys, batch);
    ++next;
    if (!s->Write(req)) break;
  }
  {
    // The server reports durable_seq to an idle stream as commits advance.
    absl::MutexLock lock(&mu);
    auto drained = [&]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu) { return sent.empty() || reader_done; };
    mu.AwaitWithTimeout(absl::Condition(&drained), absl::Seconds(drain));
    out.undrained = sent.size();
    if (durable_updates > 0) {
      out.updates_per_s = static_cast<double>(durable_updates) /
                          std::chrono::duration<double>(last_durable - t0).count();
    }
  }
  ctx.TryCancel();  // done: no need to wait for the stream's end
  reader.join();
  s->Finish().IgnoreError();
  return out;
}

// --- The baselines without RPC ----------------------------------------------

// The core's batch update in this process: what the service adds its RPC to.
double InProcess(const Workload& w, int batch, double seconds) {
  EstimatorTable table = *EstimatorTable::Create(w.entries, *CcBetaRule::Create({}), 0.0);
  // Drawn ahead, as a server has its batch decoded before it applies it:
  // 2^20 pairs, far more distinct keys than the caches hold.
  KeyGen gen(w, 3);
  std::vector<uint64_t> keys(size_t{1} << 20);
  std::vector<double> values(keys.size());
  for (size_t i = 0; i < keys.size(); ++i) {
    keys[i] = gen.Next();
    values[i] = gen.Value();
  }
  uint64_t done = 0;
  size_t cursor = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end =
      t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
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
  if (!d.Exec("PRAGMA journal_mode=WAL; PRAGMA synchronous=FULL;CREATE TABLE IF NOT EXISTS q(key "
              "INTEGER PRIMARY KEY, estimate REAL, beta REAL, cc REAL, count INTEGER, s0 REAL, s1 "
              "REAL, s2 REAL)")
           .ok()) {
    return 0;
  }
  absl::StatusOr<store::Statement> read =
      d.Prepare("SELECT estimate, beta, cc, count, s0, s1, s2 FROM q WHERE key = ?");
  absl::StatusOr<store::Statement> write = d.Prepare(
      "INSERT INTO q VALUES (?, ?, ?, ?, ?, ?, ?, ?) ON CONFLICT(key) DO UPDATE SET estimate = "
      "excluded.estimate, beta = excluded.beta, cc = excluded.cc, count = excluded.count, s0 = "
      "excluded.s0, s1 = excluded.s1, s2 = excluded.s2");
  if (!read.ok() || !write.ok()) return 0;
  const CcBetaRule rule = *CcBetaRule::Create({});
  KeyGen keys(w, 3);
  uint64_t done = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end =
      t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
  while (Clock::now() < end) {
    absl::StatusOr<store::Transaction> tx = store::Transaction::Begin(d);
    if (!tx.ok()) return 0;
    for (int i = 0; i < batch; ++i) {
      const int64_t key = static_cast<int64_t>(keys.Next());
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
      const double error = keys.Value() - e.estimate;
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

// `address`: host:port or unix:PATH.
Redis ConnectRedis(const std::string& address) {
  Redis r;
  if (address.rfind("unix:", 0) == 0) {
    r.reset(redisConnectUnix(address.substr(5).c_str()));
  } else {
    const size_t colon = address.rfind(':');
    if (colon == std::string::npos) return nullptr;
    int port = 0;
    if (!absl::SimpleAtoi(address.substr(colon + 1), &port)) return nullptr;
    r.reset(redisConnect(address.substr(0, colon).c_str(), port));
  }
  if (r == nullptr || r->err) return nullptr;
  return r;
}

// The argv of one EVALSHA applying `n` pairs.
struct Call {
  std::vector<std::string> args;
  std::vector<const char*> argv;
  std::vector<size_t> lens;
  void Build(const std::string& sha, const std::string& table, KeyGen& keys, int n) {
    args = {"EVALSHA", sha, "1", table};
    for (int i = 0; i < n; ++i) {
      args.push_back(std::to_string(keys.Next()));
      args.push_back(absl::StrFormat("%.17g", keys.Value()));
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
  KeyGen keys(w, 7);
  Call call;
  const std::string hash = "bench:rt:" + w.name;
  for (int i = -count / 10; i < count; ++i) {
    call.Build(sha, hash, keys, 1);
    const Clock::time_point t0 = Clock::now();
    Reply reply(static_cast<redisReply*>(redisCommandArgv(r, static_cast<int>(call.argv.size()),
                                                          call.argv.data(), call.lens.data())));
    if (!reply || reply->type != REDIS_REPLY_ARRAY) return h;
    const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count();
    if (i >= 0) h.Record(static_cast<uint64_t>(ns));
  }
  return h;
}

// Pipelined: `window` calls of `batch` pairs in flight on one connection.
double RedisThroughput(redisContext* r, const std::string& sha, const Workload& w, int batch,
                       int window, double seconds) {
  KeyGen keys(w, 100);
  Call call;
  const std::string hash = "bench:tp:" + w.name;
  auto send = [&] {
    call.Build(sha, hash, keys, batch);
    redisAppendCommandArgv(r, static_cast<int>(call.argv.size()), call.argv.data(),
                           call.lens.data());
  };
  for (int i = 0; i < window; ++i) send();
  uint64_t done = 0;
  const Clock::time_point t0 = Clock::now();
  const Clock::time_point end =
      t0 + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds));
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
  KeyGen gen(w, 11);
  Call call;
  call.Build(sha, "bench:check", gen, 2000);
  Reply del(static_cast<redisReply*>(redisCommand(r, "DEL bench:check")));
  Reply reply(static_cast<redisReply*>(
      redisCommandArgv(r, static_cast<int>(call.argv.size()), call.argv.data(), call.lens.data())));
  if (!reply || reply->type != REDIS_REPLY_ARRAY || reply->elements != 2000) return -1;
  // The same pairs again, for the core.
  KeyGen again(w, 11);
  std::vector<uint64_t> keys(2000), counts(keys.size());
  std::vector<double> values(keys.size()), estimates(keys.size()), betas(keys.size()),
      ccs(keys.size());
  for (size_t i = 0; i < keys.size(); ++i) {
    keys[i] = again.Next();
    values[i] = again.Value();
  }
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

// --- Memory and database per entry, start-up time ---------------------------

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

struct Footprint {
  bool ok = false;
  std::string error;
  uint64_t entries = 0;
  uint64_t rss_empty = 0, rss_created = 0, rss_written = 0, rss_idle = 0, rss_restarted = 0;
  uint64_t db_bytes = 0;  // the database file after a clean stop (WAL checkpointed)
  double create_s = 0, write_s = 0, start_s = 0;
};

// Starts a ccbetad of its own (`binary`) on a fresh database in `dir`,
// creates a table of `entries` entries, writes every entry once, stops it,
// and starts it again on the same database: how much memory and disk an
// entry costs, and how long a start-up takes that loads them all.
Footprint MeasureFootprint(const std::string& binary, const std::string& dir, uint64_t entries) {
  Footprint f;
  f.entries = entries;
  const std::string socket = dir + "/footprint.sock", db = dir + "/footprint.db";
  const std::string target = "unix:" + socket;
  ChildProcess daemon(binary, {"--listen=" + target, "--db=" + db,
                                         absl::StrCat("--max_entries_per_table=", entries)});
  daemon.set_output(dir + "/footprint.log");
  auto fail = [&](const std::string& why) {
    // With the end of ccbetad's log: a failure here once came from CI with
    // no more than the client's UNAVAILABLE to go by.
    std::ifstream in(dir + "/footprint.log", std::ios::binary);
    std::string log(std::istreambuf_iterator<char>(in), {});
    if (log.size() > 600) log = "..." + log.substr(log.size() - 600);
    f.error = absl::StrCat(why, "; ccbetad's log: ", log.empty() ? "(empty)" : log);
    return f;
  };
  if (!daemon.Start() ||
      !WaitUntilServing(target, absl::Seconds(30), {}, [&] { return daemon.Exited(); }).ok()) {
    return fail("ccbetad did not start");
  }
  f.rss_empty = ResidentBytes(daemon.pid());
  Client::Options options;
  options.timeout = absl::Minutes(5);
  auto client = Client::Connect(target, options);
  v1::Table spec;
  spec.set_name("bench.footprint");
  spec.add_shape(static_cast<uint32_t>(entries));
  Clock::time_point t0 = Clock::now();
  // The first call on a fresh channel fails at once if its first connection
  // attempt does (seen once in CI under ASan and a loaded machine:
  // "failed to connect to all addresses ... handshaker shutdown"): a few
  // tries, bounded.
  absl::StatusOr<v1::Table> created = client->CreateTable(spec);
  for (int tries = 1; !created.ok() && absl::IsUnavailable(created.status()) && tries < 20;
       ++tries) {
    std::this_thread::sleep_for(std::chrono::milliseconds(250));
    created = client->CreateTable(spec);
  }
  if (!created.ok()) return fail(created.status().ToString());
  f.create_s = std::chrono::duration<double>(Clock::now() - t0).count();
  f.rss_created = ResidentBytes(daemon.pid());
  {
    // Every entry once, in key order, batches of 4,096, then Sync: the
    // whole table is then in the database.
    LockstepStream::Options so;
    so.producer_id = ProducerId("footprint");
    auto stream = LockstepStream::Open(client.get(), so);
    if (!stream.ok()) return fail(stream.status().ToString());
    std::vector<uint64_t> keys;
    std::vector<double> values;
    t0 = Clock::now();
    for (uint64_t first = 0; first < entries; first += 4096) {
      keys.clear();
      values.clear();
      for (uint64_t k = first; k < std::min<uint64_t>(entries, first + 4096); ++k) {
        keys.push_back(k);
        values.push_back(static_cast<double>(k & 1023) / 1024);
      }
      if (auto r = (*stream)->Apply(spec.name(), keys, values); !r.ok()) {
        return fail(r.status().ToString());
      }
    }
    if (absl::Status s = (*stream)->Sync(); !s.ok()) return fail(s.ToString());
    f.write_s = std::chrono::duration<double>(Clock::now() - t0).count();
  }
  f.rss_written = ResidentBytes(daemon.pid());
  // Idle, the committer gives back the copy its last large commits used.
  std::this_thread::sleep_for(std::chrono::milliseconds(500));
  f.rss_idle = ResidentBytes(daemon.pid());
  client.reset();
  if (const int code = daemon.Stop(); code != 0) return fail(absl::StrCat("ccbetad exited ", code));
  f.db_bytes = FileBytes(db) + FileBytes(db + "-wal");
  t0 = Clock::now();
  if (!daemon.Start() ||
      !WaitUntilServing(target, absl::Minutes(5), {}, [&] { return daemon.Exited(); }).ok()) {
    return fail("ccbetad did not start again on its database");
  }
  f.start_s = std::chrono::duration<double>(Clock::now() - t0).count();
  f.rss_restarted = ResidentBytes(daemon.pid());
  // It really has them: the last entry has its one update.
  auto again = Client::Connect(target, options);
  const uint64_t last = entries - 1;
  absl::StatusOr<std::vector<v1::Entry>> e =
      again->Lookup(spec.name(), absl::MakeConstSpan(&last, 1));
  if (!e.ok() || e->size() != 1 || (*e)[0].count() != 1) {
    return fail("the restarted ccbetad does not have the entries written");
  }
  daemon.Stop();
  f.ok = true;
  return f;
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : (v[n / 2 - 1] + v[n / 2]) / 2;
}

std::vector<int> ParseList(const std::string& s) {
  std::vector<int> out;
  for (absl::string_view part : absl::StrSplit(s, ',')) out.push_back(std::stoi(std::string(part)));
  return out;
}

}  // namespace
}  // namespace ccbeta::bench

int main(int argc, char** argv) {
  using namespace ccbeta;         // NOLINT: a program's main file
  using namespace ccbeta::bench;  // NOLINT
  CLI::App app{
      "ccbeta-bench: ccbetad's Update stream beside a bare gRPC echo of the same messages, "
      "Redis+Lua, SQLite and the core in process"};
  std::string target, csv, batches = "1,16,256,4096", streams = "1,4,16,64";
  std::string keys = "uniform,skewed", tables = "small,big";
  std::string redis, redis_script = "bench/ccbeta.lua", target_normal, target_metrics, ccbetad;
  double seconds = 2.0, drain = 60;
  int count = 20000, window = 16, repeats = 3;
  uint64_t big_entries = uint64_t{1} << 24, footprint_entries = 0;
  std::string echo_target, serve_echo;
  app.add_option("--target", target, "the ccbetad to measure (host:port or unix:PATH)");
  app.add_option("--echo", echo_target,
                 "a bare gRPC echo started with --serve_echo (default: one in this process)");
  app.add_option(
      "--serve_echo", serve_echo,
      "only serve the bare gRPC echo on this address (port 0: any free one) until SIGTERM");
  app.add_option("--csv", csv, "also write every figure to this CSV file");
  app.add_option("--seconds", seconds, "per throughput point")->capture_default_str();
  app.add_option("--count", count, "round trips measured")->capture_default_str();
  app.add_option("--drain", drain, "durable: seconds to wait for the last batches to be durable")
      ->capture_default_str();
  app.add_option("--window", window, "batches in flight per stream")->capture_default_str();
  app.add_option("--repeats", repeats, "runs of each throughput point (the median is reported)")
      ->capture_default_str();
  app.add_option("--batches", batches, "batch sizes on one stream")->capture_default_str();
  app.add_option("--streams", streams, "stream counts, batches of 256")->capture_default_str();
  app.add_option("--keys", keys, "key distributions: uniform, skewed or both")
      ->capture_default_str();
  app.add_option("--tables", tables, "small ([1024, 4]), big (--big_entries) or both")
      ->capture_default_str();
  app.add_option("--big_entries", big_entries, "entries of the big table")->capture_default_str();
  app.add_option("--redis", redis, "also a Redis with the Lua script: host:port or unix:PATH");
  app.add_option("--redis_script", redis_script, "the Lua ccBeta script")->capture_default_str();
  app.add_option("--target_normal", target_normal,
                 "a second ccbetad, run with --synchronous=normal, for the durable figures");
  app.add_option("--target_metrics", target_metrics,
                 "a third ccbetad, run with --metrics_listen: what the metrics hooks cost");
  app.add_option(
      "--ccbetad", ccbetad,
      "the ccbetad binary: memory and database per entry, start-up time (it starts its own)");
  std::string sections = "round_trip,throughput,metrics,durable,redis,local,footprint";
  app.add_option("--sections", sections, "which figures to measure")->capture_default_str();
  app.add_option("--footprint_entries", footprint_entries,
                 "entries of the footprint table (default: --big_entries)");
  CLI11_PARSE(app, argc, argv);
  if (!serve_echo.empty()) return ServeEcho(serve_echo);
  if (footprint_entries == 0) footprint_entries = big_entries;
  const std::vector<std::string> wanted = absl::StrSplit(sections, ',');
  auto want = [&wanted](const char* section) {
    return std::find(wanted.begin(), wanted.end(), section) != wanted.end();
  };
  const bool uses_target = want("round_trip") || want("throughput") || want("metrics") ||
                           want("durable") || want("redis");
  if (uses_target && target.empty()) {
    std::fprintf(stderr, "ccbeta-bench: --target is required for --sections=%s\n",
                 sections.c_str());
    return 2;
  }

  std::vector<Workload> workloads;
  for (const std::string& t : std::vector<std::string>(absl::StrSplit(tables, ','))) {
    for (const std::string& k : std::vector<std::string>(absl::StrSplit(keys, ','))) {
      if ((t != "small" && t != "big") || (k != "uniform" && k != "skewed")) {
        std::fprintf(stderr, "ccbeta-bench: --tables takes small,big and --keys uniform,skewed\n");
        return 2;
      }
      Workload w;
      w.name = t + "/" + k;
      w.table = t == "small" ? "bench.small" : "bench.big";
      w.entries = t == "small" ? 4096 : big_entries;
      w.skewed = k == "skewed";
      workloads.push_back(w);
    }
  }
  std::vector<v1::Table> specs;
  for (const std::string& t : std::vector<std::string>(absl::StrSplit(tables, ','))) {
    v1::Table spec;
    spec.set_name(t == "small" ? "bench.small" : "bench.big");
    if (t == "small") {
      spec.add_shape(1024);
      spec.add_shape(4);
    } else {
      spec.add_shape(static_cast<uint32_t>(big_entries));
    }
    spec.set_description("ccbeta-bench");
    specs.push_back(spec);
  }
  auto create_tables = [&specs](const std::string& where) {
    Client::Options options;
    options.timeout = absl::Minutes(2);
    auto client = Client::Connect(where, options);
    for (const v1::Table& spec : specs) {
      if (absl::StatusOr<v1::Table> t = client->CreateTable(spec); !t.ok()) {
        std::fprintf(stderr, "ccbeta-bench: %s: creating %s: %s\n", where.c_str(),
                     spec.name().c_str(), t.status().ToString().c_str());
        return false;
      }
    }
    return true;
  };

  // The echo service: in a process of its own (--echo, as run_bench.sh
  // does: a separate process like ccbetad), or else in this one.
  EchoService echo;
  std::unique_ptr<grpc::Server> echo_server;
  if (echo_target.empty()) {
    echo_server = StartEcho(&echo, "127.0.0.1:0", &echo_target);
    if (echo_server == nullptr) return 1;
  }
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(-1);
  // Separate channels per target (a channel is one HTTP/2 connection).
  auto stub_for = [&args](const std::string& where) {
    return v1::Estimators::NewStub(
        grpc::CreateCustomChannel(where, grpc::InsecureChannelCredentials(), args));
  };
  auto echo_stub = stub_for(echo_target);
  auto server_stub = uses_target ? stub_for(target) : nullptr;
  if (uses_target && !create_tables(target)) return 1;

  // Every figure, one per row: who, workload, test, streams, batch, metric,
  // value.
  std::string rows = "target,workload,test,streams,batch,metric,value\n";
  auto row = [&rows](const std::string& who, const std::string& workload, const std::string& test,
                     int s, int b, const std::string& metric, double value) {
    absl::StrAppendFormat(&rows, "%s,%s,%s,%d,%d,%s,%.6g\n", who, workload, test, s, b, metric,
                          value);
  };
  auto latency_rows = [&row](const std::string& who, const std::string& workload,
                             const std::string& test, int s, int b, const LatencyHistogram& h,
                             double unit) {
    const char* u = unit == 1e3 ? "us" : "ms";
    row(who, workload, test, s, b, absl::StrCat("p50_", u), h.Quantile(0.5) / unit);
    row(who, workload, test, s, b, absl::StrCat("p99_", u), h.Quantile(0.99) / unit);
    row(who, workload, test, s, b, absl::StrCat("p999_", u), h.Quantile(0.999) / unit);
    row(who, workload, test, s, b, absl::StrCat("mean_", u), h.mean() / unit);
  };
  // The median of repeated runs, with their spread.
  auto throughput_rows = [&row](const std::string& who, const std::string& workload, int s, int b,
                                std::vector<double> runs) {
    row(who, workload, "throughput", s, b, "updates_per_s", Median(runs));
    row(who, workload, "throughput", s, b, "updates_per_s_min",
        *std::min_element(runs.begin(), runs.end()));
    row(who, workload, "throughput", s, b, "updates_per_s_max",
        *std::max_element(runs.begin(), runs.end()));
  };
  // Waits until everything a server received is durable: a run does not
  // inherit the commits of the one before.
  auto settle = [](const std::string& where) {
    Client::Options options;
    options.timeout = absl::Minutes(10);
    return Client::Connect(where, options)->Sync("").ok();
  };
  auto print_latency = [](const std::string& label, const LatencyHistogram& h, double unit) {
    std::printf("  %-24s %9.1f %9.1f %9.1f %9.1f\n", label.c_str(), h.Quantile(0.5) / unit,
                h.Quantile(0.99) / unit, h.Quantile(0.999) / unit, h.mean() / unit);
  };

  std::printf(
      "ccbeta-bench: ccbetad at %s against a bare gRPC echo (same messages); ccBeta tables: small "
      "= [1024, 4], big = [%llu]; keys uniform, or skewed (key = entries * u^4: 6%% of the keys "
      "take half the updates)\n\n",
      target.c_str(), static_cast<unsigned long long>(big_entries));

  std::vector<LatencyHistogram> server_trips;
  if (want("round_trip") || want("redis") || want("metrics")) {
    std::printf("single-update round trip, one stream, %d trips (us)\n", count);
    std::printf("  %-24s %9s %9s %9s %9s %8s %8s\n", "", "p50", "p99", "p99.9", "mean", "p50/echo",
                "p99/echo");
    const LatencyHistogram le = RoundTrips(echo_stub.get(), workloads[0], count);
    print_latency("echo", le, 1e3);
    latency_rows("echo", "", "round_trip", 1, 1, le, 1e3);
    for (const Workload& w : workloads) {
      server_trips.push_back(RoundTrips(server_stub.get(), w, count));
      const LatencyHistogram& h = server_trips.back();
      std::printf("  %-24s %9.1f %9.1f %9.1f %9.1f %7.2fx %7.2fx\n", ("ccbetad " + w.name).c_str(),
                  h.Quantile(0.5) / 1e3, h.Quantile(0.99) / 1e3, h.Quantile(0.999) / 1e3,
                  h.mean() / 1e3, static_cast<double>(h.Quantile(0.5)) / le.Quantile(0.5),
                  static_cast<double>(h.Quantile(0.99)) / le.Quantile(0.99));
      latency_rows("ccbetad", w.name, "round_trip", 1, 1, h, 1e3);
    }
    std::printf("  (targets: p50 <= 1.2x echo, p99 <= 1.5x echo)\n\n");
  }

  if (want("throughput")) {
    std::printf(
        "throughput, updates/s (%.1f s a point, %d batches in flight a stream); ccbetad as a "
        "fraction of echo in ()\n",
        seconds, window);
    std::printf("%8s %7s %11s", "streams", "batch", "echo");
    for (const Workload& w : workloads) std::printf(" %20s", w.name.c_str());
    std::printf("\n");
    // Each point --repeats times, the echo and every workload in turn, so
    // that the machine's drift falls on all alike; the median is reported.
    auto point = [&](int s, int b) {
      std::vector<std::vector<double>> runs(workloads.size() + 1);
      for (int r = 0; r < repeats; ++r) {
        runs[0].push_back(Throughput(echo_stub.get(), workloads[0], s, b, window, seconds));
        for (size_t i = 0; i < workloads.size(); ++i) {
          runs[i + 1].push_back(Throughput(server_stub.get(), workloads[i], s, b, window, seconds));
        }
      }
      const double e = Median(runs[0]);
      throughput_rows("echo", "", s, b, runs[0]);
      std::printf("%8d %7d %11.0f", s, b, e);
      for (size_t i = 0; i < workloads.size(); ++i) {
        const double c = Median(runs[i + 1]);
        std::printf(" %12.0f (%5.2f)", c, c / e);
        throughput_rows("ccbetad", workloads[i].name, s, b, runs[i + 1]);
      }
      std::printf("\n");
      std::fflush(stdout);
    };
    for (int b : ParseList(batches)) point(1, b);
    for (int s : ParseList(streams)) {
      if (s != 1) point(s, 256);
    }
    std::printf(
        "  (targets: one stream, batches of 256: >= 2M updates/s and >= 0.70 of echo; no fall from "
        "1 to 64 streams; big within 2x of small)\n");
  }

  if (!target_metrics.empty() && want("metrics")) {
    // The first workload's figures against the main ccbetad and one with
    // --metrics_listen, back to back, each settled first.
    if (!create_tables(target_metrics)) return 1;
    auto stub = stub_for(target_metrics);
    const Workload& w = workloads[0];
    if (!settle(target) || !settle(target_metrics)) return 1;
    const LatencyHistogram hp = RoundTrips(server_stub.get(), w, count);
    const LatencyHistogram hm = RoundTrips(stub.get(), w, count);
    std::vector<double> plain, with;
    for (int r = 0; r < repeats; ++r) {
      plain.push_back(Throughput(server_stub.get(), w, 1, 256, window, seconds));
      with.push_back(Throughput(stub.get(), w, 1, 256, window, seconds));
    }
    std::printf(
        "\nwhat the metrics hooks cost (%s; a ccbetad without, then one with --metrics_listen)\n"
        "  round trip p50 %.1f against %.1f us (%.2fx), p99 %.1f against %.1f us (%.2fx); one "
        "stream, batches of 256: %.0f against %.0f updates/s (%.2f)\n",
        w.name.c_str(), hm.Quantile(0.5) / 1e3, hp.Quantile(0.5) / 1e3,
        static_cast<double>(hm.Quantile(0.5)) / hp.Quantile(0.5), hm.Quantile(0.99) / 1e3,
        hp.Quantile(0.99) / 1e3, static_cast<double>(hm.Quantile(0.99)) / hp.Quantile(0.99),
        Median(with), Median(plain), Median(with) / Median(plain));
    latency_rows("ccbetad", w.name, "round_trip_again", 1, 1, hp, 1e3);
    latency_rows("ccbetad metrics", w.name, "round_trip", 1, 1, hm, 1e3);
    row("ccbetad", w.name, "throughput_again", 1, 256, "updates_per_s", Median(plain));
    row("ccbetad metrics", w.name, "throughput", 1, 256, "updates_per_s", Median(with));
  }

  // Durable: --target is taken to run with synchronous=full (the default).
  if (want("durable")) {
    std::printf(
        "\ndurable, one stream, batches of 256, %d in flight: updates/s made durable, and "
        "send-to-durable_seq lag (ms)\n",
        window);
    std::printf("  %-24s %-20s %12s %9s %9s %9s\n", "", "", "updates/s", "p50", "p99", "p99.9");
    std::vector<std::pair<std::string, std::string>> durable_targets = {
        {"synchronous=full", target}};
    if (!target_normal.empty()) {
      if (!create_tables(target_normal)) return 1;
      durable_targets.push_back({"synchronous=normal", target_normal});
    }
    for (const auto& [label, where] : durable_targets) {
      auto stub = stub_for(where);
      for (const Workload& w : workloads) {
        if (!settle(where)) return 1;
        const Durable d = DurableRun(stub.get(), w, 256, window, seconds, drain);
        if (!settle(where)) return 1;  // nor leaves its commits to the next
        std::printf("  %-24s %-20s %12.0f %9.2f %9.2f %9.2f %s\n", label.c_str(), w.name.c_str(),
                    d.updates_per_s, d.lag.Quantile(0.5) / 1e6, d.lag.Quantile(0.99) / 1e6,
                    d.lag.Quantile(0.999) / 1e6,
                    d.undrained
                        ? absl::StrCat(d.undrained, " batches not durable after --drain").c_str()
                        : "");
        std::fflush(stdout);
        const std::string who = "ccbetad " + label;
        row(who, w.name, "durable", 1, 256, "updates_per_s", d.updates_per_s);
        row(who, w.name, "durable", 1, 256, "undrained_batches", static_cast<double>(d.undrained));
        latency_rows(who, w.name, "durable_lag", 1, 256, d.lag, 1e6);
      }
    }
    std::printf("  (targets: synchronous=full, small table: >= 1M updates/s, lag p99 < 20 ms)\n");
  }

  if (!redis.empty() && want("redis")) {
    Redis r = ConnectRedis(redis);
    const std::string sha = r ? LoadScript(r.get(), redis_script) : "";
    if (sha.empty()) {
      std::fprintf(stderr, "ccbeta-bench: cannot reach Redis at %s or load %s\n", redis.c_str(),
                   redis_script.c_str());
      return 1;
    }
    Workload check;
    check.name = "check";
    const double worst = RedisAgreement(r.get(), sha, check);
    std::printf("\nRedis %s with %s (the Lua ccBeta; its estimates within %.1e of the core's)\n",
                redis.c_str(), redis_script.c_str(), worst);
    std::printf("  %-16s %9s %9s %9s %11s %11s", "round trip (us)", "p50", "p99", "p99.9",
                "ccbetad p50", "ccbetad p99");
    for (int b : ParseList(batches)) std::printf(" %9s", absl::StrCat("x", b, "/s").c_str());
    std::printf("\n");
    for (size_t i = 0; i < workloads.size(); ++i) {
      const Workload& w = workloads[i];
      const LatencyHistogram lr = RedisRoundTrips(r.get(), sha, w, count);
      latency_rows("redis_lua", w.name, "round_trip", 1, 1, lr, 1e3);
      std::printf("  %-16s %9.1f %9.1f %9.1f %10.2fx %10.2fx", w.name.c_str(),
                  lr.Quantile(0.5) / 1e3, lr.Quantile(0.99) / 1e3, lr.Quantile(0.999) / 1e3,
                  static_cast<double>(server_trips[i].Quantile(0.5)) / lr.Quantile(0.5),
                  static_cast<double>(server_trips[i].Quantile(0.99)) / lr.Quantile(0.99));
      for (int b : ParseList(batches)) {
        const double t = RedisThroughput(r.get(), sha, w, b, window, seconds);
        std::printf(" %9.0f", t);
        std::fflush(stdout);
        row("redis_lua", w.name, "throughput", 1, b, "updates_per_s", t);
      }
      std::printf("\n");
    }
    std::printf(
        "  (ccbetad/Redis round trip: target <= 1x; pipelined, %d calls in flight: ccbetad one "
        "stream of 256 >= 10x Redis's)\n",
        window);
  }

  // The baselines without RPC, batches of 256.
  char dir[] = "/tmp/ccbeta-bench-XXXXXX";
  if (mkdtemp(dir) == nullptr) {
    std::perror("ccbeta-bench: mkdtemp");
    return 1;
  }
  if (want("local")) {
    std::printf("\nwithout RPC, batches of 256 (updates/s)\n");
    std::printf("  %-16s %14s %14s\n", "", "in process", "SQLite");
    for (const Workload& w : workloads) {
      const double core = InProcess(w, 256, seconds);
      const double sqlite = Sqlite(w, 256, seconds, absl::StrCat(dir, "/", w.table, ".db"));
      std::printf("  %-16s %14.0f %14.0f\n", w.name.c_str(), core, sqlite);
      std::fflush(stdout);
      row("in_process", w.name, "throughput", 1, 256, "updates_per_s", core);
      row("sqlite", w.name, "throughput", 1, 256, "updates_per_s", sqlite);
    }
    std::printf("  (SQLite: read, ccBeta, UPSERT; WAL, synchronous=full, a transaction a batch)\n");
  }

  if (!ccbetad.empty() && want("footprint")) {
    const Footprint f = MeasureFootprint(ccbetad, dir, footprint_entries);
    if (!f.ok) {
      std::fprintf(stderr, "ccbeta-bench: footprint: %s\n", f.error.c_str());
      std::filesystem::remove_all(dir);
      return 1;
    }
    const double n = static_cast<double>(f.entries);
    auto per = [n](uint64_t a, uint64_t b) { return (static_cast<double>(a) - b) / n; };
    std::printf("\nfootprint: a ccbetad of its own, one table of %llu entries, each written once\n",
                static_cast<unsigned long long>(f.entries));
    std::printf(
        "  resident set: %.1f MiB empty, %.1f MiB created (%.1f s), %.1f MiB written (%.1f s), "
        "%.1f MiB idle 0.5 s later, %.1f MiB restarted\n",
        f.rss_empty / 1048576.0, f.rss_created / 1048576.0, f.create_s, f.rss_written / 1048576.0,
        f.write_s, f.rss_idle / 1048576.0, f.rss_restarted / 1048576.0);
    std::printf(
        "  memory per entry: %.1f B just written, %.1f B idle, %.1f B after a restart; database "
        "per entry: %.1f B (%.1f MiB)\n",
        per(f.rss_written, f.rss_empty), per(f.rss_idle, f.rss_empty),
        per(f.rss_restarted, f.rss_empty), f.db_bytes / n, f.db_bytes / 1048576.0);
    std::printf("  start-up on that database, to serving: %.2f s\n", f.start_s);
    std::printf(
        "  (targets: <= 96 B of memory and <= 128 B of database per entry; a 16M-entry database "
        "loads in under 5 s)\n");
    const int e = static_cast<int>(std::min<uint64_t>(f.entries, INT32_MAX));
    row("ccbetad", "", "footprint", 1, e, "rss_bytes_per_entry", per(f.rss_written, f.rss_empty));
    row("ccbetad", "", "footprint", 1, e, "rss_bytes_per_entry_idle", per(f.rss_idle, f.rss_empty));
    row("ccbetad", "", "footprint", 1, e, "rss_bytes_per_entry_restarted",
        per(f.rss_restarted, f.rss_empty));
    row("ccbetad", "", "footprint", 1, e, "db_bytes_per_entry", f.db_bytes / n);
    row("ccbetad", "", "footprint", 1, e, "create_s", f.create_s);
    row("ccbetad", "", "footprint", 1, e, "start_s", f.start_s);
  }
  std::filesystem::remove_all(dir);

  if (!csv.empty()) {
    std::ofstream(csv) << rows;
    std::printf("\nwrote %s\n", csv.c_str());
  }
  if (echo_server != nullptr) echo_server->Shutdown();
  return 0;
}
