#include "robot/bridge/byte_port.h"

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <unistd.h>

#include <cstring>

#include "absl/strings/str_cat.h"

namespace ccbeta::bridge {
namespace {

absl::StatusOr<speed_t> Speed(int baud) {
  switch (baud) {
    case 9600: return B9600;
    case 19200: return B19200;
    case 38400: return B38400;
    case 57600: return B57600;
    case 115200: return B115200;
    case 230400: return B230400;
    case 460800: return B460800;
    case 500000: return B500000;
    case 921600: return B921600;
    case 1000000: return B1000000;
    case 2000000: return B2000000;
    case 4000000: return B4000000;
    default:
      return absl::InvalidArgumentError(absl::StrCat(
          "baud ", baud, " is not one termios supports (9600, 19200, 38400, 57600, 115200, "
          "230400, 460800, 500000, 921600, 1000000, 2000000, 4000000)"));
  }
}

absl::Status Errno(const std::string& what) {
  return absl::UnavailableError(absl::StrCat(what, ": ", std::strerror(errno)));
}

}  // namespace

absl::Status SerialPort::Open() {
  Close();
  absl::StatusOr<speed_t> speed = Speed(baud_);
  if (!speed.ok()) return speed.status();
  const int fd = ::open(path_.c_str(), O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) return Errno(absl::StrCat("cannot open ", path_));
  auto fail = [&](const std::string& what) {
    absl::Status s = Errno(absl::StrCat(what, " ", path_));
    ::close(fd);
    return s;
  };
  if (::ioctl(fd, TIOCEXCL) != 0) return fail("cannot get exclusive use of");
  termios t;
  if (::tcgetattr(fd, &t) != 0) return fail("not a serial line (tcgetattr):");
  ::cfmakeraw(&t);  // no echo, no line editing, no signals, 8 bits
  t.c_cflag &= ~static_cast<tcflag_t>(PARENB | CSTOPB | CSIZE | CRTSCTS);
  t.c_cflag |= CS8 | CLOCAL | CREAD;
  t.c_iflag &= ~static_cast<tcflag_t>(IXON | IXOFF | IXANY);
  t.c_cc[VMIN] = 0;
  t.c_cc[VTIME] = 0;
  if (::cfsetispeed(&t, *speed) != 0 || ::cfsetospeed(&t, *speed) != 0) {
    return fail("cannot set the baud rate of");
  }
  if (::tcsetattr(fd, TCSANOW, &t) != 0) return fail("cannot configure");
  ::tcflush(fd, TCIOFLUSH);
  fd_ = fd;
  return absl::OkStatus();
}

absl::StatusOr<size_t> SerialPort::Read(absl::Span<uint8_t> out, absl::Duration timeout) {
  if (fd_ < 0) return absl::UnavailableError(absl::StrCat(path_, " is not open"));
  pollfd p{fd_, POLLIN, 0};
  const int ms = static_cast<int>(absl::ToInt64Milliseconds(timeout));
  int ready;
  do {
    ready = ::poll(&p, 1, ms);
  } while (ready < 0 && errno == EINTR);
  if (ready < 0) return Errno(absl::StrCat("poll ", path_));
  if (ready == 0) return 0;
  if (p.revents & (POLLERR | POLLNVAL)) {
    return absl::UnavailableError(absl::StrCat(path_, " failed (the device went away?)"));
  }
  const ssize_t n = ::read(fd_, out.data(), out.size());
  if (n > 0) return static_cast<size_t>(n);
  if (n < 0 && (errno == EAGAIN || errno == EINTR)) return 0;
  // 0 after POLLIN/POLLHUP, or EIO: the other end is gone (a pty whose
  // master closed, a USB adapter unplugged).
  return n == 0 ? absl::UnavailableError(absl::StrCat(path_, " hung up"))
                : Errno(absl::StrCat("read ", path_));
}

absl::Status SerialPort::Write(absl::Span<const uint8_t> bytes) {
  if (fd_ < 0) return absl::UnavailableError(absl::StrCat(path_, " is not open"));
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd_, bytes.data() + done, bytes.size() - done);
    if (n > 0) {
      done += static_cast<size_t>(n);
      continue;
    }
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && errno == EAGAIN) {  // the output buffer is full: wait a little
      pollfd p{fd_, POLLOUT, 0};
      if (::poll(&p, 1, 100) <= 0) {
        return absl::UnavailableError(absl::StrCat(path_, " does not take output"));
      }
      continue;
    }
    return Errno(absl::StrCat("write ", path_));
  }
  return absl::OkStatus();
}

void SerialPort::Close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
}

}  // namespace ccbeta::bridge
