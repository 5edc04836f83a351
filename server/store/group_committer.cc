#include "server/store/group_committer.h"

#include <pthread.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>

#include "absl/strings/str_cat.h"
#include "base/backoff.h"
#include "base/thread_nice.h"

namespace ccbeta::store {
namespace {

// A full disk or a busy database may clear up; anything else (an I/O error,
// a failed fsync) leaves the file's state in doubt, and the safe answer is
// to stop and recover from the last commit on restart.
bool Retryable(const absl::Status& status) {
  return absl::IsResourceExhausted(status) || absl::IsUnavailable(status);
}

// A failure that leaves the disk in doubt: exit 3 before anything more is
// acknowledged; the restart recovers from the last completed commit.
[[noreturn]] void Fatal(const char* what, const absl::Status& status) {
  std::fprintf(stderr,
               "ccbetad: fatal: %s failed (%s); exiting. The database holds the last completed "
               "commit; restart to recover from it.\n",
               what, status.ToString().c_str());
  std::fflush(stderr);
  std::_Exit(3);
}

}  // namespace

GroupCommitter::GroupCommitter(EstimatorRegistry* registry, EstimatorStore* store,
                               const Options& options, Listener listener)
    : registry_(registry), store_(store), options_(options), listener_(std::move(listener)) {
  thread_ = std::thread([this] { Run(); });
}

GroupCommitter::~GroupCommitter() { Stop().IgnoreError(); }

uint64_t GroupCommitter::Ticket() const { return registry_->cuts_taken() + 1; }

void GroupCommitter::WhenDurable(uint64_t ticket, std::function<void(absl::Status)> done) {
  bool covered;
  {
    absl::MutexLock lock(&mu_);
    covered = committed_ >= ticket;
    if (!covered && !stopped_) {
      waiters_.push_back({ticket, std::move(done)});
      poked_ = true;
      return;
    }
  }
  done(covered ? absl::OkStatus() : absl::UnavailableError("the server is shutting down"));
}

bool GroupCommitter::healthy() const {
  absl::MutexLock lock(&mu_);
  return healthy_;
}

absl::Status GroupCommitter::Stop() {
  {
    absl::MutexLock lock(&mu_);
    stop_ = true;
  }
  if (thread_.joinable()) thread_.join();
  absl::MutexLock lock(&mu_);
  return final_status_;
}

// Up to 16 MiB of a cut's copy is kept once no commit waits (a [1024, 4]
// table is 256 KiB); one commit of most of a large table must not keep a
// second copy of it resident for good.
constexpr size_t kRetainedCutEntries = (size_t{16} << 20) / sizeof(EntryState);

// A commit of fewer changed entries than this (four batches of 256; a
// robot's or a round trip's commit has a few) is light: the next runs at a
// nice value this much above the process's, so that on a contended core
// the replies to updates go first. A heavier commit carries the load, and
// the next runs at the process's own. Measured (bench/run_bench.sh
// --sections=round_trip --count=30000, five runs of the four workloads
// each, interleaved with the build before): round-trip p99 1.23-1.89x the
// echo against 1.59-2.31x; 16 streams into the small table (about 4,000
// changed entries a commit) unchanged, lag p99 22.0-24.4 ms against
// 22.5-25.7 ms (docs/PERFORMANCE.md, session 18). Nice 10 for every
// commit made the same round trips as fast but the 16 streams' lag p99
// 29.9-33.6 ms; SCHED_BATCH for light commits changed nothing (1.48-2.23x).
constexpr uint64_t kLightCommitEntries = 1024;
constexpr int kLightCommitNice = 10;

namespace {

// Whether `cut` changes no table and fewer entries than kLightCommitEntries,
// counted only as far as that (a cut of a large table has 262,144 chunks).
bool IsLight(const EstimatorRegistry::Cut& cut) {
  uint64_t changed = cut.ops.empty() ? 0 : kLightCommitEntries;
  for (auto c = cut.chunks.begin(); c != cut.chunks.end() && changed < kLightCommitEntries; ++c) {
    changed += __builtin_popcountll(c->changed);
  }
  return changed < kLightCommitEntries;
}

}  // namespace

void GroupCommitter::Run() {
  pthread_setname_np(pthread_self(), "ccbeta-commit");  // for top -H, /proc
  ThreadNice nice;
  absl::Duration wait = options_.interval;
  // After failed commits (a full disk, a busy database): twice the
  // interval, then doubling up to max_backoff.
  Backoff failures(options_.interval * 2, options_.max_backoff);
  while (true) {
    bool stopping;
    {
      absl::MutexLock lock(&mu_);
      auto woken = [this]() ABSL_EXCLUSIVE_LOCKS_REQUIRED(mu_) { return poked_ || stop_; };
      mu_.AwaitWithTimeout(absl::Condition(&woken), wait);
      stopping = stop_;
      poked_ = false;
    }
    // The log's checkpoint runs on a thread of its own: its failure is
    // heard within an interval, busy or idle.
    if (absl::Status checkpoint = store_->checkpoint_error(); !checkpoint.ok()) {
      Fatal("a checkpoint", checkpoint);
    }
    {
      absl::MutexLock lock(&mu_);
      // The log's upkeep owed (a burst logged faster than its slices
      // folded, rows to delete) is paid while idle too.
      if (!stopping && !registry_->HasChanges() && waiters_.empty() && !store_->upkeep_owed()) {
        wait = options_.interval;
        continue;
      }
    }
    const absl::Time started = absl::Now();
    const absl::Status status = CommitOnce();
    nice.Set(light_ ? kLightCommitNice : 0);
    // The interval runs from a commit's start to the next's: one slower
    // than the interval is followed by the next at once. What a commit
    // writes grows with what changed (the entry log), and any pause after
    // a long commit makes the next larger: a pause as long as the commit
    // (kept while commits rewrote whole tables) doubled it, lag p50 2.5 s
    // against 0.5 without at 1M updates/s into a 16M-entry table; a full
    // interval after each commit added a quarter to the cycle there
    // (issue 20).
    if (status.ok()) {
      failures.Reset();
      wait = std::max(absl::ZeroDuration(), options_.interval - (absl::Now() - started));
    } else {
      wait = failures.Next();
    }
    if (stopping) {
      std::vector<Waiter> left;
      {
        absl::MutexLock lock(&mu_);
        final_status_ = status;
        stopped_ = true;
        left.swap(waiters_);
      }
      for (Waiter& w : left) w.done(absl::UnavailableError("the server is shutting down"));
      return;
    }
  }
}

absl::Status GroupCommitter::CommitOnce() {
  // The clock is read only for the metrics' hook.
  const bool observed = static_cast<bool>(options_.on_commit);
  const absl::Time previous_cut = last_cut_;
  if (observed) last_cut_ = absl::Now();
  // With the store's fold slice: the log it keeps stays bounded.
  const uint32_t fold_chunks = store_->fold_chunks(registry_->total_entries());
  registry_->TakeCut(cut_, absl::Now(), store_->fold_cursor(), fold_chunks,
                     store_->fold_per_change());
  light_ = IsLight(cut_);
  const absl::Time write_start = observed ? absl::Now() : absl::InfinitePast();
  absl::Status status =
      cut_.empty() && !store_->upkeep_owed() ? absl::OkStatus() : store_->Write(cut_);
  std::vector<Waiter> ready;
  bool recovered = false, failed = false;  // healthy() changed
  if (status.ok()) {
    // Committed, but a checkpoint failed on I/O: the disk is failing, and
    // nothing of this commit is acknowledged.
    if (absl::Status checkpoint = store_->checkpoint_error(); !checkpoint.ok()) {
      Fatal("a checkpoint", checkpoint);
    }
    if (options_.on_committed && !cut_.empty()) options_.on_committed(cut_);
    registry_->MarkDurable(cut_);
    if (observed && !cut_.empty()) {
      const absl::Time now = absl::Now();
      options_.on_commit({now - write_start, now - previous_cut, store_->log_stats()});
    }
    if (!cut_.producers.empty() && listener_) listener_(cut_.producers);
    absl::MutexLock lock(&mu_);
    committed_ = cut_.number;
    recovered = !healthy_;
    healthy_ = true;
    auto keep = waiters_.begin();
    for (Waiter& w : waiters_) {
      if (w.ticket <= committed_) {
        ready.push_back(std::move(w));
      } else {
        *keep++ = std::move(w);
      }
    }
    waiters_.erase(keep, waiters_.end());
  } else {
    registry_->Uncut(cut_);
    last_cut_ = previous_cut;  // its changes wait on: as old as before
    if (!Retryable(status)) Fatal("a commit", status);
    absl::MutexLock lock(&mu_);
    failed = healthy_;
    healthy_ = false;
    ready.swap(waiters_);
  }
  // Said once each way: the operator's sign that the disk needs room.
  if (failed) {
    std::fprintf(stderr,
                 "ccbetad: a commit failed (%s): nothing is durable until one succeeds; "
                 "retrying with backoff. Updates are applied and held, changes to tables "
                 "refused, health NOT_SERVING\n",
                 status.ToString().c_str());
  } else if (recovered) {
    std::fprintf(stderr, "ccbetad: commits succeed again; everything held is durable\n");
  }
  if ((recovered || failed) && options_.on_health) options_.on_health(recovered);
  const absl::Status told =
      status.ok() ? status
                  : absl::UnavailableError(absl::StrCat("cannot persist: ", status.message()));
  for (Waiter& w : ready) w.done(told);
  // Back-to-back large commits reuse one copy (refilling fresh pages costs
  // the kernel more than the copying); once commits need a quarter of it,
  // or nothing is waiting for the next, the rest goes back.
  if (registry_->HasChanges()) {
    cut_.Trim(std::max(kRetainedCutEntries, 4 * cut_.used()));
  } else {
    cut_.Clear();
    cut_.Trim(kRetainedCutEntries);
  }
  return status;
}

}  // namespace ccbeta::store
