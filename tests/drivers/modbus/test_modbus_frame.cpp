// The link's own request frames and the check of a reply against its request (modbus_frame.hpp):
// what lets a late reply to an abandoned request be discarded instead of taken for a later one's.
#include <gtest/gtest.h>

#include <array>
#include <cstdint>
#include <vector>

#include "gonio/drivers/modbus_frame.hpp"

using namespace gonio::drivers::modbus;

namespace {

using Bytes = std::vector<std::uint8_t>;

FrameRequest read_request(int unit, std::uint16_t address, std::uint16_t count) {
  FrameRequest r;
  r.unit = unit;
  r.function = FunctionCode::read_holding_registers;
  r.address = address;
  r.count = count;
  return r;
}

FrameRequest write_one(int unit, std::uint16_t address, std::uint16_t value) {
  FrameRequest r;
  r.unit = unit;
  r.function = FunctionCode::write_single_register;
  r.address = address;
  r.values = {value};
  return r;
}

FrameRequest write_many(int unit, std::uint16_t address, std::vector<std::uint16_t> values) {
  FrameRequest r;
  r.unit = unit;
  r.function = FunctionCode::write_multiple_registers;
  r.address = address;
  r.count = static_cast<std::uint16_t>(values.size());
  r.values = std::move(values);
  return r;
}

// A reply under an MBAP header.
Bytes tcp(std::uint16_t transaction, Bytes unit_and_pdu) {
  return encode_tcp_adu(transaction, unit_and_pdu);
}

}  // namespace

TEST(ModbusFrame, EncodesTheThreeFunctionsAsTheSpecificationLaysThemOut) {
  EXPECT_EQ(encode_request(read_request(1, 1, 5)), (Bytes{0x01, 0x03, 0x00, 0x01, 0x00, 0x05}));
  EXPECT_EQ(encode_request(write_one(17, 0, 5)), (Bytes{0x11, 0x06, 0x00, 0x00, 0x00, 0x05}));
  EXPECT_EQ(encode_request(write_many(2, 2, {0x0001, 0xF448})),
            (Bytes{0x02, 0x10, 0x00, 0x02, 0x00, 0x02, 0x04, 0x00, 0x01, 0xF4, 0x48}));
}

TEST(ModbusFrame, TcpAduCarriesTransactionProtocolAndLength) {
  const Bytes pdu = encode_request(read_request(1, 1, 5));
  EXPECT_EQ(encode_tcp_adu(0x1234, pdu),
            (Bytes{0x12, 0x34, 0x00, 0x00, 0x00, 0x06, 0x01, 0x03, 0x00, 0x01, 0x00, 0x05}));
}

TEST(ModbusFrame, TcpReplyToItsRequestIsOkWithItsRegisters) {
  const auto request = read_request(1, 1, 2);
  const auto check =
      check_tcp_reply(request, 7, {}, tcp(7, {0x01, 0x03, 0x04, 0x00, 0x06, 0xFF, 0xFE}));
  ASSERT_EQ(check.verdict, ReplyVerdict::ok) << check.why;
  EXPECT_EQ(check.registers, (std::vector<std::uint16_t>{0x0006, 0xFFFE}));
}

TEST(ModbusFrame, TcpReplyToAnAbandonedTransactionIsStaleOtherwiseUnexpected) {
  // The same echo the stop expects, but under the transaction id of an earlier write: only the id
  // tells them apart.
  const auto stop = write_one(1, 0, 5);
  const Bytes late = tcp(6, {0x01, 0x06, 0x00, 0x00, 0x00, 0x05});
  const std::array<std::uint16_t, 2> abandoned{4, 6};
  EXPECT_EQ(check_tcp_reply(stop, 9, abandoned, late).verdict, ReplyVerdict::stale);
  const auto unknown = check_tcp_reply(stop, 9, {}, late);
  EXPECT_EQ(unknown.verdict, ReplyVerdict::unexpected);
  EXPECT_NE(unknown.why.find("transaction id 6, expected 9"), std::string::npos) << unknown.why;
  EXPECT_EQ(check_tcp_reply(stop, 6, {}, late).verdict, ReplyVerdict::ok);
}

TEST(ModbusFrame, TcpReplyWithAWrongEchoUnitOrLengthIsUnexpected) {
  const auto stop = write_one(1, 0, 5);
  EXPECT_EQ(check_tcp_reply(stop, 3, {}, tcp(3, {0x01, 0x06, 0x00, 0x00, 0x00, 0x01})).verdict,
            ReplyVerdict::unexpected);
  EXPECT_EQ(check_tcp_reply(stop, 3, {}, tcp(3, {0x02, 0x06, 0x00, 0x00, 0x00, 0x05})).verdict,
            ReplyVerdict::unexpected);
  Bytes wrong_length = tcp(3, {0x01, 0x06, 0x00, 0x00, 0x00, 0x05});
  wrong_length[5] = 9;
  EXPECT_EQ(check_tcp_reply(stop, 3, {}, wrong_length).verdict, ReplyVerdict::unexpected);
  const auto read = read_request(1, 1, 5);
  const auto short_read = check_tcp_reply(read, 3, {}, tcp(3, {0x01, 0x03, 0x02, 0x00, 0x01}));
  EXPECT_EQ(short_read.verdict, ReplyVerdict::unexpected);
  EXPECT_NE(short_read.why.find("holds 1 registers, 5 were asked for"), std::string::npos)
      << short_read.why;
}

TEST(ModbusFrame, ExceptionReplyCarriesItsCode) {
  const auto stop = write_one(1, 0, 5);
  const auto tcp_check = check_tcp_reply(stop, 2, {}, tcp(2, {0x01, 0x86, 0x04}));
  EXPECT_EQ(tcp_check.verdict, ReplyVerdict::exception);
  EXPECT_EQ(tcp_check.exception_code, 4);
  const auto rtu_check = check_rtu_reply(stop, Bytes{0x01, 0x86, 0x06});
  EXPECT_EQ(rtu_check.verdict, ReplyVerdict::exception);
  EXPECT_EQ(rtu_check.exception_code, 6);
}

TEST(ModbusFrame, RtuReplyThatAnswersAnotherRequestIsStale) {
  const auto stop = write_one(1, 0, 5);
  EXPECT_EQ(check_rtu_reply(stop, Bytes{0x01, 0x06, 0x00, 0x00, 0x00, 0x05}).verdict,
            ReplyVerdict::ok);
  // The late echo of CONTROL = 1, a late read, a frame of another unit.
  EXPECT_EQ(check_rtu_reply(stop, Bytes{0x01, 0x06, 0x00, 0x00, 0x00, 0x01}).verdict,
            ReplyVerdict::stale);
  EXPECT_EQ(check_rtu_reply(stop, Bytes{0x01, 0x03, 0x02, 0x00, 0x01}).verdict,
            ReplyVerdict::stale);
  EXPECT_EQ(check_rtu_reply(stop, Bytes{0x02, 0x06, 0x00, 0x00, 0x00, 0x05}).verdict,
            ReplyVerdict::stale);
  // A read of another length (the identity read) is not the poll's.
  const auto poll = read_request(1, 1, 5);
  EXPECT_EQ(check_rtu_reply(poll, Bytes{0x01, 0x03, 0x02, 0x00, 0x67}).verdict,
            ReplyVerdict::stale);
  // 16 echoes address and count.
  const auto target = write_many(1, 2, {0, 5000});
  EXPECT_EQ(check_rtu_reply(target, Bytes{0x01, 0x10, 0x00, 0x02, 0x00, 0x02}).verdict,
            ReplyVerdict::ok);
  EXPECT_EQ(check_rtu_reply(target, Bytes{0x01, 0x10, 0x00, 0x06, 0x00, 0x02}).verdict,
            ReplyVerdict::stale);
}

TEST(ModbusFrame, TruncatedFramesAreUnexpected) {
  const auto poll = read_request(1, 1, 2);
  EXPECT_EQ(check_rtu_reply(poll, Bytes{0x01}).verdict, ReplyVerdict::unexpected);
  EXPECT_EQ(check_rtu_reply(poll, Bytes{0x01, 0x03, 0x04, 0x00}).verdict, ReplyVerdict::unexpected);
  EXPECT_EQ(check_rtu_reply(poll, Bytes{0x01, 0x83}).verdict, ReplyVerdict::unexpected);
  EXPECT_EQ(check_tcp_reply(poll, 1, {}, Bytes{0x00, 0x01, 0x00, 0x00, 0x00, 0x01, 0x01}).verdict,
            ReplyVerdict::unexpected);
}
