// Family applied-motion (docs/devices/applied-motion.md): Applied Motion / MOONS' drives by the
// command opcode register. A move writes DI (the target, counts) and then the FP opcode; SKD stops,
// SK is the emergency stop; SH or FH homes; AX resets an alarm, ME enables the motor. The status
// and alarm words and the position come in one read. The map has no homed bit: the strategy knows
// the drive is homed once a homing it commanded has ended without an alarm, and takes a motor that
// turned disabled by itself (no MD sent, no alarm) for a power cycle: position and homing lost.
#include <cmath>
#include <cstdio>

#include "families.hpp"

namespace gonio::drivers::modbus {
namespace {

std::string hex(std::uint32_t value, int digits) {
  char buffer[16];
  std::snprintf(buffer, sizeof buffer, "0x%0*X", digits, static_cast<unsigned>(value));
  return buffer;
}

// The manual's numbering of a register (40001 + wire address), for messages an operator checks.
std::string holding(std::uint16_t address) { return std::to_string(40001 + static_cast<int>(address)); }

double max_of(const profile::Register& r) { return r.words == 1 ? 65535.0 : 4294967295.0; }

class AppliedMotion final : public ControllerFamily {
 public:
  AppliedMotion(const profile::ControllerProfile& p, profile::AppliedMotionMap map, const AxisScale& scale)
      : ControllerFamily(p),
        map_(std::move(map)),
        steps_per_radian_(scale.steps_per_radian()),
        angle_at_zero_(scale.home_position - static_cast<double>(map_.counts_at_home) / steps_per_radian_) {}

  double angle_at_zero() const override { return angle_at_zero_; }

  std::optional<std::string> check(const Motion& m) const override {
    const double ve = velocity_units(m.speed), ac = accel_units(m.acceleration);
    if (!whole(ve, 1, max_of(map_.velocity)))
      return "speed of " + number(m.speed) + " steps/s is VE = " + number(ve) + " (1/" +
             number(map_.velocity_units_per_rev) + " rev/s at " + number(map_.steps_per_rev) +
             " steps/rev): it must round to 1.." + number(max_of(map_.velocity));
    if (!whole(ac, 1, std::min(max_of(map_.accel), max_of(map_.decel))))
      return "acceleration of " + number(m.acceleration) + " steps/s^2 is AC = " + number(ac) + " (1/" +
             number(map_.accel_units_per_rev) + " rev/s^2): it must round to 1.." + number(max_of(map_.accel));
    if (!whole(m.window, 0, 2147483647.0))
      return "in_position_window of " + number(m.window) + " steps is out of range";
    return std::nullopt;
  }

  Result<ControllerIdentity> configure(const Wire& w, const Motion& m) override {
    // Nothing is written before the drive has shown it is the profile's.
    ControllerIdentity id;
    id.model = profile().name + " drive";
    if (map_.check_steps_per_rev) {
      auto half = w.link.read_registers(w.unit, map_.steps_per_rev_half->address, 1);
      if (!half) return not_this_family(half.error(), w, holding(map_.steps_per_rev_half->address));
      const std::int64_t drive = 2 * static_cast<std::int64_t>((*half)[0]);
      const auto expected = static_cast<std::int64_t>(std::llround(map_.steps_per_rev));
      if (drive != expected)
        return make_error(ErrorKind::protocol,
                          w.where + ": the drive's steps per revolution is " + std::to_string(drive) + " (" +
                              holding(map_.steps_per_rev_half->address) + " = " + std::to_string((*half)[0]) +
                              "), profile '" + profile().name + "' says " + std::to_string(expected) +
                              ": set the axis's overrides.settings.steps_per_rev = " + std::to_string(drive) +
                              " or the drive's electronic gearing (EG) to " + std::to_string(expected) +
                              "; another drive answering at this unit id reads differently too: check the unit");
      id.model += ", " + std::to_string(drive) + " steps/rev";
    }
    if (map_.expected_model_id || map_.expected_submodel_id) {
      auto ids = read_model_ids(w);
      if (!ids) return not_this_family(ids.error(), w, holding(map_.model_id->address));
      if (auto refusal = check_model_ids(w, ids->first, ids->second)) return *refusal;
      id.model += ", model id " + std::to_string(ids->first) + "." + std::to_string(ids->second);
    }
    auto block = w.link.read_registers(w.unit, map_.poll_block().start, map_.poll_block().count);
    if (!block) return not_this_family(block.error(), w, holding(map_.poll_block().start));
    auto decoded = decode_applied_motion_block(*block, map_, steps_per_radian_, angle_at_zero_);
    if (!decoded) return decoded.error();
    if (auto refusal = check_word_order(w, *decoded)) return *refusal;

    const auto ac = static_cast<std::uint32_t>(*whole(accel_units(m.acceleration), 1, 4294967295.0));
    const auto ve = static_cast<std::uint32_t>(*whole(velocity_units(m.speed), 1, 4294967295.0));
    if (auto st = write_value(w, map_.accel, ac); !st) return annotate(st.error());
    if (auto st = write_value(w, map_.decel, ac); !st) return annotate(st.error());
    if (auto st = write_value(w, map_.velocity, ve); !st) return annotate(st.error());
    if (auto st = opcode(w, map_.op.me, "motor enable (ME)"); !st) return st.error();
    enabled_expected_ = true;
    homed_ = homing_ = false;
    target_.reset();
    window_ = m.window;
    return id;
  }

  Result<DecodedStatus> read_status(const Wire& w) override {
    const auto poll = map_.poll_block();
    auto block = w.link.read_registers(w.unit, poll.start, poll.count);
    if (!block) return annotate(block.error());
    auto decoded = decode_applied_motion_block(*block, map_, steps_per_radian_, angle_at_zero_);
    if (!decoded) return decoded.error();
    DecodedStatus& d = *decoded;
    const bool enabled = (d.status_word & map_.bit.enabled) != 0;
    const std::uint32_t limits = map_.alarm_mask("cw_limit") | map_.alarm_mask("ccw_limit");
    if (enabled_expected_ && !enabled && d.alarm_word == 0) {
      // Disabled with no alarm and no MD from here: the drive was power-cycled (it powers up
      // disabled, power_up_enabled = false) and counts from 0 where it stands.
      d.rebooted = true;
      enabled_expected_ = false;
      homed_ = homing_ = false;
    }
    if (homing_ && !(d.status_word & (map_.bit.homing | map_.bit.moving))) {
      homing_ = false;
      homed_ = d.alarm_word == 0;
      target_.reset();
    }
    if (d.alarm_word & ~limits) homed_ = false;  // a stall or a fault: the position is not trusted
    // The drive's in-position bit, and the strategy's own window around the last target (the map
    // has no window register).
    if (target_ && d.state.in_position &&
        std::abs(static_cast<double>(d.position_steps) - static_cast<double>(*target_)) > window_ + 0.5)
      d.state.in_position = false;
    d.state.homed = homed_ && !d.rebooted;
    return decoded;
  }

  Status start_move(const Wire& w, std::int32_t counts) override {
    const auto words = encode_i32(counts, map_.word_order);
    if (auto st = w.link.write_registers(w.unit, map_.distance.address, words); !st) return annotate(st.error());
    if (auto st = opcode(w, map_.op.fp, "move (FP)"); !st) return st;
    target_ = counts;
    return ok_status();
  }

  Status home(const Wire& w) override {
    if (map_.homing == profile::AppliedMotionMap::Homing::seek_home) {
      const std::uint16_t parameters[2] = {static_cast<std::uint8_t>(map_.homing_input),
                                           static_cast<std::uint8_t>(map_.homing_condition)};
      if (auto st = w.link.write_registers(w.unit, map_.parameter.address, parameters); !st) return annotate(st.error());
      if (auto st = opcode(w, map_.op.sh, "home (SH)"); !st) return st;
    } else {
      const auto method = static_cast<std::uint16_t>(map_.homing_method);
      if (auto st = w.link.write_register(w.unit, map_.parameter.address, method); !st) return annotate(st.error());
      if (auto st = opcode(w, map_.op.fh, "home (FH)"); !st) return st;
    }
    homing_ = true;
    homed_ = false;
    return ok_status();
  }

  Status stop(const Wire& w) override { return opcode(w, map_.op.skd, "stop (SKD)"); }

  Status clear_alarm(const Wire& w) override {
    if (auto st = opcode(w, map_.op.ax, "alarm reset (AX)"); !st) return st;
    if (auto st = opcode(w, map_.op.me, "motor enable (ME)"); !st) return st;
    enabled_expected_ = true;
    return ok_status();
  }

  UrgentWrite emergency_stop_write() const override { return {map_.opcode, map_.op.sk}; }

  std::optional<DeviceError> refuse_move(const DecodedStatus& d, const std::string& where) const override {
    if (!d.alarm.empty()) {
      // The run's retry path: not_homed makes goniod reset the alarm and home before it moves.
      DeviceError e = make_error(ErrorKind::not_homed, "move_to on " + where + " refused: alarm " + d.alarm +
                                                           " is latched; it is reset (AX, ME) and the axis homed first");
      e.retryable = true;
      return e;
    }
    if (!(d.status_word & map_.bit.enabled))
      return make_error(ErrorKind::device_fault,
                        "move_to on " + where + " refused: the motor is disabled (MD, or the drive's enable input); "
                                                "clear_faults enables it (AX, ME)");
    return std::nullopt;
  }

 private:
  double velocity_units(double counts_per_s) const {
    return counts_per_s / map_.steps_per_rev * map_.velocity_units_per_rev;
  }
  double accel_units(double counts_per_s2) const {
    return counts_per_s2 / map_.steps_per_rev * map_.accel_units_per_rev;
  }

  Status write_value(const Wire& w, const profile::Register& r, std::uint32_t value) {
    if (r.words == 1) return w.link.write_register(w.unit, r.address, static_cast<std::uint16_t>(value));
    const auto words = encode_u32(value, map_.word_order);
    return w.link.write_registers(w.unit, r.address, words);
  }

  Status opcode(const Wire& w, std::uint16_t code, const char* what) {
    auto st = w.link.write_register(w.unit, map_.opcode, code);
    if (!st) {
      DeviceError e = annotate(st.error());
      e.message = std::string(what) + " on " + w.where + ": " + e.message;
      return e;
    }
    return ok_status();
  }

  // An exception reply named as the profile names its code (11h: not readable, ...).
  DeviceError annotate(DeviceError e) const {
    if (e.kind != ErrorKind::exception) return e;
    for (const auto& [name, code] : profile().exceptions)
      if (code == e.native_code) {
        e.message += " (" + hex(static_cast<std::uint32_t>(code), 2) + ": " + name + ")";
        break;
      }
    return e;
  }

  DeviceError not_this_family(DeviceError e, const Wire& w, const std::string& reg) const {
    e = annotate(std::move(e));
    if (e.kind == ErrorKind::exception)
      e.message += "; " + w.where + " refused to read " + reg + ": it does not speak profile '" + profile().name +
                   "': check the axis's profile and unit id";
    return e;
  }

  Result<std::pair<std::int64_t, std::int64_t>> read_model_ids(const Wire& w) {
    const profile::Register model = *map_.model_id, sub = *map_.submodel_id;
    if (sub.address == model.address + 1) {
      auto both = w.link.read_registers(w.unit, model.address, 2);
      if (!both) return both.error();
      return std::pair<std::int64_t, std::int64_t>{(*both)[0], (*both)[1]};
    }
    auto a = w.link.read_registers(w.unit, model.address, 1);
    if (!a) return a.error();
    auto b = w.link.read_registers(w.unit, sub.address, 1);
    if (!b) return b.error();
    return std::pair<std::int64_t, std::int64_t>{(*a)[0], (*b)[0]};
  }

  std::optional<DeviceError> check_model_ids(const Wire& w, std::int64_t model, std::int64_t sub) const {
    const bool model_ok = !map_.expected_model_id || *map_.expected_model_id == model;
    const bool sub_ok = !map_.expected_submodel_id || *map_.expected_submodel_id == sub;
    if (model_ok && sub_ok) return std::nullopt;
    const std::string read = "model id " + std::to_string(model) + ", sub-model " + std::to_string(sub) + " (" +
                             holding(map_.model_id->address) + ", " + holding(map_.submodel_id->address) + ")";
    // The drive holds the pair as one 32-bit value: in the other word order the two swap places.
    if (map_.expected_model_id && map_.expected_submodel_id && *map_.expected_model_id == sub &&
        *map_.expected_submodel_id == model && model != sub)
      return make_error(ErrorKind::protocol,
                        w.where + " reads " + read + ": the two swapped, so the drive's word order (SCL PR) is not "
                                  "the profile's word_order = \"" + to_string(map_.word_order) +
                                  "\": set the axis's word_order = \"" +
                                  to_string(map_.word_order == WordOrder::high_first ? WordOrder::low_first
                                                                                      : WordOrder::high_first) +
                                  "\", or the drive's PR to " + (map_.word_order == WordOrder::high_first ? "5" : "133"));
    return make_error(ErrorKind::protocol,
                      w.where + " reads " + read + ", profile '" + profile().name + "' expects model id " +
                          (map_.expected_model_id ? std::to_string(*map_.expected_model_id) : "any") + ", sub-model " +
                          (map_.expected_submodel_id ? std::to_string(*map_.expected_submodel_id) : "any") +
                          ": another drive answers at this unit id, or the profile is not this drive's: check the "
                          "unit id and the axis's profile (settings.model_id, submodel_id)");
  }

  // A 32-bit status or alarm word read in the wrong word order shows bits the map does not name.
  std::optional<DeviceError> check_word_order(const Wire& w, const DecodedStatus& d) const {
    const bool wide = map_.status.words == 2 || map_.alarm.words == 2;
    if (!wide) return std::nullopt;  // 16-bit words: the order cannot show here
    const std::uint32_t stray_status = map_.status.words == 2 ? d.status_word & ~map_.defined_status_bits : 0;
    const std::uint32_t stray_alarm = map_.alarm.words == 2 ? d.alarm_word & ~map_.defined_alarm_bits : 0;
    if (!stray_status && !stray_alarm) return std::nullopt;
    return make_error(ErrorKind::protocol,
                      w.where + " reads status " + hex(d.status_word, 8) + " and alarm " + hex(d.alarm_word, 8) +
                          ", with bits profile '" + profile().name + "' does not name (status " + hex(stray_status, 8) +
                          ", alarm " + hex(stray_alarm, 8) + "): the drive's word order (SCL PR) is likely not the "
                          "profile's word_order = \"" + to_string(map_.word_order) +
                          "\"; check PR on the drive (5: high_first, 133: low_first) and the axis's word_order");
  }

  const profile::AppliedMotionMap map_;
  const double steps_per_radian_;
  const double angle_at_zero_;
  // The strategy's knowledge of the drive (ModbusAxis's mutex guards it).
  bool enabled_expected_ = false;  // ME sent since the last configure or reboot
  bool homing_ = false;            // a homing was commanded and has not ended
  bool homed_ = false;
  std::optional<std::int32_t> target_;  // the last FP target
  double window_ = 0;                   // counts
};

}  // namespace

std::unique_ptr<ControllerFamily> make_applied_motion(const profile::ControllerProfile& p, const AxisScale& scale) {
  return std::make_unique<AppliedMotion>(p, checked_map(p, profile::applied_motion_map(p)), scale);
}

}  // namespace gonio::drivers::modbus
