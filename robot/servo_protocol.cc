#include "robot/servo_protocol.h"

#include "absl/strings/str_cat.h"

namespace ccbeta::robot {

uint16_t Crc16(absl::Span<const uint8_t> bytes) {
  uint16_t crc = 0xFFFF;
  for (uint8_t b : bytes) {
    crc ^= static_cast<uint16_t>(b) << 8;
    for (int i = 0; i < 8; ++i) {
      crc = (crc & 0x8000) ? static_cast<uint16_t>((crc << 1) ^ 0x1021)
                           : static_cast<uint16_t>(crc << 1);
    }
  }
  return crc;
}

std::vector<uint8_t> Encode(const Frame& frame) {
  // Built byte by byte: GCC 12 misreads an initializer list followed by an
  // insert as an overflow (-Warray-bounds).
  std::vector<uint8_t> out;
  out.reserve(7 + frame.payload.size());
  out.push_back(kMagic0);
  out.push_back(kMagic1);
  out.push_back(static_cast<uint8_t>(frame.type));
  out.push_back(frame.seq);
  out.push_back(static_cast<uint8_t>(frame.payload.size()));
  for (uint8_t b : frame.payload) out.push_back(b);
  const uint16_t crc = Crc16(absl::MakeConstSpan(out).subspan(2));
  out.push_back(static_cast<uint8_t>(crc >> 8));
  out.push_back(static_cast<uint8_t>(crc & 0xFF));
  return out;
}

std::vector<uint8_t> EncodePositions(const Positions& positions) {
  std::vector<uint8_t> out;
  out.reserve(2 * kServos);
  for (uint16_t p : positions) {
    out.push_back(static_cast<uint8_t>(p & 0xFF));
    out.push_back(static_cast<uint8_t>(p >> 8));
  }
  return out;
}

absl::StatusOr<Positions> DecodePositions(absl::Span<const uint8_t> payload) {
  if (payload.size() != 2 * kServos) {
    return absl::InvalidArgumentError(
        absl::StrCat("a positions payload is ", 2 * kServos, " bytes, got ", payload.size()));
  }
  Positions p;
  for (int i = 0; i < kServos; ++i) {
    p[i] = static_cast<uint16_t>(payload[2 * i] | (payload[2 * i + 1] << 8));
    if (p[i] < kMinPulse || p[i] > kMaxPulse) {
      return absl::InvalidArgumentError(absl::StrCat("servo ", i, " pulse ", p[i],
                                                     " us is outside [", kMinPulse, ", ",
                                                     kMaxPulse, "]"));
    }
  }
  return p;
}

void Decoder::Push(absl::Span<const uint8_t> bytes) {
  buffer_.insert(buffer_.end(), bytes.begin(), bytes.end());
}

std::optional<Frame> Decoder::Next() {
  while (true) {
    // Find a magic pair.
    while (!buffer_.empty() &&
           (buffer_[0] != kMagic0 || (buffer_.size() > 1 && buffer_[1] != kMagic1))) {
      buffer_.pop_front();
      ++skipped_;
    }
    if (buffer_.size() < 5) return std::nullopt;
    const size_t len = buffer_[4];
    if (len > kMaxPayload) {  // not a frame: a magic pair inside noise
      buffer_.pop_front();
      ++skipped_;
      ++bad_frames_;
      continue;
    }
    const size_t total = 5 + len + 2;
    if (buffer_.size() < total) return std::nullopt;
    std::vector<uint8_t> body(buffer_.begin() + 2, buffer_.begin() + 5 + len);
    const uint16_t crc = static_cast<uint16_t>((buffer_[5 + len] << 8) | buffer_[6 + len]);
    if (Crc16(body) != crc) {
      buffer_.pop_front();
      ++skipped_;
      ++bad_frames_;
      continue;
    }
    buffer_.erase(buffer_.begin(), buffer_.begin() + total);
    Frame f;
    f.type = static_cast<FrameType>(body[0]);
    f.seq = body[1];
    f.payload.assign(body.begin() + 3, body.end());
    return f;
  }
}

}  // namespace ccbeta::robot
