// The Modbus driver over RTU on a pty pair: the in-test libmodbus RTU server (one slave) runs on
// the master side, the driver opens the slave path. CRC errors and timeouts are retried.
#include <gtest/gtest.h>

#include <modbus.h>

#include <cerrno>
#include <numbers>

#include "gonio/drivers/modbus_axis.hpp"
#include "test_server.hpp"
#include "controller_profiles.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;
using gonio::test::ScriptedFault;
using gonio::test::ServerFault;
using gonio::test::TestModbusServer;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

AxisSettings settings() {
  AxisSettings s;
  s.speed = 30.0 * kDeg;
  s.acceleration = 60.0 * kDeg;
  s.soft_min = -185.0 * kDeg;
  s.soft_max = 185.0 * kDeg;
  s.backlash = 0.02 * kDeg;
  s.in_position_window = 0.005 * kDeg;
  return s;
}

std::shared_ptr<ModbusLink> rtu_link(const TestModbusServer& server, int max_retries = 3) {
  LinkOptions o;
  o.response_timeout = std::chrono::milliseconds(250);
  o.max_retries = max_retries;
  o.backoff_initial = std::chrono::milliseconds(1);
  o.backoff_max = std::chrono::milliseconds(4);
  auto link = ModbusLink::rtu({server.device(), 115200, 'N', 8, 1}, o);
  EXPECT_TRUE(link.ok());
  return *link;
}

}  // namespace

TEST(ModbusRtu, ConfigureMovePollOverAPty) {
  auto server = TestModbusServer::rtu(3);
  auto link = rtu_link(*server);
  ModbusAxis axis(link, 3, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  EXPECT_EQ(server->reg32(3, 6), 30000);
  EXPECT_EQ(axis.identity()->model, "GOAX-100");
  ASSERT_TRUE(axis.move_to(-12.5 * kDeg).ok());
  AxisState s;
  for (int i = 0; i < 20; ++i) {
    auto r = axis.poll();
    ASSERT_TRUE(r.ok()) << r.error().describe();
    s = *r;
    if (!s.moving) break;
  }
  EXPECT_TRUE(s.in_position);
  EXPECT_NEAR(s.position, -12.5 * kDeg, 1e-9);
  // From 0 down to -12.5 arrives from above: two legs.
  const auto log = server->move_log();
  ASSERT_EQ(log.size(), 2u);
  EXPECT_EQ(log[0].second, -12520);
  EXPECT_EQ(log[1].second, -12500);
  EXPECT_EQ(link->stats().errors_of(ErrorKind::crc), 0u);
}

TEST(ModbusRtu, CorruptedCrcIsRetried) {
  auto server = TestModbusServer::rtu(1);
  auto link = rtu_link(*server);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  link->reset_stats();
  server->push_faults({{ServerFault::corrupt}});
  auto r = axis.poll();
  ASSERT_TRUE(r.ok()) << r.error().describe();
  const auto stats = link->stats();
  EXPECT_EQ(stats.errors_of(ErrorKind::crc), 1u);
  EXPECT_EQ(stats.retries, 1u);
  EXPECT_EQ(stats.attempts, 2u);
}

TEST(ModbusRtu, PersistentCrcErrorsFailAsCrc) {
  auto server = TestModbusServer::rtu(1);
  auto link = rtu_link(*server, 2);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  server->push_faults({{ServerFault::corrupt}, {ServerFault::corrupt}, {ServerFault::corrupt}});
  auto r = axis.poll();
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().kind, ErrorKind::crc);
  EXPECT_TRUE(r.error().retryable);
  EXPECT_EQ(r.error().native_code, EMBBADCRC);
}

TEST(ModbusRtu, TimeoutThenRetrySucceeds) {
  auto server = TestModbusServer::rtu(1);
  auto link = rtu_link(*server);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  link->reset_stats();
  server->push_faults({{ServerFault::timeout}});
  auto r = axis.poll();
  ASSERT_TRUE(r.ok()) << r.error().describe();
  EXPECT_EQ(link->stats().errors_of(ErrorKind::timeout), 1u);
  EXPECT_EQ(link->stats().retries, 1u);
}

TEST(ModbusRtu, ExceptionReplyOverRtu) {
  auto server = TestModbusServer::rtu(1);
  auto link = rtu_link(*server);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  server->push_faults({{ServerFault::exception, 3}});
  auto st = axis.home();
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().kind, ErrorKind::exception);
  EXPECT_EQ(st.error().native_code, 3);
}

TEST(ModbusRtu, MissingDeviceIsAnIoError) {
  LinkOptions o;
  o.max_reconnects = 0;
  auto link = ModbusLink::rtu({"/dev/gonio-no-such-tty", 115200, 'N', 8, 1}, o);
  ASSERT_TRUE(link.ok());
  auto r = (*link)->read_registers(1, 1, 5);
  ASSERT_FALSE(r.ok());
  EXPECT_NE(r.error().message.find("/dev/gonio-no-such-tty"), std::string::npos);
  EXPECT_EQ(r.error().native_code, ENOENT);
}
