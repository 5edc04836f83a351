// The bridge's pure layers against scripted bytes: the servo board's frames
// and their decoder, the board client's retries and timeouts, the mouse
// decoders, the tripods' servo mapping; and the serial port on a real
// pseudo-terminal.

#include <fcntl.h>
#include <linux/input.h>
#include <stdlib.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstring>
#include <deque>
#include <functional>

#include "gtest/gtest.h"
#include "robot/bridge/byte_port.h"
#include "robot/bridge/servo_board.h"
#include "robot/legs.h"
#include "robot/odometer.h"
#include "robot/servo_protocol.h"

namespace ccbeta::bridge {
namespace {

// The robot's protocols (robot/) and the bridge's drivers of them.
using ::ccbeta::robot::Crc16;
using ::ccbeta::robot::Decoder;
using ::ccbeta::robot::DecodePositions;
using ::ccbeta::robot::Encode;
using ::ccbeta::robot::EncodePositions;
using ::ccbeta::robot::EvdevDecoder;
using ::ccbeta::robot::Frame;
using ::ccbeta::robot::FrameType;
using ::ccbeta::robot::GroupsFrom;
using ::ccbeta::robot::kServos;
using ::ccbeta::robot::MouseCounts;
using ::ccbeta::robot::MouseOdometer;
using ::ccbeta::robot::NakReason;
using ::ccbeta::robot::Positions;
using ::ccbeta::robot::PositionsFor;
using ::ccbeta::robot::Ps2Decoder;

std::vector<uint8_t> Bytes(const char* s) { return {s, s + std::strlen(s)}; }

TEST(ServoProtocolTest, CrcIsCcittFalse) {
  EXPECT_EQ(Crc16(Bytes("123456789")), 0x29B1);  // the standard check value
}

TEST(ServoProtocolTest, FramesRoundTripEvenByteByByte) {
  Positions p;
  for (int i = 0; i < kServos; ++i) p[i] = static_cast<uint16_t>(1000 + 37 * i);
  const std::vector<uint8_t> wire = Encode({FrameType::kSet, 42, EncodePositions(p)});
  ASSERT_EQ(wire.size(), 7u + 24u);
  Decoder d;
  for (size_t i = 0; i + 1 < wire.size(); ++i) {
    d.Push({&wire[i], 1});
    EXPECT_FALSE(d.Next().has_value()) << "a frame before its last byte, at " << i;
  }
  d.Push({&wire.back(), 1});
  std::optional<Frame> f = d.Next();
  ASSERT_TRUE(f.has_value());
  EXPECT_EQ(f->type, FrameType::kSet);
  EXPECT_EQ(f->seq, 42);
  EXPECT_EQ(*DecodePositions(f->payload), p);
  EXPECT_EQ(d.bad_frames(), 0u);
}

TEST(ServoProtocolTest, GarbageAndCorruptFramesCostOnlyThemselves) {
  const std::vector<uint8_t> good1 = Encode({FrameType::kPing, 1, {}});
  std::vector<uint8_t> bad = Encode({FrameType::kRead, 2, {}});
  bad[3] ^= 0x10;  // the seq, so the checksum fails
  const std::vector<uint8_t> good2 = Encode({FrameType::kPong, 3, {0, 1, 2, 3, 4}});
  std::vector<uint8_t> stream = {0x00, 0xA5, 0x13, 0x5A};  // noise, a lone magic byte
  for (const std::vector<uint8_t>* part : {&good1, static_cast<const std::vector<uint8_t>*>(&bad),
                                           &good2}) {
    stream.insert(stream.end(), part->begin(), part->end());
  }
  stream.push_back(0xA5);  // the start of something that never finishes
  Decoder d;
  d.Push(stream);
  std::optional<Frame> a = d.Next(), b = d.Next(), c = d.Next();
  ASSERT_TRUE(a.has_value());
  ASSERT_TRUE(b.has_value());
  EXPECT_FALSE(c.has_value());
  EXPECT_EQ(a->seq, 1);
  EXPECT_EQ(b->seq, 3);
  EXPECT_EQ(b->payload.size(), 5u);
  EXPECT_EQ(d.bad_frames(), 1u);
  // A length past the maximum is not a frame either.
  Decoder e;
  e.Push(std::vector<uint8_t>{0xA5, 0x5A, 0x01, 0x00, 200});
  e.Push(good1);
  std::optional<Frame> g = e.Next();
  ASSERT_TRUE(g.has_value());
  EXPECT_EQ(g->type, FrameType::kPing);
}

TEST(ServoProtocolTest, PositionsPayloadsAreChecked) {
  EXPECT_EQ(DecodePositions(std::vector<uint8_t>(23, 0)).status().code(),
            absl::StatusCode::kInvalidArgument);
  Positions p;
  p.fill(1500);
  p[7] = 2600;
  EXPECT_EQ(DecodePositions(EncodePositions(p)).status().code(),
            absl::StatusCode::kInvalidArgument);
}

// A board that answers by a script: each request gets what `answer` returns
// for it, delivered in chunks of `chunk` bytes.
class ScriptedPort final : public BytePort {
 public:
  std::function<std::vector<uint8_t>(const Frame&)> answer;
  size_t chunk = 3;
  int requests = 0;

  absl::Status Open() override { return absl::OkStatus(); }
  absl::StatusOr<size_t> Read(absl::Span<uint8_t> out, absl::Duration timeout) override {
    if (pending_.empty()) {
      absl::SleepFor(std::min(timeout, absl::Milliseconds(2)));
      return 0;
    }
    size_t n = 0;
    while (n < out.size() && n < chunk && !pending_.empty()) {
      out[n++] = pending_.front();
      pending_.pop_front();
    }
    return n;
  }
  absl::Status Write(absl::Span<const uint8_t> bytes) override {
    Decoder d;
    d.Push(bytes);
    std::optional<Frame> f = d.Next();
    if (!f.has_value()) return absl::InternalError("the host sent a bad frame");
    ++requests;
    for (uint8_t b : answer(*f)) pending_.push_back(b);
    return absl::OkStatus();
  }
  void Close() override {}
  bool is_open() const override { return true; }
  std::string name() const override { return "scripted"; }

 private:
  std::deque<uint8_t> pending_;
};

TEST(FramedServoBoardTest, RetriesSilenceAndCorruptionThenTimesOut) {
  ScriptedPort port;
  FramedServoBoard::Options o;
  o.reply_timeout = absl::Milliseconds(20);
  o.attempts = 3;
  FramedServoBoard board(&port, o);
  Positions now;
  now.fill(1500);
  // First try garbled, second silent, third good.
  port.answer = [&](const Frame& f) -> std::vector<uint8_t> {
    if (port.requests == 1) {
      std::vector<uint8_t> w = Encode({FrameType::kPositions, f.seq, EncodePositions(now)});
      w[10] ^= 1;
      return w;
    }
    if (port.requests == 2) return {};
    return Encode({FrameType::kPositions, f.seq, EncodePositions(now)});
  };
  absl::StatusOr<Positions> p = board.ReadPositions();
  ASSERT_TRUE(p.ok()) << p.status();
  EXPECT_EQ(*p, now);
  EXPECT_EQ(board.retries(), 2u);
  EXPECT_EQ(board.bad_frames(), 1u);

  // A stale reply (an older seq) is not taken for the answer.
  port.requests = 0;
  port.answer = [&](const Frame& f) {
    return Encode({FrameType::kSetAck, static_cast<uint8_t>(f.seq - 1), {}});
  };
  EXPECT_EQ(board.SetPositions(now).code(), absl::StatusCode::kDeadlineExceeded);
  EXPECT_EQ(port.requests, 3);

  // A refusal is final, not retried.
  port.requests = 0;
  port.answer = [&](const Frame& f) {
    return Encode({FrameType::kNak, f.seq, {static_cast<uint8_t>(NakReason::kOutOfRange)}});
  };
  EXPECT_EQ(board.SetPositions(now).code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(port.requests, 1);

  port.answer = [&](const Frame& f) {
    return Encode({FrameType::kPong, f.seq, {1, 0, 0, 0, 0}});
  };
  bool tripped = false;
  ASSERT_TRUE(board.Ping(&tripped).ok());
  EXPECT_TRUE(tripped);
}

TEST(MouseDecoderTest, Ps2PacketsSignsResyncAndOverflow) {
  Ps2Decoder d;
  MouseCounts c;
  std::vector<uint8_t> bytes = {0x00};  // a stray byte without bit 3: skipped
  for (auto [dx, dy] : {std::pair{5, -3}, std::pair{-255, 255}, std::pair{0, -1}}) {
    const std::vector<uint8_t> p = Ps2Decoder::Encode(dx, dy);
    bytes.insert(bytes.end(), p.begin(), p.end());
  }
  bytes.insert(bytes.end(), {0x08 | 0x40, 0x10, 0x10});  // X overflow: dropped
  d.Push({bytes.data(), 4}, &c);                          // split mid-packet
  d.Push(absl::MakeConstSpan(bytes).subspan(4), &c);
  EXPECT_EQ(c.x, 5 - 255 + 0);
  EXPECT_EQ(c.y, -3 + 255 - 1);
  EXPECT_EQ(d.skipped_bytes(), 1u);
  EXPECT_EQ(d.overflows(), 1u);
}

TEST(MouseDecoderTest, EvdevRelativeEventsAcrossReads) {
  std::vector<uint8_t> bytes;
  auto add = [&](uint16_t type, uint16_t code, int32_t value) {
    input_event e = {};
    e.type = type;
    e.code = code;
    e.value = value;
    const auto* b = reinterpret_cast<const uint8_t*>(&e);
    bytes.insert(bytes.end(), b, b + sizeof e);
  };
  add(EV_REL, REL_X, 7);
  add(EV_REL, REL_Y, -2);
  add(EV_KEY, BTN_LEFT, 1);  // ignored
  add(EV_SYN, SYN_REPORT, 0);
  add(EV_REL, REL_X, -3);
  EvdevDecoder d;
  MouseCounts c;
  d.Push({bytes.data(), 30}, &c);
  d.Push(absl::MakeConstSpan(bytes).subspan(30), &c);
  EXPECT_EQ(c.x, 4);
  EXPECT_EQ(c.y, -2);
}

TEST(MouseOdometerTest, ReadsAnEventDeviceAndAPs2StreamAndNoticesThemGoing) {
  // FIFOs stand in for the device files: the odometer reads them as it
  // reads /dev/input/event3 (by its name) and /dev/input/mice.
  char dir_template[] = "/tmp/mouse_XXXXXX";
  ASSERT_NE(mkdtemp(dir_template), nullptr);
  const std::string dir = dir_template;
  const std::string event = dir + "/event3", mice = dir + "/mice";
  ASSERT_EQ(mkfifo(event.c_str(), 0600), 0);
  ASSERT_EQ(mkfifo(mice.c_str(), 0600), 0);
  MouseOdometer evdev(event), ps2(mice);
  EXPECT_TRUE(evdev.evdev());
  EXPECT_FALSE(ps2.evdev());
  ASSERT_TRUE(evdev.Open().ok());
  ASSERT_TRUE(ps2.Open().ok());
  const int ew = open(event.c_str(), O_WRONLY), pw = open(mice.c_str(), O_WRONLY);
  ASSERT_GE(ew, 0);
  ASSERT_GE(pw, 0);
  input_event e = {};
  e.type = EV_REL;
  e.code = REL_X;
  e.value = 12;
  ASSERT_EQ(write(ew, &e, sizeof e), static_cast<ssize_t>(sizeof e));
  const std::vector<uint8_t> packet = Ps2Decoder::Encode(-4, 9);
  ASSERT_EQ(write(pw, packet.data(), packet.size()), 3);
  absl::StatusOr<MouseCounts> a = evdev.Take(), b = ps2.Take();
  ASSERT_TRUE(a.ok() && b.ok());
  EXPECT_EQ(a->x, 12);
  EXPECT_EQ(b->x, -4);
  EXPECT_EQ(b->y, 9);
  a = evdev.Take();  // nothing new: zero motion, not an error
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->x, 0);
  close(ew);  // the device goes away
  EXPECT_EQ(evdev.Take().status().code(), absl::StatusCode::kUnavailable);
  close(pw);
  unlink(event.c_str());
  unlink(mice.c_str());
  rmdir(dir.c_str());
}

TEST(LegsTest, TripodsMapToTwelveServosAndBack) {
  const hexapod::Group a{0.5, 0.25}, b{-1.0, 1.0};
  const Positions p = PositionsFor(a, b);
  EXPECT_EQ(p[0], 1750);   // L1 (tripod A) swings forward: +250 us
  EXPECT_EQ(p[6], 2000);   // R1 (tripod B) fully back, mirrored: 1500 + 500
  EXPECT_EQ(p[6 + 1], 2000);
  EXPECT_EQ(p[8], 1250);   // R2 (tripod A) forward, mirrored
  hexapod::Group ra, rb;
  GroupsFrom(p, &ra, &rb);
  EXPECT_NEAR(ra.alpha, 0.5, 1e-9);
  EXPECT_NEAR(ra.beta, 0.25, 1e-9);
  EXPECT_NEAR(rb.alpha, -1.0, 1e-9);
  EXPECT_NEAR(rb.beta, 1.0, 1e-9);
}

TEST(SerialPortTest, ARealPseudoTerminal) {
  const int master = posix_openpt(O_RDWR | O_NOCTTY);
  ASSERT_GE(master, 0);
  ASSERT_EQ(grantpt(master), 0);
  ASSERT_EQ(unlockpt(master), 0);
  SerialPort port(ptsname(master), 115200);
  ASSERT_TRUE(port.Open().ok());
  uint8_t buffer[64];
  const absl::Time start = absl::Now();
  absl::StatusOr<size_t> n = port.Read(absl::MakeSpan(buffer), absl::Milliseconds(30));
  ASSERT_TRUE(n.ok()) << n.status();
  EXPECT_EQ(*n, 0u);  // nothing came: a timeout, not an error
  EXPECT_GE(absl::Now() - start, absl::Milliseconds(25));
  // Raw mode: every byte value passes untouched, both ways (no CR/LF
  // translation, no XON/XOFF, no echo).
  std::vector<uint8_t> all(256);
  for (int i = 0; i < 256; ++i) all[i] = static_cast<uint8_t>(i);
  ASSERT_EQ(write(master, all.data(), all.size()), 256);
  std::vector<uint8_t> got;
  while (got.size() < 256) {
    n = port.Read(absl::MakeSpan(buffer), absl::Milliseconds(500));
    ASSERT_TRUE(n.ok() && *n > 0);
    got.insert(got.end(), buffer, buffer + *n);
  }
  EXPECT_EQ(got, all);
  ASSERT_TRUE(port.Write(all).ok());
  std::vector<uint8_t> back(256);
  size_t have = 0;
  while (have < 256) {
    const ssize_t r = read(master, back.data() + have, 256 - have);
    ASSERT_GT(r, 0);
    have += static_cast<size_t>(r);
  }
  EXPECT_EQ(back, all);
  // The other end goes away: an error, not a silent zero.
  close(master);
  n = port.Read(absl::MakeSpan(buffer), absl::Milliseconds(100));
  EXPECT_EQ(n.status().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(SerialPort("/nonexistent/tty", 115200).Open().code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(SerialPort("/dev/null", 12345).Open().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace ccbeta::bridge
