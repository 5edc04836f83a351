// The robot bridge's control loop: every `period` it reads the servos and the
// mouse, gives the learner the reward of its last action, asks it for the
// next one, turns that into servo targets through the paper's reflexes, and
// commands the board. The learner is sim/learners' `Learner` (the very code
// the simulator runs) over a `RemoteQStore`: learning goes through ccbetad
// on an exactly-once stream.
//
// Faults put the robot in a safe state (nothing triggered, every leg down)
// until they clear, each with one log line when it starts and one when it
// ends:
//  - ccbetad unreachable: the trace's batch is kept and applied exactly once
//    when the server is back; the Q-table is then read back in full;
//  - the board silent for `watchdog_misses` periods in a row (the watchdog);
//  - the serial port or the mouse failing or vanishing: closed and reopened
//    with backoff.
// A period that overruns its deadline is counted and logged, and the loop
// skips to the next slot rather than running late for ever.

#ifndef CCBETA_ROBOT_BRIDGE_BRIDGE_H_
#define CCBETA_ROBOT_BRIDGE_BRIDGE_H_

#include <atomic>
#include <cstdint>
#include <functional>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "base/backoff.h"
#include "robot/bridge/byte_port.h"
#include "robot/bridge/servo_board.h"
#include "robot/hexapod_model.h"
#include "robot/odometer.h"
#include "sim/learners/learner.h"
#include "sim/learners/q_store.h"

namespace ccbeta::bridge {

struct BridgeOptions {
  absl::Duration period = absl::Milliseconds(360);
  learners::LearnOptions learn;
  double counts_per_cm = 157.48;  // a 400 dpi mouse
  std::string forward = "+x";     // the mouse axis that points forward: +x -x +y -y
  int watchdog_misses = 3;        // silent periods before the watchdog trips
  FramedServoBoard::Options board;
  absl::Duration min_backoff = absl::Milliseconds(100);  // reopening the port or mouse
  absl::Duration max_backoff = absl::Seconds(2);
  int64_t steps = 0;                 // stop after this many periods (0: until stopped)
  int report_every = 100;            // a progress line every this many walking steps (0: never)
  absl::Duration shutdown_grace = absl::Seconds(5);  // to make every return durable at the end
  // Called after every period with the counts so far and how long the
  // period's work took (the systemd watchdog's heartbeat, the metrics).
  std::function<void(const struct BridgeStats&, absl::Duration work)> on_period;
};

struct BridgeStats {
  int64_t periods = 0;         // control periods run
  int64_t walking = 0;         // of them learning (not in the safe state)
  int64_t deadline_misses = 0;
  int64_t server_faults = 0, board_faults = 0, port_faults = 0, mouse_faults = 0;
  uint64_t pairs = 0;          // returns handed to ccbetad (applied, or kept until it is back)
  uint64_t board_retries = 0;  // board requests sent again (silence, garbled replies)
  uint64_t board_bad_frames = 0;  // replies that failed their checksum
  uint64_t batches = 0;
  // Batches applied and not yet reported durable, and the bytes of returns
  // kept to resend until they are (ccbetad's disk behind, or ccbetad away).
  uint64_t undurable_batches = 0;
  uint64_t retained_bytes = 0;
  double forward_cm = 0;       // as the mouse measured it, while walking
  absl::Duration walking_time;
};

class Bridge {
 public:
  // Everything must outlive the bridge. `port` and `mouse` may be closed:
  // the bridge opens them.
  Bridge(BytePort* port, robot::Odometer* mouse, learners::RemoteQStore* q,
         const BridgeOptions& options);

  // Runs until `stop` becomes true or `steps` periods have run, then makes
  // every return durable (up to `shutdown_grace`). An error only for what no
  // retry can mend (a bad option, the learner's table refused).
  absl::Status Run(const std::atomic<bool>& stop);

  const BridgeStats& stats() const { return stats_; }

  // "walking", or "safe state: " and each present fault with its cause
  // ("serial port: cannot open /dev/ttyUSB0: No such file or directory").
  // On the bridge's thread (the `on_period` callback).
  std::string StatusLine() const;

 private:
  enum Fault { kServer, kBoard, kPort, kMouse, kFaults };

  // One control period.
  absl::Status Tick();
  // Tick's parts: the mouse's counts since the last period (false without
  // them), a board failure's fault, the legs' angles (false without
  // them), the last action's reward, the server's catching up after a
  // fault, and the next action (true once the legs move).
  bool ReadMouse(robot::MouseCounts* counts);
  void BoardFailed(const absl::Status& s);
  bool ReadLegs(hexapod::Group* a, hexapod::Group* b);
  absl::Status Reward(bool have_reward, const robot::MouseCounts& counts, int state);
  void ResyncServer();
  absl::StatusOr<bool> Act(const hexapod::Group& a, const hexapod::Group& b, int state);
  // Marks fault `f` present or cleared, logging each change.
  void SetFault(Fault f, bool present, const std::string& why);
  bool AnyFault() const;
  // The learner's and its stream's counts, into stats_.
  void CountReturns();
  void EnterSafeState();
  // Opens the port (and makes the board) or the mouse when due.
  void Reopen();
  double Forward(const robot::MouseCounts& c) const;
  double Lateral(const robot::MouseCounts& c) const;

  BytePort* const port_;
  robot::Odometer* const mouse_;
  learners::RemoteQStore* const q_;
  const BridgeOptions options_;
  learners::Learner learner_;
  std::unique_ptr<FramedServoBoard> board_;
  uint64_t retries_before_ = 0, bad_frames_before_ = 0;  // of boards before this one
  bool fault_[kFaults] = {};
  // The port and the mouse start closed (a fault) but not yet reported:
  // the first failure to open them is logged and counted like any other.
  bool unreported_[kFaults] = {};
  std::string why_[kFaults];  // each present fault's cause
  int silent_ = 0;                // board periods without an answer
  absl::Time port_retry_, mouse_retry_;
  Backoff port_backoff_, mouse_backoff_;
  bool acted_ = false;            // an action awaits its reward
  bool triggered_a_ = false, triggered_b_ = false;
  int state_ = 0;
  BridgeStats stats_;
};

}  // namespace ccbeta::bridge

#endif  // CCBETA_ROBOT_BRIDGE_BRIDGE_H_
