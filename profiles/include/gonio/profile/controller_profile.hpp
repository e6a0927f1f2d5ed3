// A motor-controller profile as plain data: register addresses, bit assignments, command codes,
// word order, units and identity of one controller family, as one file under profiles/ says
// (docs/adding-a-device.md). protocol/ reads the files (profile_file.hpp) and the rig file's
// per-axis overrides into this struct; the drivers' strategies and gonio-sim's register front ends
// both take it, so each map has exactly one definition and driver and twin cannot drift apart.
// Header only, standard library only: the drivers link no gonio part for it.
#pragma once

#include <cstdint>
#include <functional>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

namespace gonio::profile {

// Order of the two 16-bit registers of a 32-bit value on the wire.
enum class WordOrder { high_first, low_first };

inline const char* to_string(WordOrder order) {
  return order == WordOrder::high_first ? "high_first" : "low_first";
}

// One register (or a run of registers) of the map.
struct Register {
  std::uint16_t address = 0;  // 0-based, as on the wire (holding register 4xxxx is 4xxxx - 40001)
  std::uint16_t words = 1;    // 1: 16 bits; 2: a 32-bit value in the profile's word order; more: a block
  bool operator==(const Register&) const = default;
};

// One bit of an alarm word and what goniod does about it.
struct AlarmBit {
  int bit = 0;
  std::string text;    // what the operator reads, e.g. "position error limit"
  bool fatal = false;  // true: the run suspends at once; false: goniod clears it, re-homes and retries
  bool operator==(const AlarmBit&) const = default;
};

// A value of [settings]: units, scaling, identity strings, homing method, ...
using Setting = std::variant<bool, std::int64_t, double, std::string>;

template <typename T>
using Table = std::map<std::string, T, std::less<>>;

struct ControllerProfile {
  std::string name;         // "applied-motion": what a rig file's profile = "..." names
  std::string family;       // the strategy and twin front end that speak it ("gonio-default", ...)
  std::string description;  // for people
  std::string source;       // where it was read: "built-in profiles/applied-motion.toml" or a path
  WordOrder word_order = WordOrder::high_first;
  int max_registers = 125;                 // registers one request may read or write
  std::vector<int> function_codes{3, 6, 16};  // the function codes the device accepts
  Table<Register> registers;
  Table<std::uint16_t> commands;      // command codes / opcodes, by name
  Table<int> status_bits;             // bit numbers of the status word, by name
  Table<AlarmBit> alarm_bits;         // bits of the alarm word, by name
  Table<std::uint16_t> fault_codes;   // values of a fault-code register, by name
  Table<int> exceptions;              // Modbus exception codes the device answers with, by meaning
  Table<Setting> settings;
  bool operator==(const ControllerProfile&) const = default;

  const Register* find_register(std::string_view key) const {
    const auto it = registers.find(key);
    return it == registers.end() ? nullptr : &it->second;
  }
  std::optional<std::uint16_t> command(std::string_view key) const { return find(commands, key); }
  std::optional<int> status_bit(std::string_view key) const { return find(status_bits, key); }
  std::optional<std::uint16_t> fault_code(std::string_view key) const { return find(fault_codes, key); }
  std::optional<int> exception(std::string_view key) const { return find(exceptions, key); }
  const Setting* setting(std::string_view key) const {
    const auto it = settings.find(key);
    return it == settings.end() ? nullptr : &it->second;
  }
  // A number setting (an integer is a number too); nullopt when absent or not a number.
  std::optional<double> number(std::string_view key) const {
    const Setting* s = setting(key);
    if (!s) return std::nullopt;
    if (const auto* i = std::get_if<std::int64_t>(s)) return static_cast<double>(*i);
    if (const auto* d = std::get_if<double>(s)) return *d;
    return std::nullopt;
  }
  std::optional<std::int64_t> integer(std::string_view key) const {
    const Setting* s = setting(key);
    if (const auto* i = s ? std::get_if<std::int64_t>(s) : nullptr) return *i;
    return std::nullopt;
  }
  std::optional<std::string> text(std::string_view key) const {
    const Setting* s = setting(key);
    if (const auto* t = s ? std::get_if<std::string>(s) : nullptr) return *t;
    return std::nullopt;
  }
  std::optional<bool> flag(std::string_view key) const {
    const Setting* s = setting(key);
    if (const auto* b = s ? std::get_if<bool>(s) : nullptr) return *b;
    return std::nullopt;
  }
  bool accepts_function(int code) const {
    for (int c : function_codes)
      if (c == code) return true;
    return false;
  }

 private:
  template <typename T>
  static std::optional<T> find(const Table<T>& table, std::string_view key) {
    const auto it = table.find(key);
    if (it == table.end()) return std::nullopt;
    return it->second;
  }
};

}  // namespace gonio::profile
