// ccbeta-bench: the service's speed beside its ceiling and its alternatives.
// Runs the same Update-stream workload, in one run on one machine, against
//  - a ccbetad (--target; --target_normal one with synchronous=normal,
//    --target_metrics one with --metrics_listen);
//  - a bare gRPC echo service built in (the same messages, answered with
//    result arrays of the same sizes and no work: the most any RPC service
//    can do on this machine; bench/echo_service.h);
//  - Redis with the Lua ccBeta script (--redis), ping-pong and pipelined
//    (bench/redis_baseline.h);
//  - the core's batch update in process, and SQLite alone (read, ccBeta,
//    UPSERT, a transaction a batch): what a user without a server would do
//    (bench/local_baselines.h);
// for each workload: a small ([1024, 4]) and a big (--big_entries, 16M)
// ccBeta table, with uniform and skewed keys. Measured: single-update round
// trips (p50, p99, p99.9), throughput for each batch size on one stream and
// for each stream count with batches of 256 (--window batches in flight a
// stream), durable throughput and send-to-durable_seq lag, with each
// second's lag p99 and maximum (the CSV's *_lag_second_N rows, and the worst
// three seconds printed: where in a run its tail was) (bench/stream_bench.h);
// and with --ccbetad, a ccbetad of its own: memory
// and database bytes per entry and the start-up time on a
// --footprint_entries database (bench/footprint.h). Prints tables, and every
// figure as a CSV row (--csv). bench/run_bench.sh starts the servers.
//
//   ccbeta-bench --target=127.0.0.1:50051 [--csv=FILE] [--seconds=2]
//                [--batches=1,16,256,4096] [--streams=1,4,16,64]
//                [--tables=small,big] [--keys=uniform,skewed] ...

#include <grpcpp/grpcpp.h>
#include <stdlib.h>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "CLI/CLI.hpp"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "bench/echo_service.h"
#include "bench/failover.h"
#include "bench/footprint.h"
#include "bench/latency_histogram.h"
#include "bench/local_baselines.h"
#include "bench/redis_baseline.h"
#include "bench/shutdown.h"
#include "bench/stream_bench.h"
#include "bench/workload.h"
#include "ccbeta/v1/ccbeta.grpc.pb.h"
#include "client/client.h"

namespace ccbeta::bench {
namespace {

// The command line.
struct Options {
  std::string target, csv, batches = "1,16,256,4096", streams = "1,4,16,64";
  std::string durable_streams = "1,16";
  double durable_rate = 0;
  std::string keys = "uniform,skewed", tables = "small,big";
  std::string redis, redis_script = "bench/ccbeta.lua", target_normal, target_metrics, ccbetad;
  std::string sections = "round_trip,throughput,metrics,durable,redis,local,footprint,shutdown";
  double seconds = 2.0, drain = 60;
  int count = 20000, window = 16, repeats = 3;
  uint64_t big_entries = uint64_t{1} << 24, footprint_entries = 0;
  std::string echo_target, serve_echo;
  std::string seeds;  // failover: the cluster's other nodes
  double failover_seconds = 10;

  // Filled by Check.
  std::vector<int> batch_sizes, stream_counts, durable_stream_counts;
  std::vector<std::string> wanted;

  bool Want(const char* section) const {
    return std::find(wanted.begin(), wanted.end(), section) != wanted.end();
  }
  bool UsesTarget() const {
    return Want("round_trip") || Want("throughput") || Want("metrics") || Want("durable") ||
           Want("redis") || Want("failover");
  }
};

void AddOptions(CLI::App& app, Options& o) {
  app.add_option("--target", o.target, "the ccbetad to measure (host:port or unix:PATH)");
  app.add_option("--echo", o.echo_target,
                 "a bare gRPC echo started with --serve_echo (default: one in this process)");
  app.add_option(
      "--serve_echo", o.serve_echo,
      "only serve the bare gRPC echo on this address (port 0: any free one) until SIGTERM");
  app.add_option("--csv", o.csv, "also write every figure to this CSV file");
  app.add_option("--seconds", o.seconds, "per throughput point")
      ->capture_default_str()
      ->check(CLI::Range(0.001, 86400.0));
  app.add_option("--count", o.count, "round trips measured")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000000));
  app.add_option("--drain", o.drain, "durable: seconds to wait for the last batches to be durable")
      ->capture_default_str()
      ->check(CLI::Range(0.0, 86400.0));
  app.add_option("--window", o.window, "batches in flight per stream")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000000));
  app.add_option("--repeats", o.repeats, "runs of each throughput point (the median is reported)")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000000));
  app.add_option("--batches", o.batches, "batch sizes on one stream")->capture_default_str();
  app.add_option("--streams", o.streams, "stream counts, batches of 256")->capture_default_str();
  app.add_option("--durable_streams", o.durable_streams, "durable: stream counts, batches of 256")
      ->capture_default_str();
  app.add_option("--durable_rate", o.durable_rate,
                 "durable: also runs offering this many updates/s in all (on a schedule; lag "
                 "from the scheduled send); 0: only as fast as the window allows")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  app.add_option("--keys", o.keys, "key distributions: uniform, skewed or both")
      ->capture_default_str();
  app.add_option("--tables", o.tables, "small ([1024, 4]), big (--big_entries) or both")
      ->capture_default_str();
  app.add_option("--big_entries", o.big_entries, "entries of the big table")
      ->capture_default_str()
      ->check(CLI::Range(uint64_t{1}, uint64_t{UINT32_MAX}));
  app.add_option("--redis", o.redis, "also a Redis with the Lua script: host:port or unix:PATH");
  app.add_option("--redis_script", o.redis_script, "the Lua ccBeta script")
      ->capture_default_str();
  app.add_option("--target_normal", o.target_normal,
                 "a second ccbetad, run with --synchronous=normal, for the durable figures");
  app.add_option("--target_metrics", o.target_metrics,
                 "a third ccbetad, run with --metrics_listen: what the metrics hooks cost");
  app.add_option(
      "--ccbetad", o.ccbetad,
      "the ccbetad binary: memory and database per entry, start-up time (it starts its own)");
  app.add_option("--sections", o.sections,
                 "which figures to measure (also failover, not by default: see --seeds)")
      ->capture_default_str();
  app.add_option("--seeds", o.seeds,
                 "failover: the cluster's other nodes, comma-separated (the producer asks them "
                 "where its table went)");
  app.add_option("--failover_seconds", o.failover_seconds,
                 "failover: how long the producer streams (kill the table's primary meanwhile)")
      ->check(CLI::Range(1.0, 3600.0))
      ->capture_default_str();
  app.add_option("--footprint_entries", o.footprint_entries,
                 "entries of the footprint table (default: --big_entries)")
      ->check(CLI::Range(uint64_t{1}, uint64_t{UINT32_MAX}));
}

// The lists of the command line, parsed; "" if they are good, else why not.
std::string Check(Options& o) {
  if (!ParseList(o.batches, &o.batch_sizes)) return "--batches takes positive integers: 1,16";
  if (!ParseList(o.streams, &o.stream_counts)) return "--streams takes positive integers: 1,4";
  if (!ParseList(o.durable_streams, &o.durable_stream_counts)) {
    return "--durable_streams takes positive integers: 1,16";
  }
  o.wanted = absl::StrSplit(o.sections, ',');
  if (o.UsesTarget() && o.target.empty()) {
    return absl::StrCat("--target is required for --sections=", o.sections);
  }
  if (o.footprint_entries == 0) o.footprint_entries = o.big_entries;
  return "";
}

// Each table of --tables with each distribution of --keys; empty if one is
// not known.
std::vector<Workload> MakeWorkloads(const Options& o) {
  std::vector<Workload> workloads;
  for (const std::string& t : std::vector<std::string>(absl::StrSplit(o.tables, ','))) {
    for (const std::string& k : std::vector<std::string>(absl::StrSplit(o.keys, ','))) {
      if ((t != "small" && t != "big") || (k != "uniform" && k != "skewed")) return {};
      Workload w;
      w.name = t + "/" + k;
      w.table = t == "small" ? "bench.small" : "bench.big";
      w.entries = t == "small" ? 4096 : o.big_entries;
      w.skewed = k == "skewed";
      workloads.push_back(w);
    }
  }
  return workloads;
}

std::vector<v1::Table> TableSpecs(const Options& o) {
  std::vector<v1::Table> specs;
  for (const std::string& t : std::vector<std::string>(absl::StrSplit(o.tables, ','))) {
    v1::Table spec;
    spec.set_name(t == "small" ? "bench.small" : "bench.big");
    if (t == "small") {
      spec.add_shape(1024);
      spec.add_shape(4);
    } else {
      spec.add_shape(static_cast<uint32_t>(o.big_entries));
    }
    spec.set_description("ccbeta-bench");
    specs.push_back(spec);
  }
  return specs;
}

// One run: the sections --sections names, in order, each printing its table
// and adding its rows to the report.
class Bench {
 public:
  Bench(const Options& o, std::vector<Workload> workloads, std::vector<v1::Table> specs)
      : o_(o), workloads_(std::move(workloads)), specs_(std::move(specs)) {
    args_.SetMaxReceiveMessageSize(-1);
  }
  int Run();

 private:
  // Separate channels per target (a channel is one HTTP/2 connection).
  std::unique_ptr<v1::Estimators::Stub> StubFor(const std::string& where) const {
    return v1::Estimators::NewStub(
        grpc::CreateCustomChannel(where, grpc::InsecureChannelCredentials(), args_));
  }
  bool CreateTables(const std::string& where) const;
  bool FollowTables(std::string& target) const;
  bool Settle(const std::string& where) const;
  void RoundTripSection();
  void ThroughputPoint(int streams, int batch);
  void ThroughputSection();
  bool MetricsSection();
  bool DurableSection();
  bool FailoverSection() const;
  // One durable run: `streams` streams offering `rate` updates/s (0: as fast
  // as the window allows); prints and reports it.
  bool DurablePoint(const std::string& label, const std::string& where,
                    v1::Estimators::Stub* stub, const Workload& w, int streams, double rate);
  bool RedisSection();
  void LocalSection(const std::string& dir);
  bool FootprintSection(const std::string& dir);
  bool ShutdownSection(const std::string& dir);

  Options o_;  // a copy: --target follows the tables in a cluster
  const std::vector<Workload> workloads_;
  const std::vector<v1::Table> specs_;
  grpc::ChannelArguments args_;
  EchoService echo_;
  std::unique_ptr<grpc::Server> echo_server_;
  std::unique_ptr<v1::Estimators::Stub> echo_stub_, server_stub_;
  std::vector<LatencyHistogram> server_trips_;  // a workload's, for Redis's comparison
  Report report_;
};

bool Bench::CreateTables(const std::string& where) const {
  Client::Options options;
  options.timeout = absl::Minutes(2);
  auto client = Client::Connect(where, options);
  for (const v1::Table& spec : specs_) {
    if (absl::StatusOr<v1::Table> t = client->CreateTable(spec); !t.ok()) {
      std::fprintf(stderr, "ccbeta-bench: %s: creating %s: %s\n", where.c_str(),
                   spec.name().c_str(), t.status().ToString().c_str());
      return false;
    }
  }
  return true;
}

// In a cluster, the node that serves the tables: --target becomes it (the
// streams open there). All of them on one node, or the bench cannot run.
bool Bench::FollowTables(std::string& target) const {
  std::vector<std::string> names;
  for (const v1::Table& spec : specs_) names.push_back(spec.name());
  absl::StatusOr<v1::LocateResponse> where = Client::Connect(target)->Locate(names);
  if (!where.ok()) {
    std::fprintf(stderr, "ccbeta-bench: %s: Locate: %s\n", target.c_str(),
                 where.status().ToString().c_str());
    return false;
  }
  if (where->nodes().empty()) return true;  // a server alone
  std::string primary;
  for (const v1::TableLocation& l : where->locations()) {
    if (!primary.empty() && l.primary_address() != primary) {
      std::fprintf(stderr,
                   "ccbeta-bench: the bench's tables are on different nodes (%s on %s, not %s): "
                   "measure one table (--tables)\n",
                   l.table().c_str(), l.primary_address().c_str(), primary.c_str());
      return false;
    }
    primary = l.primary_address();
  }
  if (primary.empty()) return false;
  if (primary != target) {
    std::printf("ccbeta-bench: the tables are served by %s: measuring there\n", primary.c_str());
    target = primary;
  }
  return true;
}

// Waits until everything a server received is durable: a run does not
// inherit the commits of the one before.
bool Bench::Settle(const std::string& where) const {
  Client::Options options;
  options.timeout = absl::Minutes(10);
  return Client::Connect(where, options)->Sync("").ok();
}

int Bench::Run() {
  // The echo service: in a process of its own (--echo, as run_bench.sh
  // does: a separate process like ccbetad), or else in this one.
  std::string echo_target = o_.echo_target;
  if (echo_target.empty()) {
    echo_server_ = StartEcho(&echo_, "127.0.0.1:0", &echo_target);
    if (echo_server_ == nullptr) return 1;
  }
  echo_stub_ = StubFor(echo_target);
  if (o_.UsesTarget()) {
    if (!CreateTables(o_.target)) return 1;
    if (!FollowTables(o_.target)) return 1;
    server_stub_ = StubFor(o_.target);
  }
  std::printf(
      "ccbeta-bench: ccbetad at %s against a bare gRPC echo (same messages); ccBeta tables: small "
      "= [1024, 4], big = [%llu]; keys uniform, or skewed (key = entries * u^4: 6%% of the keys "
      "take half the updates)\n\n",
      o_.target.c_str(), static_cast<unsigned long long>(o_.big_entries));
  if (o_.Want("round_trip") || o_.Want("redis") || o_.Want("metrics")) RoundTripSection();
  if (o_.Want("throughput")) ThroughputSection();
  if (!o_.target_metrics.empty() && o_.Want("metrics") && !MetricsSection()) return 1;
  if (o_.Want("durable") && !DurableSection()) return 1;
  if (o_.Want("failover") && !FailoverSection()) return 1;
  if (!o_.redis.empty() && o_.Want("redis") && !RedisSection()) return 1;
  // The baselines without RPC, and the footprint, work in a folder of their own.
  char dir[] = "/tmp/ccbeta-bench-XXXXXX";
  if (mkdtemp(dir) == nullptr) {
    std::perror("ccbeta-bench: mkdtemp");
    return 1;
  }
  if (o_.Want("local")) LocalSection(dir);
  const bool footprint_ok = o_.ccbetad.empty() || !o_.Want("footprint") || FootprintSection(dir);
  const bool shutdown_ok = o_.ccbetad.empty() || !o_.Want("shutdown") || ShutdownSection(dir);
  std::filesystem::remove_all(dir);
  if (!footprint_ok || !shutdown_ok) return 1;
  if (!o_.csv.empty()) {
    std::ofstream(o_.csv) << report_.csv();
    std::printf("\nwrote %s\n", o_.csv.c_str());
  }
  if (echo_server_ != nullptr) echo_server_->Shutdown();
  return 0;
}

void Bench::RoundTripSection() {
  std::printf("single-update round trip, one stream, %d trips (us)\n", o_.count);
  std::printf("  %-24s %9s %9s %9s %9s %8s %8s\n", "", "p50", "p99", "p99.9", "mean", "p50/echo",
              "p99/echo");
  const LatencyHistogram le = RoundTrips(echo_stub_.get(), workloads_[0], o_.count);
  PrintLatency("echo", le, 1e3);
  report_.LatencyRows("echo", "", "round_trip", 1, 1, le, 1e3);
  for (const Workload& w : workloads_) {
    server_trips_.push_back(RoundTrips(server_stub_.get(), w, o_.count));
    const LatencyHistogram& h = server_trips_.back();
    std::printf("  %-24s %9.1f %9.1f %9.1f %9.1f %7.2fx %7.2fx\n", ("ccbetad " + w.name).c_str(),
                h.Quantile(0.5) / 1e3, h.Quantile(0.99) / 1e3, h.Quantile(0.999) / 1e3,
                h.mean() / 1e3, static_cast<double>(h.Quantile(0.5)) / le.Quantile(0.5),
                static_cast<double>(h.Quantile(0.99)) / le.Quantile(0.99));
    report_.LatencyRows("ccbetad", w.name, "round_trip", 1, 1, h, 1e3);
  }
  std::printf("  (targets: p50 <= 1.1x echo, p99 <= 1.5x echo)\n\n");
}

// One point --repeats times, the echo and every workload in turn, so that the
// machine's drift falls on all alike; the median is reported.
void Bench::ThroughputPoint(int streams, int batch) {
  std::vector<std::vector<double>> runs(workloads_.size() + 1);
  for (int r = 0; r < o_.repeats; ++r) {
    runs[0].push_back(
        Throughput(echo_stub_.get(), workloads_[0], streams, batch, o_.window, o_.seconds));
    for (size_t i = 0; i < workloads_.size(); ++i) {
      runs[i + 1].push_back(
          Throughput(server_stub_.get(), workloads_[i], streams, batch, o_.window, o_.seconds));
    }
  }
  const double e = Median(runs[0]);
  report_.ThroughputRows("echo", "", streams, batch, runs[0]);
  std::printf("%8d %7d %11.0f", streams, batch, e);
  for (size_t i = 0; i < workloads_.size(); ++i) {
    const double c = Median(runs[i + 1]);
    std::printf(" %12.0f (%5.2f)", c, c / e);
    report_.ThroughputRows("ccbetad", workloads_[i].name, streams, batch, runs[i + 1]);
  }
  std::printf("\n");
  std::fflush(stdout);
}

void Bench::ThroughputSection() {
  std::printf(
      "throughput, updates/s (%.1f s a point, %d batches in flight a stream); ccbetad as a "
      "fraction of echo in ()\n",
      o_.seconds, o_.window);
  std::printf("%8s %7s %11s", "streams", "batch", "echo");
  for (const Workload& w : workloads_) std::printf(" %20s", w.name.c_str());
  std::printf("\n");
  for (int b : o_.batch_sizes) ThroughputPoint(1, b);
  for (int s : o_.stream_counts) {
    if (s != 1) ThroughputPoint(s, 256);
  }
  std::printf(
      "  (targets: one stream, batches of 256: >= 2M updates/s and >= 0.70 of echo; no fall from "
      "1 to 64 streams; big within 2x of small)\n");
}

// The first workload's figures against the main ccbetad and one with
// --metrics_listen, back to back, each settled first.
bool Bench::MetricsSection() {
  if (!CreateTables(o_.target_metrics)) return false;
  auto stub = StubFor(o_.target_metrics);
  const Workload& w = workloads_[0];
  if (!Settle(o_.target) || !Settle(o_.target_metrics)) return false;
  const LatencyHistogram hp = RoundTrips(server_stub_.get(), w, o_.count);
  const LatencyHistogram hm = RoundTrips(stub.get(), w, o_.count);
  std::vector<double> plain, with;
  for (int r = 0; r < o_.repeats; ++r) {
    plain.push_back(Throughput(server_stub_.get(), w, 1, 256, o_.window, o_.seconds));
    with.push_back(Throughput(stub.get(), w, 1, 256, o_.window, o_.seconds));
  }
  std::printf(
      "\nwhat the metrics hooks cost (%s; a ccbetad without, then one with --metrics_listen)\n"
      "  round trip p50 %.1f against %.1f us (%.2fx), p99 %.1f against %.1f us (%.2fx); one "
      "stream, batches of 256: %.0f against %.0f updates/s (%.2f)\n",
      w.name.c_str(), hm.Quantile(0.5) / 1e3, hp.Quantile(0.5) / 1e3,
      static_cast<double>(hm.Quantile(0.5)) / hp.Quantile(0.5), hm.Quantile(0.99) / 1e3,
      hp.Quantile(0.99) / 1e3, static_cast<double>(hm.Quantile(0.99)) / hp.Quantile(0.99),
      Median(with), Median(plain), Median(with) / Median(plain));
  report_.LatencyRows("ccbetad", w.name, "round_trip_again", 1, 1, hp, 1e3);
  report_.LatencyRows("ccbetad metrics", w.name, "round_trip", 1, 1, hm, 1e3);
  report_.Row("ccbetad", w.name, "throughput_again", 1, 256, "updates_per_s", Median(plain));
  report_.Row("ccbetad metrics", w.name, "throughput", 1, 256, "updates_per_s", Median(with));
  return true;
}

bool Bench::DurablePoint(const std::string& label, const std::string& where,
                         v1::Estimators::Stub* stub, const Workload& w, int streams,
                         double rate) {
  if (!Settle(where)) return false;
  const Durable d = DurableStreams(stub, w, streams, 256, o_.window, o_.seconds, o_.drain, rate);
  if (!Settle(where)) return false;  // nor leaves its commits to the next
  const std::string offered = rate > 0 ? absl::StrFormat("%.0f", rate) : "max";
  std::printf("  %-24s %-20s %7d %10s %12.0f %9.2f %9.2f %9.2f %s\n", label.c_str(),
              w.name.c_str(), streams, offered.c_str(), d.updates_per_s,
              d.lag.Quantile(0.5) / 1e6, d.lag.Quantile(0.99) / 1e6, d.lag.Quantile(0.999) / 1e6,
              d.undrained ? absl::StrCat(d.undrained, " batches not durable after --drain").c_str()
                          : "");
  std::fflush(stdout);
  const std::string who = "ccbetad " + label;
  const std::string test = rate > 0 ? "durable_at_rate" : "durable";
  if (rate > 0) report_.Row(who, w.name, test, streams, 256, "offered_updates_per_s", rate);
  report_.Row(who, w.name, test, streams, 256, "updates_per_s", d.updates_per_s);
  report_.Row(who, w.name, test, streams, 256, "undrained_batches",
              static_cast<double>(d.undrained));
  report_.LatencyRows(who, w.name, test == "durable" ? "durable_lag" : "durable_lag_at_rate",
                      streams, 256, d.lag, 1e6);
  // Where in the run the tail was: each second's lags in the CSV, and the
  // worst three seconds by p99 printed.
  std::vector<std::pair<uint64_t, size_t>> worst;  // p99, second
  for (size_t i = 0; i < d.by_second.size(); ++i) {
    const LatencyHistogram& h = d.by_second[i];
    if (h.count() == 0) continue;
    const std::string second = absl::StrCat(test, "_lag_second_", i);
    report_.Row(who, w.name, second, streams, 256, "batches", static_cast<double>(h.count()));
    report_.Row(who, w.name, second, streams, 256, "p99_ms", h.Quantile(0.99) / 1e6);
    report_.Row(who, w.name, second, streams, 256, "max_ms", h.max() / 1e6);
    worst.emplace_back(h.Quantile(0.99), i);
  }
  std::sort(worst.rbegin(), worst.rend());
  worst.resize(std::min<size_t>(worst.size(), 3));
  std::string line;
  for (const auto& [p99, i] : worst) {
    absl::StrAppendFormat(&line, "%s%zu s: %.1f / %.1f", line.empty() ? "" : ", ", i, p99 / 1e6,
                          d.by_second[i].max() / 1e6);
  }
  std::printf("  %-24s %-20s worst seconds (p99 / max ms): %s\n", "", "", line.c_str());
  return true;
}

// --target is taken to run with synchronous=full (the default).
bool Bench::DurableSection() {
  std::printf(
      "\ndurable, batches of 256, %d in flight per stream: updates/s made durable (all "
      "streams), and send-to-durable_seq lag (ms)\n",
      o_.window);
  std::printf("  %-24s %-20s %7s %10s %12s %9s %9s %9s\n", "", "", "streams", "offered",
              "updates/s", "p50", "p99", "p99.9");
  std::vector<std::pair<std::string, std::string>> durable_targets = {
      {"synchronous=full", o_.target}};
  if (!o_.target_normal.empty()) {
    if (!CreateTables(o_.target_normal)) return false;
    durable_targets.push_back({"synchronous=normal", o_.target_normal});
  }
  for (const auto& [label, where] : durable_targets) {
    auto stub = StubFor(where);
    for (const Workload& w : workloads_) {
      for (int streams : o_.durable_stream_counts) {
        // The offered rate first: a run as fast as possible leaves a backlog
        // of folding behind it.
        if (o_.durable_rate > 0 &&
            !DurablePoint(label, where, stub.get(), w, streams, o_.durable_rate)) {
          return false;
        }
        if (!DurablePoint(label, where, stub.get(), w, streams, 0)) return false;
      }
    }
  }
  std::printf(
      "  (targets, synchronous=full: small table >= 4M updates/s, lag p99 <= 20 ms; big table, "
      "1 and 16 streams: >= 1M updates/s, lag p99 <= 50 ms)\n");
  return true;
}

bool Bench::FailoverSection() const {
  const std::vector<std::string> seeds =
      o_.seeds.empty() ? std::vector<std::string>() : absl::StrSplit(o_.seeds, ',');
  std::printf(
      "\nfailover: one producer, durable batches of 256 into %s, for %.0f s, through %s "
      "knowing %zu other nodes\n",
      specs_.front().name().c_str(), o_.failover_seconds, o_.target.c_str(), seeds.size());
  std::fflush(stdout);
  FailoverResult r = MeasureFailover(o_.target, seeds, specs_.front().name(),
                                     absl::Seconds(o_.failover_seconds), absl::Seconds(o_.drain));
  std::printf("  longest wait for durability %.3f s; %llu updates, %llu reconnects, %s\n",
              absl::ToDoubleSeconds(r.longest_wait), static_cast<unsigned long long>(r.updates),
              static_cast<unsigned long long>(r.reconnects),
              r.durable ? "all durable" : ("NOT all durable: " + r.error).c_str());
  std::printf("  (target: the producer waits at most 5 s when the table's primary dies)\n");
  return r.durable;
}

bool Bench::RedisSection() {
  Redis r = ConnectRedis(o_.redis);
  const std::string sha = r ? LoadScript(r.get(), o_.redis_script) : "";
  if (sha.empty()) {
    std::fprintf(stderr, "ccbeta-bench: cannot reach Redis at %s or load %s\n", o_.redis.c_str(),
                 o_.redis_script.c_str());
    return false;
  }
  Workload check;
  check.name = "check";
  const double worst = RedisAgreement(r.get(), sha, check);
  std::printf("\nRedis %s with %s (the Lua ccBeta; its estimates within %.1e of the core's)\n",
              o_.redis.c_str(), o_.redis_script.c_str(), worst);
  std::printf("  %-16s %9s %9s %9s %11s %11s", "round trip (us)", "p50", "p99", "p99.9",
              "ccbetad p50", "ccbetad p99");
  for (int b : o_.batch_sizes) std::printf(" %9s", absl::StrCat("x", b, "/s").c_str());
  std::printf("\n");
  for (size_t i = 0; i < workloads_.size(); ++i) {
    const Workload& w = workloads_[i];
    const LatencyHistogram lr = RedisRoundTrips(r.get(), sha, w, o_.count);
    report_.LatencyRows("redis_lua", w.name, "round_trip", 1, 1, lr, 1e3);
    std::printf("  %-16s %9.1f %9.1f %9.1f %10.2fx %10.2fx", w.name.c_str(),
                lr.Quantile(0.5) / 1e3, lr.Quantile(0.99) / 1e3, lr.Quantile(0.999) / 1e3,
                static_cast<double>(server_trips_[i].Quantile(0.5)) / lr.Quantile(0.5),
                static_cast<double>(server_trips_[i].Quantile(0.99)) / lr.Quantile(0.99));
    for (int b : o_.batch_sizes) {
      const double t = RedisThroughput(r.get(), sha, w, b, o_.window, o_.seconds);
      std::printf(" %9.0f", t);
      std::fflush(stdout);
      report_.Row("redis_lua", w.name, "throughput", 1, b, "updates_per_s", t);
    }
    std::printf("\n");
  }
  std::printf(
      "  (ccbetad/Redis round trip: target <= 1x; pipelined, %d calls in flight: ccbetad one "
      "stream of 256 >= 10x Redis's)\n",
      o_.window);
  return true;
}

// The baselines without RPC, batches of 256.
void Bench::LocalSection(const std::string& dir) {
  std::printf("\nwithout RPC, batches of 256 (updates/s)\n");
  std::printf("  %-16s %14s %14s\n", "", "in process", "SQLite");
  for (const Workload& w : workloads_) {
    const double core = InProcess(w, 256, o_.seconds);
    const double sqlite = Sqlite(w, 256, o_.seconds, absl::StrCat(dir, "/", w.table, ".db"));
    std::printf("  %-16s %14.0f %14.0f\n", w.name.c_str(), core, sqlite);
    std::fflush(stdout);
    report_.Row("in_process", w.name, "throughput", 1, 256, "updates_per_s", core);
    report_.Row("sqlite", w.name, "throughput", 1, 256, "updates_per_s", sqlite);
  }
  std::printf("  (SQLite: read, ccBeta, UPSERT; WAL, synchronous=full, a transaction a batch)\n");
}

bool Bench::FootprintSection(const std::string& dir) {
  const Footprint f = MeasureFootprint(o_.ccbetad, dir, o_.footprint_entries);
  if (!f.ok) {
    std::fprintf(stderr, "ccbeta-bench: footprint: %s\n", f.error.c_str());
    return false;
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
      "  then %llu updates at random keys (%.1f s): %llu records in the entry log, database per "
      "entry %.1f B (%.1f MiB), start-up to serving %.2f s\n",
      static_cast<unsigned long long>(f.entries), f.scatter_s,
      static_cast<unsigned long long>(f.log_records), f.full_db_bytes / n,
      f.full_db_bytes / 1048576.0, f.full_start_s);
  std::printf(
      "  (targets: <= 96 B of memory and <= 128 B of database per entry; a 16M-entry database "
      "loads in under 5 s)\n");
  const int e = static_cast<int>(std::min<uint64_t>(f.entries, INT32_MAX));
  report_.Row("ccbetad", "", "footprint", 1, e, "rss_bytes_per_entry",
              per(f.rss_written, f.rss_empty));
  report_.Row("ccbetad", "", "footprint", 1, e, "rss_bytes_per_entry_idle",
              per(f.rss_idle, f.rss_empty));
  report_.Row("ccbetad", "", "footprint", 1, e, "rss_bytes_per_entry_restarted",
              per(f.rss_restarted, f.rss_empty));
  report_.Row("ccbetad", "", "footprint", 1, e, "db_bytes_per_entry", f.db_bytes / n);
  report_.Row("ccbetad", "", "footprint", 1, e, "create_s", f.create_s);
  report_.Row("ccbetad", "", "footprint", 1, e, "start_s", f.start_s);
  report_.Row("ccbetad", "", "footprint", 1, e, "log_records", static_cast<double>(f.log_records));
  report_.Row("ccbetad", "", "footprint", 1, e, "db_bytes_per_entry_full_log",
              f.full_db_bytes / n);
  report_.Row("ccbetad", "", "footprint", 1, e, "start_s_full_log", f.full_start_s);
  return true;
}

bool Bench::ShutdownSection(const std::string& dir) {
  constexpr int kStarts = 10;
  std::printf("\nshutdown: an idle ccbetad of its own, SIGTERM to exit, %d starts each\n", kStarts);
  bool ok = true;
  for (const ShutdownTimes& t : MeasureShutdown(o_.ccbetad, dir, kStarts)) {
    if (!t.error.empty()) {
      std::fprintf(stderr, "ccbeta-bench: shutdown: %s\n", t.error.c_str());
      ok = false;
      continue;
    }
    const double median = t.ms[t.ms.size() / 2], worst = t.ms.back();
    std::printf("  %-13s median %7.1f ms, worst %7.1f ms\n", t.config.c_str(), median, worst);
    report_.Row("ccbetad", "", "shutdown_" + t.config, 1, 0, "sigterm_to_exit_ms_median", median);
    report_.Row("ccbetad", "", "shutdown_" + t.config, 1, 0, "sigterm_to_exit_ms_worst", worst);
  }
  std::printf("  (target: within 200 ms when idle)\n");
  return ok;
}

}  // namespace
}  // namespace ccbeta::bench

int main(int argc, char** argv) {
  using ccbeta::bench::Options;
  CLI::App app{
      "ccbeta-bench: ccbetad's Update stream beside a bare gRPC echo of the same messages, "
      "Redis+Lua, SQLite and the core in process"};
  Options o;
  ccbeta::bench::AddOptions(app, o);
  CLI11_PARSE(app, argc, argv);
  if (!o.serve_echo.empty()) return ccbeta::bench::ServeEcho(o.serve_echo);
  if (const std::string bad = ccbeta::bench::Check(o); !bad.empty()) {
    std::fprintf(stderr, "ccbeta-bench: %s\n", bad.c_str());
    return 2;
  }
  std::vector<ccbeta::bench::Workload> workloads = ccbeta::bench::MakeWorkloads(o);
  if (workloads.empty()) {
    std::fprintf(stderr, "ccbeta-bench: --tables takes small,big and --keys uniform,skewed\n");
    return 2;
  }
  ccbeta::bench::Bench bench(o, std::move(workloads), ccbeta::bench::TableSpecs(o));
  return bench.Run();
}
