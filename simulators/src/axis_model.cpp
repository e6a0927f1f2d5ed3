#include "gonio/sim/axis_model.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>

#include "front_end.hpp"
#include "gonio/protocol/profile_file.hpp"

namespace gonio::sim {
namespace {

// Position slack for switch and window comparisons: far below a step (1e-3 deg at 1000 steps/deg)
// and far above the rounding of the analytic profile.
constexpr double position_slack = 1e-9;

}  // namespace

const profile::ControllerProfile& default_controller_profile() {
  static const profile::ControllerProfile p = [] {
    auto builtin = protocol::builtin_profile("gonio-default");
    if (!builtin) throw std::logic_error("the built-in profile gonio-default is missing (profiles/gonio-default.toml)");
    return *builtin;
  }();
  return p;
}

std::optional<std::string> SimAxisConfig::validate() const {
  std::ostringstream error;
  const std::string who = "axis \"" + name + "\": ";
  if (name.empty()) error << "axis name is empty; ";
  if (unit < 1 || unit > 247) error << who << "unit " << unit << " is not a Modbus unit id 1..247; ";
  if (!(steps_per_degree > 0) || !std::isfinite(steps_per_degree))
    error << who << "steps_per_degree must be > 0; ";
  if (!(speed > 0) || !std::isfinite(speed)) error << who << "speed must be > 0 deg/s; ";
  if (!(acceleration > 0) || !std::isfinite(acceleration))
    error << who << "acceleration must be > 0 deg/s^2; ";
  if (!(hard_min < hard_max)) error << who << "hard_limits must be [min, max] with min < max; ";
  if (!(home_position > hard_min && home_position < hard_max))
    error << who << "home_position must lie inside the hard limits; ";
  if (!(initial_position >= hard_min && initial_position <= hard_max))
    error << who << "initial_position must lie inside the hard limits; ";
  if (!(backlash >= 0)) error << who << "backlash must be >= 0; ";
  if (!(encoder_noise >= 0)) error << who << "encoder_noise must be >= 0; ";
  if (!(following_error >= 0)) error << who << "following_error must be >= 0; ";
  if (!(in_position_window >= 0)) error << who << "in_position_window must be >= 0; ";
  if (!(home_switch_width >= 0)) error << who << "home_switch_width must be >= 0; ";
  std::string text = error.str();
  if (text.size() >= 2) text.resize(text.size() - 2);
  if (text.empty()) return std::nullopt;
  return text;
}

SimAxis::SimAxis(SimAxisConfig config, const VirtualClock& clock, CommandLog* log,
                 FaultScript* faults)
    : config_(std::move(config)), clock_(clock), log_(log), faults_(faults) {
  if (const auto error = config_.validate())
    throw std::invalid_argument(*error);
  front_ = FrontEnd::make(config_);
  noise_state_ = config_.seed ^ (0x5851f42d4c957f2dULL * static_cast<std::uint64_t>(config_.unit));
  rest_motor_ = rest_load_ = config_.initial_position;
  t_command_ = clock_.now();
  ctl_.regs.assign(front_->register_count(), 0);
  ctl_.physical_target = rest_load_;
  front_->power_up(ctl_);
}

SimAxis::~SimAxis() = default;

int SimAxis::too_many_registers_exception() const { return front_->too_many_registers(); }

// ---------------------------------------------------------------------------------------------
// Motion profile

const SimAxis::Segment* SimAxis::segment_at(double t) const {
  for (const Segment& segment : segments_)
    if (t < segment.t0 + segment.duration) return &segment;
  return nullptr;
}

double SimAxis::motor_at(double t) const {
  if (segments_.empty()) return rest_motor_;
  if (t <= segments_.front().t0) return segments_.front().p0;
  const Segment* s = segment_at(t);
  if (!s) return rest_motor_;
  const double tau = t - s->t0;
  return s->p0 + s->v0 * tau + 0.5 * s->a * tau * tau;
}

double SimAxis::velocity_at(double t) const {
  if (segments_.empty() || t < segments_.front().t0) return 0.0;
  const Segment* s = segment_at(t);
  return s ? s->v0 + s->a * (t - s->t0) : 0.0;
}

double SimAxis::load_at(double t) const {
  if (segments_.empty()) return rest_load_;
  if (t <= segments_.front().t0) return load_start_.front();
  const Segment* s = segment_at(t);
  if (!s) return rest_load_;
  // The motor is monotone within a segment, so the play operator is a clamp of its start load.
  const double motor = motor_at(t);
  const std::size_t index = static_cast<std::size_t>(s - segments_.data());
  return std::clamp(load_start_[index], motor, motor + config_.backlash);
}

double SimAxis::motion_end() const {
  if (segments_.empty()) return t_command_;
  const Segment& last = segments_.back();
  return last.t0 + last.duration;
}

// Plans a profile from the motor state at `now` to `physical_target`:
// if the target lies behind the stopping point, decelerate to rest first, then rest to rest;
// otherwise from speed u: v_peak = min(v_max, sqrt((d + u^2/2a) / (1/2a + 1/2d'))), cruise,
// decelerate (a: acceleration, d': deceleration; with a = d' this is sqrt((2 a d + u^2) / 2)).
void SimAxis::plan_locked(double now, double physical_target, const Limits& limits) {
  const double speed = limits.speed;
  const double accel = limits.accel;
  const double decel = limits.decel;
  double x = motor_at(now);
  double v = velocity_at(now);
  double load = load_at(now);
  segments_.clear();
  load_start_.clear();
  t_command_ = now;
  pending_ = Pending::none;
  double t = now;
  auto push = [&](double v0, double a, double duration) {
    if (!(duration > 0)) return;
    segments_.push_back({t, x, v0, a, duration});
    load_start_.push_back(load);
    x += v0 * duration + 0.5 * a * duration * duration;
    load = std::clamp(load, x, x + config_.backlash);
    t += duration;
  };
  if (v != 0.0) {
    const double direction = v > 0 ? 1.0 : -1.0;
    const double ahead = (physical_target - x) * direction;
    const double stopping = v * v / (2 * decel);
    if (ahead < stopping) {  // overshoots: stop first, then come back from rest
      push(v, -direction * decel, std::abs(v) / decel);
      v = 0.0;
    }
  }
  const double distance = std::abs(physical_target - x);
  if (distance > 0) {
    const double direction = physical_target > x ? 1.0 : -1.0;
    const double u = std::abs(v);  // toward the target (or zero)
    const double reachable = accel == decel ? std::sqrt((2 * accel * distance + u * u) / 2)
                                            : std::sqrt((distance + u * u / (2 * accel)) /
                                                        (1 / (2 * accel) + 1 / (2 * decel)));
    const double peak = std::min(speed, reachable);
    const double d1 = std::abs(peak * peak - u * u) / (2 * accel);
    const double d3 = peak * peak / (2 * decel);
    const double cruise = std::max(0.0, distance - d1 - d3);
    push(direction * u, direction * (peak >= u ? accel : -accel), std::abs(peak - u) / accel);
    push(direction * peak, 0.0, cruise / peak);
    push(direction * peak, -direction * decel, peak / decel);
  }
  // The last segment ends at rest exactly on the target (the formula only rounds).
  rest_motor_ = segments_.empty() ? x : physical_target;
  rest_load_ = std::clamp(load, rest_motor_, rest_motor_ + config_.backlash);
}

void SimAxis::cut_at_locked(double t) {
  const double motor = motor_at(t), load = load_at(t);
  while (!segments_.empty() && segments_.back().t0 >= t) {
    segments_.pop_back();
    load_start_.pop_back();
  }
  if (!segments_.empty()) {
    Segment& last = segments_.back();
    last.duration = std::min(last.duration, t - last.t0);
  }
  rest_motor_ = motor;
  rest_load_ = load;
}

// A hard limit switch in the way stops the motor dead on it (the switch cuts the drive).
void SimAxis::check_limits_locked() {
  for (const Segment& s : segments_) {
    const double p1 = s.p0 + s.v0 * s.duration + 0.5 * s.a * s.duration * s.duration;
    const bool up = p1 > s.p0;
    const double limit = up ? config_.hard_max : config_.hard_min;
    const bool reaches = up ? p1 >= limit : p1 <= limit;
    if (p1 == s.p0 || !reaches) continue;
    double lo = 0.0, hi = s.duration;  // monotone within the segment: bisect the crossing
    const bool already = up ? s.p0 >= limit : s.p0 <= limit;
    if (!already) {
      for (int i = 0; i < 80; ++i) {
        const double mid = 0.5 * (lo + hi);
        const double p = s.p0 + s.v0 * mid + 0.5 * s.a * mid * mid;
        ((up ? p >= limit : p <= limit) ? hi : lo) = mid;
      }
    } else {
      hi = 0.0;
    }
    const double crossing = s.t0 + hi;
    cut_at_locked(crossing);
    if (!already) {
      rest_motor_ = limit;  // exactly on the switch
      rest_load_ = std::clamp(rest_load_, rest_motor_, rest_motor_ + config_.backlash);
    }
    pending_ = up ? Pending::limit_high : Pending::limit_low;
    pending_time_ = crossing;
    break;
  }
}

void SimAxis::start_motion_locked(double now, double physical_target, bool homing, const Limits& limits) {
  plan_locked(now, physical_target, limits);
  if (homing) {
    pending_ = Pending::homed;
    pending_time_ = motion_end();
  }
  check_limits_locked();
  if (homing || !faults_) return;
  // Scripted axis faults fire halfway through the move they are scheduled for.
  const std::optional<Fault> fault = faults_->on_event(FaultSite::axis, config_.unit);
  if (!fault) return;
  const double t_fault = now + 0.5 * (motion_end() - now);
  const bool up = physical_target >= motor_at(now);
  if (pending_ == Pending::limit_low || pending_ == Pending::limit_high) {
    if (pending_time_ <= t_fault) return;  // the real switch trips first
  }
  cut_at_locked(t_fault);
  pending_time_ = t_fault;
  switch (fault->kind) {
    case FaultKind::axis_reboot: pending_ = Pending::reboot; break;
    case FaultKind::axis_stall: pending_ = Pending::stall; break;
    case FaultKind::axis_limit: pending_ = up ? Pending::limit_high : Pending::limit_low; break;
    case FaultKind::axis_alarm:
      pending_ = Pending::alarm;
      pending_alarm_ = fault->alarm;
      break;
    default: pending_ = Pending::none; break;
  }
}

// One deceleration segment from the current speed to rest (a stop command).
void SimAxis::decelerate_locked(double now, double decel) {
  const double v = velocity_at(now);
  const double x = motor_at(now), load = load_at(now);
  segments_.clear();
  load_start_.clear();
  t_command_ = now;
  pending_ = Pending::none;
  rest_motor_ = x;
  rest_load_ = load;
  if (v != 0.0) {
    segments_.push_back({now, x, v, v > 0 ? -decel : decel, std::abs(v) / decel});
    load_start_.push_back(load);
    rest_motor_ = x + v * std::abs(v) / (2 * decel);
    rest_load_ = std::clamp(load, rest_motor_, rest_motor_ + config_.backlash);
    check_limits_locked();
  }
}

// ---------------------------------------------------------------------------------------------
// Controller state

void SimAxis::apply_event(Controller& c, Pending event, double t) const {
  using Cause = Controller::Cause;
  auto latch = [&](bool Controller::*flag, Cause fault) {
    c.*flag = true;
    if (c.first_fault == Cause::none) c.first_fault = fault;
    c.homing = false;
    c.jogging = false;
  };
  switch (event) {
    case Pending::none: break;
    case Pending::limit_low: latch(&Controller::limit_low, Cause::limit_low); break;
    case Pending::limit_high: latch(&Controller::limit_high, Cause::limit_high); break;
    case Pending::stall: latch(&Controller::stall, Cause::stall); break;
    case Pending::alarm:
      if (std::find(c.alarms.begin(), c.alarms.end(), pending_alarm_) == c.alarms.end())
        c.alarms.push_back(pending_alarm_);
      c.homing = false;
      c.jogging = false;
      break;
    case Pending::reboot: {
      // Power-up: the incremental encoder counts from zero where the load stands.
      c.origin = load_at(t);
      c.homed = false;
      c.homing = false;
      c.jogging = false;
      c.stopping = false;
      c.rebooted = true;
      c.stall = c.limit_low = c.limit_high = false;
      c.alarms.clear();
      c.first_fault = Cause::rebooted;
      c.move_count = 0;
      c.physical_target = c.origin;
      std::fill(c.regs.begin(), c.regs.end(), std::uint16_t{0});
      front_->power_up(c);
      break;
    }
    case Pending::homed: {
      c.origin = config_.home_position - front_->home_reading(c);
      c.homed = true;
      c.homing = false;
      c.physical_target = config_.home_position;
      front_->homed(c);
      break;
    }
  }
  if (event == Pending::limit_low || event == Pending::limit_high || event == Pending::stall || event == Pending::alarm)
    front_->faulted(c);
}

void SimAxis::settle_locked(double now) {
  if (pending_ != Pending::none && now >= pending_time_) {
    const Pending event = pending_;
    pending_ = Pending::none;
    apply_event(ctl_, event, pending_time_);
  }
  if (ctl_.stopping && now >= motion_end()) ctl_.stopping = false;
  if (ctl_.jogging && now >= motion_end()) ctl_.jogging = false;
}

SimAxisState SimAxis::evaluate(const Controller& c, double t) const {
  SimAxisState s;
  s.rig_time = t;
  s.motor = motor_at(t);
  s.load = load_at(t);
  s.position = s.load - c.origin;
  s.target = c.physical_target - c.origin;
  s.velocity = velocity_at(t);
  s.moving = t < motion_end();
  s.in_position = !s.moving && !c.homing &&
                  std::abs(s.load - c.physical_target) <= front_->window(c) + position_slack;
  s.homed = c.homed;
  s.homing = c.homing;
  s.enabled = c.enabled;
  s.move_count = c.move_count;
  s.motion_start = t_command_;
  s.motion_end = motion_end();
  front_->decorate(c, s);
  return s;
}

SimAxisState SimAxis::state() {
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  return evaluate(ctl_, now);
}

SimAxisState SimAxis::state_at(double rig_time) {
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(std::min(now, rig_time));
  if (pending_ != Pending::none && rig_time >= pending_time_) {
    Controller future = ctl_;  // the event lies ahead of now: apply it to a copy only
    apply_event(future, pending_, pending_time_);
    return evaluate(future, rig_time);
  }
  return evaluate(ctl_, rig_time);
}

void SimAxis::reboot() {
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  cut_at_locked(now);
  pending_ = Pending::none;
  apply_event(ctl_, Pending::reboot, now);
}

double SimAxis::gaussian() {
  // Box-Muller over two splitmix64 draws: seeded, and cheap enough for every register read.
  auto next = [&] {
    std::uint64_t z = (noise_state_ += 0x9e3779b97f4a7c15ULL);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
    z ^= z >> 31;
    return (static_cast<double>(z >> 11) + 0.5) * 0x1.0p-53;  // (0, 1): log() stays finite
  };
  const double u1 = next(), u2 = next();
  return std::sqrt(-2.0 * std::log(u1)) * std::cos(6.283185307179586 * u2);
}

void SimAxis::log_locked(double t, double target_deg, const char* kind) {
  if (log_) log_->record(t, config_.name, config_.unit, target_deg, kind);
}

// ---------------------------------------------------------------------------------------------
// Registers and commands: the family's front end, under the axis lock

int SimAxis::control(ControlCode code) {
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  return front_->control(*this, now, code);
}

int SimAxis::move_to(double target_deg) {
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  return front_->move_to(*this, now, target_deg);
}

int SimAxis::read_registers(int address, int count, std::uint16_t* out) {
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  return front_->read(*this, now, address, count, out);
}

int SimAxis::write_registers(int address, int count, const std::uint16_t* values) {
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  return front_->write(*this, now, address, count, values);
}

// ---------------------------------------------------------------------------------------------
// The model's operations for the front ends

void FrontEnd::begin_move(SimAxis& a, double now, double target, const SimAxis::Limits& limits, const char* kind) {
  SimAxis::Controller& c = a.ctl_;
  a.log_locked(now, target, kind);
  c.move_count = static_cast<std::uint16_t>(c.move_count + 1);  // wraps, as documented
  c.physical_target = target + c.origin;
  c.stopping = false;
  a.start_motion_locked(now, c.physical_target, false, limits);
}

void FrontEnd::begin_home(SimAxis& a, double now, double logged_target, const SimAxis::Limits& limits) {
  SimAxis::Controller& c = a.ctl_;
  a.log_locked(now, logged_target, "home");
  c.homing = true;
  c.stopping = false;
  c.physical_target = a.config_.home_position;
  a.start_motion_locked(now, a.config_.home_position, true, limits);
  a.settle_locked(now);  // already on the switch: homed at once
}

void FrontEnd::decelerate(SimAxis& a, double now, double decel) {
  SimAxis::Controller& c = a.ctl_;
  const bool was_moving = now < a.motion_end();
  a.decelerate_locked(now, decel);
  c.homing = false;  // the target stays: a stopped axis short of it is not in position
  c.stopping = was_moving;
  a.log_locked(now, a.rest_load_ - c.origin, "stop");
}

void FrontEnd::halt(SimAxis& a, double now, const char* kind) {
  SimAxis::Controller& c = a.ctl_;
  a.cut_at_locked(now);
  a.pending_ = SimAxis::Pending::none;
  c.homing = false;
  c.jogging = false;
  c.stopping = false;
  a.log_locked(now, a.rest_load_ - c.origin, kind);
}

void FrontEnd::clear_faults(SimAxis& a) {
  SimAxis::Controller& c = a.ctl_;
  c.stall = c.limit_low = c.limit_high = false;
  c.alarms.clear();
  c.first_fault = SimAxis::Controller::Cause::none;
  c.rebooted = false;
}

double FrontEnd::encoder_reading(SimAxis& a, const SimAxisState& s) {
  double reading = s.load + a.config_.encoder_noise * a.gaussian();
  if (s.moving) reading += a.config_.following_error * a.gaussian();
  return reading - a.ctl_.origin;
}

void FrontEnd::set_position(SimAxis& a, double now, double position) {
  SimAxis::Controller& c = a.ctl_;
  const double target = c.physical_target - c.origin;
  c.origin = a.load_at(now) - position;
  c.physical_target = target + c.origin;
}

}  // namespace gonio::sim
