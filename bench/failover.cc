#include "bench/failover.h"

#include <atomic>
#include <memory>
#include <thread>

#include "absl/status/status.h"
#include "absl/synchronization/notification.h"
#include "absl/time/clock.h"
#include "client/client.h"

namespace ccbeta::bench {

FailoverResult MeasureFailover(const std::string& target, const std::vector<std::string>& seeds,
                               const std::string& table, absl::Duration run, absl::Duration drain) {
  FailoverResult result;
  Client::Options options;
  options.seeds = seeds;
  options.keepalive_time = absl::Seconds(1);
  options.keepalive_timeout = absl::Seconds(1);
  std::unique_ptr<Client> client = Client::Connect(target, options);
  UpdateStream::Options stream_options;
  stream_options.producer_id = "ccbeta-bench/failover";
  stream_options.table = table;
  stream_options.max_batch_updates = 256;
  // A stream that cannot reach the table's primary fills up: the loop below
  // then waits for room until the run ends, rather than for ever (the table
  // may have no node to fail over to: no unclean election).
  stream_options.block_when_full = false;
  std::atomic<uint64_t> failed{0};
  absl::StatusOr<std::unique_ptr<UpdateStream>> stream =
      UpdateStream::Open(client.get(), stream_options, [&failed](const UpdateStream::Result& r) {
        if (!r.status.ok()) failed.fetch_add(1);
      });
  if (!stream.ok()) {
    result.error = stream.status().ToString();
    return result;
  }
  // The watcher: how long durable_seq stands still while batches wait.
  absl::Notification done;
  absl::Duration longest;
  std::thread watcher([&] {
    uint64_t last = (*stream)->durable_seq();
    absl::Time since = absl::Now();
    while (!done.WaitForNotificationWithTimeout(absl::Milliseconds(5))) {
      const uint64_t now = (*stream)->durable_seq();
      if (now != last || (*stream)->retained_batches() == 0) {
        last = now;
        since = absl::Now();
      }
      longest = std::max(longest, absl::Now() - since);
    }
  });
  std::vector<uint64_t> keys(256);
  std::vector<double> values(256, 1.0);
  const absl::Time end = absl::Now() + run;
  for (uint64_t n = 0; absl::Now() < end; ++n) {
    for (size_t i = 0; i < keys.size(); ++i) keys[i] = (n * 256 + i) % 1024;
    if (absl::Status s = (*stream)->AddBatch(table, keys, values); !s.ok()) {
      if (absl::IsResourceExhausted(s)) {
        absl::SleepFor(absl::Milliseconds(1));
        continue;
      }
      result.error = s.ToString();
      break;
    }
    result.updates += keys.size();
    // About 2,000 batches a second: the figure is the wait, not the rate.
    absl::SleepFor(absl::Microseconds(500));
  }
  const absl::Status drained = (*stream)->Drain(drain, /*durable=*/true);
  done.Notify();
  watcher.join();
  result.longest_wait = longest;
  result.reconnects = (*stream)->reconnects();
  result.durable = drained.ok() && failed.load() == 0 && result.error.empty();
  if (!drained.ok() && result.error.empty()) result.error = drained.ToString();
  if (failed.load() > 0 && result.error.empty()) result.error = "some batches failed";
  (*stream)->Close();
  return result;
}

}  // namespace ccbeta::bench
