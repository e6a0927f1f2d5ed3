// The register front ends of gonio-sim's axis twins (front_end.hpp): gonio-default
// (docs/devices/gonio-default.md) and applied-motion (docs/devices/applied-motion.md). Every
// address, bit and code comes from the axis's profile.
#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <optional>
#include <stdexcept>

#include "front_end.hpp"
#include "gonio/profile/families.hpp"

namespace gonio::sim {
namespace {

namespace gpr = gonio::profile;

constexpr double position_slack = 1e-9;  // as axis_model.cpp: far below a step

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

template <typename Map>
Map checked(const gpr::ControllerProfile& p, gpr::MapOrProblem<Map> map) {
  if (const auto* problem = std::get_if<gpr::ProfileProblem>(&map))
    throw std::invalid_argument("profile '" + p.name + "': " + problem->section +
                                (problem->key.empty() ? "" : "." + problem->key) + ": " + problem->what);
  return std::get<Map>(std::move(map));
}

// The register file: one word per address up to the profile's last register.
std::size_t table_size(const gpr::ControllerProfile& p) {
  std::size_t size = 0;
  for (const auto& [key, r] : p.registers) {
    (void)key;
    size = std::max<std::size_t>(size, static_cast<std::size_t>(r.address) + r.words);
  }
  return size;
}

// Whether every address of [address, address + count) belongs to a register of the profile.
bool all_named(const gpr::ControllerProfile& p, int address, int count) {
  for (int a = address; a < address + count; ++a) {
    bool named = false;
    for (const auto& [key, r] : p.registers) {
      (void)key;
      if (a >= r.address && a < r.address + r.words) {
        named = true;
        break;
      }
    }
    if (!named) return false;
  }
  return true;
}

bool overlaps(int address, int count, const gpr::Register& r) {
  return address < r.address + r.words && address + count > r.address;
}

// 32-bit values in the registers, in the profile's word order.
struct Words {
  gpr::WordOrder order;
  std::uint32_t get(const std::vector<std::uint16_t>& regs, int address) const {
    const std::uint32_t first = regs[address], second = regs[address + 1];
    return order == gpr::WordOrder::high_first ? (first << 16) | second : (second << 16) | first;
  }
  void set(std::vector<std::uint16_t>& regs, int address, std::uint32_t value) const {
    const auto high = static_cast<std::uint16_t>(value >> 16);
    const auto low = static_cast<std::uint16_t>(value & 0xffffu);
    regs[address] = order == gpr::WordOrder::high_first ? high : low;
    regs[address + 1] = order == gpr::WordOrder::high_first ? low : high;
  }
  std::uint32_t get(const std::vector<std::uint16_t>& regs, const gpr::Register& r) const {
    return r.words == 1 ? regs[r.address] : get(regs, r.address);
  }
  void set(std::vector<std::uint16_t>& regs, const gpr::Register& r, std::uint32_t value) const {
    if (r.words == 1) regs[r.address] = static_cast<std::uint16_t>(value);
    else set(regs, r.address, value);
  }
};

// ---- gonio-default ----------------------------------------------------------------------

class GonioDefaultFrontEnd final : public FrontEnd {
 public:
  GonioDefaultFrontEnd(const SimAxisConfig& config, gpr::GonioDefaultMap map)
      : config_(config), m_(std::move(map)), words_{m_.word_order}, size_(table_size(config.profile)) {}

  std::size_t register_count() const override { return size_; }

  void power_up(SimAxis::Controller& c) const override {
    const double spd = config_.steps_per_degree;
    words_.set(c.regs, m_.target, static_cast<std::uint32_t>(clamp_i32((c.physical_target - c.origin) * spd)));
    words_.set(c.regs, m_.speed, clamp_u32(config_.speed * spd));
    words_.set(c.regs, m_.acceleration, clamp_u32(config_.acceleration * spd));
    words_.set(c.regs, m_.home_offset, static_cast<std::uint32_t>(clamp_i32(config_.home_position * spd)));
    c.regs[m_.window] = clamp_u16(config_.in_position_window * spd);
  }

  SimAxis::Limits limits(const SimAxis::Controller& c) const override {
    const double spd = config_.steps_per_degree;
    const double accel = words_.get(c.regs, m_.acceleration) / spd;
    return {words_.get(c.regs, m_.speed) / spd, accel, accel};  // ACCEL is also the deceleration
  }
  double window(const SimAxis::Controller& c) const override { return c.regs[m_.window] / config_.steps_per_degree; }
  double home_reading(const SimAxis::Controller& c) const override {
    return static_cast<std::int32_t>(words_.get(c.regs, m_.home_offset)) / config_.steps_per_degree;
  }
  void homed(SimAxis::Controller& c) const override {
    words_.set(c.regs, m_.target, words_.get(c.regs, m_.home_offset));
  }

  void decorate(const SimAxis::Controller& c, SimAxisState& s) const override {
    const auto& bit = m_.bit;
    std::uint32_t status = 0;
    if (c.stall) status |= bit.stall;
    if (c.limit_low) status |= bit.limit_low;
    if (c.limit_high) status |= bit.limit_high;
    if (s.moving) status |= bit.moving;
    if (s.in_position) status |= bit.in_position;
    if (c.homed) status |= bit.homed;
    if (s.motor <= config_.hard_min + position_slack) status |= bit.limit_low;
    if (s.motor >= config_.hard_max - position_slack) status |= bit.limit_high;
    if (std::abs(s.load - config_.home_position) <= 0.5 * config_.home_switch_width + position_slack)
      status |= bit.home_switch;
    if (c.latched()) status |= bit.fault_latched;
    if (c.rebooted) status |= bit.rebooted;
    s.status = status;
    using Cause = SimAxis::Controller::Cause;
    switch (c.first_fault) {
      case Cause::none: s.fault_code = 0; break;
      case Cause::stall: s.fault_code = m_.fault.stall; break;
      case Cause::following_error: s.fault_code = m_.fault.following_error; break;
      case Cause::limit_low: s.fault_code = m_.fault.limit_low; break;
      case Cause::limit_high: s.fault_code = m_.fault.limit_high; break;
      case Cause::rebooted: s.fault_code = m_.fault.rebooted; break;
    }
  }

  int read(SimAxis& a, double now, int address, int count, std::uint16_t* out) override {
    if (count < 1 || address < 0 || !all_named(config_.profile, address, count)) return m_.exception.illegal_address;
    SimAxis::Controller& c = ctl(a);
    const SimAxisState s = evaluate(a, c, now);
    std::vector<std::uint16_t> view = c.regs;
    if (overlaps(address, count, {m_.position, 2}))
      words_.set(view, m_.position,
                 static_cast<std::uint32_t>(clamp_i32(encoder_reading(a, s) * config_.steps_per_degree)));
    view[m_.control] = 0;
    view[m_.status] = static_cast<std::uint16_t>(s.status);
    view[m_.fault_code] = s.fault_code;
    view[m_.move_count] = s.move_count;
    const std::string& model = m_.model;
    for (int i = 0; i < m_.ident_registers; ++i) {
      const auto at = static_cast<std::size_t>(2 * i);
      const auto high = at < model.size() ? static_cast<unsigned char>(model[at]) : 0u;
      const auto low = at + 1 < model.size() ? static_cast<unsigned char>(model[at + 1]) : 0u;
      view[m_.ident + i] = static_cast<std::uint16_t>((high << 8) | low);
    }
    view[m_.firmware] = m_.firmware_version;
    std::copy(view.begin() + address, view.begin() + address + count, out);
    return 0;
  }

  int write(SimAxis& a, double now, int address, int count, const std::uint16_t* values) override {
    if (count < 1 || address < 0) return m_.exception.illegal_address;
    for (int i = 0; i < count; ++i)
      if (!writable(address + i)) return m_.exception.illegal_address;
    SimAxis::Controller& c = ctl(a);
    if (address == m_.control) {  // CONTROL is followed by read-only STATUS: always alone
      const std::uint16_t code = values[0];
      const auto& k = m_.code;
      if (code == k.move) return command(a, now, ControlCode::move);
      if (code == k.home) return command(a, now, ControlCode::home);
      if (code == k.stop) return command(a, now, ControlCode::stop);
      if (code == k.clear_faults) return command(a, now, ControlCode::clear_faults);
      if (code == k.emergency_stop) return command(a, now, ControlCode::estop);
      return m_.exception.illegal_value;
    }
    std::vector<std::uint16_t> staged = c.regs;
    for (int i = 0; i < count; ++i) staged[address + i] = values[i];
    if (words_.get(staged, m_.speed) == 0 || words_.get(staged, m_.acceleration) == 0)
      return m_.exception.illegal_value;  // a zero speed or acceleration could never move
    c.regs = std::move(staged);
    return 0;
  }

  int control(SimAxis& a, double now, ControlCode code) override { return command(a, now, code); }

  int move_to(SimAxis& a, double now, double target_deg) override {
    SimAxis::Controller& c = ctl(a);
    if (c.latched() || c.homing) return m_.exception.busy;
    words_.set(c.regs, m_.target, static_cast<std::uint32_t>(clamp_i32(target_deg * config_.steps_per_degree)));
    return command(a, now, ControlCode::move);
  }

  int too_many_registers() const override { return m_.exception.illegal_value; }
  bool knows_alarm(std::string_view) const override { return false; }
  bool alarm_disables(std::string_view) const override { return false; }

 private:
  bool writable(int address) const {
    auto in = [&](std::uint16_t start, int words) { return address >= start && address < start + words; };
    return in(m_.control, 1) || in(m_.target, 2) || in(m_.speed, 2) || in(m_.acceleration, 2) ||
           in(m_.home_offset, 2) || in(m_.window, 1);
  }

  int command(SimAxis& a, double now, ControlCode code) {
    SimAxis::Controller& c = ctl(a);
    const double spd = config_.steps_per_degree;
    switch (code) {
      case ControlCode::move: {
        if (c.latched() || c.homing) return m_.exception.busy;
        const double target = static_cast<std::int32_t>(words_.get(c.regs, m_.target)) / spd;  // controller degrees
        begin_move(a, now, target, limits(c));
        return 0;
      }
      case ControlCode::home:
        if (c.latched() || c.homing) return m_.exception.busy;
        begin_home(a, now, home_reading(c), limits(c));
        return 0;
      case ControlCode::stop:
        decelerate(a, now, limits(c).decel);
        return 0;
      case ControlCode::clear_faults:
        clear_faults(a);
        return 0;
      case ControlCode::estop:
        halt(a, now);
        return 0;
    }
    return m_.exception.illegal_value;
  }

  const SimAxisConfig& config_;
  const gpr::GonioDefaultMap m_;
  const Words words_;
  const std::size_t size_;
};

// ---- applied-motion ---------------------------------------------------------------------

class AppliedMotionFrontEnd final : public FrontEnd {
 public:
  AppliedMotionFrontEnd(const SimAxisConfig& config, gpr::AppliedMotionMap map)
      : config_(config), m_(std::move(map)), words_{m_.word_order}, size_(table_size(config.profile)) {
    const gpr::ControllerProfile& p = config.profile;
    for (const char* key : {"accel", "decel", "velocity", "distance", "opcode", "parameter", "jog_accel", "jog_decel",
                            "jog_speed", "running_current", "idle_current"})
      if (const gpr::Register* r = p.find_register(key)) writable_.push_back(*r);
    for (const char* key : {"encoder_position", "position_command", "actual_velocity", "target_velocity",
                            "temperature", "bus_voltage", "position_error", "input_status", "jog_accel",
                            "jog_decel", "jog_speed"})
      optional_[key] = p.find_register(key) ? std::optional<gpr::Register>(*p.find_register(key)) : std::nullopt;
  }

  std::size_t register_count() const override { return size_; }

  // Counts per second of a VE value, and per second squared of an AC or DE value.
  double counts_per_s(std::uint32_t ve) const { return ve / m_.velocity_units_per_rev * m_.steps_per_rev; }
  double counts_per_s2(std::uint32_t ac) const { return ac / m_.accel_units_per_rev * m_.steps_per_rev; }
  double deg(double counts) const { return counts / config_.steps_per_degree; }

  void power_up(SimAxis::Controller& c) const override {
    const double spd = config_.steps_per_degree;
    const std::uint32_t ve = std::max<std::uint32_t>(
        1, clamp_u32(config_.speed * spd / m_.steps_per_rev * m_.velocity_units_per_rev));
    const std::uint32_t ac = std::max<std::uint32_t>(
        1, clamp_u32(config_.acceleration * spd / m_.steps_per_rev * m_.accel_units_per_rev));
    words_.set(c.regs, m_.velocity, ve);
    words_.set(c.regs, m_.accel, ac);
    words_.set(c.regs, m_.decel, ac);
    words_.set(c.regs, m_.distance, 0);
    if (const auto& js = optional_.at("jog_speed")) words_.set(c.regs, *js, ve);
    if (const auto& ja = optional_.at("jog_accel")) words_.set(c.regs, *ja, ac);
    if (const auto& jl = optional_.at("jog_decel")) words_.set(c.regs, *jl, ac);
    if (m_.steps_per_rev_half)
      c.regs[m_.steps_per_rev_half->address] = clamp_u16(std::round(m_.steps_per_rev / 2));
    // The drive holds model and sub-model as one 32-bit value: in its word order (!).
    if (m_.model_id && m_.submodel_id) {
      const auto model = static_cast<std::uint16_t>(std::max<std::int64_t>(0, config_.profile.integer("model_id").value_or(0)));
      const auto sub = static_cast<std::uint16_t>(std::max<std::int64_t>(0, config_.profile.integer("submodel_id").value_or(0)));
      const bool high_first = m_.word_order == gpr::WordOrder::high_first;
      c.regs[m_.model_id->address] = high_first ? model : sub;
      c.regs[m_.submodel_id->address] = high_first ? sub : model;
    }
    c.enabled = m_.power_up_enabled;
  }

  SimAxis::Limits limits(const SimAxis::Controller& c) const override {
    return {deg(counts_per_s(words_.get(c.regs, m_.velocity))), deg(counts_per_s2(words_.get(c.regs, m_.accel))),
            deg(counts_per_s2(words_.get(c.regs, m_.decel)))};
  }
  SimAxis::Limits jog_limits(const SimAxis::Controller& c) const {
    SimAxis::Limits l = limits(c);
    if (const auto& js = optional_.at("jog_speed")) l.speed = deg(counts_per_s(std::max<std::uint32_t>(1, words_.get(c.regs, *js))));
    if (const auto& ja = optional_.at("jog_accel")) l.accel = deg(counts_per_s2(std::max<std::uint32_t>(1, words_.get(c.regs, *ja))));
    if (const auto& jl = optional_.at("jog_decel")) l.decel = deg(counts_per_s2(std::max<std::uint32_t>(1, words_.get(c.regs, *jl))));
    return l;
  }
  double window(const SimAxis::Controller&) const override { return config_.in_position_window; }
  void faulted(SimAxis::Controller& c) const override {
    if (disabling(c)) c.enabled = false;  // the drive faults: its motor is off until AX and ME
  }
  double home_reading(const SimAxis::Controller&) const override { return deg(static_cast<double>(m_.counts_at_home)); }

  void decorate(const SimAxis::Controller& c, SimAxisState& s) const override {
    std::uint32_t alarm = 0;
    for (const std::string& key : c.alarms) alarm |= m_.alarm_mask(key);
    if (c.stall) alarm |= m_.alarm_mask("position_error_limit");
    const bool low = c.limit_low || s.motor <= config_.hard_min + position_slack;
    const bool high = c.limit_high || s.motor >= config_.hard_max - position_slack;
    if (high) alarm |= m_.alarm_mask(m_.cw_is_positive ? "cw_limit" : "ccw_limit");
    if (low) alarm |= m_.alarm_mask(m_.cw_is_positive ? "ccw_limit" : "cw_limit");
    // The drive's position is the motor's step count: in position when the motor is on target.
    s.in_position = !s.moving && !c.homing && std::abs(s.motor - c.physical_target) <= config_.in_position_window + position_slack;
    std::uint32_t status = 0;
    const auto& bit = m_.bit;
    if (c.enabled) status |= bit.enabled;
    if (disabling(c)) status |= bit.fault;
    if (s.in_position) status |= bit.in_position;
    if (s.moving) status |= bit.moving;
    if (c.stopping && s.moving) status |= bit.stopping;
    if (alarm) status |= bit.alarm;
    if (c.homing) status |= bit.homing;
    if (const auto jogging = config_.profile.status_bit("jogging"); jogging && c.jogging && s.moving)
      status |= 1u << *jogging;
    s.status = status;
    s.alarm = alarm;
    s.fault_code = 0;
  }

  int read(SimAxis& a, double now, int address, int count, std::uint16_t* out) override {
    if (count < 1) return m_.exception.illegal_value;
    if (count > m_.max_registers) return m_.exception.too_many_registers;
    // The drive's register space is one block (40001 up to its last register); the manual lists
    // the registers it documents, with gaps (40003) that the poll's one read of 40001-40008 spans.
    // Those read 0 (!); past the last register is exception 02.
    if (address < 0 || static_cast<std::size_t>(address + count) > size_) return m_.exception.illegal_address;
    SimAxis::Controller& c = ctl(a);
    const SimAxisState s = evaluate(a, c, now);
    const double spd = config_.steps_per_degree;
    std::vector<std::uint16_t> view = c.regs;
    words_.set(view, m_.alarm, s.alarm);
    words_.set(view, m_.status, s.status);
    const double motor = s.motor - c.origin;
    words_.set(view, m_.position, static_cast<std::uint32_t>(clamp_i32(motor * spd)));
    view[m_.opcode] = 0;
    auto put = [&](const char* key, double value, bool is_signed) {
      const auto& r = optional_.at(key);
      if (!r) return;
      const std::uint32_t word = is_signed ? static_cast<std::uint32_t>(clamp_i32(value)) : clamp_u32(std::max(0.0, value));
      if (r->words == 1) view[r->address] = static_cast<std::uint16_t>(is_signed ? static_cast<std::uint16_t>(word & 0xffffu) : std::min<std::uint32_t>(word, 65535));
      else words_.set(view, r->address, word);
    };
    if (const auto& e = optional_.at("encoder_position"); e && overlaps(address, count, *e))
      put("encoder_position", encoder_reading(a, s) * spd, true);
    put("position_command", (c.physical_target - c.origin) * spd, true);
    put("actual_velocity", std::abs(s.velocity) * spd / m_.steps_per_rev * m_.velocity_units_per_rev, false);
    put("target_velocity", words_.get(c.regs, m_.velocity), false);
    put("temperature", 350, false);  // 35.0 degC (!): the twin has no thermal model
    put("bus_voltage", 480, false);  // 48.0 V (!)
    put("position_error", (s.load - s.motor) * spd, true);
    put("input_status", std::abs(s.load - config_.home_position) <= 0.5 * config_.home_switch_width + position_slack ? 1 : 0, false);
    std::copy(view.begin() + address, view.begin() + address + count, out);
    return 0;
  }

  int write(SimAxis& a, double now, int address, int count, const std::uint16_t* values) override {
    if (count < 1) return m_.exception.illegal_value;
    if (count > m_.max_registers) return m_.exception.too_many_registers;
    if (address < 0 || !all_named(config_.profile, address, count)) return m_.exception.illegal_address;
    for (int i = 0; i < count; ++i)
      if (!is_writable(address + i)) return m_.exception.not_writable;
    SimAxis::Controller& c = ctl(a);
    std::vector<std::uint16_t> staged = c.regs;
    for (int i = 0; i < count; ++i) staged[address + i] = values[i];
    for (const gpr::Register& r : {m_.velocity, m_.accel, m_.decel})
      if (words_.get(staged, r) == 0) return m_.exception.out_of_range;  // a zero rate could never move
    const bool runs = address <= m_.opcode && address + count > m_.opcode;
    const std::uint16_t code = staged[m_.opcode];
    if (runs && !known_opcode(code)) return m_.exception.illegal_value;
    c.regs = std::move(staged);
    // Parameters written with the opcode in one request are in place before it runs.
    return runs ? opcode(a, now, code) : 0;
  }

  int control(SimAxis& a, double now, ControlCode code) override {
    switch (code) {
      case ControlCode::move: return opcode(a, now, m_.op.fp);
      case ControlCode::home:
        return opcode(a, now, m_.homing == gpr::AppliedMotionMap::Homing::seek_home ? m_.op.sh : m_.op.fh);
      case ControlCode::stop: return opcode(a, now, m_.op.skd);
      case ControlCode::clear_faults:
        opcode(a, now, m_.op.ax);
        return opcode(a, now, m_.op.me);
      case ControlCode::estop: return opcode(a, now, m_.op.sk);
    }
    return m_.exception.illegal_value;
  }

  int move_to(SimAxis& a, double now, double target_deg) override {
    SimAxis::Controller& c = ctl(a);
    words_.set(c.regs, m_.distance, static_cast<std::uint32_t>(clamp_i32(target_deg * config_.steps_per_degree)));
    return opcode(a, now, m_.op.fp);
  }

  int too_many_registers() const override { return m_.exception.too_many_registers; }
  bool knows_alarm(std::string_view key) const override { return m_.alarm_named(key) != nullptr; }
  // A fatal alarm and a position error fault the drive (motor disabled until AX and ME); limits,
  // communication and a command refused while disabled leave it enabled.
  bool alarm_disables(std::string_view key) const override {
    const auto* alarm = m_.alarm_named(key);
    return alarm && (alarm->fatal || key == "position_error_limit");
  }

 private:
  bool disabling(const SimAxis::Controller& c) const {
    if (c.stall) return true;
    return std::any_of(c.alarms.begin(), c.alarms.end(), [&](const std::string& key) { return alarm_disables(key); });
  }
  bool is_writable(int address) const {
    return std::any_of(writable_.begin(), writable_.end(),
                       [&](const gpr::Register& r) { return address >= r.address && address < r.address + r.words; });
  }
  bool known_opcode(std::uint16_t code) const {
    for (const auto& [key, value] : config_.profile.commands) {
      (void)key;
      if (value == code) return true;
    }
    return false;
  }
  void latch(SimAxis::Controller& c, const char* key) const {
    if (!m_.alarm_named(key)) return;
    if (std::find(c.alarms.begin(), c.alarms.end(), key) == c.alarms.end()) c.alarms.emplace_back(key);
  }

  // Runs an opcode as the drive does: at once, its Modbus reply an echo whatever it does (a
  // command refused while disabled latches an alarm instead).
  int opcode(SimAxis& a, double now, std::uint16_t code) {
    SimAxis::Controller& c = ctl(a);
    const auto& op = m_.op;
    const double spd = config_.steps_per_degree;
    if (disabling(c)) c.enabled = false;
    const bool can_run = c.enabled && !disabling(c);
    auto refused = [&] {
      latch(c, "run_while_disabled");
      return 0;
    };
    if (code == op.fp || code == op.fl) {
      if (!can_run) return refused();
      const double distance = static_cast<std::int32_t>(words_.get(c.regs, m_.distance)) / spd;
      const double target = code == op.fp ? distance : (c.physical_target - c.origin) + distance;
      begin_move(a, now, target, limits(c));
      return 0;
    }
    if (code == op.sh || code == op.fh) {
      if (!can_run) return refused();
      begin_home(a, now, home_reading(c), limits(c));
      return 0;
    }
    if (code == op.sk) {
      halt(a, now);
      return 0;
    }
    if (code == op.skd) {
      decelerate(a, now, limits(c).decel);
      return 0;
    }
    if (code == op.me) {
      if (!disabling(c)) c.enabled = true;
      return 0;
    }
    if (code == op.md) {
      c.enabled = false;
      if (now < evaluate(a, c, now).motion_end) halt(a, now, "stop");
      return 0;
    }
    if (code == op.ax) {
      clear_faults(a);
      return 0;
    }
    const auto& cmd = config_.profile.commands;
    auto is = [&](const char* key) {
      const auto it = cmd.find(key);
      return it != cmd.end() && it->second == code;
    };
    if (is("cj")) {  // jog toward the positive end at JS until SJ (or the limit switch)
      if (!can_run) return refused();
      begin_move(a, now, config_.hard_max + 1.0 - c.origin, jog_limits(c), "jog");
      c.jogging = true;
      return 0;
    }
    if (is("sj")) {
      if (c.jogging) decelerate(a, now, jog_limits(c).decel);
      c.jogging = false;
      return 0;
    }
    if (is("sp") || is("ep")) {  // the position reads the 32-bit parameter from now on (!)
      const auto value = static_cast<std::int32_t>(words_.get(c.regs, m_.parameter.address));
      set_position(a, now, value / spd);
      return 0;
    }
    if (is("qx")) {  // the twin holds no Q program
      latch(c, "empty_q_segment");
      return 0;
    }
    return m_.exception.illegal_value;
  }

  const SimAxisConfig& config_;
  const gpr::AppliedMotionMap m_;
  const Words words_;
  const std::size_t size_;
  std::vector<gpr::Register> writable_;
  std::map<std::string, std::optional<gpr::Register>, std::less<>> optional_;
};

}  // namespace

std::unique_ptr<FrontEnd> FrontEnd::make(const SimAxisConfig& config) {
  const gpr::ControllerProfile& p = config.profile;
  if (const auto problem = gpr::check_profile(p))
    throw std::invalid_argument("axis \"" + config.name + "\": profile '" + p.name + "': " + problem->section +
                                (problem->key.empty() ? "" : "." + problem->key) + ": " + problem->what);
  if (p.family == "gonio-default")
    return std::make_unique<GonioDefaultFrontEnd>(config, checked(p, gpr::gonio_default_map(p)));
  if (p.family == "applied-motion")
    return std::make_unique<AppliedMotionFrontEnd>(config, checked(p, gpr::applied_motion_map(p)));
  throw std::invalid_argument("axis \"" + config.name + "\": gonio-sim has no twin of family '" + p.family + "'");
}

}  // namespace gonio::sim
