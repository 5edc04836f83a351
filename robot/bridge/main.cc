// ccbeta-bridge: runs beside the robot. Drives the servo board on a serial
// line, reads the mouse dragged behind, and learns to walk through ccbetad.
//
//   ccbeta-bridge --server=127.0.0.1:50051 --serial=/dev/ttyUSB0 --baud=115200
//                 --mouse=/dev/input/mice --table=stumpy.q [--flagfile=/etc/ccbeta/bridge.flags]
//
// Runs until SIGTERM or SIGINT (or --steps periods), then makes every return
// durable and prints what it did. Exit codes: 0 done, 1 a fault no retry
// can mend (the learner's table refused, returns left undurable), 2 bad
// flags.

#include <signal.h>

#include <atomic>
#include <cstdio>
#include <functional>
#include <memory>
#include <optional>
#include <string>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/time.h"
#include "base/backoff.h"
#include "base/mutex_checks.h"
#include "base/service_flags.h"
#include "base/systemd_notify.h"
#include "client/client.h"
#include "robot/bridge/bridge.h"
#include "robot/bridge/bridge_metrics.h"
#include "robot/hexapod_model.h"
#include "sim/learners/rule_names.h"

ABSL_FLAG(std::string, server, "127.0.0.1:50051", "ccbetad: host:port or unix:PATH");
ABSL_FLAG(std::string, tls_ca, "",
          "PEM file of the CA that signed ccbetad's certificate: connect with TLS");
ABSL_FLAG(std::string, tls_cert, "", "PEM file of this bridge's certificate, for mutual TLS");
ABSL_FLAG(std::string, tls_key, "", "PEM file of this bridge's private key");
ABSL_FLAG(std::string, tls_server_name, "",
          "the name ccbetad's certificate must carry, if not the --server host");
ABSL_FLAG(std::string, token_file, "", "file holding the bearer token to send to ccbetad");
ABSL_FLAG(std::string, serial, "/dev/ttyUSB0", "the servo board's serial device");
ABSL_FLAG(int, baud, 115200, "the serial line's baud rate (8N1, no flow control)");
ABSL_FLAG(std::string, mouse, "/dev/input/mice",
          "the mouse: /dev/input/eventN (evdev) or a PS/2 byte stream (/dev/input/mice, a tty)");
ABSL_FLAG(double, mouse_counts_per_cm, 157.48, "mouse counts per cm of travel (400 dpi: 157.48)");
ABSL_FLAG(std::string, mouse_forward, "+x", "the mouse axis pointing forward: +x, -x, +y or -y");
ABSL_FLAG(std::string, table, "stumpy.q", "the Q-table in ccbetad ([1024, 4]; created if missing)");
ABSL_FLAG(std::string, producer_id, "",
          "the update stream's producer id, stable across restarts (default: bridge/TABLE)");
ABSL_FLAG(bool, fresh, false, "reset the table first instead of resuming what it learned");
ABSL_FLAG(std::string, learner, "ctrace-fv", "ctrace-mv, ctrace-fv or q1");
ABSL_FLAG(
    std::string, rule, "ccbeta",
    "ccbeta, ccbeta-cc2, ccbeta-raw, reducing, fixed-BETA, or any rule of docs/RULES.md by name");
ABSL_FLAG(double, gamma, 0.9, "discount");
ABSL_FLAG(double, epsilon, 0.1, "probability of a random action");
ABSL_FLAG(int, max_trace, 100, "steps after which a trace is closed");
ABSL_FLAG(uint64_t, seed, 1, "exploration seed");
ABSL_FLAG(absl::Duration, period, absl::Milliseconds(360), "the control period");
ABSL_FLAG(int64_t, steps, 0, "stop after this many periods (0: run until stopped)");
ABSL_FLAG(absl::Duration, server_timeout, absl::Milliseconds(100),
          "how long a batch may wait for ccbetad before the robot goes to its safe state");
ABSL_FLAG(absl::Duration, board_timeout, absl::Milliseconds(30), "the board's reply timeout");
ABSL_FLAG(int, board_attempts, 3, "tries per board request");
ABSL_FLAG(int, watchdog_misses, 3, "silent periods before the watchdog puts the robot safe");
ABSL_FLAG(int, report_every, 100, "a progress line every this many walking steps (0: never)");
ABSL_FLAG(std::string, metrics_listen, "",
          "host:port to serve Prometheus metrics on (e.g. 127.0.0.1:9465); empty: none");
ABSL_FLAG(absl::Duration, shutdown_grace, absl::Seconds(5),
          "at the end, how long to wait for ccbetad to make every return durable");

namespace {

using namespace ccbeta;  // NOLINT: a program's main file

std::atomic<bool> g_stop{false};

void OnSignal(int) { g_stop.store(true); }

int Usage(const std::string& message) {
  std::fprintf(stderr, "ccbeta-bridge: %s\n", message.c_str());
  return 2;
}

// The bridge's options from the flags, and the rule to learn with;
// InvalidArgument naming the bad flag.
absl::StatusOr<bridge::BridgeOptions> OptionsFromFlags(
    std::optional<learners::RuleChoice>* chosen) {
  absl::StatusOr<learners::Algorithm> algorithm =
      learners::ParseAlgorithm(absl::GetFlag(FLAGS_learner));
  if (!algorithm.ok()) return algorithm.status();
  absl::StatusOr<learners::RuleChoice> rule = learners::ParseRule(absl::GetFlag(FLAGS_rule));
  if (!rule.ok()) return rule.status();
  const double gamma = absl::GetFlag(FLAGS_gamma), epsilon = absl::GetFlag(FLAGS_epsilon);
  if (!(gamma >= 0 && gamma <= 1) || !(epsilon >= 0 && epsilon <= 1)) {
    return absl::InvalidArgumentError("--gamma and --epsilon must be in [0, 1]");
  }
  if (absl::GetFlag(FLAGS_max_trace) < 1 || absl::GetFlag(FLAGS_board_attempts) < 1 ||
      absl::GetFlag(FLAGS_watchdog_misses) < 1 || absl::GetFlag(FLAGS_steps) < 0 ||
      !(absl::GetFlag(FLAGS_mouse_counts_per_cm) > 0)) {
    return absl::InvalidArgumentError(
        "--max_trace, --board_attempts, --watchdog_misses and --mouse_counts_per_cm must be "
        "positive, --steps not negative");
  }
  if (absl::GetFlag(FLAGS_period) <= absl::ZeroDuration() ||
      absl::GetFlag(FLAGS_server_timeout) <= absl::ZeroDuration() ||
      absl::GetFlag(FLAGS_board_timeout) <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError(
        "--period, --server_timeout and --board_timeout must be positive");
  }

  bridge::BridgeOptions options;
  options.period = absl::GetFlag(FLAGS_period);
  options.learn.algorithm = *algorithm;
  options.learn.gamma = gamma;
  options.learn.epsilon = epsilon;
  options.learn.max_trace = absl::GetFlag(FLAGS_max_trace);
  options.learn.seed = absl::GetFlag(FLAGS_seed);
  options.counts_per_cm = absl::GetFlag(FLAGS_mouse_counts_per_cm);
  options.forward = absl::GetFlag(FLAGS_mouse_forward);
  options.watchdog_misses = absl::GetFlag(FLAGS_watchdog_misses);
  options.board.reply_timeout = absl::GetFlag(FLAGS_board_timeout);
  options.board.attempts = absl::GetFlag(FLAGS_board_attempts);
  options.steps = absl::GetFlag(FLAGS_steps);
  options.report_every = absl::GetFlag(FLAGS_report_every);
  options.shutdown_grace = absl::GetFlag(FLAGS_shutdown_grace);
  chosen->emplace(*std::move(rule));
  return options;
}

// The learner's table, waited for until ccbetad answers (or a signal
// comes: then nullptr); any other refusal is returned.
absl::StatusOr<std::unique_ptr<learners::RemoteQStore>> OpenTable(
    Client* client, const std::string& table, const learners::RuleChoice& rule,
    const std::string& producer) {
  // The table first: until ccbetad answers there is nothing to learn into.
  learners::RemoteQStore::Options q_options;
  q_options.fresh = absl::GetFlag(FLAGS_fresh);
  q_options.timeout = absl::GetFlag(FLAGS_server_timeout);
  Backoff backoff(absl::Milliseconds(100), absl::Seconds(5));
  while (!g_stop.load()) {
    absl::StatusOr<std::unique_ptr<learners::RemoteQStore>> q = learners::RemoteQStore::Create(
        client, table, hexapod::kStates, hexapod::kActions, rule.wire, producer, q_options);
    if (q.ok() || !absl::IsUnavailable(q.status())) return q;
    std::fprintf(stderr, "ccbeta-bridge: waiting for ccbetad at %s: %s\n",
                 absl::GetFlag(FLAGS_server).c_str(), std::string(q.status().message()).c_str());
    absl::SleepFor(backoff.Next());
  }
  return nullptr;
}

// Every period: the metrics, systemctl status (what the robot waits for,
// a device it cannot open or ccbetad away, not only in the log), and the
// watchdog, a third of its interval apart. `running` is read once set.
std::function<void(const bridge::BridgeStats&, absl::Duration)> OnPeriod(
    bridge::BridgeMetrics* metrics, bridge::Bridge* const* running) {
  const absl::Duration watchdog = systemd::WatchdogInterval();
  return [metrics, running, watchdog, last = absl::InfinitePast(),
          status = std::string()](const bridge::BridgeStats& stats, absl::Duration work) mutable {
    if (metrics != nullptr) metrics->Update(stats, work);
    if (*running != nullptr) {
      if (std::string now = (*running)->StatusLine(); now != status) {
        status = std::move(now);
        systemd::NotifyStatus(status);
      }
    }
    if (watchdog <= absl::ZeroDuration() || absl::Now() - last < watchdog / 3) return;
    last = absl::Now();
    systemd::NotifyWatchdog();
  };
}

// The run's summary on stdout.
void PrintSummary(const bridge::BridgeStats& s, const std::string& table,
                  const learners::RemoteQStore& q) {
  const double walked = absl::ToDoubleSeconds(s.walking_time);
  std::printf(
      "ccbeta-bridge: %lld periods, %lld walking, %.2f cm/s forward (mouse); %llu returns in "
      "%llu batches to %s (last seq %llu, durable %llu); %lld deadline misses; faults: %lld "
      "ccbetad, %lld board, %lld port, %lld mouse; board retries %llu, bad frames %llu\n",
      static_cast<long long>(s.periods), static_cast<long long>(s.walking),
      walked > 0 ? s.forward_cm / walked : 0.0, static_cast<unsigned long long>(s.pairs),
      static_cast<unsigned long long>(s.batches), table.c_str(),
      static_cast<unsigned long long>(q.stream().last_seq()),
      static_cast<unsigned long long>(q.stream().durable_seq()),
      static_cast<long long>(s.deadline_misses), static_cast<long long>(s.server_faults),
      static_cast<long long>(s.board_faults), static_cast<long long>(s.port_faults),
      static_cast<long long>(s.mouse_faults), static_cast<unsigned long long>(s.board_retries),
      static_cast<unsigned long long>(s.board_bad_frames));
  std::fflush(stdout);
}

}  // namespace

int main(int argc, char** argv) {
  ccbeta::SkipMutexDeadlockChecks();
  absl::SetProgramUsageMessage(
      "the robot bridge: ccbeta-bridge --server=ADDR --serial=DEV --mouse=DEV --table=NAME");
  ccbeta::ParseServiceFlags(argc, argv);  // bad configuration: exit 2
  using namespace ccbeta;  // NOLINT: a program's main file
  std::optional<learners::RuleChoice> rule;
  absl::StatusOr<bridge::BridgeOptions> options = OptionsFromFlags(&rule);
  if (!options.ok()) return Usage(std::string(options.status().message()));

  struct sigaction sa = {};
  sa.sa_handler = OnSignal;
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);

  const std::string table = absl::GetFlag(FLAGS_table);
  std::string producer = absl::GetFlag(FLAGS_producer_id);
  if (producer.empty()) producer = absl::StrCat("bridge/", table);
  Client::Options client_options;
  client_options.tls_server_name = absl::GetFlag(FLAGS_tls_server_name);
  if (absl::Status s =
          Client::LoadSecurityFiles({absl::GetFlag(FLAGS_tls_ca), absl::GetFlag(FLAGS_tls_cert),
                                     absl::GetFlag(FLAGS_tls_key), absl::GetFlag(FLAGS_token_file)},
                                    &client_options);
      !s.ok()) {
    return Usage(std::string(s.message()));
  }
  auto client = Client::Connect(absl::GetFlag(FLAGS_server), client_options);
  // The table first: until ccbetad answers there is nothing to learn into.
  absl::StatusOr<std::unique_ptr<learners::RemoteQStore>> q =
      OpenTable(client.get(), table, *rule, producer);
  if (g_stop.load()) return 0;  // stopped while waiting
  if (!q.ok()) {
    std::fprintf(stderr, "ccbeta-bridge: table %s: %s\n", table.c_str(),
                 q.status().ToString().c_str());
    return 2;  // a table it cannot use: configuration
  }
  std::fprintf(stderr,
               "ccbeta-bridge: learning %s with %s into %s on %s (producer %s), board %s at %d "
               "baud, mouse %s, period %s\n",
               absl::GetFlag(FLAGS_learner).c_str(), absl::GetFlag(FLAGS_rule).c_str(),
               table.c_str(), absl::GetFlag(FLAGS_server).c_str(), producer.c_str(),
               absl::GetFlag(FLAGS_serial).c_str(), absl::GetFlag(FLAGS_baud),
               absl::GetFlag(FLAGS_mouse).c_str(),
               absl::FormatDuration(options->period).c_str());

  std::unique_ptr<bridge::BridgeMetrics> metrics;
  if (const std::string listen = absl::GetFlag(FLAGS_metrics_listen); !listen.empty()) {
    absl::StatusOr<std::unique_ptr<bridge::BridgeMetrics>> m =
        bridge::BridgeMetrics::Start(listen, options->period);
    if (!m.ok()) {
      std::fprintf(stderr, "ccbeta-bridge: %s\n", std::string(m.status().message()).c_str());
      return 2;  // a taken or bad address: configuration
    }
    metrics = std::move(*m);
    std::fprintf(stderr, "ccbeta-bridge: metrics on http://%s/metrics (port %d)\n",
                 listen.c_str(), metrics->port());
  }
  systemd::NotifyReady(absl::StrCat("learning into ", table, " on ", absl::GetFlag(FLAGS_server)));
  bridge::Bridge* running = nullptr;  // set once made: the status line is its
  options->on_period = OnPeriod(metrics.get(), &running);
  bridge::SerialPort port(absl::GetFlag(FLAGS_serial), absl::GetFlag(FLAGS_baud));
  robot::MouseOdometer mouse(absl::GetFlag(FLAGS_mouse));
  bridge::Bridge bridge(&port, &mouse, q->get(), *options);
  running = &bridge;
  const absl::Status done = bridge.Run(g_stop);
  systemd::NotifyStopping();
  PrintSummary(bridge.stats(), table, **q);
  if (!done.ok()) {
    std::fprintf(stderr, "ccbeta-bridge: %s\n", done.ToString().c_str());
    return absl::IsInvalidArgument(done) ? 2 : 1;
  }
  return 0;
}
