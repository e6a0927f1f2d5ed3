// Modbus motor-controller register profile (docs/register-map.md, profile `gonio-default`), the
// 32-bit word codecs and the pure decoder of the STATUS/POSITION block. No libmodbus here.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>

#include "gonio/drivers/axis.hpp"
#include "gonio/drivers/result.hpp"

namespace gonio::drivers::modbus {

// Order of the two 16-bit registers of a 32-bit value on the wire.
enum class WordOrder { high_first, low_first };

std::optional<WordOrder> word_order_from_string(std::string_view name);  // "high_first" | "low_first"
const char* to_string(WordOrder order);

// CONTROL register command codes.
enum class ControlCode : std::uint16_t {
  move = 1,
  home = 2,
  stop = 3,
  clear_faults = 4,
  emergency_stop = 5,
};

// STATUS register bits.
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

// Addresses (0-based, as on the wire) of each holding register, the word order of 32-bit values
// and the scaling. 32-bit registers occupy `address` and `address + 1`.
struct RegisterProfile {
  std::string name = "gonio-default";
  std::uint16_t control = 0;
  std::uint16_t status = 1;
  std::uint16_t target = 2;       // i32
  std::uint16_t position = 4;     // i32
  std::uint16_t speed = 6;        // u32, steps/s
  std::uint16_t acceleration = 8; // u32, steps/s^2
  std::uint16_t home_offset = 10; // i32
  std::uint16_t window = 12;      // u16, steps
  std::uint16_t fault_code = 13;  // u16
  std::uint16_t move_count = 14;  // u16
  std::uint16_t ident = 100;      // ident_registers registers, two ASCII chars each, high byte first
  std::uint16_t ident_registers = 4;
  std::uint16_t firmware = 104;   // u16, version x100
  WordOrder word_order = WordOrder::high_first;
  double steps_per_degree = 1000.0;
  std::string expected_model = "GOAX-100";  // configure() refuses another model; empty: accept any

  double steps_per_radian() const;
  // The one read that poll() makes: from min(status, position) to max(status, position + 1).
  std::uint16_t poll_block_start() const;
  std::uint16_t poll_block_count() const;

  // Empty when valid; otherwise what is wrong and how to fix it.
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// The built-in profiles by name ("gonio-default"); nullopt for an unknown name.
std::optional<RegisterProfile> builtin_profile(std::string_view name);

// 32-bit values as two registers in the given word order.
std::array<std::uint16_t, 2> encode_u32(std::uint32_t value, WordOrder order);
std::array<std::uint16_t, 2> encode_i32(std::int32_t value, WordOrder order);
std::uint32_t decode_u32(std::uint16_t first, std::uint16_t second, WordOrder order);
std::int32_t decode_i32(std::uint16_t first, std::uint16_t second, WordOrder order);

// ASCII packed two characters a register, first character in the high byte; trailing NUL and
// spaces are dropped.
std::string decode_ascii(std::span<const std::uint16_t> registers);

// Everything the STATUS word and POSITION say, beyond AxisState.
struct DecodedStatus {
  AxisState state;
  std::int32_t position_steps = 0;
  bool rebooted = false;       // position and homing are lost (state.homed is false then)
  bool fault_latched = false;  // moves are refused until CONTROL = 4
  bool home_switch = false;
  bool limit_low = false, limit_high = false;
};

// Pure decode of one STATUS word and a POSITION in steps (fuzz target).
DecodedStatus decode_status(std::uint16_t status, std::int32_t position_steps,
                            double steps_per_radian);

// Pure decode of the registers read by poll() (poll_block_start, poll_block_count words).
// A block of the wrong length is a protocol error.
Result<DecodedStatus> decode_poll_block(std::span<const std::uint16_t> block,
                                        const RegisterProfile& profile);

}  // namespace gonio::drivers::modbus
