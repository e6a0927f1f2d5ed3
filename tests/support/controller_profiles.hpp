// The built-in controller profiles as the tests take them (protocol/ parses profiles/*.toml), and
// gonio-default's map as docs/devices/gonio-default.md writes it: the tests' own copy, written
// from the document and not from the profile file, so a wrong address in the file fails a test
// instead of moving both sides at once.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>

#include "gonio/profile/controller_profile.hpp"
#include "gonio/protocol/profile_file.hpp"

namespace gonio::test {

inline const profile::ControllerProfile& builtin(const std::string& name) {
  static thread_local std::string last_name;
  static thread_local profile::ControllerProfile last;
  if (name != last_name) {
    auto p = protocol::builtin_profile(name);
    if (!p) throw std::logic_error("no built-in profile '" + name + "' (profiles/" + name + ".toml)");
    last = std::move(*p);
    last_name = name;
  }
  return last;
}
inline profile::ControllerProfile gonio_default() { return builtin("gonio-default"); }
inline profile::ControllerProfile applied_motion() { return builtin("applied-motion"); }

// docs/devices/gonio-default.md: addresses (0-based), STATUS bits, CONTROL codes.
namespace gonio_default_map {
namespace reg {
inline constexpr int control = 0;
inline constexpr int status = 1;
inline constexpr int target = 2;
inline constexpr int position = 4;
inline constexpr int speed = 6;
inline constexpr int accel = 8;
inline constexpr int home_offset = 10;
inline constexpr int window = 12;
inline constexpr int fault_code = 13;
inline constexpr int move_count = 14;
inline constexpr int ident = 100;
inline constexpr int firmware = 104;
}  // namespace reg
namespace status_bit {
inline constexpr std::uint16_t moving = 1u << 0;
inline constexpr std::uint16_t in_position = 1u << 1;
inline constexpr std::uint16_t homed = 1u << 2;
inline constexpr std::uint16_t stall = 1u << 3;
inline constexpr std::uint16_t following_error = 1u << 4;
inline constexpr std::uint16_t limit_low = 1u << 5;
inline constexpr std::uint16_t limit_high = 1u << 6;
inline constexpr std::uint16_t home_switch = 1u << 7;
inline constexpr std::uint16_t fault_latched = 1u << 8;
inline constexpr std::uint16_t rebooted = 1u << 9;
}  // namespace status_bit
// FAULT_CODE values.
enum class AxisFaultCode : std::uint16_t { none = 0, stall = 1, following_error = 2, limit_low = 3, limit_high = 4, rebooted = 5 };
}  // namespace gonio_default_map

}  // namespace gonio::test
