// ccbeta-fakebot: a robot that does not exist. It opens two pseudo-terminals
// and plays, on one, the servo board (servo_protocol.h) with the simulated
// hexapod's physics in real time, and writes, on the other, the PS/2 byte
// stream of the mouse dragged behind it. The bridge opens the two terminals
// as it would a serial line and a mouse, and cannot tell the difference.
//
//   ccbeta-fakebot --link_dir=DIR [--speedup=1] [--surface=carpet] [--seed=1]
//
// DIR/servo and DIR/mouse are made symbolic links to the two terminals. The
// board's own watchdog puts every leg down after --watchdog without a good
// frame, as a real board's firmware should. Misbehaviour, on demand:
//   --drop_rate P      each byte the board sends is lost with probability P
//   --corrupt_rate P   each reply has one byte changed with probability P
//   SIGUSR1            the board stops answering (again: answers again)
//   SIGUSR2            the robot vanishes (both terminals close) for
//                      --vanish_for, then comes back on new terminals (the
//                      links follow)
// SIGTERM or SIGINT: prints how far it walked, and exits 0.

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <termios.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <random>
#include <string>

#include "absl/flags/flag.h"
#include "absl/flags/parse.h"
#include "absl/flags/usage.h"
#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "robot/legs.h"
#include "robot/odometer.h"
#include "robot/servo_protocol.h"
#include "sim/hexapod/hexapod.h"

ABSL_FLAG(std::string, link_dir, "", "where to put the links servo and mouse (required)");
ABSL_FLAG(double, speedup, 1.0, "simulated seconds per real second");
ABSL_FLAG(std::string, surface, "carpet", "carpet, tile, rough, or a schedule (carpet,rough@5000)");
ABSL_FLAG(uint64_t, seed, 1, "the physics' seed");
ABSL_FLAG(absl::Duration, tick, absl::Milliseconds(5), "physics step, in real time");
ABSL_FLAG(double, counts_per_cm, 157.48, "mouse counts per cm (400 dpi)");
ABSL_FLAG(absl::Duration, watchdog, absl::Seconds(1),
          "the board puts the legs down after this long without a good frame");
ABSL_FLAG(double, drop_rate, 0.0, "probability that each byte the board sends is lost");
ABSL_FLAG(double, corrupt_rate, 0.0, "probability that a reply has one byte changed");
ABSL_FLAG(absl::Duration, vanish_for, absl::Seconds(1), "how long SIGUSR2 makes the robot vanish");

namespace {

using namespace ccbeta;  // NOLINT: a program's main file
namespace fs = std::filesystem;

std::atomic<bool> g_stop{false};
std::atomic<int> g_mute_toggles{0};
std::atomic<int> g_vanish{0};

void OnStop(int) { g_stop.store(true); }
void OnUsr1(int) { g_mute_toggles.fetch_add(1); }
void OnUsr2(int) { g_vanish.fetch_add(1); }

void Log(const std::string& line) {
  std::fprintf(stderr, "ccbeta-fakebot: %s\n", line.c_str());
  std::fflush(stderr);
}

// A pseudo-terminal whose slave side is in raw mode, linked from `link`.
struct Pty {
  int master = -1;
  std::string slave;

  // Empty on success, else why not.
  std::string Open(const fs::path& link) {
    master = ::posix_openpt(O_RDWR | O_NOCTTY | O_NONBLOCK | O_CLOEXEC);
    if (master < 0 || ::grantpt(master) != 0 || ::unlockpt(master) != 0) {
      return absl::StrCat("cannot make a pseudo-terminal: ", std::strerror(errno));
    }
    slave = ::ptsname(master);
    // Raw from the start, so no line discipline touches a byte before the
    // bridge sets the line up itself.
    const int fd = ::open(slave.c_str(), O_RDWR | O_NOCTTY | O_CLOEXEC);
    if (fd < 0) return absl::StrCat("cannot open ", slave, ": ", std::strerror(errno));
    termios t;
    ::tcgetattr(fd, &t);
    ::cfmakeraw(&t);
    ::tcsetattr(fd, TCSANOW, &t);
    ::close(fd);
    std::error_code ec;
    fs::remove(link, ec);
    fs::create_symlink(slave, link, ec);
    return ec ? absl::StrCat("cannot make the link ", link.string(), ": ", ec.message()) : "";
  }
  void Close(const fs::path& link) {
    if (master >= 0) ::close(master);
    master = -1;
    std::error_code ec;
    fs::remove(link, ec);
  }
};

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("a fake robot for ccbeta-bridge: ccbeta-fakebot --link_dir=DIR");
  absl::ParseCommandLine(argc, argv);
  const std::string dir = absl::GetFlag(FLAGS_link_dir);
  if (dir.empty()) {
    std::fprintf(stderr, "ccbeta-fakebot: --link_dir is required\n");
    return 2;
  }
  absl::StatusOr<std::vector<hexapod::SurfaceChange>> surfaces =
      hexapod::ParseSurfaceSchedule(absl::GetFlag(FLAGS_surface));
  if (!surfaces.ok()) {
    std::fprintf(stderr, "ccbeta-fakebot: %s\n", std::string(surfaces.status().message()).c_str());
    return 2;
  }
  const double speedup = absl::GetFlag(FLAGS_speedup);
  const double drop_rate = absl::GetFlag(FLAGS_drop_rate);
  const double corrupt_rate = absl::GetFlag(FLAGS_corrupt_rate);
  if (!(speedup > 0) || !(drop_rate >= 0 && drop_rate <= 1) ||
      !(corrupt_rate >= 0 && corrupt_rate <= 1)) {
    std::fprintf(stderr, "ccbeta-fakebot: --speedup must be positive, the rates in [0, 1]\n");
    return 2;
  }
  struct sigaction sa = {};
  sa.sa_handler = OnStop;
  sigaction(SIGTERM, &sa, nullptr);
  sigaction(SIGINT, &sa, nullptr);
  sa.sa_handler = OnUsr1;
  sigaction(SIGUSR1, &sa, nullptr);
  sa.sa_handler = OnUsr2;
  sigaction(SIGUSR2, &sa, nullptr);

  const fs::path servo_link = fs::path(dir) / "servo", mouse_link = fs::path(dir) / "mouse";
  Pty servo, mouse;
  std::string why = servo.Open(servo_link);
  if (why.empty()) why = mouse.Open(mouse_link);
  if (!why.empty()) {
    std::fprintf(stderr, "ccbeta-fakebot: cannot make the pseudo-terminals in %s: %s\n",
                 dir.c_str(), why.c_str());
    return 2;  // bad configuration, as for ccbetad and the bridge
  }
  Log(absl::StrCat("servo board on ", servo.slave, " (", servo_link.string(), "), mouse on ",
                   mouse.slave, " (", mouse_link.string(), ")"));

  const uint64_t seed = absl::GetFlag(FLAGS_seed);
  hexapod::Hexapod robot(seed, *surfaces);
  std::mt19937_64 faults(seed ^ 0x5eed);
  auto chance = [&faults](double p) {
    return p > 0 && static_cast<double>(faults() >> 11) * 0x1.0p-53 < p;
  };
  hexapod::Group target_a = robot.group_a(), target_b = robot.group_b();
  robot::Decoder decoder;
  bool muted = false;
  bool tripped = false;        // since the last ping
  bool watchdog_down = false;  // the legs are down for want of frames
  int mute_toggles_seen = 0, vanish_seen = 0;
  const absl::Time start = absl::Now();
  absl::Time last_good = start, next_tick = start;
  const absl::Duration tick = absl::GetFlag(FLAGS_tick);
  const double fraction = absl::ToDoubleSeconds(tick) * speedup / hexapod::kStepSeconds;
  const double counts_per_cm = absl::GetFlag(FLAGS_counts_per_cm);
  double counts_x = 0, counts_y = 0;  // not yet sent
  uint64_t frames = 0, replies = 0;

  auto send = [&](int fd, std::vector<uint8_t> bytes, bool board) {
    if (fd < 0) return;
    if (board && chance(corrupt_rate) && !bytes.empty()) {
      bytes[faults() % bytes.size()] ^= static_cast<uint8_t>(1 + faults() % 255);
    }
    std::vector<uint8_t> out;
    for (uint8_t b : bytes) {
      if (!board || !chance(drop_rate)) out.push_back(b);
    }
    if (!out.empty() && ::write(fd, out.data(), out.size()) < 0 && errno != EAGAIN) {
      // Nobody has the terminal open (EIO): the bytes are lost, as on a wire.
    }
  };

  while (!g_stop.load()) {
    const int toggles = g_mute_toggles.load();
    if (toggles != mute_toggles_seen) {
      mute_toggles_seen = toggles;
      muted = !muted;
      Log(muted ? "the board stops answering" : "the board answers again");
    }
    if (g_vanish.load() != vanish_seen) {
      vanish_seen = g_vanish.load();
      Log(absl::StrCat("vanishing for ", absl::FormatDuration(absl::GetFlag(FLAGS_vanish_for))));
      servo.Close(servo_link);
      mouse.Close(mouse_link);
      absl::SleepFor(absl::GetFlag(FLAGS_vanish_for));
      std::string again = servo.Open(servo_link);
      if (again.empty()) again = mouse.Open(mouse_link);
      if (!again.empty()) {
        Log("cannot make the pseudo-terminals again: " + again);
        return 1;
      }
      decoder.Reset();
      next_tick = absl::Now();
      Log(absl::StrCat("back: servo board on ", servo.slave, ", mouse on ", mouse.slave));
    }

    // The board: answer whatever arrived.
    pollfd p{servo.master, POLLIN, 0};
    const int wait_ms = static_cast<int>(
        std::max<int64_t>(0, absl::ToInt64Milliseconds(next_tick - absl::Now())));
    const int ready = ::poll(&p, 1, wait_ms);
    if (ready > 0 && (p.revents & POLLIN)) {
      uint8_t buffer[512];
      const ssize_t n = ::read(servo.master, buffer, sizeof buffer);
      if (n > 0) decoder.Push(absl::MakeConstSpan(buffer, static_cast<size_t>(n)));
    } else if (ready > 0 && (p.revents & POLLHUP)) {
      // The bridge has the line closed: nothing to read until it reopens.
      absl::SleepFor(std::max(absl::ZeroDuration(), next_tick - absl::Now()));
    }
    for (std::optional<robot::Frame> f; (f = decoder.Next()).has_value();) {
      ++frames;
      if (muted) continue;
      last_good = absl::Now();
      watchdog_down = false;
      robot::Frame reply{robot::FrameType::kNak, f->seq, {}};
      switch (f->type) {
        case robot::FrameType::kSet: {
          absl::StatusOr<robot::Positions> pos = robot::DecodePositions(f->payload);
          if (pos.ok()) {
            robot::GroupsFrom(*pos, &target_a, &target_b);
            reply.type = robot::FrameType::kSetAck;
          } else {
            reply.payload = {static_cast<uint8_t>(f->payload.size() == 2 * robot::kServos
                                                      ? robot::NakReason::kOutOfRange
                                                      : robot::NakReason::kBadLength)};
          }
          break;
        }
        case robot::FrameType::kRead:
          reply.type = robot::FrameType::kPositions;
          reply.payload =
              robot::EncodePositions(robot::PositionsFor(robot.group_a(), robot.group_b()));
          break;
        case robot::FrameType::kPing: {
          reply.type = robot::FrameType::kPong;
          const uint32_t ms = static_cast<uint32_t>(absl::ToInt64Milliseconds(absl::Now() - start));
          reply.payload = {static_cast<uint8_t>(tripped ? 1 : 0), static_cast<uint8_t>(ms),
                           static_cast<uint8_t>(ms >> 8), static_cast<uint8_t>(ms >> 16),
                           static_cast<uint8_t>(ms >> 24)};
          tripped = false;
          break;
        }
        default:
          reply.payload = {static_cast<uint8_t>(robot::NakReason::kUnknownType)};
      }
      ++replies;
      send(servo.master, robot::Encode(reply), /*board=*/true);
    }

    // The physics, in real time.
    const absl::Time now = absl::Now();
    if (now < next_tick) continue;
    next_tick += tick;
    if (next_tick < now) next_tick = now + tick;  // fell behind: do not catch up in a burst
    if (!watchdog_down && now - last_good > absl::GetFlag(FLAGS_watchdog)) {
      Log(absl::StrCat("watchdog: no good frame for ",
                       absl::FormatDuration(absl::GetFlag(FLAGS_watchdog)), "; every leg down"));
      watchdog_down = tripped = true;
      target_a.beta = target_b.beta = 0;
    }
    const hexapod::StepResult r = robot.Drive(target_a, target_b, fraction);
    counts_x += r.mouse_dx * counts_per_cm;
    counts_y += r.mouse_dy * counts_per_cm;
    while (std::abs(counts_x) >= 1 || std::abs(counts_y) >= 1) {
      const int dx = static_cast<int>(std::clamp(std::trunc(counts_x), -255.0, 255.0));
      const int dy = static_cast<int>(std::clamp(std::trunc(counts_y), -255.0, 255.0));
      counts_x -= dx;
      counts_y -= dy;
      send(mouse.master, robot::Ps2Decoder::Encode(dx, dy), /*board=*/false);
    }
  }
  const double simulated = absl::ToDoubleSeconds(absl::Now() - start) * speedup;
  std::printf("ccbeta-fakebot: walked %.1f cm in %.1f simulated s (%.3f cm/s); %llu frames in, "
              "%llu replies, %llu bad frames\n",
              robot.distance(), simulated, simulated > 0 ? robot.distance() / simulated : 0.0,
              static_cast<unsigned long long>(frames), static_cast<unsigned long long>(replies),
              static_cast<unsigned long long>(decoder.bad_frames()));
  std::fflush(stdout);
  servo.Close(servo_link);
  mouse.Close(mouse_link);
  return 0;
}
