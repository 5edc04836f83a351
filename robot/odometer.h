// The mouse dragged behind the robot, read as an odometer. Two byte formats,
// each a pure decoder, and one reader for a device file:
//  - PS/2: the 3-byte packets of /dev/input/mice (or a PS/2 mouse on a
//    serial line): buttons and sign bits, then X and Y, 9-bit two's
//    complement; bit 3 of the first byte is always set, which is how a
//    decoder that starts mid-packet finds its footing.
//  - evdev: `struct input_event` records from /dev/input/eventN, of which
//    EV_REL REL_X and REL_Y count.

#ifndef CCBETA_ROBOT_ODOMETER_H_
#define CCBETA_ROBOT_ODOMETER_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/types/span.h"

namespace ccbeta::robot {

struct MouseCounts {
  int64_t x = 0, y = 0;
};

class Ps2Decoder {
 public:
  // Adds the motion of every complete packet in `bytes` (kept across calls)
  // to `*counts`. Packets with an overflow bit are dropped (their motion is
  // unknown) and counted.
  void Push(absl::Span<const uint8_t> bytes, MouseCounts* counts);
  uint64_t overflows() const { return overflows_; }
  uint64_t skipped_bytes() const { return skipped_; }

  // The packet for a motion of (dx, dy), each within [-255, 255].
  static std::vector<uint8_t> Encode(int dx, int dy);

 private:
  std::vector<uint8_t> partial_;
  uint64_t overflows_ = 0;
  uint64_t skipped_ = 0;
};

class EvdevDecoder {
 public:
  void Push(absl::Span<const uint8_t> bytes, MouseCounts* counts);

 private:
  std::vector<uint8_t> partial_;
};

class Odometer {
 public:
  virtual ~Odometer() = default;
  virtual absl::Status Open() = 0;
  // The motion since the last call; never blocks. Unavailable if the
  // device failed or went away.
  virtual absl::StatusOr<MouseCounts> Take() = 0;
  virtual void Close() = 0;
  virtual std::string name() const = 0;
};

// A mouse device file: evdev if the path names an event device
// (".../event<N>"), PS/2 otherwise. A terminal (a PS/2 mouse on a serial
// line, or a pseudo-terminal) is put in raw mode.
class MouseOdometer final : public Odometer {
 public:
  explicit MouseOdometer(std::string path) : path_(std::move(path)) {}
  ~MouseOdometer() override { Close(); }
  absl::Status Open() override;
  absl::StatusOr<MouseCounts> Take() override;
  void Close() override;
  std::string name() const override { return path_; }
  bool evdev() const;

 private:
  const std::string path_;
  int fd_ = -1;
  Ps2Decoder ps2_;
  EvdevDecoder evdev_;
};

}  // namespace ccbeta::robot

#endif  // CCBETA_ROBOT_ODOMETER_H_
