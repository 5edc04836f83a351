#include "robot/odometer.h"

#include <errno.h>
#include <fcntl.h>
#include <linux/input.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <cstring>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace ccbeta::robot {

void Ps2Decoder::Push(absl::Span<const uint8_t> bytes, MouseCounts* counts) {
  for (uint8_t b : bytes) {
    if (partial_.empty() && (b & 0x08) == 0) {  // not a first byte: resync
      ++skipped_;
      continue;
    }
    partial_.push_back(b);
    if (partial_.size() < 3) continue;
    const uint8_t head = partial_[0];
    if (head & 0xC0) {
      ++overflows_;
    } else {
      counts->x += static_cast<int>(partial_[1]) - ((head & 0x10) ? 256 : 0);
      counts->y += static_cast<int>(partial_[2]) - ((head & 0x20) ? 256 : 0);
    }
    partial_.clear();
  }
}

std::vector<uint8_t> Ps2Decoder::Encode(int dx, int dy) {
  dx = std::clamp(dx, -255, 255);
  dy = std::clamp(dy, -255, 255);
  const uint8_t head =
      static_cast<uint8_t>(0x08 | (dx < 0 ? 0x10 : 0) | (dy < 0 ? 0x20 : 0));
  return {head, static_cast<uint8_t>(dx & 0xFF), static_cast<uint8_t>(dy & 0xFF)};
}

void EvdevDecoder::Push(absl::Span<const uint8_t> bytes, MouseCounts* counts) {
  partial_.insert(partial_.end(), bytes.begin(), bytes.end());
  size_t used = 0;
  for (; used + sizeof(input_event) <= partial_.size(); used += sizeof(input_event)) {
    input_event e;
    std::memcpy(&e, partial_.data() + used, sizeof e);
    if (e.type != EV_REL) continue;
    if (e.code == REL_X) counts->x += e.value;
    if (e.code == REL_Y) counts->y += e.value;
  }
  partial_.erase(partial_.begin(), partial_.begin() + static_cast<std::ptrdiff_t>(used));
}

bool MouseOdometer::evdev() const {
  const size_t slash = path_.rfind('/');
  return absl::StartsWith(slash == std::string::npos ? path_ : path_.substr(slash + 1), "event");
}

absl::Status MouseOdometer::Open() {
  Close();
  const int fd = ::open(path_.c_str(), O_RDONLY | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) {
    return absl::UnavailableError(
        absl::StrCat("cannot open the mouse ", path_, ": ", std::strerror(errno)));
  }
  if (::isatty(fd)) {
    termios t;
    if (::tcgetattr(fd, &t) == 0) {
      ::cfmakeraw(&t);
      t.c_cflag |= CLOCAL | CREAD;
      ::tcsetattr(fd, TCSANOW, &t);
    }
  }
  fd_ = fd;
  ps2_ = Ps2Decoder();
  evdev_ = EvdevDecoder();
  return absl::OkStatus();
}

absl::StatusOr<MouseCounts> MouseOdometer::Take() {
  if (fd_ < 0) return absl::UnavailableError(absl::StrCat("the mouse ", path_, " is not open"));
  MouseCounts counts;
  uint8_t buffer[1024];
  // A real mouse sends a few bytes a period; a device that never runs dry
  // (the wrong path, /dev/zero) must not keep the control loop here: at
  // most 64 KiB a period, then the period goes on.
  for (int reads = 0; reads < 64; ++reads) {
    const ssize_t n = ::read(fd_, buffer, sizeof buffer);
    if (n > 0) {
      const absl::Span<const uint8_t> got(buffer, static_cast<size_t>(n));
      if (evdev()) {
        evdev_.Push(got, &counts);
      } else {
        ps2_.Push(got, &counts);
      }
      continue;
    }
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && errno == EAGAIN) return counts;
    return absl::UnavailableError(absl::StrCat(
        "the mouse ", path_, (n == 0 ? " hung up" : absl::StrCat(": ", std::strerror(errno)))));
  }
  return absl::UnavailableError(
      absl::StrCat("the mouse ", path_, " sends more than any mouse does: not a mouse?"));
}

void MouseOdometer::Close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

}  // namespace ccbeta::robot
