#include "robot/bridge/bridge.h"

#include <algorithm>
#include <cmath>
#include <cstdio>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/time/clock.h"
#include "robot/legs.h"

namespace ccbeta::bridge {
namespace {

constexpr const char* kFaultNames[] = {"ccbetad", "servo board", "serial port", "mouse"};

void Log(const std::string& line) {
  std::fprintf(stderr, "ccbeta-bridge: %s\n", line.c_str());
  std::fflush(stderr);
}

}  // namespace

Bridge::Bridge(BytePort* port, robot::Odometer* mouse, learners::RemoteQStore* q,
               const BridgeOptions& options)
    : port_(port),
      mouse_(mouse),
      q_(q),
      options_(options),
      learner_(*q, options.learn),
      port_backoff_(options.min_backoff, options.max_backoff),
      mouse_backoff_(options.min_backoff, options.max_backoff) {
  fault_[kPort] = fault_[kMouse] = true;  // closed until Reopen opens them
  unreported_[kPort] = unreported_[kMouse] = true;
}

std::string Bridge::StatusLine() const {
  std::string faults;
  for (int f = 0; f < kFaults; ++f) {
    if (!fault_[f]) continue;
    absl::StrAppend(&faults, faults.empty() ? "" : "; ", kFaultNames[f],
                    why_[f].empty() ? " (opening)" : absl::StrCat(": ", why_[f]));
  }
  return faults.empty() ? "walking" : absl::StrCat("safe state: ", faults);
}

bool Bridge::AnyFault() const {
  for (bool f : fault_) {
    if (f) return true;
  }
  return false;
}

void Bridge::SetFault(Fault f, bool present, const std::string& why) {
  if (present) why_[f] = why;
  if (fault_[f] == present && !(present && unreported_[f])) return;
  const bool first = unreported_[f];
  unreported_[f] = false;
  const bool was_safe = AnyFault() && !(first && present);
  fault_[f] = present;
  if (!present) why_[f].clear();
  if (present) {
    BridgeStats& s = stats_;
    ++(f == kServer ? s.server_faults : f == kBoard ? s.board_faults
                                      : f == kPort  ? s.port_faults
                                                    : s.mouse_faults);
    Log(absl::StrCat("fault: ", kFaultNames[f], ": ", why,
                     was_safe ? "" : "; robot in the safe state (nothing triggered, legs down)"));
  } else {
    Log(absl::StrCat(kFaultNames[f], " ok", why.empty() ? "" : ": ", why,
                     AnyFault() ? "" : "; walking"));
  }
}

void Bridge::Reopen() {
  const absl::Time now = absl::Now();
  if (!port_->is_open() && now >= port_retry_) {
    if (absl::Status s = port_->Open(); s.ok()) {
      retries_before_ = stats_.board_retries;
      bad_frames_before_ = stats_.board_bad_frames;
      board_ = std::make_unique<FramedServoBoard>(port_, options_.board);
      silent_ = 0;
      port_backoff_.Reset();
      SetFault(kPort, false, port_->name());
    } else {
      SetFault(kPort, true, std::string(s.message()));
      port_retry_ = now + port_backoff_.Next();
    }
  }
  if (fault_[kMouse] && now >= mouse_retry_) {
    if (absl::Status s = mouse_->Open(); s.ok()) {
      mouse_backoff_.Reset();
      SetFault(kMouse, false, mouse_->name());
    } else {
      SetFault(kMouse, true, std::string(s.message()));
      mouse_retry_ = now + mouse_backoff_.Next();
    }
  }
}

double Bridge::Forward(const robot::MouseCounts& c) const {
  const double sign = options_.forward[0] == '-' ? -1.0 : 1.0;
  const int64_t along = options_.forward[1] == 'x' ? c.x : c.y;
  return sign * static_cast<double>(along) / options_.counts_per_cm;
}

double Bridge::Lateral(const robot::MouseCounts& c) const {
  const int64_t across = options_.forward[1] == 'x' ? c.y : c.x;
  return static_cast<double>(across) / options_.counts_per_cm;
}

bool Bridge::ReadMouse(robot::MouseCounts* counts) {
  if (fault_[kMouse]) return false;
  absl::StatusOr<robot::MouseCounts> c = mouse_->Take();
  if (!c.ok()) {
    mouse_->Close();
    mouse_retry_ = absl::Now() + mouse_backoff_.current();
    SetFault(kMouse, true, std::string(c.status().message()));
    return false;
  }
  *counts = *c;
  return true;
}

void Bridge::BoardFailed(const absl::Status& s) {
  if (absl::IsUnavailable(s)) {  // the port itself
    board_.reset();
    port_->Close();
    port_retry_ = absl::Now() + port_backoff_.current();
    SetFault(kPort, true, std::string(s.message()));
  } else if (++silent_ >= options_.watchdog_misses) {
    SetFault(kBoard, true,
             absl::StrCat("watchdog: no good answer for ", silent_, " periods (", s.message(),
                          ")"));
  }
}

bool Bridge::ReadLegs(hexapod::Group* a, hexapod::Group* b) {
  if (board_ == nullptr) return false;
  absl::StatusOr<robot::Positions> p = board_->ReadPositions();
  if (!p.ok()) {
    BoardFailed(p.status());
    return false;
  }
  silent_ = 0;
  SetFault(kBoard, false, "");
  robot::GroupsFrom(*p, a, b);
  return true;
}

absl::Status Bridge::Reward(bool have_reward, const robot::MouseCounts& counts, int state) {
  if (!acted_) return absl::OkStatus();
  acted_ = false;
  absl::Status s;
  if (have_reward) {
    const double forward = Forward(counts);
    stats_.forward_cm += forward;
    s = learner_.Observe(forward - std::abs(Lateral(counts)), state);
  } else {
    s = learner_.Interrupt(state_);
  }
  if (absl::IsUnavailable(s)) {
    SetFault(kServer, true, std::string(s.message()));
    return absl::OkStatus();
  }
  return s;
}

void Bridge::ResyncServer() {
  if (!fault_[kServer]) return;
  absl::Status s = q_->Sync();
  if (s.ok()) s = q_->Refresh();
  if (s.ok()) {
    SetFault(kServer, false,
             absl::StrCat("every kept return applied (seq ", q_->stream().last_seq(), ")"));
  }
}

absl::StatusOr<bool> Bridge::Act(const hexapod::Group& a, const hexapod::Group& b, int state) {
  absl::StatusOr<int> action = learner_.Act(state);
  if (!action.ok()) {
    if (!absl::IsUnavailable(action.status())) return action.status();
    SetFault(kServer, true, std::string(action.status().message()));
    return false;
  }
  triggered_a_ = *action == 0 || *action == 1;
  triggered_b_ = *action == 0 || *action == 2;
  state_ = state;
  const absl::Status s = board_->SetPositions(robot::PositionsFor(
      hexapod::ReflexTarget(a, triggered_a_), hexapod::ReflexTarget(b, triggered_b_)));
  if (s.ok()) {
    acted_ = true;
    ++stats_.walking;
    stats_.walking_time += options_.period;
    return true;
  }
  BoardFailed(s);
  if (absl::Status i = learner_.Interrupt(state); absl::IsUnavailable(i)) {
    SetFault(kServer, true, std::string(i.message()));
  }
  return false;
}

absl::Status Bridge::Tick() {
  Reopen();
  robot::MouseCounts counts;
  const bool have_mouse = ReadMouse(&counts);
  // Where the legs are, and so the learner's state.
  hexapod::Group a, b;
  const bool have_legs = ReadLegs(&a, &b);
  const int state = have_legs ? hexapod::StateIndex(a, b, triggered_a_, triggered_b_) : state_;

  // The last action's reward; without legs or mouse it has none, and the
  // trace ends where the action was taken.
  if (absl::Status s = Reward(have_legs && have_mouse, counts, state); !s.ok()) return s;
  // The server back: the batches kept meanwhile are applied by Sync; the
  // table is then read again, since their results never came back.
  ResyncServer();

  if (!have_legs) return absl::OkStatus();  // nothing can be commanded
  if (!AnyFault()) {
    absl::StatusOr<bool> walking = Act(a, b, state);
    if (!walking.ok()) return walking.status();
    if (*walking) return absl::OkStatus();
  }
  // The safe state: nothing triggered, every leg down where it stands.
  triggered_a_ = triggered_b_ = false;
  if (board_ != nullptr) {
    const absl::Status s =
        board_->SetPositions(robot::PositionsFor({a.alpha, 0.0}, {b.alpha, 0.0}));
    if (!s.ok() && absl::IsUnavailable(s)) BoardFailed(s);
  }
  return absl::OkStatus();
}

void Bridge::CountReturns() {
  const LockstepStream& stream = q_->stream();
  stats_.pairs = q_->pairs();
  stats_.batches = static_cast<uint64_t>(learner_.batches());
  stats_.undurable_batches = stream.last_seq() - std::min(stream.last_seq(), stream.durable_seq());
  stats_.retained_bytes = stream.retained_bytes();
}

absl::Status Bridge::Run(const std::atomic<bool>& stop) {
  if (options_.period <= absl::ZeroDuration()) {
    return absl::InvalidArgumentError("the period must be positive");
  }
  if (options_.forward.size() != 2 || (options_.forward[0] != '+' && options_.forward[0] != '-') ||
      (options_.forward[1] != 'x' && options_.forward[1] != 'y')) {
    return absl::InvalidArgumentError(
        absl::StrCat("forward must be +x, -x, +y or -y, got \"", options_.forward, "\""));
  }
  absl::Time next = absl::Now();
  int64_t reported_at = 0;
  double reported_cm = 0;
  while (!stop.load() && (options_.steps == 0 || stats_.periods < options_.steps)) {
    const absl::Time work_start = absl::Now();
    if (absl::Status s = Tick(); !s.ok()) return s;
    ++stats_.periods;
    CountReturns();
    if (board_ != nullptr) {
      stats_.board_retries = retries_before_ + board_->retries();
      stats_.board_bad_frames = bad_frames_before_ + board_->bad_frames();
    }
    if (options_.on_period) options_.on_period(stats_, absl::Now() - work_start);
    if (options_.report_every > 0 && stats_.walking - reported_at >= options_.report_every) {
      const double seconds =
          absl::ToDoubleSeconds(options_.period) * static_cast<double>(stats_.walking - reported_at);
      Log(absl::StrFormat("%d walking steps: %.2f cm/s (mouse) over the last %d, %d deadline "
                          "misses, %d faults",
                          stats_.walking, (stats_.forward_cm - reported_cm) / seconds,
                          stats_.walking - reported_at, stats_.deadline_misses,
                          stats_.server_faults + stats_.board_faults + stats_.port_faults +
                              stats_.mouse_faults));
      reported_at = stats_.walking;
      reported_cm = stats_.forward_cm;
    }
    next += options_.period;
    const absl::Time now = absl::Now();
    if (now > next) {
      absl::Duration rest;  // IDivDuration writes it: it must not be null
      const int64_t late = absl::IDivDuration(now - next, options_.period, &rest) + 1;
      ++stats_.deadline_misses;
      Log(absl::StrCat("deadline missed: period ", stats_.periods, " ran ",
                       absl::FormatDuration(now - next + options_.period), " (period ",
                       absl::FormatDuration(options_.period), "); skipping ", late, " slot(s)"));
      next += late * options_.period;
    }
    while (!stop.load() && absl::Now() < next) {
      absl::SleepFor(std::min(next - absl::Now(), absl::Milliseconds(50)));
    }
  }

  // The end: close the trace, then make every return durable.
  absl::Status last = learner_.Interrupt(state_);
  const absl::Time give_up = absl::Now() + options_.shutdown_grace;
  do {
    last = q_->Sync();
  } while (!last.ok() && absl::IsUnavailable(last) && absl::Now() < give_up);
  CountReturns();
  if (!last.ok()) {
    Log(absl::StrCat("stopping with returns not yet durable: ", last.message()));
    return last;
  }
  return absl::OkStatus();
}

}  // namespace ccbeta::bridge
