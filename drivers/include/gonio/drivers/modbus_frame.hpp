// Modbus request frames and the check of a reply against its request, pure (no libmodbus, no
// I/O). The link sends these frames itself and matches what comes back, so that a wait for a
// reply can be abandoned and a reply arriving after its request was given up is never taken for
// a later request's (Modbus Application Protocol v1.1b3 sections 6.3, 6.6, 6.12 and 7; Modbus
// Messaging on TCP/IP v1.0b section 3.1.3, the MBAP header).
#pragma once

#include <cstdint>
#include <span>
#include <string>
#include <vector>

namespace gonio::drivers::modbus {

enum class FunctionCode : std::uint8_t {
  read_holding_registers = 0x03,
  write_single_register = 0x06,
  write_multiple_registers = 0x10,
};

struct FrameRequest {
  int unit = 1;
  FunctionCode function = FunctionCode::read_holding_registers;
  std::uint16_t address = 0;
  std::uint16_t count = 1;            // registers read or written (1 for function 06)
  std::vector<std::uint16_t> values;  // 06 and 16: the registers written
};

// Unit id followed by the PDU: what modbus_send_raw_request takes (on RTU libmodbus appends the
// CRC), and the tail of a TCP ADU.
std::vector<std::uint8_t> encode_request(const FrameRequest& request);
// MBAP header (transaction id, protocol 0, length) followed by `unit_and_pdu`.
std::vector<std::uint8_t> encode_tcp_adu(std::uint16_t transaction,
                                         std::span<const std::uint8_t> unit_and_pdu);

enum class ReplyVerdict {
  ok,          // the reply to this request; `registers` holds what a read returned
  exception,   // the device refused this request with `exception_code`
  stale,       // a reply to an earlier request: discard it and keep waiting for this one's
  unexpected,  // a garbled or foreign frame; `why` says what is wrong
};

struct ReplyCheck {
  ReplyVerdict verdict = ReplyVerdict::unexpected;
  std::uint8_t exception_code = 0;
  std::vector<std::uint16_t> registers;
  std::string why;
};

// One TCP ADU (MBAP header first) against its request. A frame with another transaction id is
// stale when that id is in `abandoned` (requests given up on this connection), otherwise
// unexpected; so is a wrong protocol id, unit, function, echo or register count.
ReplyCheck check_tcp_reply(const FrameRequest& request, std::uint16_t transaction,
                           std::span<const std::uint16_t> abandoned,
                           std::span<const std::uint8_t> adu);

// One RTU frame (unit id first, CRC already checked and left off) against its request. A serial
// line has no transaction id, so a late reply is recognised by what it says: another unit, another
// function, another echoed address, value or count (06, 16) or another register count (03) makes
// the frame stale. A reply identical to this request's cannot be told from it.
ReplyCheck check_rtu_reply(const FrameRequest& request, std::span<const std::uint8_t> frame);

}  // namespace gonio::drivers::modbus
