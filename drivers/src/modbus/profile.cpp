#include <algorithm>
#include <cmath>
#include <numbers>

#include "gonio/drivers/modbus_profile.hpp"

namespace gonio::drivers::modbus {

std::optional<WordOrder> word_order_from_string(std::string_view name) {
  if (name == "high_first") return WordOrder::high_first;
  if (name == "low_first") return WordOrder::low_first;
  return std::nullopt;
}

const char* to_string(WordOrder order) {
  return order == WordOrder::high_first ? "high_first" : "low_first";
}

double RegisterProfile::steps_per_radian() const {
  return steps_per_degree * 180.0 / std::numbers::pi;
}

std::uint16_t RegisterProfile::poll_block_start() const { return std::min(status, position); }

std::uint16_t RegisterProfile::poll_block_count() const {
  const int end = std::max<int>(status + 1, position + 2);
  return static_cast<std::uint16_t>(end - poll_block_start());
}

std::optional<std::string> RegisterProfile::validate() const {
  if (!(steps_per_degree > 0.0) || !std::isfinite(steps_per_degree)) {
    return "profile '" + name + "': steps_per_degree must be a positive number, got " +
           std::to_string(steps_per_degree);
  }
  // 125 registers is the Modbus limit of one function-03 read. The span is computed in int:
  // STATUS 65535 with POSITION 0 spans 65536 registers, which poll_block_count()'s uint16_t wraps
  // to 0, so that check alone let decode_poll_block index far past an empty block (found by
  // fuzz_modbus_status, tests/fuzz_regressions/modbus_status/).
  const int span = std::max<int>(status + 1, position + 2) - std::min<int>(status, position);
  if (span > 125) {
    return "profile '" + name + "': STATUS (" + std::to_string(status) + ") and POSITION (" +
           std::to_string(position) +
           ") must lie within 125 registers of each other so that one read fetches both";
  }
  if (ident_registers == 0 || ident_registers > 32) {
    return "profile '" + name + "': ident_registers must be 1..32";
  }
  for (std::uint16_t a : {target, position, speed, acceleration, home_offset}) {
    if (a == 0xFFFF) return "profile '" + name + "': a 32-bit register cannot start at 65535";
  }
  return std::nullopt;
}

std::optional<RegisterProfile> builtin_profile(std::string_view name) {
  if (name == "gonio-default") return RegisterProfile{};
  return std::nullopt;
}

std::array<std::uint16_t, 2> encode_u32(std::uint32_t value, WordOrder order) {
  const auto high = static_cast<std::uint16_t>(value >> 16);
  const auto low = static_cast<std::uint16_t>(value & 0xFFFFu);
  if (order == WordOrder::high_first) return {high, low};
  return {low, high};
}

std::array<std::uint16_t, 2> encode_i32(std::int32_t value, WordOrder order) {
  return encode_u32(static_cast<std::uint32_t>(value), order);
}

std::uint32_t decode_u32(std::uint16_t first, std::uint16_t second, WordOrder order) {
  const std::uint32_t high = order == WordOrder::high_first ? first : second;
  const std::uint32_t low = order == WordOrder::high_first ? second : first;
  return (high << 16) | low;
}

std::int32_t decode_i32(std::uint16_t first, std::uint16_t second, WordOrder order) {
  // Two's complement reinterpretation; well defined since C++20.
  return static_cast<std::int32_t>(decode_u32(first, second, order));
}

std::string decode_ascii(std::span<const std::uint16_t> registers) {
  std::string out;
  out.reserve(registers.size() * 2);
  for (std::uint16_t r : registers) {
    out.push_back(static_cast<char>(r >> 8));
    out.push_back(static_cast<char>(r & 0xFF));
  }
  while (!out.empty() && (out.back() == '\0' || out.back() == ' ')) out.pop_back();
  return out;
}

DecodedStatus decode_status(std::uint16_t status, std::int32_t position_steps,
                            double steps_per_radian) {
  DecodedStatus d;
  d.position_steps = position_steps;
  d.rebooted = (status & status_bit::rebooted) != 0;
  d.fault_latched = (status & status_bit::fault_latched) != 0;
  d.home_switch = (status & status_bit::home_switch) != 0;
  d.limit_low = (status & status_bit::limit_low) != 0;
  d.limit_high = (status & status_bit::limit_high) != 0;
  AxisState& s = d.state;
  s.position = static_cast<double>(position_steps) / steps_per_radian;
  s.moving = (status & status_bit::moving) != 0;
  // A moving axis is not in position, whatever the bit says.
  s.in_position = !s.moving && (status & status_bit::in_position) != 0;
  // After a reboot the controller's homing flag (and position) mean nothing.
  s.homed = !d.rebooted && (status & status_bit::homed) != 0;
  s.faults.stall = (status & status_bit::stall) != 0;
  s.faults.following_error = (status & status_bit::following_error) != 0;
  s.faults.limit = d.limit_low || d.limit_high;
  s.faults.communication = false;
  return d;
}

Result<DecodedStatus> decode_poll_block(std::span<const std::uint16_t> block,
                                        const RegisterProfile& profile) {
  const std::size_t expected = profile.poll_block_count();
  if (block.size() != expected) {
    DeviceError e;
    e.kind = ErrorKind::protocol;
    e.message = "STATUS/POSITION block has " + std::to_string(block.size()) +
                " registers, expected " + std::to_string(expected);
    return e;
  }
  const std::size_t base = profile.poll_block_start();
  const std::uint16_t status = block[profile.status - base];
  const std::size_t p = profile.position - base;
  const std::int32_t position = decode_i32(block[p], block[p + 1], profile.word_order);
  return decode_status(status, position, profile.steps_per_radian());
}

}  // namespace gonio::drivers::modbus
