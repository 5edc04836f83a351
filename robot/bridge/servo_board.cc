#include "robot/bridge/servo_board.h"

#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"

namespace ccbeta::bridge {

absl::StatusOr<robot::Frame> FramedServoBoard::Request(robot::FrameType type, std::vector<uint8_t> payload,
                                                robot::FrameType reply) {
  robot::Frame request{type, 0, std::move(payload)};
  for (int attempt = 0; attempt < options_.attempts; ++attempt) {
    if (attempt > 0) ++retries_;
    request.seq = ++seq_;
    decoder_.Reset();  // whatever is left belongs to an older request
    if (absl::Status s = port_->Write(robot::Encode(request)); !s.ok()) return s;
    const absl::Time deadline = absl::Now() + options_.reply_timeout;
    while (true) {
      const absl::Duration left = deadline - absl::Now();
      if (left <= absl::ZeroDuration()) break;
      uint8_t buffer[256];
      absl::StatusOr<size_t> n = port_->Read(absl::MakeSpan(buffer), left);
      if (!n.ok()) return n.status();
      decoder_.Push(absl::MakeConstSpan(buffer, *n));
      std::optional<robot::Frame> f;
      while ((f = decoder_.Next()).has_value()) {
        if (f->seq != request.seq) continue;  // a late reply to an earlier try
        if (f->type == robot::FrameType::kNak) {
          return absl::InvalidArgumentError(absl::StrCat(
              "the board refused request type ", static_cast<int>(type), " (reason ",
              f->payload.empty() ? 0 : f->payload[0], ")"));
        }
        if (f->type == reply) return *std::move(f);
      }
    }
  }
  return absl::DeadlineExceededError(absl::StrCat(
      "the board on ", port_->name(), " did not answer in ", options_.attempts, " tries of ",
      absl::FormatDuration(options_.reply_timeout)));
}

absl::Status FramedServoBoard::SetPositions(const robot::Positions& positions) {
  return Request(robot::FrameType::kSet, robot::EncodePositions(positions), robot::FrameType::kSetAck).status();
}

absl::StatusOr<robot::Positions> FramedServoBoard::ReadPositions() {
  absl::StatusOr<robot::Frame> f = Request(robot::FrameType::kRead, {}, robot::FrameType::kPositions);
  if (!f.ok()) return f.status();
  absl::StatusOr<robot::Positions> p = robot::DecodePositions(f->payload);
  if (!p.ok()) return absl::DataLossError(absl::StrCat("the board's reply: ", p.status().message()));
  return p;
}

absl::Status FramedServoBoard::Ping(bool* watchdog_tripped) {
  absl::StatusOr<robot::Frame> f = Request(robot::FrameType::kPing, {}, robot::FrameType::kPong);
  if (!f.ok()) return f.status();
  if (f->payload.size() != 5) {
    return absl::DataLossError(absl::StrCat("a pong is 5 bytes, got ", f->payload.size()));
  }
  if (watchdog_tripped != nullptr) *watchdog_tripped = (f->payload[0] & 1) != 0;
  return absl::OkStatus();
}

}  // namespace ccbeta::bridge
