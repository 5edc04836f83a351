// The servo board's wire protocol (docs/ROBOT-PROTOCOL.md): frames, their
// checksum, and a decoder that finds frames in a byte stream that may drop,
// split or corrupt bytes. Pure: no I/O, no clock.
//
//   0xA5 0x5A | type | seq | len | payload[len] | crc16 (big-endian)
//
// The CRC is CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF) over
// type, seq, len and the payload. A reply carries its request's seq.

#ifndef CCBETA_ROBOT_SERVO_PROTOCOL_H_
#define CCBETA_ROBOT_SERVO_PROTOCOL_H_

#include <array>
#include <cstdint>
#include <deque>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/types/span.h"

namespace ccbeta::robot {

inline constexpr uint8_t kMagic0 = 0xA5;
inline constexpr uint8_t kMagic1 = 0x5A;
inline constexpr size_t kMaxPayload = 64;
inline constexpr int kServos = 12;

// Pulse widths in microseconds, servo i = leg * 2 + (0 swing, 1 lift); legs
// in the order L1 L2 L3 R1 R2 R3 (see legs.h).
using Positions = std::array<uint16_t, kServos>;
inline constexpr uint16_t kMinPulse = 500;
inline constexpr uint16_t kMaxPulse = 2500;

enum class FrameType : uint8_t {
  // Host to board.
  kSet = 0x01,   // payload: 12 x uint16 LE pulse widths; reply kSetAck
  kRead = 0x02,  // empty; reply kPositions
  kPing = 0x03,  // empty; reply kPong
  // Board to host.
  kSetAck = 0x81,     // empty
  kPositions = 0x82,  // 12 x uint16 LE: where the servos are now
  kPong = 0x83,       // uint8 flags (bit 0: watchdog tripped since the last
                      // ping), uint32 LE milliseconds since power-up
  kNak = 0xFF,        // uint8 reason (NakReason)
};

enum class NakReason : uint8_t {
  kUnknownType = 1,
  kBadLength = 2,
  kOutOfRange = 3,  // a pulse width outside [kMinPulse, kMaxPulse]
};

struct Frame {
  FrameType type;
  uint8_t seq = 0;
  std::vector<uint8_t> payload;
};

uint16_t Crc16(absl::Span<const uint8_t> bytes);

// The bytes of `frame` on the wire. Requires payload.size() <= kMaxPayload.
std::vector<uint8_t> Encode(const Frame& frame);

// Payload codecs. The decoders fail with InvalidArgument on a wrong length
// or an out-of-range pulse width.
std::vector<uint8_t> EncodePositions(const Positions& positions);
absl::StatusOr<Positions> DecodePositions(absl::Span<const uint8_t> payload);

// Finds frames in a byte stream. Bytes before a magic pair are skipped; a
// frame whose checksum fails is dropped and the search resumes one byte
// after its start, so a corrupt or truncated frame costs only itself.
class Decoder {
 public:
  void Push(absl::Span<const uint8_t> bytes);
  // The next complete, valid frame, if one has arrived.
  std::optional<Frame> Next();

  uint64_t skipped_bytes() const { return skipped_; }  // outside any valid frame
  uint64_t bad_frames() const { return bad_frames_; }  // checksum failures
  void Reset() { buffer_.clear(); }

 private:
  std::deque<uint8_t> buffer_;
  uint64_t skipped_ = 0;
  uint64_t bad_frames_ = 0;
};

}  // namespace ccbeta::robot

#endif  // CCBETA_ROBOT_SERVO_PROTOCOL_H_
