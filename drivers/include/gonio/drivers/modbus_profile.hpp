// The pure parts of the Modbus motor-controller families: 32-bit word codecs, ASCII identity
// registers, and the decoders of each family's one poll read (fuzz targets). The maps themselves
// are data (profiles/*.toml, read into profile::ControllerProfile by protocol/ and viewed per
// family by profile/families.hpp); no address or bit is written here. No libmodbus here.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>

#include "gonio/drivers/axis.hpp"
#include "gonio/drivers/result.hpp"
#include "gonio/profile/controller_profile.hpp"
#include "gonio/profile/families.hpp"

namespace gonio::drivers::modbus {

using profile::WordOrder;
using profile::to_string;  // "high_first" | "low_first"

std::optional<WordOrder> word_order_from_string(std::string_view name);  // "high_first" | "low_first"

// 32-bit values as two registers in the given word order.
std::array<std::uint16_t, 2> encode_u32(std::uint32_t value, WordOrder order);
std::array<std::uint16_t, 2> encode_i32(std::int32_t value, WordOrder order);
std::uint32_t decode_u32(std::uint16_t first, std::uint16_t second, WordOrder order);
std::int32_t decode_i32(std::uint16_t first, std::uint16_t second, WordOrder order);

// ASCII packed two characters a register, first character in the high byte; trailing NUL and
// spaces are dropped.
std::string decode_ascii(std::span<const std::uint16_t> registers);

// Everything one poll read says, beyond AxisState.
struct DecodedStatus {
  AxisState state;
  std::int32_t position_steps = 0;  // counts, as the controller reports them
  bool rebooted = false;       // position and homing are lost (state.homed is false then)
  bool fault_latched = false;  // moves are refused until clear_faults
  bool home_switch = false;
  bool limit_low = false, limit_high = false;
  // Families with an alarm word (Applied Motion): the word, what its set bits mean ("over-current,
  // CW limit"; empty: no alarm), and whether any of them is fatal (profile alarm_bits).
  std::uint32_t status_word = 0;
  std::uint32_t alarm_word = 0;
  std::string alarm;
  bool alarm_fatal = false;
};

// gonio-default: one STATUS word and a POSITION in steps (fuzz target).
DecodedStatus decode_status(std::uint16_t status, std::int32_t position_steps, double steps_per_radian,
                            const profile::GonioDefaultMap& map);

// gonio-default: the registers poll() reads (map.poll_block_start(), poll_block_count() words).
// A block of the wrong length is a protocol error.
Result<DecodedStatus> decode_poll_block(std::span<const std::uint16_t> block, const profile::GonioDefaultMap& map,
                                        double steps_per_radian);

// applied-motion: the alarm, status and position read in one block (map.poll_block()); the
// position becomes radians as angle_at_zero + counts / steps_per_radian. Homed and the strategy's
// own window are the strategy's (applied_motion.cpp): here homed is false, in_position the drive's
// bit. A block of the wrong length is a protocol error.
Result<DecodedStatus> decode_applied_motion_block(std::span<const std::uint16_t> block,
                                                  const profile::AppliedMotionMap& map, double steps_per_radian,
                                                  double angle_at_zero = 0.0);

}  // namespace gonio::drivers::modbus
