// What each controller family needs from its profile, read once into a typed view and checked:
// the drivers' strategy and gonio-sim's register front end of a family both build their view
// here, and protocol/ builds it when it reads a profile or a rig file, so a profile that lacks a
// register or gives it the wrong width is refused at FILE:LINE before anything connects. The
// addresses, bits and codes themselves are only in profiles/*.toml. Header only (see
// controller_profile.hpp).
#pragma once

#include <algorithm>
#include <cstdint>
#include <optional>
#include <string>
#include <variant>
#include <vector>

#include "gonio/profile/controller_profile.hpp"

namespace gonio::profile {

// The first thing wrong with a profile: the section and key to change (key empty: the section).
struct ProfileProblem {
  std::string section;  // "registers", "status_bits", "settings", "profile", ...
  std::string key;
  std::string what;     // what is wrong and what to write
};

template <typename Map>
using MapOrProblem = std::variant<Map, ProfileProblem>;

namespace detail {

// Reads named entries, keeping the first problem (later reads return zeros and are ignored).
class Reader {
 public:
  explicit Reader(const ControllerProfile& p) : p_(p) {}
  const std::optional<ProfileProblem>& problem() const { return problem_; }
  void fail(std::string section, std::string key, std::string what) {
    if (!problem_) problem_ = ProfileProblem{std::move(section), std::move(key), std::move(what)};
  }

  // A register of `min_words`..`max_words` words.
  Register reg(const std::string& key, int min_words = 1, int max_words = 1) {
    const Register* r = p_.find_register(key);
    if (!r) {
      fail("registers", key, "profile '" + p_.name + "' has no register '" + key + "' (family " + p_.family +
                                 " needs it): add " + key + " = ADDRESS to [registers]");
      return {};
    }
    check_width(key, *r, min_words, max_words);
    return *r;
  }
  std::optional<Register> optional_reg(const std::string& key, int min_words = 1, int max_words = 1) {
    const Register* r = p_.find_register(key);
    if (!r) return std::nullopt;
    check_width(key, *r, min_words, max_words);
    return *r;
  }
  std::uint16_t command(const std::string& key) {
    if (const auto c = p_.command(key)) return *c;
    fail("commands", key, "profile '" + p_.name + "' has no command '" + key + "' (family " + p_.family +
                              " needs it): add " + key + " = CODE to [commands]");
    return 0;
  }
  std::optional<std::uint16_t> optional_command(const std::string& key) { return p_.command(key); }
  // The mask of a status bit within a word of `bits` bits.
  std::uint32_t bit(const std::string& key, int bits) {
    const auto b = p_.status_bit(key);
    if (!b) {
      fail("status_bits", key, "profile '" + p_.name + "' has no status bit '" + key + "' (family " + p_.family +
                                   " needs it): add " + key + " = BIT to [status_bits]");
      return 0;
    }
    return mask(*b, bits, "status_bits", key);
  }
  std::uint32_t optional_bit(const std::string& key, int bits) {
    const auto b = p_.status_bit(key);
    return b ? mask(*b, bits, "status_bits", key) : 0u;
  }
  std::uint32_t mask(int b, int bits, const std::string& section, const std::string& key) {
    if (b < 0 || b >= bits) {
      fail(section, key, "bit " + std::to_string(b) + " of '" + key + "' does not fit the " + std::to_string(bits) +
                             "-bit word: give a bit 0.." + std::to_string(bits - 1));
      return 0;
    }
    return 1u << b;
  }
  std::uint16_t fault_code(const std::string& key) {
    if (const auto c = p_.fault_code(key)) return *c;
    fail("fault_codes", key, "profile '" + p_.name + "' has no fault code '" + key + "': add it to [fault_codes]");
    return 0;
  }
  int exception(const std::string& key) {
    if (const auto c = p_.exception(key)) return *c;
    fail("exceptions", key, "profile '" + p_.name + "' has no exception code '" + key + "': add it to [exceptions]");
    return 0;
  }
  double number(const std::string& key, double min_exclusive) {
    const auto v = p_.number(key);
    if (!v) {
      fail("settings", key, "profile '" + p_.name + "' has no number setting '" + key + "': add it to [settings]");
      return 0;
    }
    if (!(*v > min_exclusive)) fail("settings", key, "setting '" + key + "' must be > " + std::to_string(min_exclusive));
    return *v;
  }
  std::int64_t integer(const std::string& key, std::int64_t fallback) {
    if (!p_.setting(key)) return fallback;
    if (const auto v = p_.integer(key)) return *v;
    fail("settings", key, "setting '" + key + "' must be an integer");
    return fallback;
  }
  bool flag(const std::string& key, bool fallback) {
    if (!p_.setting(key)) return fallback;
    if (const auto v = p_.flag(key)) return *v;
    fail("settings", key, "setting '" + key + "' must be true or false");
    return fallback;
  }
  std::string text(const std::string& key, const std::string& fallback) {
    if (!p_.setting(key)) return fallback;
    if (const auto v = p_.text(key)) return *v;
    fail("settings", key, "setting '" + key + "' must be a string");
    return fallback;
  }
  std::optional<std::int64_t> optional_integer(const std::string& key) {
    if (!p_.setting(key)) return std::nullopt;
    if (const auto v = p_.integer(key)) return v;
    fail("settings", key, "setting '" + key + "' must be an integer");
    return std::nullopt;
  }

 private:
  void check_width(const std::string& key, const Register& r, int min_words, int max_words) {
    if (r.words < min_words || r.words > max_words) {
      const std::string wanted = min_words == max_words ? std::to_string(min_words)
                                                        : std::to_string(min_words) + ".." + std::to_string(max_words);
      fail("registers", key, "register '" + key + "' has " + std::to_string(r.words) + " word(s), family " +
                                 p_.family + " reads it as " + wanted + ": write " + key + " = { address = " +
                                 std::to_string(r.address) + ", words = " + std::to_string(min_words) + " }");
    }
    if (static_cast<int>(r.address) + r.words > 65536)
      fail("registers", key, "register '" + key + "' runs past address 65535");
  }
  const ControllerProfile& p_;
  std::optional<ProfileProblem> problem_;
};

// The one read that covers every register in `regs`: [start, start + count).
struct Block {
  std::uint16_t start = 0;
  std::uint16_t count = 0;
};
inline Block block_of(std::initializer_list<Register> regs) {
  int lo = 65536, hi = 0;
  for (const Register& r : regs) {
    lo = std::min<int>(lo, r.address);
    hi = std::max<int>(hi, r.address + r.words);
  }
  const int count = hi - lo;
  // Computed in int: a span of 65536 would wrap to 0 in uint16_t (fuzz_modbus_status found the
  // uint16_t form of this indexing far past an empty block).
  return {static_cast<std::uint16_t>(lo), static_cast<std::uint16_t>(std::clamp(count, 0, 65535))};
}

inline void check_block(Reader& in, const ControllerProfile& p, const std::string& what, int span) {
  const int limit = std::min(p.max_registers, 125);
  if (span > limit)
    in.fail("registers", "", what + " span " + std::to_string(span) + " registers, more than one request may read (" +
                                 std::to_string(limit) + "): move them closer together");
}

}  // namespace detail

// ---- gonio-default (docs/devices/gonio-default.md) ------------------------------------------

struct GonioDefaultMap {
  WordOrder word_order = WordOrder::high_first;
  int max_registers = 125;
  std::uint16_t control = 0, status = 0, target = 0, position = 0, speed = 0, acceleration = 0,
                home_offset = 0, window = 0, fault_code = 0, move_count = 0, ident = 0, firmware = 0;
  std::uint16_t ident_registers = 0;
  struct {
    std::uint16_t move = 0, home = 0, stop = 0, clear_faults = 0, emergency_stop = 0;
  } code;
  struct {  // masks of the STATUS word
    std::uint16_t moving = 0, in_position = 0, homed = 0, stall = 0, following_error = 0, limit_low = 0,
                  limit_high = 0, home_switch = 0, fault_latched = 0, rebooted = 0;
  } bit;
  struct {  // FAULT_CODE values
    std::uint16_t stall = 0, following_error = 0, limit_low = 0, limit_high = 0, rebooted = 0;
  } fault;
  struct {
    int illegal_function = 0, illegal_address = 0, illegal_value = 0, busy = 0;
  } exception;
  std::string model;               // IDENT as the controller reports it
  std::uint16_t firmware_version = 0;  // FIRMWARE (x100) the twin reports

  // The one read poll() makes: STATUS through POSITION.
  std::uint16_t poll_block_start() const { return std::min(status, position); }
  std::uint16_t poll_block_count() const {
    return detail::block_of({{status, 1}, {position, 2}}).count;
  }
};

inline MapOrProblem<GonioDefaultMap> gonio_default_map(const ControllerProfile& p) {
  detail::Reader in(p);
  GonioDefaultMap m;
  m.word_order = p.word_order;
  m.max_registers = p.max_registers;
  m.control = in.reg("control").address;
  m.status = in.reg("status").address;
  m.target = in.reg("target", 2, 2).address;
  m.position = in.reg("position", 2, 2).address;
  m.speed = in.reg("speed", 2, 2).address;
  m.acceleration = in.reg("acceleration", 2, 2).address;
  m.home_offset = in.reg("home_offset", 2, 2).address;
  m.window = in.reg("window").address;
  m.fault_code = in.reg("fault_code").address;
  m.move_count = in.reg("move_count").address;
  const Register ident = in.reg("ident", 1, 32);
  m.ident = ident.address;
  m.ident_registers = ident.words;
  m.firmware = in.reg("firmware").address;
  m.code = {in.command("move"), in.command("home"), in.command("stop"), in.command("clear_faults"),
            in.command("emergency_stop")};
  auto bit = [&](const char* key) { return static_cast<std::uint16_t>(in.bit(key, 16)); };
  m.bit = {bit("moving"),     bit("in_position"), bit("homed"),       bit("stall"),         bit("following_error"),
           bit("limit_low"),  bit("limit_high"),  bit("home_switch"), bit("fault_latched"), bit("rebooted")};
  m.fault = {in.fault_code("stall"), in.fault_code("following_error"), in.fault_code("limit_low"),
             in.fault_code("limit_high"), in.fault_code("rebooted")};
  m.exception = {in.exception("illegal_function"), in.exception("illegal_address"), in.exception("illegal_value"),
                 in.exception("busy")};
  m.model = in.text("model", "");
  const std::int64_t firmware = in.integer("firmware", 0);
  if (firmware < 0 || firmware > 65535) in.fail("settings", "firmware", "firmware must be 0..65535 (version x100)");
  m.firmware_version = static_cast<std::uint16_t>(std::clamp<std::int64_t>(firmware, 0, 65535));
  detail::check_block(in, p, "STATUS and POSITION", detail::block_of({{m.status, 1}, {m.position, 2}}).count);
  if (in.problem()) return *in.problem();
  return m;
}

// ---- applied-motion (docs/devices/applied-motion.md) ----------------------------------------

struct AppliedMotionMap {
  struct Alarm {
    std::uint32_t mask = 0;
    std::string key, text;
    bool fatal = false;
  };
  enum class Homing { seek_home, find_home };  // SH (input and condition) | FH (a method number)

  WordOrder word_order = WordOrder::high_first;
  int max_registers = 50;
  Register alarm, status, position;     // alarm and status: 1 word (ST map) or 2 (MDX+)
  Register accel, decel, velocity;      // AC, DE, VE: 1 word (ST map) or 2 (MDX+)
  Register distance;                    // DI, 32-bit
  std::uint16_t opcode = 0;             // the command opcode register (40125 on the ST map)
  Register parameter;                   // the opcodes' parameters (40126-40130)
  std::optional<Register> model_id, submodel_id;  // STF: 40199, 40200
  std::optional<Register> steps_per_rev_half;     // 40053: the drive's steps per revolution / 2
  struct {
    std::uint16_t fl = 0, fp = 0, sh = 0, fh = 0, sk = 0, skd = 0, me = 0, md = 0, ax = 0;
  } op;
  struct {  // masks of the status word
    std::uint32_t enabled = 0, fault = 0, in_position = 0, moving = 0, stopping = 0, alarm = 0, homing = 0;
  } bit;
  std::uint32_t defined_status_bits = 0;  // every bit [status_bits] names
  std::vector<Alarm> alarms;              // [alarm_bits]
  std::uint32_t defined_alarm_bits = 0;
  double velocity_units_per_rev = 240;    // VE counts 1/240 rev/s
  double accel_units_per_rev = 6;         // AC, DE count 1/6 rev/s^2
  double steps_per_rev = 20000;           // the drive's counts per motor revolution (EG)
  Homing homing = Homing::seek_home;
  char homing_input = '1', homing_condition = 'L';  // SH: ASCII I/O point and condition
  std::int64_t homing_method = 1;                     // FH
  std::int64_t counts_at_home = 0;  // what the position reads when homing ends
  bool cw_is_positive = true;       // the CW limit is the one at the positive end of travel
  int max_unit = 32;                // addresses the drive accepts: 1..max_unit
  bool power_up_enabled = false;    // the drive powers up with its motor enabled (twin)
  bool check_steps_per_rev = true;  // compare steps_per_rev with 40053 x 2 at connect
  std::optional<std::int64_t> expected_model_id, expected_submodel_id;  // STF identity check
  struct {
    int illegal_function = 0, illegal_address = 0, illegal_value = 0, not_readable = 0, not_writable = 0,
        out_of_range = 0, too_many_registers = 0;
  } exception;

  const Alarm* alarm_named(std::string_view key) const {
    for (const Alarm& a : alarms)
      if (a.key == key) return &a;
    return nullptr;
  }
  std::uint32_t alarm_mask(std::string_view key) const {
    const Alarm* a = alarm_named(key);
    return a ? a->mask : 0u;
  }
  // The one read poll() makes: alarm, status and position.
  detail::Block poll_block() const { return detail::block_of({alarm, status, position}); }
};

inline MapOrProblem<AppliedMotionMap> applied_motion_map(const ControllerProfile& p) {
  detail::Reader in(p);
  AppliedMotionMap m;
  m.word_order = p.word_order;
  m.max_registers = p.max_registers;
  m.alarm = in.reg("alarm", 1, 2);
  m.status = in.reg("status", 1, 2);
  m.position = in.reg("position", 2, 2);
  m.accel = in.reg("accel", 1, 2);
  m.decel = in.reg("decel", 1, 2);
  m.velocity = in.reg("velocity", 1, 2);
  m.distance = in.reg("distance", 2, 2);
  m.opcode = in.reg("opcode").address;
  m.parameter = in.reg("parameter", 2, 5);
  m.model_id = in.optional_reg("model_id");
  m.submodel_id = in.optional_reg("submodel_id");
  m.steps_per_rev_half = in.optional_reg("steps_per_rev_half");
  m.op = {in.command("fl"), in.command("fp"), in.command("sh"), in.command("fh"), in.command("sk"),
          in.command("skd"), in.command("me"), in.command("md"), in.command("ax")};
  const int status_bits = 16 * m.status.words;
  m.bit = {in.bit("enabled", status_bits), in.bit("fault", status_bits), in.bit("in_position", status_bits),
           in.bit("moving", status_bits), in.bit("stopping", status_bits), in.bit("alarm", status_bits),
           in.bit("homing", status_bits)};
  for (const auto& [key, b] : p.status_bits) m.defined_status_bits |= in.mask(b, status_bits, "status_bits", key);
  const int alarm_bits = 16 * m.alarm.words;
  for (const auto& [key, a] : p.alarm_bits) {
    const std::uint32_t mask = in.mask(a.bit, alarm_bits, "alarm_bits", key);
    if (m.defined_alarm_bits & mask) in.fail("alarm_bits", key, "bit " + std::to_string(a.bit) + " is named twice");
    m.defined_alarm_bits |= mask;
    m.alarms.push_back({mask, key, a.text.empty() ? key : a.text, a.fatal});
  }
  std::sort(m.alarms.begin(), m.alarms.end(), [](const auto& a, const auto& b) { return a.mask < b.mask; });
  m.velocity_units_per_rev = in.number("velocity_units_per_rev", 0);
  m.accel_units_per_rev = in.number("accel_units_per_rev", 0);
  m.steps_per_rev = in.number("steps_per_rev", 0);
  const std::string method = in.text("homing_method", "SH");
  if (method == "SH") m.homing = AppliedMotionMap::Homing::seek_home;
  else if (method == "FH") m.homing = AppliedMotionMap::Homing::find_home;
  else in.fail("settings", "homing_method", "homing_method = \"" + method + "\": write \"SH\" (seek home) or \"FH\" (find home)");
  const std::string input = in.text("homing_input", "1"), condition = in.text("homing_condition", "L");
  if (input.size() != 1) in.fail("settings", "homing_input", "homing_input is one character, the SH input (e.g. \"1\")");
  if (condition.size() != 1 || std::string("LHRF").find(condition.front()) == std::string::npos)
    in.fail("settings", "homing_condition", "homing_condition is one of \"L\", \"H\", \"R\", \"F\" (the SH condition)");
  if (!input.empty()) m.homing_input = input.front();
  if (!condition.empty()) m.homing_condition = condition.front();
  m.homing_method = in.integer("homing_fh_method", 1);
  m.counts_at_home = in.integer("counts_at_home", 0);
  m.cw_is_positive = in.flag("cw_is_positive", true);
  m.max_unit = static_cast<int>(in.integer("max_unit", 32));
  if (m.max_unit < 1 || m.max_unit > 247) in.fail("settings", "max_unit", "max_unit must be 1..247");
  m.power_up_enabled = in.flag("power_up_enabled", false);
  m.check_steps_per_rev = in.flag("check_steps_per_rev", true);
  if (m.check_steps_per_rev && !m.steps_per_rev_half)
    in.fail("registers", "steps_per_rev_half",
            "check_steps_per_rev = true needs the register steps_per_rev_half (40053 on the ST map); add it or set "
            "check_steps_per_rev = false");
  // -1 (or absent): not checked.
  if (const auto id = in.optional_integer("model_id"); id && *id >= 0) m.expected_model_id = id;
  if (const auto id = in.optional_integer("submodel_id"); id && *id >= 0) m.expected_submodel_id = id;
  for (const auto& id : {m.expected_model_id, m.expected_submodel_id})
    if (id && *id > 65535) in.fail("settings", "model_id", "model_id and submodel_id are 16-bit registers: 0..65535");
  if ((m.expected_model_id || m.expected_submodel_id) && !(m.model_id && m.submodel_id))
    in.fail("registers", "model_id", "the settings model_id / submodel_id need the registers model_id and submodel_id");
  m.exception = {in.exception("illegal_function"), in.exception("illegal_address"), in.exception("illegal_value"),
                 in.exception("not_readable"),     in.exception("not_writable"),    in.exception("out_of_range"),
                 in.exception("too_many_registers")};
  if (p.max_registers < 1) in.fail("profile", "max_registers", "max_registers must be at least 1");
  detail::check_block(in, p, "alarm, status and position", m.poll_block().count);
  if (in.problem()) return *in.problem();
  return m;
}

// ---- every family ---------------------------------------------------------------------------

inline const std::vector<std::string>& known_families() {
  static const std::vector<std::string> families = {"gonio-default", "applied-motion"};
  return families;
}

// nullopt when the profile serves its family, else the first problem.
inline std::optional<ProfileProblem> check_profile(const ControllerProfile& p) {
  auto problem_of = [](const auto& result) -> std::optional<ProfileProblem> {
    if (const auto* problem = std::get_if<ProfileProblem>(&result)) return *problem;
    return std::nullopt;
  };
  if (p.max_registers < 1 || p.max_registers > 125)
    return ProfileProblem{"profile", "max_registers", "max_registers must be 1..125 (one Modbus read)"};
  for (int fc : {3, 6, 16})
    if (!p.accepts_function(fc))
      return ProfileProblem{"profile", "function_codes",
                            "function code " + std::to_string(fc) + " is missing: every family reads with 03 and writes with 06 and 16"};
  if (p.family == "gonio-default") return problem_of(gonio_default_map(p));
  if (p.family == "applied-motion") return problem_of(applied_motion_map(p));
  std::string names;
  for (const auto& f : known_families()) names += (names.empty() ? "" : ", ") + f;
  return ProfileProblem{"profile", "family", "unknown controller family '" + p.family + "': known families are " + names};
}

}  // namespace gonio::profile
