#include "bench/stream_bench.h"

#include <algorithm>
#include <atomic>
#include <deque>
#include <memory>
#include <thread>
#include <utility>
#include <vector>

#include "absl/base/thread_annotations.h"
#include "absl/strings/str_cat.h"
#include "absl/synchronization/mutex.h"

namespace ccbeta::bench {
namespace {

using Stream = grpc::ClientReaderWriter<v1::UpdateRequest, v1::UpdateResponse>;

// Opens a session of `producer` for `table`; returns the next seq, or 0 on
// failure.
uint64_t Open(Stream& s, const std::string& producer, const std::string& table) {
  v1::UpdateRequest open;
  open.mutable_open()->set_producer_id(producer);
  open.mutable_open()->set_table(table);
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

// A batch due at `due` (counting from `t0`) seen durable at `now`.
void RecordLag(Durable& out, Clock::time_point t0, Clock::time_point due, Clock::time_point now) {
  const auto lag = static_cast<uint64_t>(
      std::chrono::duration_cast<std::chrono::nanoseconds>(now - due).count());
  out.lag.Record(lag);
  const auto second = static_cast<size_t>(
      std::max<int64_t>(0, std::chrono::duration_cast<std::chrono::seconds>(due - t0).count()));
  if (out.by_second.size() <= second) out.by_second.resize(second + 1);
  out.by_second[second].Record(lag);
}

}  // namespace

LatencyHistogram RoundTrips(v1::Estimators::Stub* stub, const Workload& w, int count) {
  LatencyHistogram h;
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> s = stub->Update(&ctx);
  uint64_t seq = Open(*s, ProducerId("latency"), w.table);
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

double Throughput(v1::Estimators::Stub* stub, const Workload& w, int streams, int batch, int window,
                  double seconds) {
  std::atomic<uint64_t> acked{0};
  std::atomic<bool> counting{false}, stop{false};
  std::vector<std::thread> threads;
  for (int t = 0; t < streams; ++t) {
    threads.emplace_back([&, t] {
      grpc::ClientContext ctx;
      std::unique_ptr<Stream> s = stub->Update(&ctx);
      uint64_t seq =
          Open(*s, ProducerId(absl::StrCat("throughput/", streams, "x", batch, "/", t)), w.table);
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

Durable DurableRun(v1::Estimators::Stub* stub, const Workload& w, int batch, int window,
                   double seconds, double drain, int index, double rate) {
  Durable out;
  grpc::ClientContext ctx;
  std::unique_ptr<Stream> s = stub->Update(&ctx);
  const uint64_t first =
      Open(*s, ProducerId(absl::StrCat("durable/", w.name, "/", batch, "/", index)), w.table);
  if (first == 0) return out;
  KeyGen keys(w, 5 + index);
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
          RecordLag(out, t0, sent.front().second, now);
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
  const auto period = std::chrono::duration_cast<Clock::duration>(
      std::chrono::duration<double>(rate > 0 ? batch / rate : 0));
  Clock::time_point due = start;  // when the next batch is to be sent
  while (Clock::now() - start < total) {
    // On schedule, or now.
    rate > 0 ? std::this_thread::sleep_until(due) : void(due = Clock::now());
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
      sent.emplace_back(next, due);
    }
    due += period;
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

Durable DurableStreams(v1::Estimators::Stub* stub, const Workload& w, int streams, int batch,
                       int window, double seconds, double drain, double rate) {
  std::vector<Durable> each(streams);
  std::vector<std::thread> threads;
  for (int i = 0; i < streams; ++i) {
    threads.emplace_back(
        [&, i] { each[i] = DurableRun(stub, w, batch, window, seconds, drain, i, rate / streams); });
  }
  for (std::thread& t : threads) t.join();
  Durable out;
  for (const Durable& d : each) {
    out.updates_per_s += d.updates_per_s;
    out.lag.Merge(d.lag);
    if (out.by_second.size() < d.by_second.size()) out.by_second.resize(d.by_second.size());
    for (size_t i = 0; i < d.by_second.size(); ++i) out.by_second[i].Merge(d.by_second[i]);
    out.undrained += d.undrained;
  }
  return out;
}

}  // namespace ccbeta::bench
