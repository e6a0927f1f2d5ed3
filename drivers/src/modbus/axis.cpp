#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <mutex>
#include <numbers>
#include <stdexcept>

#include "gonio/drivers/modbus_axis.hpp"

#include "families.hpp"

namespace gonio::drivers::modbus {

namespace {

std::string degrees(double radians) {
  char buffer[48];
  std::snprintf(buffer, sizeof buffer, "%.6g deg", radians * 180.0 / std::numbers::pi);
  return buffer;
}

constexpr double kInt32Min = static_cast<double>(std::numeric_limits<std::int32_t>::min());
constexpr double kInt32Max = static_cast<double>(std::numeric_limits<std::int32_t>::max());

std::string link_name(const std::shared_ptr<ModbusLink>& link) { return link ? link->name() : "no link"; }

std::unique_ptr<ControllerFamily> checked_family(const profile::ControllerProfile& p, const AxisScale& scale) {
  if (auto why = scale.validate()) throw std::invalid_argument("ModbusAxis: " + *why);
  return make_family(p, scale);
}

}  // namespace

std::string ControllerIdentity::firmware_text() const {
  char buffer[16];
  std::snprintf(buffer, sizeof buffer, "%u.%02u", static_cast<unsigned>(firmware / 100),
                static_cast<unsigned>(firmware % 100));
  return buffer;
}

ModbusAxis::ModbusAxis(std::shared_ptr<ModbusLink> link, int unit, const profile::ControllerProfile& profile,
                       AxisScale scale)
    : link_(std::move(link)),
      unit_(unit),
      scale_(scale),
      where_("unit " + std::to_string(unit) + " (" + link_name(link_) + ")"),
      family_(checked_family(profile, scale_)),
      steps_per_radian_(scale_.steps_per_radian()),
      angle_at_zero_(family_->angle_at_zero()) {}

std::string ModbusAxis::where() const { return where_; }

std::int32_t ModbusAxis::counts_of(double angle) const {
  return static_cast<std::int32_t>(
      std::clamp<long long>(std::llround((angle - angle_at_zero_) * steps_per_radian_),
                            std::numeric_limits<std::int32_t>::min(), std::numeric_limits<std::int32_t>::max()));
}

std::optional<std::string> ModbusAxis::validate(const AxisSettings& s) const {
  const double spr = steps_per_radian_;
  if (!(s.speed > 0.0) || !std::isfinite(s.speed))
    return "speed must be positive, got " + std::to_string(s.speed) + " rad/s";
  if (!(s.acceleration > 0.0) || !std::isfinite(s.acceleration))
    return "acceleration must be positive, got " + std::to_string(s.acceleration) + " rad/s^2";
  if (!std::isfinite(s.soft_min) || !std::isfinite(s.soft_max) || !(s.soft_min < s.soft_max)) {
    return "soft limits must be finite with min < max, got [" + degrees(s.soft_min) + ", " +
           degrees(s.soft_max) + "]";
  }
  if (!whole((s.soft_min - angle_at_zero_) * spr, kInt32Min, kInt32Max) ||
      !whole((s.soft_max - angle_at_zero_) * spr, kInt32Min, kInt32Max)) {
    return "soft limits exceed the controller's 32-bit step range";
  }
  if (!(s.backlash >= 0.0) || !whole(s.backlash * spr, 0, 1e9) ||
      s.backlash >= s.soft_max - s.soft_min) {
    return "backlash must be >= 0 and smaller than the soft-limit span, got " +
           degrees(s.backlash);
  }
  if (s.backlash_side != 1 && s.backlash_side != -1) {
    return "backlash_side must be +1 (approach from below) or -1 (from above), got " +
           std::to_string(s.backlash_side);
  }
  if (!(s.in_position_window >= 0.0) || !std::isfinite(s.in_position_window))
    return "in_position_window must be >= 0, got " + degrees(s.in_position_window);
  return family_->check({s.speed * spr, s.acceleration * spr, s.in_position_window * spr});
}

MovePlan ModbusAxis::plan_move(std::int32_t from, std::int32_t target, std::int32_t backlash,
                               int side, std::int32_t soft_min, std::int32_t soft_max) {
  MovePlan plan;
  plan.target = target;
  // Arriving moving up is arriving from below: right for side +1 when from < target.
  const bool wrong_side = side > 0 ? from > target : from < target;
  if (backlash <= 0 || !wrong_side) return plan;
  const std::int64_t take = static_cast<std::int64_t>(target) -
                            static_cast<std::int64_t>(side) * backlash;
  const auto clamped = static_cast<std::int32_t>(std::clamp<std::int64_t>(take, soft_min, soft_max));
  if (clamped != target) plan.take_up = clamped;  // at a limit there is no room: one leg only
  return plan;
}

Status ModbusAxis::configure(const AxisSettings& settings) {
  std::lock_guard lock(mutex_);
  if (!link_) return make_error(ErrorKind::invalid_argument, "ModbusAxis has no link");
  if (estopped_.load()) return estop_refusal("configure");
  if (auto why = validate(settings)) {
    return make_error(ErrorKind::invalid_argument,
                      "axis settings for " + where() + ": " + *why + "; fix the rig file");
  }
  const double spr = steps_per_radian_;
  auto id = family_->configure(wire(), {settings.speed * spr, settings.acceleration * spr,
                                        settings.in_position_window * spr});
  if (!id) return id.error();
  identity_ = *id;
  settings_ = settings;
  // Limits rounded inward so that no commanded step lies outside them.
  soft_min_steps_ = static_cast<std::int32_t>(std::ceil((settings.soft_min - angle_at_zero_) * spr));
  soft_max_steps_ = static_cast<std::int32_t>(std::floor((settings.soft_max - angle_at_zero_) * spr));
  backlash_steps_ = static_cast<std::int32_t>(std::lround(settings.backlash * spr));
  leg_ = Leg::idle;
  configured_ = true;
  return ok_status();
}

Result<DecodedStatus> ModbusAxis::read_status() {
  auto decoded = family_->read_status(wire());
  if (decoded) last_ = *decoded;
  return decoded;
}

Status ModbusAxis::start_leg(std::int32_t steps) {
  if (auto st = family_->start_move(wire(), steps); !st) return st;
  ++legs_started_;
  return ok_status();
}

Status ModbusAxis::move_to(double target) {
  std::lock_guard lock(mutex_);
  if (estopped_.load()) return estop_refusal("move_to");
  if (!configured_) {
    return make_error(ErrorKind::invalid_argument,
                      "move_to on " + where() + " before configure(): configure the axis first");
  }
  if (!std::isfinite(target) || target < settings_.soft_min || target > settings_.soft_max) {
    return make_error(ErrorKind::invalid_argument,
                      "move_to(" + degrees(target) + ") on " + where() +
                          " refused: outside the soft limits [" + degrees(settings_.soft_min) +
                          ", " + degrees(settings_.soft_max) + "]; choose a target inside them");
  }
  const auto steps = std::clamp(counts_of(target), soft_min_steps_, soft_max_steps_);

  auto decoded = read_status();
  if (!decoded) return decoded.error();
  if (auto refusal = family_->refuse_move(*decoded, where())) return *refusal;
  // A controller that lost its homing (power cycle, reboot) has no trusted position: no motion
  // until it is homed again.
  if (settings_.require_homed && !decoded->state.homed) {
    DeviceError e = make_error(ErrorKind::not_homed,
                               "move_to on " + where() +
                                   " refused: the controller is not homed (power cycle or reboot?); home it first");
    e.retryable = true;  // after homing
    return e;
  }

  const MovePlan plan = plan_move(decoded->position_steps, steps, backlash_steps_,
                                  settings_.backlash_side, soft_min_steps_, soft_max_steps_);
  leg_ = Leg::idle;
  final_target_ = plan.target;
  if (auto st = start_leg(plan.take_up.value_or(plan.target)); !st) {
    // An emergency stop came while this move was under way: the link refused its writes.
    if (estopped_.load()) return estop_refusal("move_to");
    return st;
  }
  leg_ = plan.take_up ? Leg::take_up : Leg::final;
  return ok_status();
}

Result<AxisState> ModbusAxis::poll() {
  std::lock_guard lock(mutex_);
  if (estopped_.load()) leg_ = Leg::idle;  // the stop voided the rest of the sequence
  auto decoded = read_status();
  if (!decoded) {
    last_.state.faults.communication = true;
    return decoded.error();
  }
  DecodedStatus d = *decoded;
  const bool alarm = !d.alarm.empty();
  if (leg_ != Leg::idle) {
    const bool faulted = d.state.faults.any() || d.fault_latched || d.rebooted || alarm;
    // The controller sets `moving` before it acknowledges the move's command, so a stopped axis
    // after a leg was commanded has finished that leg. The take-up leg only has to be passed:
    // with the play on the other side the encoder may read up to one backlash off its target
    // there, so its in-position bit is not required; the final leg must be in position.
    const bool arrived =
        !d.state.moving && (leg_ == Leg::take_up || d.state.in_position);
    if (faulted) {
      leg_ = Leg::idle;  // the controller stopped the axis; the rest of the sequence is void
    } else if (arrived && leg_ == Leg::take_up) {
      if (auto st = start_leg(final_target_); !st) {
        leg_ = Leg::idle;
        // An emergency stop came between the read and this leg, which the link refused: the
        // state read is the answer (the stop has stopped the axis or is about to).
        if (!estopped_.load()) return st.error();
        d.state.legs_started = legs_started_;
        last_ = d;
        return d.state;
      }
      leg_ = Leg::final;
      d.state.moving = true;
      d.state.in_position = false;
    } else if (arrived) {
      leg_ = Leg::idle;
    } else {
      // Still on its way (or settling): the move is not over until the final leg is in position.
      d.state.moving = true;
      d.state.in_position = false;
    }
  }
  d.state.legs_started = legs_started_;
  last_ = d;
  if (alarm) {
    DeviceError e = make_error(
        ErrorKind::device_fault,
        "alarm on " + where() + ": " + d.alarm + " (alarm word 0x" + [&] {
          char hex[16];
          std::snprintf(hex, sizeof hex, "%04X", static_cast<unsigned>(d.alarm_word));
          return std::string(hex);
        }() + ", profile '" + profile().name + "'); " +
            (d.alarm_fatal ? "the drive needs attention: remove the cause, then resume (goniod resets the alarm and "
                             "homes the axis again)"
                           : "goniod resets the alarm, homes the axis again and retries"));
    e.retryable = !d.alarm_fatal;
    return e;
  }
  return d.state;
}

Status ModbusAxis::home() {
  std::lock_guard lock(mutex_);
  if (estopped_.load()) return estop_refusal("home");
  leg_ = Leg::idle;
  auto st = family_->home(wire());
  if (!st && estopped_.load()) return estop_refusal("home");
  return st;
}

DeviceError ModbusAxis::estop_refusal(const char* what) const {
  return make_error(ErrorKind::device_fault,
                    std::string(what) + " on " + where() +
                        " refused: an emergency stop holds this axis until it is released (resume the run)");
}

void ModbusAxis::release_emergency_stop() {
  // Not on the stop's path, so it may wait for a poll: no leg planned before the stop survives.
  std::lock_guard lock(mutex_);
  leg_ = Leg::idle;
  if (link_) link_->release_writes(unit_);
  estopped_.store(false);
}

Status ModbusAxis::stop() {
  std::lock_guard lock(mutex_);
  leg_ = Leg::idle;
  auto st = family_->stop(wire());
  if (!st && estopped_.load()) return estop_refusal("stop");
  return st;
}

void ModbusAxis::hold_for_emergency_stop() {
  estopped_.store(true);
  if (link_) link_->hold_writes(unit_);
}

Status ModbusAxis::emergency_stop() {
  if (!link_) {
    return make_error(ErrorKind::invalid_argument,
                      "emergency stop on " + where() +
                          " NOT sent: the axis has no link; stop it by hand");
  }
  // No lock: the hold goes first, so a leg or a move racing this on another thread either went
  // out before the stop's write (which stops it) or is refused by the link; a poll in progress
  // sees estopped_ and voids its sequence.
  hold_for_emergency_stop();
  const UrgentWrite stop = family_->emergency_stop_write();
  auto st = link_->write_register_urgent(unit_, stop.address, stop.value);
  if (!st) {
    DeviceError e = st.error();
    e.message = "emergency stop on " + where() + " NOT confirmed by the controller: " +
                e.message +
                "; stop this axis by hand (its controller's stop input or power), then check the link";
    return e;
  }
  return ok_status();
}

Status ModbusAxis::clear_faults() {
  std::lock_guard lock(mutex_);
  auto st = family_->clear_alarm(wire());
  if (!st && estopped_.load()) return estop_refusal("clear_faults");
  return st;
}

}  // namespace gonio::drivers::modbus
