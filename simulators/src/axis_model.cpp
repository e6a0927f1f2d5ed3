#include "gonio/sim/axis_model.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <stdexcept>

namespace gonio::sim {
namespace {

// Position slack for switch and window comparisons: far below a step (1e-3 deg at 1000 steps/deg)
// and far above the rounding of the analytic profile.
constexpr double position_slack = 1e-9;

std::uint16_t clamp_u16(double value) {
  return static_cast<std::uint16_t>(std::clamp(std::llround(value), 0LL, 65535LL));
}

std::uint32_t clamp_u32(double value) {
  return static_cast<std::uint32_t>(std::clamp(std::llround(value), 0LL, 4294967295LL));
}

std::int32_t clamp_i32(double value) {
  // Positions past the i32 range are not representable on the wire: saturate, never wrap.
  if (!(value > -2147483648.0)) return std::numeric_limits<std::int32_t>::min();
  if (!(value < 2147483647.0)) return std::numeric_limits<std::int32_t>::max();
  return static_cast<std::int32_t>(std::llround(value));
}

bool writable(int address) {
  return address == reg::control || address == reg::target || address == reg::target + 1 ||
         (address >= reg::speed && address <= reg::window);
}

constexpr char ident_text[9] = "GOAX-100";
constexpr std::uint16_t firmware_version = 103;

}  // namespace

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
  noise_state_ = config_.seed ^ (0x5851f42d4c957f2dULL * static_cast<std::uint64_t>(config_.unit));
  rest_motor_ = rest_load_ = config_.initial_position;
  t_command_ = clock_.now();
  power_up_registers(ctl_, rest_load_);
}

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
// otherwise from speed u: v_peak = min(v_max, sqrt((2 a d + u^2) / 2)), cruise, decelerate.
void SimAxis::plan_locked(double now, double physical_target) {
  const double speed = get32(ctl_, reg::speed) / config_.steps_per_degree;
  const double accel = get32(ctl_, reg::accel) / config_.steps_per_degree;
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
    const double stopping = v * v / (2 * accel);
    if (ahead < stopping) {  // overshoots: stop first, then come back from rest
      push(v, -direction * accel, std::abs(v) / accel);
      v = 0.0;
    }
  }
  const double distance = std::abs(physical_target - x);
  if (distance > 0) {
    const double direction = physical_target > x ? 1.0 : -1.0;
    const double u = std::abs(v);  // toward the target (or zero)
    const double peak = std::min(speed, std::sqrt((2 * accel * distance + u * u) / 2));
    const double d1 = std::abs(peak * peak - u * u) / (2 * accel);
    const double d3 = peak * peak / (2 * accel);
    const double cruise = std::max(0.0, distance - d1 - d3);
    push(direction * u, direction * (peak >= u ? accel : -accel), std::abs(peak - u) / accel);
    push(direction * peak, 0.0, cruise / peak);
    push(direction * peak, -direction * accel, peak / accel);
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

void SimAxis::start_motion_locked(double now, double physical_target, bool homing) {
  plan_locked(now, physical_target);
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
    default: pending_ = Pending::none; break;
  }
}

// ---------------------------------------------------------------------------------------------
// Controller state

void SimAxis::power_up_registers(Controller& c, double load) const {
  std::fill(std::begin(c.regs), std::end(c.regs), std::uint16_t{0});
  const double spd = config_.steps_per_degree;
  set32(c, reg::target, static_cast<std::uint32_t>(clamp_i32((load - c.origin) * spd)));
  set32(c, reg::speed, clamp_u32(config_.speed * spd));
  set32(c, reg::accel, clamp_u32(config_.acceleration * spd));
  set32(c, reg::home_offset, static_cast<std::uint32_t>(clamp_i32(config_.home_position * spd)));
  c.regs[reg::window] = clamp_u16(config_.in_position_window * spd);
  c.physical_target = load;
}

std::uint32_t SimAxis::get32(const Controller& c, int address) const {
  const std::uint32_t first = c.regs[address], second = c.regs[address + 1];
  return config_.high_word_first ? (first << 16) | second : (second << 16) | first;
}

void SimAxis::set32(Controller& c, int address, std::uint32_t value) const {
  const auto high = static_cast<std::uint16_t>(value >> 16);
  const auto low = static_cast<std::uint16_t>(value & 0xffffu);
  c.regs[address] = config_.high_word_first ? high : low;
  c.regs[address + 1] = config_.high_word_first ? low : high;
}

void SimAxis::apply_event(Controller& c, Pending event, double t) const {
  auto latch = [&](std::uint16_t bit, AxisFaultCode code) {
    c.latched = static_cast<std::uint16_t>(c.latched | bit);
    if (c.fault_code == 0) c.fault_code = static_cast<std::uint16_t>(code);
    c.homing = false;
  };
  switch (event) {
    case Pending::none: break;
    case Pending::limit_low: latch(status_bit::limit_low, AxisFaultCode::limit_low); break;
    case Pending::limit_high: latch(status_bit::limit_high, AxisFaultCode::limit_high); break;
    case Pending::stall: latch(status_bit::stall, AxisFaultCode::stall); break;
    case Pending::reboot: {
      // Power-up: the incremental encoder counts from zero where the load stands.
      c.origin = load_at(t);
      c.homed = false;
      c.homing = false;
      c.rebooted = true;
      c.latched = 0;
      c.fault_code = static_cast<std::uint16_t>(AxisFaultCode::rebooted);
      c.move_count = 0;
      power_up_registers(c, c.origin);
      break;
    }
    case Pending::homed: {
      const double offset = static_cast<std::int32_t>(get32(c, reg::home_offset)) /
                            config_.steps_per_degree;
      c.origin = config_.home_position - offset;
      c.homed = true;
      c.homing = false;
      c.physical_target = config_.home_position;
      set32(c, reg::target, get32(c, reg::home_offset));
      break;
    }
  }
}

void SimAxis::settle_locked(double now) {
  if (pending_ != Pending::none && now >= pending_time_) {
    const Pending event = pending_;
    pending_ = Pending::none;
    apply_event(ctl_, event, pending_time_);
  }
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
  const double window = c.regs[reg::window] / config_.steps_per_degree;
  s.in_position = !s.moving && !c.homing &&
                  std::abs(s.load - c.physical_target) <= window + position_slack;
  s.homed = c.homed;
  s.homing = c.homing;
  s.fault_code = c.fault_code;
  s.move_count = c.move_count;
  s.motion_start = t_command_;
  s.motion_end = motion_end();
  std::uint16_t status = c.latched;
  if (s.moving) status |= status_bit::moving;
  if (s.in_position) status |= status_bit::in_position;
  if (c.homed) status |= status_bit::homed;
  if (s.motor <= config_.hard_min + position_slack) status |= status_bit::limit_low;
  if (s.motor >= config_.hard_max - position_slack) status |= status_bit::limit_high;
  if (std::abs(s.load - config_.home_position) <= 0.5 * config_.home_switch_width + position_slack)
    status |= status_bit::home_switch;
  if (c.latched != 0 || c.fault_code != 0) status |= status_bit::fault_latched;
  if (c.rebooted) status |= status_bit::rebooted;
  s.status = status;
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
// Commands and registers

int SimAxis::command_locked(ControlCode code, double now) {
  settle_locked(now);
  const double spd = config_.steps_per_degree;
  const bool latched = ctl_.latched != 0 || ctl_.fault_code != 0;
  switch (code) {
    case ControlCode::move: {
      if (latched || ctl_.homing) return modbus_exception::busy;
      const double target =
          static_cast<std::int32_t>(get32(ctl_, reg::target)) / spd;  // controller degrees
      log_locked(now, target, "move");
      ctl_.move_count = static_cast<std::uint16_t>(ctl_.move_count + 1);  // wraps, as documented
      ctl_.physical_target = target + ctl_.origin;
      start_motion_locked(now, ctl_.physical_target, false);
      return 0;
    }
    case ControlCode::home: {
      if (latched || ctl_.homing) return modbus_exception::busy;
      log_locked(now, static_cast<std::int32_t>(get32(ctl_, reg::home_offset)) / spd, "home");
      ctl_.homing = true;
      ctl_.physical_target = config_.home_position;
      start_motion_locked(now, config_.home_position, true);
      settle_locked(now);  // already on the switch: homed at once
      return 0;
    }
    case ControlCode::stop: {
      const double v = velocity_at(now);
      const double accel = get32(ctl_, reg::accel) / spd;
      const double x = motor_at(now), load = load_at(now);
      segments_.clear();
      load_start_.clear();
      t_command_ = now;
      pending_ = Pending::none;
      rest_motor_ = x;
      rest_load_ = load;
      if (v != 0.0) {  // one deceleration segment from speed v to rest
        segments_.push_back({now, x, v, v > 0 ? -accel : accel, std::abs(v) / accel});
        load_start_.push_back(load);
        rest_motor_ = x + v * std::abs(v) / (2 * accel);
        rest_load_ = std::clamp(load, rest_motor_, rest_motor_ + config_.backlash);
        check_limits_locked();
      }
      ctl_.homing = false;  // the target stays: a stopped axis short of it is not in position
      log_locked(now, rest_load_ - ctl_.origin, "stop");
      return 0;
    }
    case ControlCode::clear_faults:
      ctl_.latched = 0;
      ctl_.fault_code = 0;
      ctl_.rebooted = false;
      return 0;
    case ControlCode::estop: {
      cut_at_locked(now);
      pending_ = Pending::none;
      ctl_.homing = false;
      log_locked(now, rest_load_ - ctl_.origin, "estop");
      return 0;
    }
  }
  return modbus_exception::illegal_value;
}

int SimAxis::control(ControlCode code) {
  std::lock_guard lock(mutex_);
  const auto raw = static_cast<std::uint16_t>(code);
  if (raw < 1 || raw > 5) return modbus_exception::illegal_value;
  return command_locked(code, clock_.now());
}

int SimAxis::move_to(double target_deg) {
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  if (ctl_.latched != 0 || ctl_.fault_code != 0 || ctl_.homing) return modbus_exception::busy;
  set32(ctl_, reg::target,
        static_cast<std::uint32_t>(clamp_i32(target_deg * config_.steps_per_degree)));
  return command_locked(ControlCode::move, now);
}

int SimAxis::read_registers(int address, int count, std::uint16_t* out) {
  const bool in_main = address >= 0 && address + count <= reg::main_count;
  const bool in_ident = address >= reg::ident && address + count <= reg::ident + reg::ident_count;
  if (count < 1 || !(in_main || in_ident)) return modbus_exception::illegal_address;
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  const SimAxisState s = evaluate(ctl_, now);
  Controller view = ctl_;
  if (address <= reg::position + 1 && address + count > reg::position) {
    double reading = s.load + config_.encoder_noise * gaussian();
    if (s.moving) reading += config_.following_error * gaussian();
    set32(view, reg::position,
          static_cast<std::uint32_t>(clamp_i32((reading - ctl_.origin) * config_.steps_per_degree)));
  }
  view.regs[reg::control] = 0;
  view.regs[reg::status] = s.status;
  view.regs[reg::fault_code] = s.fault_code;
  view.regs[reg::move_count] = s.move_count;
  for (int i = 0; i < count; ++i) {
    const int a = address + i;
    if (a < reg::main_count) {
      out[i] = view.regs[a];
    } else if (a < reg::ident + 4) {
      const int k = 2 * (a - reg::ident);
      out[i] = static_cast<std::uint16_t>((static_cast<unsigned char>(ident_text[k]) << 8) |
                                          static_cast<unsigned char>(ident_text[k + 1]));
    } else {
      out[i] = firmware_version;
    }
  }
  return 0;
}

int SimAxis::write_registers(int address, int count, const std::uint16_t* values) {
  if (count < 1 || address < 0) return modbus_exception::illegal_address;
  for (int i = 0; i < count; ++i)
    if (!writable(address + i)) return modbus_exception::illegal_address;
  std::lock_guard lock(mutex_);
  const double now = clock_.now();
  settle_locked(now);
  if (address == reg::control) {  // CONTROL is followed by read-only STATUS: always alone
    const std::uint16_t code = values[0];
    if (code < 1 || code > 5) return modbus_exception::illegal_value;
    return command_locked(static_cast<ControlCode>(code), now);
  }
  Controller staged = ctl_;
  for (int i = 0; i < count; ++i) staged.regs[address + i] = values[i];
  if (get32(staged, reg::speed) == 0 || get32(staged, reg::accel) == 0)
    return modbus_exception::illegal_value;  // a zero speed or acceleration could never move
  std::copy(std::begin(staged.regs), std::end(staged.regs), std::begin(ctl_.regs));
  return 0;
}

}  // namespace gonio::sim
