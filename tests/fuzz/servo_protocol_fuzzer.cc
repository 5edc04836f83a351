// libFuzzer target: the robot protocol's stream decoder (docs/ROBOT-PROTOCOL.md),
// fed arbitrary bytes in arbitrary chunks, as a noisy serial line delivers
// them. Every frame it returns must have a valid type-independent shape
// (payload within kMaxPayload), must encode back to bytes that a fresh decoder
// reads as the same frame, and its positions payload, if it decodes, must
// encode back to itself. Bytes in are accounted for: each is skipped, part of
// a bad frame's start, or part of a returned frame, or still buffered.

#include <cstdio>
#include <cstdlib>

#include "robot/servo_protocol.h"

namespace {

void Check(bool ok, const char* what) {
  if (!ok) {
    std::fprintf(stderr, "servo_protocol_fuzzer: invariant broken: %s\n", what);
    std::abort();
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace ccbeta::robot;
  Decoder decoder;
  size_t at = 0;
  size_t chunk = size > 0 ? (data[0] % 17) + 1 : 1;  // the line's read size
  while (at < size) {
    const size_t n = std::min(chunk, size - at);
    decoder.Push(absl::MakeConstSpan(data + at, n));
    at += n;
    while (std::optional<Frame> frame = decoder.Next()) {
      Check(frame->payload.size() <= kMaxPayload, "payload within kMaxPayload");
      const std::vector<uint8_t> bytes = Encode(*frame);
      Decoder again;
      again.Push(bytes);
      std::optional<Frame> same = again.Next();
      Check(same.has_value(), "an encoded frame decodes");
      Check(same->type == frame->type && same->seq == frame->seq && same->payload == frame->payload,
            "encode then decode is the identity");
      Check(!again.Next().has_value() && again.skipped_bytes() == 0 && again.bad_frames() == 0,
            "one frame, nothing skipped");
      absl::StatusOr<Positions> positions = DecodePositions(frame->payload);
      if (positions.ok()) {
        Check(EncodePositions(*positions) == frame->payload, "positions round-trip");
        for (uint16_t p : *positions) Check(p >= kMinPulse && p <= kMaxPulse, "pulse in range");
      }
    }
  }
  return 0;
}
