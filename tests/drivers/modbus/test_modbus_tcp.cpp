// The Modbus driver against the in-test libmodbus TCP server: register contents, moves and
// backlash legs, soft-limit refusal, and every error path (timeout, exception, drop, garble).
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "gonio/drivers/modbus_axis.hpp"
#include "axis_settings.hpp"
#include "test_server.hpp"
#include "controller_profiles.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;
using gonio::test::ScriptedFault;
using gonio::test::ServerFault;
using gonio::test::TestModbusServer;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

AxisSettings settings() { return gonio::test::example_axis_settings(); }

LinkOptions fast_options() {
  LinkOptions o;
  o.response_timeout = std::chrono::milliseconds(250);
  o.max_retries = 3;
  o.backoff_initial = std::chrono::milliseconds(1);
  o.backoff_max = std::chrono::milliseconds(4);
  return o;
}

std::shared_ptr<ModbusLink> tcp_link(const TestModbusServer& server, LinkOptions o = fast_options()) {
  auto link = ModbusLink::tcp({"127.0.0.1", server.port()}, std::move(o));
  EXPECT_TRUE(link.ok());
  return *link;
}

// Polls until the move is over; bounded by a count, not by time.
AxisState settle(ModbusAxis& axis, int max_polls = 50) {
  AxisState s;
  for (int i = 0; i < max_polls; ++i) {
    auto r = axis.poll();
    EXPECT_TRUE(r.ok()) << (r.ok() ? "" : r.error().describe());
    if (!r.ok()) return s;
    s = *r;
    if (!s.moving) return s;
  }
  ADD_FAILURE() << "axis still moving after " << max_polls << " polls";
  return s;
}

}  // namespace

TEST(ModbusTcp, ConfigureWritesRegistersAndReadsIdentity) {
  auto server = TestModbusServer::tcp({1, 2});
  auto link = tcp_link(*server);
  ModbusAxis a1(link, 1, gonio::test::gonio_default()), a2(link, 2, gonio::test::gonio_default());
  ASSERT_TRUE(a1.configure(settings()).ok());
  auto s2 = settings();
  s2.speed = 40.0 * kDeg;
  s2.acceleration = 80.0 * kDeg;
  ASSERT_TRUE(a2.configure(s2).ok());
  EXPECT_EQ(server->reg32(1, 6), 30000);  // steps/s at 1000 steps/deg
  EXPECT_EQ(server->reg32(1, 8), 60000);
  EXPECT_EQ(server->reg(1, 12), 5);
  EXPECT_EQ(server->reg32(2, 6), 40000);
  EXPECT_EQ(server->reg32(2, 8), 80000);
  ASSERT_TRUE(a1.identity());
  EXPECT_EQ(a1.identity()->model, "GOAX-100");
  EXPECT_EQ(a1.identity()->firmware, 103);
  EXPECT_EQ(a1.identity()->firmware_text(), "1.03");
  EXPECT_EQ(server->connections(), 1u);  // both units over one connection
}

TEST(ModbusTcp, WrongModelIsRefused) {
  auto server = TestModbusServer::tcp({1});
  server->set_reg(1, 100, ('X' << 8) | 'Y');
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  auto st = axis.configure(settings());
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.error().message.find("XYAX-100"), std::string::npos) << st.error().message;
  EXPECT_NE(st.error().message.find("GOAX-100"), std::string::npos);
}

TEST(ModbusTcp, MoveFromBelowIsOneLeg) {
  auto server = TestModbusServer::tcp({1});
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  ASSERT_TRUE(axis.move_to(5.0 * kDeg).ok());
  EXPECT_EQ(server->reg32(1, 2), 5000);
  const auto s = settle(axis);
  EXPECT_TRUE(s.in_position);
  EXPECT_NEAR(s.position, 5.0 * kDeg, 1e-9);
  const auto log = server->move_log();
  ASSERT_EQ(log.size(), 1u);
  EXPECT_EQ(log[0], (std::pair<int, std::int32_t>{1, 5000}));
}

TEST(ModbusTcp, MoveFromAboveTakesUpBacklashInTwoLegs) {
  auto server = TestModbusServer::tcp({1});
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  ASSERT_TRUE(axis.move_to(5.0 * kDeg).ok());
  settle(axis);
  ASSERT_TRUE(axis.move_to(1.0 * kDeg).ok());
  // While the take-up leg is done the axis is still reported moving.
  bool saw_leg_one_arrival = false;
  AxisState s;
  for (int i = 0; i < 50; ++i) {
    auto r = axis.poll();
    ASSERT_TRUE(r.ok());
    s = *r;
    if (server->move_log().size() == 3 && !saw_leg_one_arrival) {
      saw_leg_one_arrival = true;
      EXPECT_TRUE(s.moving);
      EXPECT_FALSE(s.in_position);
    }
    if (!s.moving) break;
  }
  EXPECT_TRUE(saw_leg_one_arrival);
  EXPECT_TRUE(s.in_position);
  EXPECT_NEAR(s.position, 1.0 * kDeg, 1e-9);
  const auto log = server->move_log();
  ASSERT_EQ(log.size(), 3u);
  EXPECT_EQ(log[1].second, 1000 - 20);
  EXPECT_EQ(log[2].second, 1000);
}

TEST(ModbusTcp, TakeUpIsClampedAtTheSoftLimit) {
  auto server = TestModbusServer::tcp({1});
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  ASSERT_TRUE(axis.move_to(-184.99 * kDeg).ok());  // from 0, above: take-up would be -185.01
  settle(axis);
  const auto log = server->move_log();
  ASSERT_EQ(log.size(), 2u);
  EXPECT_EQ(log[0].second, -185000);  // clamped to the soft limit, never past it
  EXPECT_EQ(log[1].second, -184990);
  for (const auto& [unit, target] : log) {
    EXPECT_GE(target, -185000);
    EXPECT_LE(target, 185000);
  }
}

TEST(ModbusTcp, TargetOutsideSoftLimitsIsRefusedWithoutTraffic) {
  auto server = TestModbusServer::tcp({1});
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  const auto before = server->requests();
  auto st = axis.move_to(190.0 * kDeg);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().kind, ErrorKind::invalid_argument);
  EXPECT_FALSE(st.error().retryable);
  EXPECT_NE(st.error().message.find("190 deg"), std::string::npos) << st.error().message;
  EXPECT_NE(st.error().message.find("[-185 deg, 185 deg]"), std::string::npos);
  EXPECT_FALSE(axis.move_to(std::nan("")).ok());
  EXPECT_EQ(server->requests(), before);
  EXPECT_TRUE(server->move_log().empty());
}

TEST(ModbusTcp, TwoUnitsShareOneLinkIndependently) {
  auto server = TestModbusServer::tcp({1, 2});
  auto link = tcp_link(*server);
  ModbusAxis a1(link, 1, gonio::test::gonio_default()), a2(link, 2, gonio::test::gonio_default());
  ASSERT_TRUE(a1.configure(settings()).ok());
  ASSERT_TRUE(a2.configure(settings()).ok());
  ASSERT_TRUE(a1.move_to(10.0 * kDeg).ok());
  ASSERT_TRUE(a2.move_to(20.0 * kDeg).ok());
  EXPECT_NEAR(settle(a1).position, 10.0 * kDeg, 1e-9);
  EXPECT_NEAR(settle(a2).position, 20.0 * kDeg, 1e-9);
  EXPECT_EQ(server->reg32(1, 4), 10000);
  EXPECT_EQ(server->reg32(2, 4), 20000);
  const auto stats = link->stats();
  EXPECT_EQ(stats.errors_of(ErrorKind::timeout), 0u);
  EXPECT_EQ(stats.attempts, stats.requests);
  EXPECT_GT(stats.requests, 10u);
}

TEST(ModbusTcp, HomeStopEmergencyStop) {
  auto server = TestModbusServer::tcp({1});
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  server->set_reg(1, 11, 250);  // HOME_OFFSET = 250 steps
  ASSERT_TRUE(axis.home().ok());
  EXPECT_EQ(server->reg(1, 0), 2);
  auto s = settle(axis);
  EXPECT_TRUE(s.homed);
  EXPECT_NEAR(s.position, 0.25 * kDeg, 1e-9);
  ASSERT_TRUE(axis.move_to(50.0 * kDeg).ok());
  ASSERT_TRUE(axis.stop().ok());
  EXPECT_EQ(server->reg(1, 0), 3);
  EXPECT_FALSE(axis.move_in_progress());
  ASSERT_TRUE(axis.emergency_stop().ok());
  EXPECT_EQ(server->reg(1, 0), 5);
  s = *axis.poll();
  EXPECT_FALSE(s.moving);
}

TEST(ModbusTcp, TimeoutsAreRetriedWithBackoff) {
  auto server = TestModbusServer::tcp({1});
  auto link = tcp_link(*server);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  link->reset_stats();
  server->push_faults({{ServerFault::timeout}, {ServerFault::timeout}});
  auto r = axis.poll();
  ASSERT_TRUE(r.ok()) << r.error().describe();
  const auto stats = link->stats();
  EXPECT_EQ(stats.requests, 1u);
  EXPECT_EQ(stats.attempts, 3u);
  EXPECT_EQ(stats.retries, 2u);
  EXPECT_EQ(stats.errors_of(ErrorKind::timeout), 2u);
  EXPECT_EQ(stats.failures, 0u);
  // A timed-out attempt lasts the response timeout (250 ms) and lands in the 500 ms bucket.
  EXPECT_GE(stats.latency_max_micros, 240000.0);
  EXPECT_GE(stats.latency[LinkStats::kBucketUpperMicros.size() - 2], 2u);
}

TEST(ModbusTcp, TimeoutsBeyondTheRetryBudgetFail) {
  auto server = TestModbusServer::tcp({1});
  std::vector<std::string> logs;
  auto options = fast_options();
  options.max_retries = 2;
  options.log = [&](LogLevel, const std::string& m) { logs.push_back(m); };
  auto link = tcp_link(*server, options);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  server->push_faults({{ServerFault::timeout}, {ServerFault::timeout}, {ServerFault::timeout}});
  auto r = axis.poll();
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().kind, ErrorKind::timeout);
  EXPECT_TRUE(r.error().retryable);
  EXPECT_EQ(r.error().native_code, ETIMEDOUT);
  EXPECT_TRUE(axis.last_status().state.faults.communication);
  EXPECT_EQ(link->stats().failures, 1u);
  EXPECT_FALSE(logs.empty());
  // The link recovers: the next poll goes through.
  EXPECT_TRUE(axis.poll().ok());
}

TEST(ModbusTcp, ExceptionReplyCarriesItsCode) {
  auto server = TestModbusServer::tcp({1});
  auto link = tcp_link(*server);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  server->push_faults({{ServerFault::exception, 2}});
  auto r = axis.poll();
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().kind, ErrorKind::exception);
  EXPECT_EQ(r.error().native_code, 2);
  EXPECT_FALSE(r.error().retryable);
  EXPECT_EQ(link->stats().retries, 0u);  // exceptions are not retried

  server->push_faults({{ServerFault::exception, 6}});
  auto st = axis.move_to(1.0 * kDeg);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().native_code, 6);
  EXPECT_TRUE(st.error().retryable);  // busy: may work later
}

TEST(ModbusTcp, DroppedConnectionIsReconnected) {
  auto server = TestModbusServer::tcp({1});
  auto link = tcp_link(*server);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  server->push_faults({{ServerFault::drop}});
  auto r = axis.poll();
  ASSERT_TRUE(r.ok()) << r.error().describe();
  const auto stats = link->stats();
  EXPECT_EQ(stats.reconnects, 1u);
  EXPECT_EQ(stats.errors_of(ErrorKind::disconnected), 1u);
  EXPECT_EQ(server->connections(), 2u);
}

TEST(ModbusTcp, ServerGoneIsDisconnectedError) {
  auto server = TestModbusServer::tcp({1});
  const int port = server->port();
  auto options = fast_options();
  options.max_reconnects = 1;
  auto link = ModbusLink::tcp({"127.0.0.1", port}, options);
  ASSERT_TRUE(link.ok());
  ModbusAxis axis(*link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  server.reset();  // the port is closed now
  auto r = axis.poll();
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().kind, ErrorKind::disconnected);
  EXPECT_TRUE(r.error().retryable);
}

TEST(ModbusTcp, GarbledReplyIsRetried) {
  auto server = TestModbusServer::tcp({1});
  auto link = tcp_link(*server);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  link->reset_stats();
  server->push_faults({{ServerFault::corrupt}});
  auto r = axis.poll();
  ASSERT_TRUE(r.ok()) << r.error().describe();
  EXPECT_EQ(link->stats().errors_of(ErrorKind::protocol), 1u);
  EXPECT_EQ(link->stats().retries, 1u);
}

TEST(ModbusTcp, StallAbortsTheSequenceAndIsReported) {
  auto server = TestModbusServer::tcp({1});
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  ASSERT_TRUE(axis.move_to(5.0 * kDeg).ok());
  settle(axis);
  server->stall_next_move(1);
  ASSERT_TRUE(axis.move_to(1.0 * kDeg).ok());  // two legs planned; the first stalls
  const auto s = settle(axis);
  EXPECT_FALSE(s.moving);
  EXPECT_TRUE(s.faults.stall);
  EXPECT_FALSE(s.in_position);
  EXPECT_EQ(server->move_log().size(), 2u);  // the final leg was never commanded
  auto st = axis.move_to(2.0 * kDeg);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().kind, ErrorKind::device_fault);
  ASSERT_TRUE(axis.clear_faults().ok());
  EXPECT_TRUE(axis.move_to(2.0 * kDeg).ok());
}

TEST(ModbusTcp, RebootIsLostHoming) {
  auto server = TestModbusServer::tcp({1});
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  ASSERT_TRUE(axis.home().ok());
  ASSERT_TRUE(settle(axis).homed);
  server->reboot(1);
  auto s = axis.poll();
  ASSERT_TRUE(s.ok());
  EXPECT_FALSE(s->homed);
  EXPECT_TRUE(axis.last_status().rebooted);
}

TEST(ModbusTcp, InvalidSettingsSendNothing) {
  auto server = TestModbusServer::tcp({1});
  ModbusAxis axis(tcp_link(*server), 1, gonio::test::gonio_default());
  auto s = settings();
  s.soft_min = s.soft_max;
  auto st = axis.configure(s);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().kind, ErrorKind::invalid_argument);
  EXPECT_EQ(server->requests(), 0u);
  EXPECT_FALSE(axis.move_to(0.0).ok());  // not configured
  EXPECT_EQ(server->requests(), 0u);
}

TEST(ModbusTcp, StatsSummaryNamesErrors) {
  auto server = TestModbusServer::tcp({1});
  auto link = tcp_link(*server);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  server->push_faults({{ServerFault::timeout}});
  ASSERT_TRUE(axis.poll().ok());
  const auto text = link->stats().summary();
  EXPECT_NE(text.find("timeout=1"), std::string::npos) << text;
  EXPECT_NE(text.find("p50"), std::string::npos) << text;
}
