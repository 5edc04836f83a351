// ccbeta-fakebot: a robot that does not exist. It opens two pseudo-terminals
// and plays, on one, the servo board (servo_protocol.h) with the simulated
// hexapod's physics in real time, and writes, on the other, the PS/2 byte
// stream of the mouse dragged behind it. The bridge opens the two terminals
// as it would a serial line and a mouse, and cannot tell the difference.
//
//   ccbeta-fakebot --link_dir=DIR [--speedup=1] [--surface=carpet] [--seed=1]
//                  [--lockstep]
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
//
// --lockstep makes a run the same whatever the machine's load: the physics
// stands still between frames, and each good Set frame advances it by one
// control step (0.36 s simulated, the paper's), whose mouse bytes are on the
// mouse terminal before the Set's reply leaves. A bridge reads the mouse at
// the start of each period, so it takes exactly that step's counts. Every
// Set is a step, so give the bridge a board timeout it never reaches (a Set
// sent again is a step again); the board's watchdog is off (no time passes
// without frames), and --speedup and --tick do not apply.

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <stdlib.h>
#include <sys/file.h>
#include <sys/ioctl.h>
#include <termios.h>
#include <unistd.h>

#include <atomic>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <algorithm>
#include <filesystem>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "absl/flags/flag.h"
#include "absl/flags/usage.h"
#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/time/clock.h"
#include "absl/time/time.h"
#include "base/service_flags.h"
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
ABSL_FLAG(bool, lockstep, false,
          "one control step of physics per Set frame, its mouse bytes delivered before the "
          "reply, instead of real time");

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
  int held = -1;  // the slave, held open to count what waits there unread
  std::string slave;

  // Empty on success, else why not. With `hold`, the slave stays open here
  // too (the master then never sees the reader hang up).
  std::string Open(const fs::path& link, bool hold = false) {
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
    if (hold) {
      held = fd;
    } else {
      ::close(fd);
    }
    std::error_code ec;
    fs::remove(link, ec);
    fs::create_symlink(slave, link, ec);
    return ec ? absl::StrCat("cannot make the link ", link.string(), ": ", ec.message()) : "";
  }
  // Bytes written to the master and waiting, unread, on the slave (-1
  // unless held). They pass through the kernel's flip buffer first, so a
  // byte just written may not be counted yet.
  int Waiting() const {
    int n = 0;
    return held >= 0 && ::ioctl(held, FIONREAD, &n) == 0 ? n : -1;
  }
  // Closes the terminal, and removes the link if it is still ours.
  void Close(const fs::path& link) {
    if (master >= 0) ::close(master);
    if (held >= 0) ::close(held);
    master = held = -1;
    std::error_code ec;
    if (!slave.empty() && fs::read_symlink(link, ec) == slave) fs::remove(link, ec);
  }
};

// One fake robot per link folder: a second one would point the links at
// its own terminals and, exiting, remove them. False if another holds the
// folder's lock (a folder that cannot be opened is left to OpenTerminals
// to report). The lock lasts as long as the process.
bool LockLinkDir(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  return fd < 0 || ::flock(fd, LOCK_EX | LOCK_NB) == 0 || errno != EWOULDBLOCK;
}

// The flags, checked.
struct Settings {
  std::string dir;
  std::vector<hexapod::SurfaceChange> surfaces;
  double speedup = 1, drop_rate = 0, corrupt_rate = 0, counts_per_cm = 0;
  uint64_t seed = 1;
  absl::Duration tick, watchdog, vanish_for;
  bool lockstep = false;
};

absl::StatusOr<Settings> SettingsFromFlags() {
  Settings s;
  s.dir = absl::GetFlag(FLAGS_link_dir);
  if (s.dir.empty()) return absl::InvalidArgumentError("--link_dir is required");
  absl::StatusOr<std::vector<hexapod::SurfaceChange>> surfaces =
      hexapod::ParseSurfaceSchedule(absl::GetFlag(FLAGS_surface));
  if (!surfaces.ok()) return surfaces.status();
  s.surfaces = *std::move(surfaces);
  s.speedup = absl::GetFlag(FLAGS_speedup);
  s.drop_rate = absl::GetFlag(FLAGS_drop_rate);
  s.corrupt_rate = absl::GetFlag(FLAGS_corrupt_rate);
  if (!(s.speedup > 0) || !(s.drop_rate >= 0 && s.drop_rate <= 1) ||
      !(s.corrupt_rate >= 0 && s.corrupt_rate <= 1)) {
    return absl::InvalidArgumentError("--speedup must be positive, the rates in [0, 1]");
  }
  s.seed = absl::GetFlag(FLAGS_seed);
  s.tick = absl::GetFlag(FLAGS_tick);
  s.watchdog = absl::GetFlag(FLAGS_watchdog);
  s.vanish_for = absl::GetFlag(FLAGS_vanish_for);
  s.counts_per_cm = absl::GetFlag(FLAGS_counts_per_cm);
  s.lockstep = absl::GetFlag(FLAGS_lockstep);
  if (s.tick < absl::Microseconds(100) || s.tick > absl::Seconds(1)) {
    return absl::InvalidArgumentError("--tick must be from 100us to 1s");
  }
  if (s.watchdog <= absl::ZeroDuration() || s.vanish_for < absl::ZeroDuration()) {
    return absl::InvalidArgumentError("--watchdog must be positive, --vanish_for not negative");
  }
  // Mice count from about 100 to 25,000 counts per inch.
  if (!(s.counts_per_cm >= 1 && s.counts_per_cm <= 10000)) {
    return absl::InvalidArgumentError("--counts_per_cm must be from 1 to 10000");
  }
  return s;
}

// The simulated hexapod behind the board's protocol on one pty and the
// mouse's PS/2 bytes on another, in real time.
class FakeRobot {
 public:
  explicit FakeRobot(const Settings& s)
      : s_(s),
        servo_link_(fs::path(s.dir) / "servo"),
        mouse_link_(fs::path(s.dir) / "mouse"),
        robot_(s.seed, s.surfaces),
        faults_(s.seed ^ 0x5eed),
        target_a_(robot_.group_a()),
        target_b_(robot_.group_b()),
        start_(absl::Now()),
        last_good_(start_),
        next_tick_(start_),
        fraction_(absl::ToDoubleSeconds(s.tick) * s.speedup / hexapod::kStepSeconds) {}

  // Makes the two terminals and their links; empty on success, else why not.
  std::string OpenTerminals() {
    std::string why = servo_.Open(servo_link_);
    if (why.empty()) why = mouse_.Open(mouse_link_, /*hold=*/s_.lockstep);
    return why;
  }
  void CloseTerminals() {
    servo_.Close(servo_link_);
    mouse_.Close(mouse_link_);
  }
  std::string Where() const {
    return absl::StrCat("servo board on ", servo_.slave, " (", servo_link_.string(),
                        "), mouse on ", mouse_.slave, " (", mouse_link_.string(), ")");
  }

  // Until SIGTERM or SIGINT; 1 if the terminals cannot be made again after
  // vanishing, else 0.
  int Run() {
    while (!g_stop.load()) {
      TakeSignals();
      if (g_vanish.load() != vanish_seen_ && !Vanish()) return 1;
      ReadBoard();
      for (std::optional<robot::Frame> f; (f = decoder_.Next()).has_value();) {
        ++frames_;
        if (muted_) continue;
        last_good_ = absl::Now();
        watchdog_down_ = false;
        ++replies_;
        Send(servo_.master, robot::Encode(Answer(*f)), /*board=*/true);
      }
      if (!s_.lockstep) Step();
    }
    return 0;
  }

  void PrintSummary() const {
    const double simulated =
        s_.lockstep ? robot_.steps() * hexapod::kStepSeconds
                    : absl::ToDoubleSeconds(absl::Now() - start_) * s_.speedup;
    std::printf(
        "ccbeta-fakebot: walked %.1f cm in %.1f simulated s (%.3f cm/s); %llu frames in, "
        "%llu replies, %llu bad frames\n",
        robot_.distance(), simulated, simulated > 0 ? robot_.distance() / simulated : 0.0,
        static_cast<unsigned long long>(frames_), static_cast<unsigned long long>(replies_),
        static_cast<unsigned long long>(decoder_.bad_frames()));
    std::fflush(stdout);
  }

 private:
  bool Chance(double p) { return p > 0 && static_cast<double>(faults_() >> 11) * 0x1.0p-53 < p; }

  // Bytes to a terminal; the board's may be corrupted and dropped. How many
  // the terminal took.
  size_t Send(int fd, std::vector<uint8_t> bytes, bool board) {
    if (fd < 0) return 0;
    if (board && Chance(s_.corrupt_rate) && !bytes.empty()) {
      bytes[faults_() % bytes.size()] ^= static_cast<uint8_t>(1 + faults_() % 255);
    }
    std::vector<uint8_t> out;
    for (uint8_t b : bytes) {
      if (!board || !Chance(s_.drop_rate)) out.push_back(b);
    }
    // Nobody has the terminal open (EIO), or it is full (EAGAIN): the bytes
    // are lost, as on a wire.
    const ssize_t n = out.empty() ? 0 : ::write(fd, out.data(), out.size());
    return n > 0 ? static_cast<size_t>(n) : 0;
  }

  void TakeSignals() {
    const int toggles = g_mute_toggles.load();
    if (toggles != mute_toggles_seen_) {
      mute_toggles_seen_ = toggles;
      muted_ = !muted_;
      Log(muted_ ? "the board stops answering" : "the board answers again");
    }
  }

  // SIGUSR2: both terminals close for --vanish_for, then come back on new
  // ones (the links follow). False if they cannot be made again.
  bool Vanish() {
    vanish_seen_ = g_vanish.load();
    Log(absl::StrCat("vanishing for ", absl::FormatDuration(s_.vanish_for)));
    CloseTerminals();
    absl::SleepFor(s_.vanish_for);
    if (std::string again = OpenTerminals(); !again.empty()) {
      Log("cannot make the pseudo-terminals again: " + again);
      return false;
    }
    decoder_.Reset();
    next_tick_ = absl::Now();
    Log(absl::StrCat("back: servo board on ", servo_.slave, ", mouse on ", mouse_.slave));
    return true;
  }

  // Whatever arrived for the board, waiting at most until the next tick.
  void ReadBoard() {
    pollfd p{servo_.master, POLLIN, 0};
    // In lockstep nothing is due but frames: wake only to take signals.
    const int wait_ms =
        s_.lockstep ? 50
                    : static_cast<int>(std::max<int64_t>(
                          0, absl::ToInt64Milliseconds(next_tick_ - absl::Now())));
    const int ready = ::poll(&p, 1, wait_ms);
    if (ready > 0 && (p.revents & POLLIN)) {
      uint8_t buffer[512];
      const ssize_t n = ::read(servo_.master, buffer, sizeof buffer);
      if (n > 0) decoder_.Push(absl::MakeConstSpan(buffer, static_cast<size_t>(n)));
    } else if (ready > 0 && (p.revents & POLLHUP)) {
      // The bridge has the line closed: nothing to read until it reopens.
      absl::SleepFor(s_.lockstep ? absl::Milliseconds(50)
                                 : std::max(absl::ZeroDuration(), next_tick_ - absl::Now()));
    }
  }

  // The board's answer to a good frame.
  robot::Frame Answer(const robot::Frame& f) {
    robot::Frame reply{robot::FrameType::kNak, f.seq, {}};
    switch (f.type) {
      case robot::FrameType::kSet: {
        absl::StatusOr<robot::Positions> pos = robot::DecodePositions(f.payload);
        if (pos.ok()) {
          robot::GroupsFrom(*pos, &target_a_, &target_b_);
          if (s_.lockstep) LockstepStep();
          reply.type = robot::FrameType::kSetAck;
        } else {
          reply.payload = {static_cast<uint8_t>(f.payload.size() == 2 * robot::kServos
                                                    ? robot::NakReason::kOutOfRange
                                                    : robot::NakReason::kBadLength)};
        }
        break;
      }
      case robot::FrameType::kRead:
        reply.type = robot::FrameType::kPositions;
        reply.payload =
            robot::EncodePositions(robot::PositionsFor(robot_.group_a(), robot_.group_b()));
        break;
      case robot::FrameType::kPing: {
        reply.type = robot::FrameType::kPong;
        const uint32_t ms = static_cast<uint32_t>(absl::ToInt64Milliseconds(absl::Now() - start_));
        reply.payload = {static_cast<uint8_t>(tripped_ ? 1 : 0), static_cast<uint8_t>(ms),
                         static_cast<uint8_t>(ms >> 8), static_cast<uint8_t>(ms >> 16),
                         static_cast<uint8_t>(ms >> 24)};
        tripped_ = false;
        break;
      }
      default:
        reply.payload = {static_cast<uint8_t>(robot::NakReason::kUnknownType)};
    }
    return reply;
  }

  // The physics, in real time: a tick when one is due, the board's own
  // watchdog, and the mouse's counts.
  void Step() {
    const absl::Time now = absl::Now();
    if (now < next_tick_) return;
    next_tick_ += s_.tick;
    if (next_tick_ < now) next_tick_ = now + s_.tick;  // fell behind: do not catch up in a burst
    if (!watchdog_down_ && now - last_good_ > s_.watchdog) {
      Log(absl::StrCat("watchdog: no good frame for ", absl::FormatDuration(s_.watchdog),
                       "; every leg down"));
      watchdog_down_ = tripped_ = true;
      target_a_.beta = target_b_.beta = 0;
    }
    Mouse(robot_.Drive(target_a_, target_b_, fraction_));
  }

  // The mouse's counts for a step (or part of one) of physics, as PS/2
  // packets; how many bytes the terminal took.
  size_t Mouse(const hexapod::StepResult& r) {
    counts_x_ += r.mouse_dx * s_.counts_per_cm;
    counts_y_ += r.mouse_dy * s_.counts_per_cm;
    size_t sent = 0;
    while (std::abs(counts_x_) >= 1 || std::abs(counts_y_) >= 1) {
      const int dx = static_cast<int>(std::clamp(std::trunc(counts_x_), -255.0, 255.0));
      const int dy = static_cast<int>(std::clamp(std::trunc(counts_y_), -255.0, 255.0));
      counts_x_ -= dx;
      counts_y_ -= dy;
      sent += Send(mouse_.master, robot::Ps2Decoder::Encode(dx, dy), /*board=*/false);
    }
    return sent;
  }

  // --lockstep: one whole control step toward the targets just set, and its
  // mouse bytes readable on the mouse's terminal before the Set is answered
  // (waited for: the kernel moves them from the master to the slave on its
  // own time, microseconds unless the machine is starved). If nobody has
  // read the mouse for a while (more than 2 KiB wait there), they are not
  // waited for: the buffer is filling and no reader would see them anyway.
  // Bytes that do not show up within a second were taken by another reader
  // of the terminal: said, and after three such steps no longer waited for.
  void LockstepStep() {
    const int before = mouse_.Waiting();
    const size_t sent = Mouse(robot_.Drive(target_a_, target_b_, 1.0));
    if (before < 0 || before > 2048 || sent == 0 || lost_deliveries_ >= 3) return;
    const absl::Time give_up = absl::Now() + absl::Seconds(1);
    while (mouse_.Waiting() < before + static_cast<int>(sent)) {
      if (absl::Now() >= give_up) {
        ++lost_deliveries_;
        Log(absl::StrCat("lockstep: step ", robot_.steps(), "'s mouse bytes did not reach ",
                         mouse_link_.string(), " in 1s: does something else read it?",
                         lost_deliveries_ < 3 ? "" : " No longer waiting for them: this run "
                                                     "is not repeatable"));
        return;
      }
      absl::SleepFor(absl::Microseconds(50));
    }
  }

  const Settings s_;
  const fs::path servo_link_, mouse_link_;
  Pty servo_, mouse_;
  hexapod::Hexapod robot_;
  std::mt19937_64 faults_;
  hexapod::Group target_a_, target_b_;
  robot::Decoder decoder_;
  bool muted_ = false;
  bool tripped_ = false;        // since the last ping
  bool watchdog_down_ = false;  // the legs are down for want of frames
  int mute_toggles_seen_ = 0, vanish_seen_ = 0;
  const absl::Time start_;
  absl::Time last_good_, next_tick_;
  const double fraction_;
  double counts_x_ = 0, counts_y_ = 0;  // not yet sent
  uint64_t frames_ = 0, replies_ = 0;
  int lost_deliveries_ = 0;  // lockstep steps whose mouse bytes never showed up
};

}  // namespace

int main(int argc, char** argv) {
  absl::SetProgramUsageMessage("a fake robot for ccbeta-bridge: ccbeta-fakebot --link_dir=DIR");
  ParseServiceFlags(argc, argv);  // a bad flag: exit 2, as for every bad configuration
  absl::StatusOr<Settings> settings = SettingsFromFlags();
  if (!settings.ok()) {
    std::fprintf(stderr, "ccbeta-fakebot: %s\n", std::string(settings.status().message()).c_str());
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

  if (!LockLinkDir(settings->dir)) {
    std::fprintf(stderr, "ccbeta-fakebot: another ccbeta-fakebot uses %s\n",
                 settings->dir.c_str());
    return 2;
  }
  FakeRobot robot(*settings);
  if (std::string why = robot.OpenTerminals(); !why.empty()) {
    std::fprintf(stderr, "ccbeta-fakebot: cannot make the pseudo-terminals in %s: %s\n",
                 settings->dir.c_str(), why.c_str());
    return 2;  // bad configuration, as for ccbetad and the bridge
  }
  Log(robot.Where());
  const int code = robot.Run();
  if (code != 0) return code;
  robot.PrintSummary();
  robot.CloseTerminals();
  return 0;
}
