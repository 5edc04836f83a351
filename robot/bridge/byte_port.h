// A byte port: what the servo board (or anything else on a serial line) is
// reached through, small enough to fake. `SerialPort` is the POSIX one.

#ifndef CCBETA_ROBOT_BRIDGE_BYTE_PORT_H_
#define CCBETA_ROBOT_BRIDGE_BYTE_PORT_H_

#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/time/time.h"
#include "absl/types/span.h"

namespace ccbeta::bridge {

class BytePort {
 public:
  virtual ~BytePort() = default;
  virtual absl::Status Open() = 0;
  // Up to out.size() bytes; waits at most `timeout` for the first (0 bytes
  // after a timeout is OK). Unavailable if the port failed or is closed.
  virtual absl::StatusOr<size_t> Read(absl::Span<uint8_t> out, absl::Duration timeout) = 0;
  // All of `bytes`, or Unavailable.
  virtual absl::Status Write(absl::Span<const uint8_t> bytes) = 0;
  virtual void Close() = 0;
  virtual bool is_open() const = 0;
  virtual std::string name() const = 0;
};

// A serial line (or a pseudo-terminal, which looks the same): termios raw
// mode, 8 data bits, no parity, 1 stop bit, no flow control, the receiver
// on and modem lines ignored, opened exclusively (TIOCEXCL: a second
// opener gets EBUSY, so two bridges cannot fight over one board).
class SerialPort final : public BytePort {
 public:
  // `baud` must be one termios knows (9600 ... 4000000); checked by Open.
  SerialPort(std::string path, int baud) : path_(std::move(path)), baud_(baud) {}
  ~SerialPort() override { Close(); }

  absl::Status Open() override;
  absl::StatusOr<size_t> Read(absl::Span<uint8_t> out, absl::Duration timeout) override;
  absl::Status Write(absl::Span<const uint8_t> bytes) override;
  void Close() override;
  bool is_open() const override { return fd_ >= 0; }
  std::string name() const override { return path_; }

 private:
  const std::string path_;
  const int baud_;
  int fd_ = -1;
};

}  // namespace ccbeta::bridge

#endif  // CCBETA_ROBOT_BRIDGE_BYTE_PORT_H_
