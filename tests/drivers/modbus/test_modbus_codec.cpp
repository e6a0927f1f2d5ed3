// Pure parts of the Modbus driver: word codecs, status decoding, profile checks, error mapping,
// rate-limited logging, backlash planning.
#include <gtest/gtest.h>
#include <modbus.h>

#include <cerrno>
#include <numbers>

#include "gonio/drivers/modbus_axis.hpp"
#include "gonio/drivers/modbus_link.hpp"
#include "gonio/drivers/modbus_log.hpp"
#include "gonio/drivers/modbus_profile.hpp"
#include "gonio/profile/families.hpp"
#include "controller_profiles.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;
using namespace gonio::test::gonio_default_map;  // the map as docs/devices/gonio-default.md writes it

namespace {

const gonio::profile::GonioDefaultMap& map() {
  static const auto m = std::get<gonio::profile::GonioDefaultMap>(gonio::profile::gonio_default_map(gonio::test::gonio_default()));
  return m;
}
DecodedStatus decode_status(std::uint16_t status, std::int32_t steps, double spr) {
  return gonio::drivers::modbus::decode_status(status, steps, spr, map());
}
constexpr double kDefaultStepsPerRadian = 1000.0 * 180.0 / std::numbers::pi;

}  // namespace

TEST(ModbusCodec, Int32HighFirstPutsHighWordFirst) {
  const auto w = encode_i32(0x12345678, WordOrder::high_first);
  EXPECT_EQ(w[0], 0x1234);
  EXPECT_EQ(w[1], 0x5678);
  EXPECT_EQ(decode_i32(w[0], w[1], WordOrder::high_first), 0x12345678);
}

TEST(ModbusCodec, Int32LowFirstSwapsWords) {
  const auto w = encode_i32(0x12345678, WordOrder::low_first);
  EXPECT_EQ(w[0], 0x5678);
  EXPECT_EQ(w[1], 0x1234);
  EXPECT_EQ(decode_i32(w[0], w[1], WordOrder::low_first), 0x12345678);
  // Read in the wrong order the value is different: the order matters.
  EXPECT_NE(decode_i32(w[0], w[1], WordOrder::high_first), 0x12345678);
}

TEST(ModbusCodec, NegativeInt32RoundTripsInBothOrders) {
  for (std::int32_t v : {-1, -5000, -185000, std::numeric_limits<std::int32_t>::min(),
                         std::numeric_limits<std::int32_t>::max(), 0, 1, 65536, -65536}) {
    for (auto order : {WordOrder::high_first, WordOrder::low_first}) {
      const auto w = encode_i32(v, order);
      EXPECT_EQ(decode_i32(w[0], w[1], order), v) << v;
    }
  }
  const auto w = encode_i32(-2, WordOrder::high_first);
  EXPECT_EQ(w[0], 0xFFFF);
  EXPECT_EQ(w[1], 0xFFFE);
}

TEST(ModbusCodec, Uint32RoundTripsAboveInt32Range) {
  const std::uint32_t v = 0xF0000001u;
  for (auto order : {WordOrder::high_first, WordOrder::low_first}) {
    const auto w = encode_u32(v, order);
    EXPECT_EQ(decode_u32(w[0], w[1], order), v);
  }
  EXPECT_EQ(decode_u32(0x0001, 0x0000, WordOrder::high_first), 65536u);
  EXPECT_EQ(decode_u32(0x0001, 0x0000, WordOrder::low_first), 1u);
}

TEST(ModbusCodec, AsciiHighByteFirstAndTrimmed) {
  const std::uint16_t regs[] = {('G' << 8) | 'O', ('A' << 8) | 'X', ('-' << 8) | '1', ('0' << 8) | '0'};
  EXPECT_EQ(decode_ascii(regs), "GOAX-100");
  const std::uint16_t padded[] = {('A' << 8) | 'B', (' ' << 8) | 0};
  EXPECT_EQ(decode_ascii(padded), "AB");
}

TEST(ModbusCodec, WordOrderNames) {
  EXPECT_EQ(word_order_from_string("high_first"), WordOrder::high_first);
  EXPECT_EQ(word_order_from_string("low_first"), WordOrder::low_first);
  EXPECT_FALSE(word_order_from_string("big"));
}

TEST(ModbusProfile, DefaultMatchesRegisterMap) {
  // profiles/gonio-default.toml against the document's table (controller_profiles.hpp).
  const auto& p = map();
  EXPECT_EQ(p.control, reg::control);
  EXPECT_EQ(p.status, reg::status);
  EXPECT_EQ(p.target, reg::target);
  EXPECT_EQ(p.position, reg::position);
  EXPECT_EQ(p.speed, reg::speed);
  EXPECT_EQ(p.acceleration, reg::accel);
  EXPECT_EQ(p.home_offset, reg::home_offset);
  EXPECT_EQ(p.window, reg::window);
  EXPECT_EQ(p.fault_code, reg::fault_code);
  EXPECT_EQ(p.move_count, reg::move_count);
  EXPECT_EQ(p.ident, reg::ident);
  EXPECT_EQ(p.ident_registers, 4);
  EXPECT_EQ(p.firmware, reg::firmware);
  EXPECT_EQ(p.word_order, WordOrder::high_first);
  EXPECT_EQ(p.bit.moving, status_bit::moving);
  EXPECT_EQ(p.bit.in_position, status_bit::in_position);
  EXPECT_EQ(p.bit.homed, status_bit::homed);
  EXPECT_EQ(p.bit.stall, status_bit::stall);
  EXPECT_EQ(p.bit.following_error, status_bit::following_error);
  EXPECT_EQ(p.bit.limit_low, status_bit::limit_low);
  EXPECT_EQ(p.bit.limit_high, status_bit::limit_high);
  EXPECT_EQ(p.bit.home_switch, status_bit::home_switch);
  EXPECT_EQ(p.bit.fault_latched, status_bit::fault_latched);
  EXPECT_EQ(p.bit.rebooted, status_bit::rebooted);
  EXPECT_EQ(p.code.move, 1);
  EXPECT_EQ(p.code.home, 2);
  EXPECT_EQ(p.code.stop, 3);
  EXPECT_EQ(p.code.clear_faults, 4);
  EXPECT_EQ(p.code.emergency_stop, 5);
  EXPECT_EQ(p.model, "GOAX-100");
  // The poll reads addresses 0..5? No: STATUS..POSITION is 1..5.
  EXPECT_EQ(p.poll_block_start(), 1);
  EXPECT_EQ(p.poll_block_count(), 5);
  EXPECT_FALSE(gonio::profile::check_profile(gonio::test::gonio_default()));
  EXPECT_FALSE(gonio::protocol::builtin_profile("acme"));
}

TEST(ModbusProfile, RejectsFarApartStatusAndPosition) {
  auto p = gonio::test::gonio_default();
  p.registers["position"].address = 300;
  const auto problem = gonio::profile::check_profile(p);
  ASSERT_TRUE(problem);
  EXPECT_NE(problem->what.find("125"), std::string::npos) << problem->what;
  AxisScale scale;
  scale.steps_per_degree = 0;
  EXPECT_NE(scale.validate().value_or("").find("steps_per_degree"), std::string::npos);
}

TEST(ModbusStatus, DecodesEveryBit) {
  const double spr = 1000.0 * 180.0 / std::numbers::pi;
  auto d = decode_status(0, 5000, spr);
  EXPECT_NEAR(d.state.position, 5.0 * std::numbers::pi / 180.0, 1e-12);
  EXPECT_FALSE(d.state.moving || d.state.in_position || d.state.homed || d.state.faults.any());

  d = decode_status(status_bit::moving | status_bit::homed, -1, spr);
  EXPECT_TRUE(d.state.moving);
  EXPECT_TRUE(d.state.homed);
  EXPECT_FALSE(d.state.in_position);
  EXPECT_LT(d.state.position, 0.0);

  d = decode_status(status_bit::in_position | status_bit::homed, 0, spr);
  EXPECT_TRUE(d.state.in_position);

  d = decode_status(status_bit::stall | status_bit::fault_latched, 0, spr);
  EXPECT_TRUE(d.state.faults.stall);
  EXPECT_TRUE(d.fault_latched);
  EXPECT_FALSE(d.state.faults.limit);

  d = decode_status(status_bit::following_error, 0, spr);
  EXPECT_TRUE(d.state.faults.following_error);
  d = decode_status(status_bit::limit_low, 0, spr);
  EXPECT_TRUE(d.state.faults.limit && d.limit_low && !d.limit_high);
  d = decode_status(status_bit::limit_high, 0, spr);
  EXPECT_TRUE(d.state.faults.limit && d.limit_high);
  d = decode_status(status_bit::home_switch, 0, spr);
  EXPECT_TRUE(d.home_switch);
  EXPECT_FALSE(d.state.faults.any());
}

TEST(ModbusStatus, RebootedMeansNotHomed) {
  const auto d = decode_status(status_bit::homed | status_bit::rebooted | status_bit::in_position,
                               0, 1.0);
  EXPECT_TRUE(d.rebooted);
  EXPECT_FALSE(d.state.homed);
}

TEST(ModbusStatus, MovingIsNeverInPosition) {
  const auto d = decode_status(status_bit::moving | status_bit::in_position, 0, 1.0);
  EXPECT_TRUE(d.state.moving);
  EXPECT_FALSE(d.state.in_position);
}

TEST(ModbusStatus, PollBlockUsesProfileOffsetsAndWordOrder) {
  auto p = map();
  const auto pos = encode_i32(-123456, WordOrder::high_first);
  const std::uint16_t block[] = {status_bit::homed, 0, 0, pos[0], pos[1]};
  auto d = decode_poll_block(block, p, kDefaultStepsPerRadian);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->position_steps, -123456);
  EXPECT_TRUE(d->state.homed);

  p.word_order = WordOrder::low_first;
  const auto low = encode_i32(-123456, WordOrder::low_first);
  const std::uint16_t block_low[] = {0, 0, 0, low[0], low[1]};
  EXPECT_EQ(decode_poll_block(block_low, p, kDefaultStepsPerRadian)->position_steps, -123456);

  const std::uint16_t short_block[] = {0, 0, 0};
  auto bad = decode_poll_block(short_block, p, kDefaultStepsPerRadian);
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.error().kind, ErrorKind::protocol);
}

TEST(ModbusErrors, ExceptionRepliesKeepTheirCode) {
  for (int code = 1; code <= 11; ++code) {
    if (code == 9) continue;  // no exception 09 in the standard (libmodbus has no EMBX for it)
    const auto e = translate_modbus_error(MODBUS_ENOBASE + code, "read");
    EXPECT_EQ(e.kind, ErrorKind::exception) << code;
    EXPECT_EQ(e.native_code, code);
    EXPECT_EQ(e.native_text, modbus_strerror(MODBUS_ENOBASE + code));
  }
  EXPECT_TRUE(translate_modbus_error(EMBXSBUSY, "x").retryable);
  EXPECT_FALSE(translate_modbus_error(EMBXILADD, "x").retryable);
  EXPECT_FALSE(translate_modbus_error(EMBXILVAL, "x").retryable);
}

TEST(ModbusErrors, TransportErrorsMapToKinds) {
  struct Case {
    int errnum;
    ErrorKind kind;
    bool retryable;
  };
  const Case cases[] = {
      {ETIMEDOUT, ErrorKind::timeout, true},       {EMBBADCRC, ErrorKind::crc, true},
      {EMBBADDATA, ErrorKind::protocol, true},     {EMBBADEXC, ErrorKind::protocol, true},
      {EMBUNKEXC, ErrorKind::protocol, true},      {EMBMDATA, ErrorKind::protocol, false},
      {ECONNRESET, ErrorKind::disconnected, true}, {EPIPE, ErrorKind::disconnected, true},
      {ECONNREFUSED, ErrorKind::disconnected, true}, {EBADF, ErrorKind::disconnected, true},
      {ENOENT, ErrorKind::io, false},
  };
  for (const auto& c : cases) {
    const auto e = translate_modbus_error(c.errnum, "unit 1: read");
    EXPECT_EQ(e.kind, c.kind) << c.errnum;
    EXPECT_EQ(e.retryable, c.retryable) << c.errnum;
    EXPECT_EQ(e.native_code, c.errnum);
    EXPECT_EQ(e.native_text, modbus_strerror(c.errnum));
    EXPECT_NE(e.message.find("unit 1: read"), std::string::npos);
    EXPECT_NE(e.describe().find(e.native_text), std::string::npos);
  }
}

TEST(ModbusRateLimitedLog, CollapsesRepeatsWithCount) {
  using namespace std::chrono;
  steady_clock::time_point now{};
  std::vector<std::string> out;
  {
    RateLimitedLog log([&](LogLevel, const std::string& m) { out.push_back(m); }, seconds(10),
                       [&] { return now; });
    log.log(LogLevel::warning, "timeout/1", "unit 1 timed out");
    for (int i = 0; i < 12; ++i) {
      now += milliseconds(500);
      log.log(LogLevel::warning, "timeout/1", "unit 1 timed out");
    }
    log.log(LogLevel::warning, "timeout/2", "unit 2 timed out");  // another key: not collapsed
    ASSERT_EQ(out.size(), 2u);
    EXPECT_EQ(log.suppressed_total(), 12u);
    now += seconds(10);
    log.log(LogLevel::warning, "timeout/1", "unit 1 timed out");
    ASSERT_EQ(out.size(), 3u);
    EXPECT_EQ(out[2], "unit 1 timed out (12 more in 10 s)");
    log.log(LogLevel::warning, "timeout/1", "unit 1 timed out");
  }
  // The destructor flushes the pending repeat.
  ASSERT_EQ(out.size(), 4u);
  EXPECT_EQ(out[3], "unit 1 timed out (1 more in 10 s)");
}

TEST(ModbusBacklash, SameSideIsOneLeg) {
  auto p = ModbusAxis::plan_move(0, 5000, 20, +1, -185000, 185000);
  EXPECT_FALSE(p.take_up);
  EXPECT_EQ(p.target, 5000);
  p = ModbusAxis::plan_move(5000, 0, 20, -1, -185000, 185000);
  EXPECT_FALSE(p.take_up);
}

TEST(ModbusBacklash, OtherSideGoesPastFirst) {
  auto p = ModbusAxis::plan_move(5000, 0, 20, +1, -185000, 185000);
  ASSERT_TRUE(p.take_up);
  EXPECT_EQ(*p.take_up, -20);
  EXPECT_EQ(p.target, 0);
  p = ModbusAxis::plan_move(0, 5000, 20, -1, -185000, 185000);
  ASSERT_TRUE(p.take_up);
  EXPECT_EQ(*p.take_up, 5020);
}

TEST(ModbusBacklash, TakeUpIsClampedInsideSoftLimits) {
  auto p = ModbusAxis::plan_move(0, -184990, 20, +1, -185000, 185000);
  ASSERT_TRUE(p.take_up);
  EXPECT_EQ(*p.take_up, -185000);
  // At the limit itself there is no room: one leg.
  p = ModbusAxis::plan_move(0, -185000, 20, +1, -185000, 185000);
  EXPECT_FALSE(p.take_up);
  p = ModbusAxis::plan_move(0, 184995, 20, -1, -185000, 185000);
  ASSERT_TRUE(p.take_up);
  EXPECT_EQ(*p.take_up, 185000);
}

TEST(ModbusBacklash, ZeroBacklashIsOneLeg) {
  EXPECT_FALSE(ModbusAxis::plan_move(5000, 0, 0, +1, -185000, 185000).take_up);
}

TEST(ModbusAxisSettings, NamesWhatIsWrong) {
  AxisSettings s;
  s.speed = 0.5;
  s.acceleration = 1.0;
  s.soft_min = -1.0;
  s.soft_max = 1.0;
  s.backlash = 0.001;
  s.in_position_window = 0.0001;
  const ModbusAxis axis(nullptr, 1, gonio::test::gonio_default());
  EXPECT_FALSE(axis.validate(s)) << axis.validate(s).value_or("");
  auto bad = s;
  bad.speed = -1;
  EXPECT_NE(axis.validate(bad).value_or("").find("speed"), std::string::npos);
  bad = s;
  bad.soft_min = 2.0;
  EXPECT_NE(axis.validate(bad).value_or("").find("soft limits"), std::string::npos);
  bad = s;
  bad.backlash_side = 0;
  EXPECT_NE(axis.validate(bad).value_or("").find("backlash_side"), std::string::npos);
  bad = s;
  bad.in_position_window = 10.0;  // 573k steps: too big for a u16
  EXPECT_NE(axis.validate(bad).value_or("").find("in_position_window"), std::string::npos);
}

TEST(ModbusLinkStats, QuantilesFromBuckets) {
  LinkStats s;
  s.latency[1] = 90;  // <= 100 us
  s.latency[5] = 10;  // <= 2000 us
  EXPECT_EQ(s.latency_quantile_upper_micros(0.5), 100.0);
  EXPECT_EQ(s.latency_quantile_upper_micros(0.95), 2000.0);
}

TEST(ModbusLinkOptions, UrgentSettingsAreChecked) {
  LinkOptions o;
  EXPECT_FALSE(o.validate()) << o.validate().value_or("");
  o.urgent_attempts = 0;
  EXPECT_NE(o.validate().value_or("").find("urgent_attempts must be 1..5"), std::string::npos) << o.validate().value_or("");
  o.urgent_attempts = 6;
  EXPECT_NE(o.validate().value_or("").find("got 6"), std::string::npos) << o.validate().value_or("");
  o.urgent_attempts = 2;
  o.urgent_response_timeout = o.response_timeout + std::chrono::milliseconds(1);
  EXPECT_NE(o.validate().value_or("").find("urgent_response_timeout"), std::string::npos) << o.validate().value_or("");
  o.urgent_response_timeout = std::chrono::milliseconds(25);
  o.urgent_connect_timeout = std::chrono::milliseconds(0);
  EXPECT_NE(o.validate().value_or("").find("urgent_connect_timeout"), std::string::npos) << o.validate().value_or("");
  auto link = ModbusLink::tcp({"127.0.0.1", 502}, o);
  ASSERT_FALSE(link.ok());
  EXPECT_EQ(link.error().kind, ErrorKind::invalid_argument);
}

TEST(ModbusStatus, GonioDefaultReportsNoStopInput) {
  // The profile has no STATUS bit for the controller's hardware stop input: the field stays
  // empty, whatever the word says, rather than claiming the input is inactive.
  const std::uint16_t block[] = {0xFFFF, 0, 0, 0, 0};
  auto d = decode_poll_block(block, map(), kDefaultStepsPerRadian);
  ASSERT_TRUE(d.ok());
  EXPECT_FALSE(d->state.stop_input.has_value());
}
