// The driver against gonio-sim's Modbus server (in process), over TCP and over RTU on a pty,
// with each Modbus and axis fault kind of the fault script.
#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <numbers>
#include <thread>

#include "gonio/drivers/modbus_axis.hpp"
#include "axis_settings.hpp"
#include "gonio/sim/axis_model.hpp"
#include "gonio/sim/faults.hpp"
#include "gonio/sim/modbus_server.hpp"
#include "controller_profiles.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;
namespace sim = gonio::sim;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

sim::Fault fault(sim::FaultKind kind, std::int64_t after, std::int64_t count = 1, int code = 4) {
  sim::Fault f;
  f.kind = kind;
  f.unit = 1;
  f.after = after;
  f.count = count;
  f.code = code;
  return f;
}

sim::SimAxisConfig axis_config() {
  sim::SimAxisConfig c;
  c.name = "sample";
  c.unit = 1;
  c.speed = 30.0;
  c.acceleration = 60.0;
  c.hard_min = -190.0;
  c.hard_max = 190.0;
  c.backlash = 0.02;
  return c;
}

AxisSettings settings() { return gonio::test::example_axis_settings(); }

// One simulated axis behind gonio-sim's server, and the driver on one link to it.
struct SimRig {
  explicit SimRig(bool rtu, std::vector<sim::Fault> faults = {})
      : clock(200.0), script(std::move(faults), 7), axis(axis_config(), clock, nullptr, &script),
        server(clock, &script) {
    LinkOptions o;
    o.response_timeout = std::chrono::milliseconds(300);
    o.max_retries = 3;
    o.backoff_initial = std::chrono::milliseconds(1);
    o.backoff_max = std::chrono::milliseconds(4);
    if (rtu) {
      const std::string path = server.add_rtu(axis);
      link = *ModbusLink::rtu({path, 115200, 'N', 8, 1}, o);
    } else {
      const int port = server.add_tcp({&axis});
      link = *ModbusLink::tcp({"127.0.0.1", port}, o);
    }
    driver = std::make_unique<ModbusAxis>(link, 1, gonio::test::gonio_default());
  }
  // Polls until the axis stops, bounded in count and in wall time.
  AxisState settle() {
    AxisState s;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    for (int i = 0; i < 100000 && std::chrono::steady_clock::now() < deadline; ++i) {
      auto r = driver->poll();
      EXPECT_TRUE(r.ok()) << (r.ok() ? "" : r.error().describe());
      if (!r.ok()) return s;
      s = *r;
      if (!s.moving) return s;
    }
    ADD_FAILURE() << "axis still moving";
    return s;
  }
  // Requests the driver made so far (the simulator's fault counter counts them too).
  std::int64_t attempts() const { return static_cast<std::int64_t>(link->stats().attempts); }

  sim::VirtualClock clock;
  sim::FaultScript script;
  sim::SimAxis axis;
  sim::ModbusServer server;
  std::shared_ptr<ModbusLink> link;
  std::unique_ptr<ModbusAxis> driver;
};

class ModbusSim : public ::testing::TestWithParam<bool> {};

constexpr std::int64_t kConfigureRequests = 5;  // SPEED, ACCEL, WINDOW writes; IDENT, FIRMWARE reads

}  // namespace

TEST_P(ModbusSim, ConfigureHomeMoveWithBacklash) {
  SimRig rig(GetParam());
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  EXPECT_EQ(rig.driver->identity()->model, "GOAX-100");
  ASSERT_EQ(rig.attempts(), kConfigureRequests);
  ASSERT_TRUE(rig.driver->clear_faults().ok());
  ASSERT_TRUE(rig.driver->home().ok());
  EXPECT_TRUE(rig.settle().homed);
  ASSERT_TRUE(rig.driver->move_to(10.0 * kDeg).ok());
  auto s = rig.settle();
  EXPECT_TRUE(s.in_position);
  EXPECT_NEAR(s.position, 10.0 * kDeg, 0.006 * kDeg);
  EXPECT_EQ(s.legs_started, 1u);
  ASSERT_TRUE(rig.driver->move_to(2.0 * kDeg).ok());  // from above: take-up leg first
  s = rig.settle();
  EXPECT_TRUE(s.in_position);
  EXPECT_NEAR(s.position, 2.0 * kDeg, 0.006 * kDeg);
  EXPECT_NEAR(rig.axis.state().target, 2.0, 1e-9);
  EXPECT_EQ(rig.axis.state().move_count, 3);  // one leg, then two
  EXPECT_EQ(s.legs_started, 3u);              // what goniod times its polls by
  EXPECT_EQ(rig.link->stats().failures, 0u);
}

TEST_P(ModbusSim, TimeoutBurstIsRetried) {
  SimRig rig(GetParam(), {fault(sim::FaultKind::modbus_timeout, kConfigureRequests, 2)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  auto r = rig.driver->poll();
  ASSERT_TRUE(r.ok()) << r.error().describe();
  EXPECT_EQ(rig.link->stats().errors_of(ErrorKind::timeout), 2u);
  EXPECT_EQ(rig.link->stats().retries, 2u);
}

TEST_P(ModbusSim, CorruptReplyIsRetried) {
  SimRig rig(GetParam(), {fault(sim::FaultKind::modbus_crc, kConfigureRequests)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  auto r = rig.driver->poll();
  ASSERT_TRUE(r.ok()) << r.error().describe();
  // RTU: a wrong CRC; TCP: a wrong transaction id (garbled frame).
  const auto kind = GetParam() ? ErrorKind::crc : ErrorKind::protocol;
  EXPECT_EQ(rig.link->stats().errors_of(kind), 1u);
  EXPECT_EQ(rig.link->stats().retries, 1u);
}

TEST_P(ModbusSim, ExceptionIsAnErrorWithItsCode) {
  SimRig rig(GetParam(), {fault(sim::FaultKind::modbus_exception, kConfigureRequests, 1, 4)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  auto r = rig.driver->poll();
  ASSERT_FALSE(r.ok());
  EXPECT_EQ(r.error().kind, ErrorKind::exception);
  EXPECT_EQ(r.error().native_code, 4);
  EXPECT_FALSE(r.error().retryable);
  EXPECT_TRUE(rig.driver->poll().ok());
}

TEST_P(ModbusSim, DropIsReconnected) {
  SimRig rig(GetParam(), {fault(sim::FaultKind::modbus_drop, kConfigureRequests)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  auto r = rig.driver->poll();
  ASSERT_TRUE(r.ok()) << r.error().describe();
  if (GetParam()) {
    EXPECT_EQ(rig.link->stats().errors_of(ErrorKind::timeout), 1u);  // RTU: a drop is silence
  } else {
    EXPECT_EQ(rig.link->stats().reconnects, 1u);
    EXPECT_EQ(rig.server.stats().connections, 2u);
  }
}

TEST_P(ModbusSim, RebootIsLostHoming) {
  SimRig rig(GetParam(), {fault(sim::FaultKind::axis_reboot, 0)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->clear_faults().ok());
  ASSERT_TRUE(rig.driver->home().ok());
  ASSERT_TRUE(rig.settle().homed);
  ASSERT_TRUE(rig.driver->move_to(20.0 * kDeg).ok());  // the first move reboots the controller
  const auto s = rig.settle();
  EXPECT_FALSE(s.homed);
  EXPECT_TRUE(rig.driver->last_status().rebooted);
  EXPECT_FALSE(rig.driver->move_in_progress());
}

TEST_P(ModbusSim, StallStopsTheAxisAndIsReported) {
  SimRig rig(GetParam(), {fault(sim::FaultKind::axis_stall, 0)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->clear_faults().ok());
  ASSERT_TRUE(rig.driver->move_to(20.0 * kDeg).ok());
  const auto s = rig.settle();
  EXPECT_FALSE(s.moving);
  EXPECT_TRUE(s.faults.stall);
  EXPECT_FALSE(s.in_position);
  EXPECT_TRUE(rig.driver->last_status().fault_latched);
  auto st = rig.driver->move_to(5.0 * kDeg);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().kind, ErrorKind::device_fault);
}

TEST_P(ModbusSim, LimitTripStopsTheAxisAndIsReported) {
  SimRig rig(GetParam(), {fault(sim::FaultKind::axis_limit, 0)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->clear_faults().ok());
  ASSERT_TRUE(rig.driver->move_to(20.0 * kDeg).ok());
  const auto s = rig.settle();
  EXPECT_FALSE(s.moving);
  EXPECT_TRUE(s.faults.limit);
  EXPECT_FALSE(s.in_position);
}

// An emergency stop from another thread while the driver moves and chains backlash legs: once
// emergency_stop() has returned, no move reaches the controller (the sim counts every move), and
// move_to and home are refused until the stop is released.
TEST_P(ModbusSim, EmergencyStopFromAnotherThreadHoldsTheAxis) {
  SimRig rig(GetParam());
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->clear_faults().ok());
  ASSERT_TRUE(rig.driver->home().ok());
  rig.settle();
  for (int round = 0; round < 12; ++round) {
    // Alternately up and down: every second move takes a take-up leg that poll() chains.
    const double target = (round % 2 ? 1.0 : 3.0) * kDeg;
    ASSERT_TRUE(rig.driver->move_to(target).ok()) << "round " << round;
    std::atomic<bool> stopped{false};
    std::thread mover([&] {
      while (!stopped) {
        auto r = rig.driver->poll();
        if (!r.ok() || !r->moving) break;
      }
    });
    // A different moment of the move each round (its own wall time: the sim runs 200 times fast).
    std::this_thread::sleep_for(std::chrono::microseconds(50 * round));
    ASSERT_TRUE(rig.driver->emergency_stop().ok());
    const auto moves = rig.axis.state().move_count;
    stopped = true;
    mover.join();
    for (int k = 0; k < 5; ++k) ASSERT_TRUE(rig.driver->poll().ok());
    EXPECT_EQ(rig.axis.state().move_count, moves) << "a leg was commanded after the emergency stop";
    auto refused = rig.driver->move_to(2.0 * kDeg);
    ASSERT_FALSE(refused.ok());
    EXPECT_NE(refused.error().message.find("emergency stop"), std::string::npos) << refused.error().message;
    EXPECT_FALSE(rig.driver->home().ok());
    EXPECT_EQ(rig.axis.state().move_count, moves);
    rig.driver->release_emergency_stop();
    ASSERT_TRUE(rig.driver->clear_faults().ok());
  }
  ASSERT_TRUE(rig.driver->move_to(2.0 * kDeg).ok());
  EXPECT_TRUE(rig.settle().in_position);
}

INSTANTIATE_TEST_SUITE_P(TcpAndRtu, ModbusSim, ::testing::Values(false, true),
                         [](const auto& param_info) { return param_info.param ? "rtu" : "tcp"; });
