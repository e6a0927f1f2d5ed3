#include <algorithm>

#include "gonio/drivers/modbus_frame.hpp"

namespace gonio::drivers::modbus {

namespace {

void put_word(std::vector<std::uint8_t>& out, unsigned value) {
  out.push_back(static_cast<std::uint8_t>((value >> 8) & 0xFFu));
  out.push_back(static_cast<std::uint8_t>(value & 0xFFu));
}

unsigned word_at(std::span<const std::uint8_t> bytes, std::size_t at) {
  return (static_cast<unsigned>(bytes[at]) << 8) | bytes[at + 1];
}

std::string hex(unsigned value) {
  static const char digits[] = "0123456789ABCDEF";
  std::string out = "0x";
  out.push_back(digits[(value >> 4) & 0xF]);
  out.push_back(digits[value & 0xF]);
  return out;
}

ReplyCheck verdict(ReplyVerdict v, std::string why = {}) {
  ReplyCheck c;
  c.verdict = v;
  c.why = std::move(why);
  return c;
}

// The PDU (function code onward) against the request. `mismatch` is what a reply that belongs to
// another request is: stale on a serial line (nothing else tells it apart), unexpected on TCP
// (where the transaction id already matched).
ReplyCheck check_pdu(const FrameRequest& r, std::span<const std::uint8_t> pdu,
                     ReplyVerdict mismatch) {
  if (pdu.empty()) return verdict(ReplyVerdict::unexpected, "empty reply");
  const auto function = static_cast<unsigned>(r.function);
  if (pdu[0] == (function | 0x80u)) {
    if (pdu.size() != 2)
      return verdict(ReplyVerdict::unexpected, "exception reply of the wrong length");
    ReplyCheck c = verdict(ReplyVerdict::exception);
    c.exception_code = pdu[1];
    return c;
  }
  if (pdu[0] != function) {
    return verdict(mismatch, "reply of function " + hex(pdu[0]) + " to a request of function " +
                                 hex(function));
  }
  switch (r.function) {
    case FunctionCode::read_holding_registers: {
      if (pdu.size() < 2)
        return verdict(ReplyVerdict::unexpected, "read reply without a byte count");
      const std::size_t bytes = pdu[1];
      if (bytes != 2u * r.count) {
        return verdict(mismatch, "reply holds " + std::to_string(bytes / 2) + " registers, " +
                                     std::to_string(r.count) + " were asked for");
      }
      if (pdu.size() != 2 + bytes)
        return verdict(ReplyVerdict::unexpected, "read reply of the wrong length");
      ReplyCheck c = verdict(ReplyVerdict::ok);
      c.registers.reserve(r.count);
      for (std::size_t i = 0; i < r.count; ++i) {
        c.registers.push_back(static_cast<std::uint16_t>(word_at(pdu, 2 + 2 * i)));
      }
      return c;
    }
    case FunctionCode::write_single_register:
    case FunctionCode::write_multiple_registers: {
      if (pdu.size() != 5)
        return verdict(ReplyVerdict::unexpected, "write reply of the wrong length");
      const unsigned address = word_at(pdu, 1), second = word_at(pdu, 3);
      // 06 echoes address and value; 16 echoes address and register count.
      const unsigned expected = r.function == FunctionCode::write_single_register
                                    ? (r.values.empty() ? 0u : r.values[0])
                                    : r.count;
      if (address != r.address || second != expected) {
        return verdict(mismatch, "reply echoes address " + std::to_string(address) + " and " +
                                     std::to_string(second) + ", the request was address " +
                                     std::to_string(r.address) + " and " +
                                     std::to_string(expected));
      }
      return verdict(ReplyVerdict::ok);
    }
  }
  return verdict(ReplyVerdict::unexpected, "unknown function");
}

}  // namespace

std::vector<std::uint8_t> encode_request(const FrameRequest& r) {
  std::vector<std::uint8_t> out;
  out.reserve(7 + 2 * r.values.size());
  out.push_back(static_cast<std::uint8_t>(r.unit));
  out.push_back(static_cast<std::uint8_t>(r.function));
  put_word(out, r.address);
  switch (r.function) {
    case FunctionCode::read_holding_registers:
      put_word(out, r.count);
      break;
    case FunctionCode::write_single_register:
      put_word(out, r.values.empty() ? 0u : r.values[0]);
      break;
    case FunctionCode::write_multiple_registers:
      put_word(out, r.count);
      out.push_back(static_cast<std::uint8_t>(2 * r.count));
      for (std::size_t i = 0; i < r.count && i < r.values.size(); ++i) put_word(out, r.values[i]);
      break;
  }
  return out;
}

std::vector<std::uint8_t> encode_tcp_adu(std::uint16_t transaction,
                                         std::span<const std::uint8_t> unit_and_pdu) {
  std::vector<std::uint8_t> out;
  out.reserve(6 + unit_and_pdu.size());
  put_word(out, transaction);
  put_word(out, 0);  // protocol: Modbus
  put_word(out, static_cast<unsigned>(unit_and_pdu.size()));
  out.insert(out.end(), unit_and_pdu.begin(), unit_and_pdu.end());
  return out;
}

ReplyCheck check_tcp_reply(const FrameRequest& r, std::uint16_t transaction,
                           std::span<const std::uint16_t> abandoned,
                           std::span<const std::uint8_t> adu) {
  if (adu.size() < 8)
    return verdict(ReplyVerdict::unexpected, "frame shorter than an MBAP header and a function");
  const auto id = static_cast<std::uint16_t>(word_at(adu, 0));
  if (id != transaction) {
    if (std::find(abandoned.begin(), abandoned.end(), id) != abandoned.end()) {
      return verdict(ReplyVerdict::stale, "late reply to transaction " + std::to_string(id));
    }
    return verdict(ReplyVerdict::unexpected, "transaction id " + std::to_string(id) +
                                                 ", expected " + std::to_string(transaction));
  }
  if (word_at(adu, 2) != 0) return verdict(ReplyVerdict::unexpected, "MBAP protocol id is not 0");
  if (word_at(adu, 4) != adu.size() - 6)
    return verdict(ReplyVerdict::unexpected, "MBAP length disagrees with the frame");
  if (adu[6] != r.unit) {
    return verdict(ReplyVerdict::unexpected, "reply from unit " + std::to_string(adu[6]) +
                                                 " to a request for unit " +
                                                 std::to_string(r.unit));
  }
  return check_pdu(r, adu.subspan(7), ReplyVerdict::unexpected);
}

ReplyCheck check_rtu_reply(const FrameRequest& r, std::span<const std::uint8_t> frame) {
  if (frame.size() < 2)
    return verdict(ReplyVerdict::unexpected, "frame shorter than a unit and a function");
  if (frame[0] != r.unit) {
    return verdict(ReplyVerdict::stale, "frame from unit " + std::to_string(frame[0]));
  }
  return check_pdu(r, frame.subspan(1), ReplyVerdict::stale);
}

}  // namespace gonio::drivers::modbus
