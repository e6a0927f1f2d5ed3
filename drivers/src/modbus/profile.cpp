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

namespace {

DeviceError block_error(std::size_t got, std::size_t expected, const char* what) {
  DeviceError e;
  e.kind = ErrorKind::protocol;
  e.message = std::string(what) + " block has " + std::to_string(got) + " registers, expected " +
              std::to_string(expected);
  return e;
}

// A register of 1 or 2 words out of a block read from `base`.
std::uint32_t word_at(std::span<const std::uint16_t> block, std::size_t base, const profile::Register& r,
                      WordOrder order) {
  const std::size_t at = r.address - base;
  if (r.words == 1) return block[at];
  return decode_u32(block[at], block[at + 1], order);
}

}  // namespace

DecodedStatus decode_status(std::uint16_t status, std::int32_t position_steps, double steps_per_radian,
                            const profile::GonioDefaultMap& map) {
  const auto& bit = map.bit;
  DecodedStatus d;
  d.status_word = status;
  d.position_steps = position_steps;
  d.rebooted = (status & bit.rebooted) != 0;
  d.fault_latched = (status & bit.fault_latched) != 0;
  d.home_switch = (status & bit.home_switch) != 0;
  d.limit_low = (status & bit.limit_low) != 0;
  d.limit_high = (status & bit.limit_high) != 0;
  AxisState& s = d.state;
  s.position = static_cast<double>(position_steps) / steps_per_radian;
  s.moving = (status & bit.moving) != 0;
  // A moving axis is not in position, whatever the bit says.
  s.in_position = !s.moving && (status & bit.in_position) != 0;
  // After a reboot the controller's homing flag (and position) mean nothing.
  s.homed = !d.rebooted && (status & bit.homed) != 0;
  s.faults.stall = (status & bit.stall) != 0;
  s.faults.following_error = (status & bit.following_error) != 0;
  s.faults.limit = d.limit_low || d.limit_high;
  s.faults.communication = false;
  return d;
}

Result<DecodedStatus> decode_poll_block(std::span<const std::uint16_t> block, const profile::GonioDefaultMap& map,
                                        double steps_per_radian) {
  const std::size_t expected = map.poll_block_count();
  if (block.size() != expected) return block_error(block.size(), expected, "STATUS/POSITION");
  const std::size_t base = map.poll_block_start();
  const std::uint16_t status = block[map.status - base];
  const std::size_t p = map.position - base;
  const std::int32_t position = decode_i32(block[p], block[p + 1], map.word_order);
  return decode_status(status, position, steps_per_radian, map);
}

Result<DecodedStatus> decode_applied_motion_block(std::span<const std::uint16_t> block,
                                                  const profile::AppliedMotionMap& map, double steps_per_radian,
                                                  double angle_at_zero) {
  const auto poll = map.poll_block();
  if (block.size() != poll.count) return block_error(block.size(), poll.count, "alarm/status/position");
  const std::uint32_t alarm = word_at(block, poll.start, map.alarm, map.word_order);
  const std::uint32_t status = word_at(block, poll.start, map.status, map.word_order);
  const std::size_t p = map.position.address - poll.start;
  const std::int32_t counts = decode_i32(block[p], block[p + 1], map.word_order);

  DecodedStatus d;
  d.status_word = status;
  d.alarm_word = alarm;
  d.position_steps = counts;
  const std::uint32_t position_error = map.alarm_mask("position_error_limit");
  const std::uint32_t cw = map.alarm_mask("cw_limit"), ccw = map.alarm_mask("ccw_limit");
  const bool cw_on = (alarm & cw) != 0, ccw_on = (alarm & ccw) != 0;
  d.limit_high = map.cw_is_positive ? cw_on : ccw_on;
  d.limit_low = map.cw_is_positive ? ccw_on : cw_on;
  // Every set bit by name, in bit order; a bit the profile does not name is fatal: nobody knows
  // what the drive did.
  for (int b = 0; b < 32; ++b) {
    const std::uint32_t mask = 1u << b;
    if (!(alarm & mask)) continue;
    const auto it = std::find_if(map.alarms.begin(), map.alarms.end(), [&](const auto& a) { return a.mask == mask; });
    const std::string text = it != map.alarms.end() ? it->text : "alarm bit " + std::to_string(b) + " (not in the profile)";
    d.alarm += (d.alarm.empty() ? "" : ", ") + text;
    d.alarm_fatal = d.alarm_fatal || it == map.alarms.end() || it->fatal;
  }
  const bool enabled = (status & map.bit.enabled) != 0;
  d.fault_latched = alarm != 0 || !enabled;
  AxisState& s = d.state;
  s.position = angle_at_zero + static_cast<double>(counts) / steps_per_radian;
  s.moving = (status & (map.bit.moving | map.bit.homing)) != 0;
  s.in_position = !s.moving && (status & map.bit.in_position) != 0;
  s.homed = false;  // the strategy's: the map has no homed bit
  s.faults.following_error = (alarm & position_error) != 0;
  s.faults.limit = d.limit_low || d.limit_high;
  return d;
}

}  // namespace gonio::drivers::modbus
