// The servo board as the bridge sees it, behind an interface so that another
// board (another protocol) can take its place. `FramedServoBoard` speaks
// servo_protocol.h over a BytePort: one request at a time, each answered or
// retried.

#ifndef CCBETA_ROBOT_BRIDGE_SERVO_BOARD_H_
#define CCBETA_ROBOT_BRIDGE_SERVO_BOARD_H_

#include <cstdint>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "robot/bridge/byte_port.h"
#include "robot/servo_protocol.h"

namespace ccbeta::bridge {

class ServoBoard {
 public:
  virtual ~ServoBoard() = default;
  // Commands every servo. DeadlineExceeded if the board does not answer,
  // Unavailable if the port failed, InvalidArgument if the board refused.
  virtual absl::Status SetPositions(const robot::Positions& positions) = 0;
  // Where the servos are now (the same errors).
  virtual absl::StatusOr<robot::Positions> ReadPositions() = 0;
  // Whether the board is alive; true in `*watchdog_tripped` if its own
  // watchdog put the legs down since the last ping.
  virtual absl::Status Ping(bool* watchdog_tripped) = 0;
};

class FramedServoBoard final : public ServoBoard {
 public:
  struct Options {
    absl::Duration reply_timeout = absl::Milliseconds(50);
    int attempts = 3;  // per request; requests are idempotent
  };
  // `port` must be open and outlive the board.
  FramedServoBoard(BytePort* port, const Options& options) : port_(port), options_(options) {}

  absl::Status SetPositions(const robot::Positions& positions) override;
  absl::StatusOr<robot::Positions> ReadPositions() override;
  absl::Status Ping(bool* watchdog_tripped) override;

  // Counters for the log and the metrics.
  uint64_t retries() const { return retries_; }
  uint64_t bad_frames() const { return decoder_.bad_frames(); }

 private:
  // Sends `type` with `payload` and returns the reply of type `reply` with
  // the same seq, retrying on silence or a garbled reply.
  absl::StatusOr<robot::Frame> Request(robot::FrameType type, std::vector<uint8_t> payload, robot::FrameType reply);

  BytePort* const port_;
  const Options options_;
  robot::Decoder decoder_;
  uint8_t seq_ = 0;
  uint64_t retries_ = 0;
};

}  // namespace ccbeta::bridge

#endif  // CCBETA_ROBOT_BRIDGE_SERVO_BOARD_H_
