// ccbeta-soak: many streams against a real ccbetad for a long time, watching
// its resident memory and its sanitizer output.
//
//   ccbeta-soak --ccbetad=build-asan/server/ccbetad --streams=64 --seconds=300
//
// `--streams` producers (UpdateStream, each on its own channel) stream into
// four tables at a learner's pace, a reader thread Looks up and Watches, and
// every `--sample` the server's VmRSS is read from /proc. After the warm-up
// (the first quarter), resident memory must stay within `--max_growth` of
// where the warm-up left it. At the end the producers drain durably, ccbetad
// stops cleanly (exit 0), and its output must hold no sanitizer report.
// Prints the samples and a verdict; exits 1 on failure.

#include <atomic>
#include <cinttypes>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <thread>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/strings/str_cat.h"
#include "client/client.h"
#include "tests/support/daemon_process.h"

ABSL_FLAG(std::string, ccbetad, "", "the ccbetad binary");
ABSL_FLAG(int, streams, 64, "producers, each with an Update stream");
ABSL_FLAG(int, seconds, 20, "how long to soak");
ABSL_FLAG(absl::Duration, sample, absl::Seconds(1), "how often to read the server's RSS");
ABSL_FLAG(double, max_growth, 0.05, "largest RSS growth allowed after the warm-up");

namespace ccbeta {
namespace {

namespace fs = std::filesystem;

int Run() {
  const std::string binary = absl::GetFlag(FLAGS_ccbetad);
  if (binary.empty()) {
    std::fprintf(stderr, "ccbeta-soak: --ccbetad is required\n");
    return 2;
  }
  testing::ShrinkAsanQuarantine();  // freed memory in quarantine is not growth
  const fs::path dir = fs::temp_directory_path() / absl::StrCat("ccbeta-soak-", getpid());
  fs::remove_all(dir);
  fs::create_directories(dir);
  const std::string target = "unix:" + (dir / "sock").string();
  const fs::path log = dir / "ccbetad.log";
  testing::DaemonProcess daemon(binary,
                                {"--listen=" + target, "--db=" + (dir / "ccbeta.db").string()});
  daemon.set_output(log.string());
  if (!daemon.Start() || !daemon.WaitServing(target, absl::Seconds(60))) {
    std::fprintf(stderr, "ccbeta-soak: ccbetad did not start\n");
    return 1;
  }
  const char* tables[] = {"s0", "s1", "s2", "s3"};
  {
    auto admin = Client::Connect(target);
    for (int i = 0; i < 4; ++i) {
      v1::Table spec;
      spec.set_name(tables[i]);
      spec.add_shape(i == 0 ? 1 << 16 : 1024);
      spec.add_shape(4);
      if (i == 2) spec.mutable_rule()->mutable_fixed()->set_beta(0.1);
      if (!admin->CreateTable(spec).ok()) return 1;
    }
  }

  std::atomic<bool> stop{false};
  std::atomic<uint64_t> updates{0}, errors{0}, reads{0};
  std::vector<std::thread> threads;
  const int streams = absl::GetFlag(FLAGS_streams);
  for (int p = 0; p < streams; ++p) {
    threads.emplace_back([&, p] {
      auto client = Client::Connect(target);
      UpdateStream::Options o;
      o.producer_id = absl::StrCat("soak-", p);
      o.max_retained_batches = 32;
      auto stream = UpdateStream::Open(client->stub(), o, [&](const UpdateStream::Result& r) {
        if (!r.status.ok()) ++errors;
      });
      if (!stream.ok()) {
        ++errors;
        return;
      }
      std::mt19937_64 rng(static_cast<uint64_t>(p));
      std::vector<uint64_t> keys(64);
      std::vector<double> values(64);
      while (!stop.load()) {
        const int t = static_cast<int>(rng() % 4);
        const uint64_t entries = t == 0 ? (1 << 16) * 4 : 1024 * 4;
        for (size_t i = 0; i < keys.size(); ++i) {
          keys[i] = rng() % entries;
          values[i] = static_cast<double>(rng() >> 11) * 0x1.0p-53;
        }
        if (!(*stream)->AddBatch(tables[t], keys, values).ok()) ++errors;
        updates += keys.size();
        absl::SleepFor(absl::Milliseconds(5));
      }
      if (!(*stream)->Drain(absl::Seconds(120), /*durable=*/true).ok()) ++errors;
    });
  }
  threads.emplace_back([&] {  // a dashboard: lookups and short watches
    auto client = Client::Connect(target);
    while (!stop.load()) {
      if (client->Lookup("s1", {0, 1, 2, 4095}).ok()) ++reads;
      v1::WatchRequest w;
      w.set_table("s3");
      w.set_min_interval_ms(50);
      client
          ->Watch(w, absl::Milliseconds(300),
                  [&](const v1::WatchResponse&) {
                    ++reads;
                    return true;
                  })
          .IgnoreError();
    }
  });

  const int seconds = absl::GetFlag(FLAGS_seconds);
  const absl::Time start = absl::Now();
  const absl::Time warm = start + absl::Seconds(seconds) / 4;
  const absl::Time end = start + absl::Seconds(seconds);
  double at_warm = -1, peak = 0, last = 0;
  std::printf("ccbeta-soak: %d streams for %d s against %s\n  t(s)  RSS(MiB)  updates\n", streams,
              seconds, binary.c_str());
  while (absl::Now() < end) {
    absl::SleepFor(absl::GetFlag(FLAGS_sample));
    last = ResidentMiB(daemon.pid());
    const double t = absl::ToDoubleSeconds(absl::Now() - start);
    if (absl::Now() >= warm) {
      if (at_warm < 0) at_warm = last;
      peak = std::max(peak, last);
    }
    std::printf("  %5.0f  %8.1f  %" PRIu64 "\n", t, last, updates.load());
    std::fflush(stdout);
  }
  stop = true;
  for (std::thread& t : threads) t.join();
  const int exit_code = daemon.Stop();
  std::ifstream in(log);
  const std::string output((std::istreambuf_iterator<char>(in)), {});
  const bool reports = output.find("Sanitizer") != std::string::npos ||
                       output.find("runtime error:") != std::string::npos;
  const double growth = at_warm > 0 ? peak / at_warm - 1.0 : 0.0;
  const bool flat = growth <= absl::GetFlag(FLAGS_max_growth);
  const bool ok = flat && !reports && exit_code == 0 && errors.load() == 0;
  std::printf("ccbeta-soak: %" PRIu64 " updates, %" PRIu64 " reads, %" PRIu64
              " errors; RSS %.1f MiB after warm-up, peak %.1f MiB (%+.1f%%), %.1f MiB at the "
              "end; sanitizer reports: %s; ccbetad exit %d: %s\n",
              updates.load(), reads.load(), errors.load(), at_warm, peak, 100 * growth, last,
              reports ? "YES" : "none", exit_code, ok ? "ok" : "FAILED");
  if (reports) std::fprintf(stderr, "%s\n", output.c_str());
  if (ok) fs::remove_all(dir);
  return ok ? 0 : 1;
}

}  // namespace
}  // namespace ccbeta

int main(int argc, char** argv) {
  absl::ParseCommandLine(argc, argv);
  return ccbeta::Run();
}
