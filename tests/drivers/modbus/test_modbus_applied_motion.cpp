// The applied-motion strategy against gonio-sim's Applied Motion twin (in process), over TCP and
// over RTU on a pty: a move by DI + FP, homing, stops, the alarm word named, the power cycle, and
// a wrong profile refused at connect before anything moves. The vendor's example frames
// (real-devices.md section 1) byte for byte against the twin and against what the driver sends
// are in test_modbus_applied_motion_frames.cpp.
#include <gtest/gtest.h>
#include <modbus.h>

#include <atomic>
#include <chrono>
#include <thread>
#include <numbers>

#include "controller_profiles.hpp"
#include "gonio/drivers/modbus_axis.hpp"
#include "gonio/sim/axis_model.hpp"
#include "gonio/sim/faults.hpp"
#include "gonio/sim/modbus_server.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;
namespace sim = gonio::sim;
namespace gpr = gonio::profile;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
// The manual's map (real-devices.md section 1), written here and not read from the profile.
constexpr int kAccel = 27, kDecel = 28, kVelocity = 29, kDistance = 30;

sim::Fault fault(sim::FaultKind kind, std::int64_t after, std::string alarm = "") {
  sim::Fault f;
  f.kind = kind;
  f.unit = 1;
  f.after = after;
  f.alarm = std::move(alarm);
  return f;
}

sim::SimAxisConfig twin_config(gpr::ControllerProfile profile) {
  sim::SimAxisConfig c;
  c.name = "sample";
  c.unit = 1;
  c.steps_per_degree = 1000.0;  // counts per degree of the stage (a gearbox after the motor)
  c.speed = 30.0;
  c.acceleration = 60.0;
  c.hard_min = -190.0;
  c.hard_max = 190.0;
  c.profile = std::move(profile);
  return c;
}

AxisSettings settings() {
  AxisSettings s;
  s.speed = 30.0 * kDeg;         // 30000 counts/s = 1.5 rev/s at 20000 counts/rev: VE 360
  s.acceleration = 60.0 * kDeg;  // 60000 counts/s^2 = 3 rev/s^2: AC = DE = 18
  s.soft_min = -185.0 * kDeg;
  s.soft_max = 185.0 * kDeg;
  s.in_position_window = 0.005 * kDeg;
  return s;
}

struct AmRig {
  AmRig(bool rtu, std::vector<sim::Fault> faults = {}, gpr::ControllerProfile twin = gonio::test::applied_motion(),
        gpr::ControllerProfile driver_profile = gonio::test::applied_motion())
      : clock(200.0), script(std::move(faults), 7), axis(twin_config(std::move(twin)), clock, nullptr, &script),
        server(clock, &script) {
    LinkOptions o;
    o.response_timeout = std::chrono::milliseconds(300);
    o.backoff_initial = std::chrono::milliseconds(1);
    o.backoff_max = std::chrono::milliseconds(4);
    if (rtu) {
      link = *ModbusLink::rtu({server.add_rtu(axis), 115200, 'N', 8, 1}, o);
    } else {
      port = server.add_tcp({&axis});
      link = *ModbusLink::tcp({"127.0.0.1", port}, o);
    }
    AxisScale scale;
    scale.steps_per_degree = 1000.0;
    driver = std::make_unique<ModbusAxis>(link, 1, driver_profile, scale);
  }
  // Polls until the axis stops; an error ends it (returned through `error`).
  AxisState settle(std::optional<DeviceError>* error = nullptr) {
    AxisState s;
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
    while (std::chrono::steady_clock::now() < deadline) {
      auto r = driver->poll();
      if (!r.ok()) {
        if (error) *error = r.error();
        else ADD_FAILURE() << r.error().describe();
        return s;
      }
      s = *r;
      if (!s.moving) return s;
    }
    ADD_FAILURE() << "axis still moving";
    return s;
  }
  std::uint16_t twin_register(int address) {
    std::uint16_t v = 0;
    EXPECT_EQ(axis.read_registers(address, 1, &v), 0);
    return v;
  }

  sim::VirtualClock clock;
  sim::FaultScript script;
  sim::SimAxis axis;
  sim::ModbusServer server;
  int port = 0;
  std::shared_ptr<ModbusLink> link;
  std::unique_ptr<ModbusAxis> driver;
};

class AppliedMotion : public ::testing::TestWithParam<bool> {};

}  // namespace

TEST_P(AppliedMotion, ConfigureHomeMoveStop) {
  AmRig rig(GetParam());
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  EXPECT_NE(rig.driver->identity()->model.find("20000 steps/rev"), std::string::npos) << rig.driver->identity()->model;
  // The drive's units: VE 1/240 rev/s, AC and DE 1/6 rev/s^2.
  EXPECT_EQ(rig.twin_register(kVelocity), 360);
  EXPECT_EQ(rig.twin_register(kAccel), 18);
  EXPECT_EQ(rig.twin_register(kDecel), 18);
  EXPECT_TRUE(rig.axis.state().enabled);  // ME

  auto s = rig.driver->poll();
  ASSERT_TRUE(s.ok()) << s.error().describe();
  EXPECT_FALSE(s->homed);  // no homing commanded yet: the map has no homed bit
  ASSERT_TRUE(rig.driver->home().ok());
  EXPECT_TRUE(rig.settle().homed);

  ASSERT_TRUE(rig.driver->move_to(10.0 * kDeg).ok());
  EXPECT_EQ(static_cast<std::int32_t>((rig.twin_register(kDistance) << 16) | rig.twin_register(kDistance + 1)), 10000);
  AxisState at = rig.settle();
  EXPECT_TRUE(at.in_position);
  EXPECT_TRUE(at.homed);
  EXPECT_NEAR(at.position, 10.0 * kDeg, 0.002 * kDeg);
  EXPECT_NEAR(rig.axis.state().target, 10.0, 1e-9);

  // SKD: decelerates and stops short of a far target.
  ASSERT_TRUE(rig.driver->move_to(150.0 * kDeg).ok());
  ASSERT_TRUE(rig.driver->stop().ok());
  at = rig.settle();
  EXPECT_FALSE(at.moving);
  EXPECT_LT(at.position, 140.0 * kDeg);
  EXPECT_EQ(rig.link->stats().failures, 0u);
}

TEST_P(AppliedMotion, AlarmMidMoveIsNamedAndFatal) {
  AmRig rig(GetParam(), {fault(sim::FaultKind::axis_alarm, 0, "over_current")});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->home().ok());
  rig.settle();
  ASSERT_TRUE(rig.driver->move_to(20.0 * kDeg).ok());
  std::optional<DeviceError> error;
  rig.settle(&error);
  ASSERT_TRUE(error);
  EXPECT_EQ(error->kind, ErrorKind::device_fault);
  EXPECT_NE(error->message.find("over-current"), std::string::npos) << error->message;
  EXPECT_FALSE(error->retryable);
  EXPECT_FALSE(rig.axis.state().enabled);  // the drive faulted: motor off
  // A move is refused until the alarm is reset; the reset (AX, ME) brings the motor back, unhomed.
  auto refused = rig.driver->move_to(5.0 * kDeg);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.error().message.find("over-current"), std::string::npos) << refused.error().message;
  ASSERT_TRUE(rig.driver->clear_faults().ok());
  auto s = rig.driver->poll();
  ASSERT_TRUE(s.ok()) << s.error().describe();
  EXPECT_FALSE(s->homed);
  EXPECT_TRUE(rig.axis.state().enabled);
}

TEST_P(AppliedMotion, LimitIsNamedAndRetryable) {
  AmRig rig(GetParam(), {fault(sim::FaultKind::axis_limit, 0)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->move_to(20.0 * kDeg).ok());  // upward: the CW (positive) limit
  std::optional<DeviceError> error;
  rig.settle(&error);
  ASSERT_TRUE(error);
  EXPECT_NE(error->message.find("CW limit"), std::string::npos) << error->message;
  EXPECT_TRUE(error->retryable);
}

TEST_P(AppliedMotion, PowerCycleLosesHoming) {
  AmRig rig(GetParam(), {fault(sim::FaultKind::axis_reboot, 0)});
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->home().ok());
  ASSERT_TRUE(rig.settle().homed);
  ASSERT_TRUE(rig.driver->move_to(20.0 * kDeg).ok());  // the drive power-cycles halfway
  const auto s = rig.settle();
  EXPECT_FALSE(s.homed);
  EXPECT_TRUE(rig.driver->last_status().rebooted);
  EXPECT_FALSE(rig.axis.state().enabled);  // it powers up disabled
}

TEST_P(AppliedMotion, EmergencyStopIsSkAndHoldsTheAxis) {
  AmRig rig(GetParam());
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->home().ok());
  rig.settle();
  ASSERT_TRUE(rig.driver->move_to(150.0 * kDeg).ok());
  ASSERT_TRUE(rig.driver->emergency_stop().ok());
  const auto moves = rig.axis.state().move_count;
  auto s = rig.driver->poll();
  ASSERT_TRUE(s.ok());
  EXPECT_FALSE(s->moving);  // SK stops at once: no ramp left
  EXPECT_LT(s->position, 10.0 * kDeg);
  EXPECT_FALSE(rig.driver->move_to(2.0 * kDeg).ok());
  EXPECT_EQ(rig.axis.state().move_count, moves);
}

// As ModbusSim.EmergencyStopFromAnotherThreadHoldsTheAxis, on the Applied Motion twin: SK from
// another thread while the driver moves and chains backlash legs (DI + FP each); once
// emergency_stop() has returned, no move reaches the drive until the stop is released.
TEST_P(AppliedMotion, EmergencyStopFromAnotherThreadHoldsTheAxis) {
  AmRig rig(GetParam());
  AxisSettings s = settings();
  s.backlash = 0.02 * kDeg;
  ASSERT_TRUE(rig.driver->configure(s).ok());
  ASSERT_TRUE(rig.driver->home().ok());
  rig.settle();
  for (int round = 0; round < 8; ++round) {
    const double target = (round % 2 ? 1.0 : 3.0) * kDeg;
    ASSERT_TRUE(rig.driver->move_to(target).ok()) << "round " << round;
    std::atomic<bool> stopped{false};
    std::thread mover([&] {
      while (!stopped) {
        auto r = rig.driver->poll();
        if (!r.ok() || !r->moving) break;
      }
    });
    std::this_thread::sleep_for(std::chrono::microseconds(50 * round));  // another moment of the move
    ASSERT_TRUE(rig.driver->emergency_stop().ok());
    const auto moves = rig.axis.state().move_count;
    stopped = true;
    mover.join();
    for (int k = 0; k < 5; ++k) ASSERT_TRUE(rig.driver->poll().ok());
    EXPECT_EQ(rig.axis.state().move_count, moves) << "a leg was commanded after the emergency stop";
    EXPECT_FALSE(rig.driver->move_to(2.0 * kDeg).ok());
    EXPECT_FALSE(rig.driver->home().ok());
    EXPECT_EQ(rig.axis.state().move_count, moves);
    rig.driver->release_emergency_stop();
  }
  ASSERT_TRUE(rig.driver->move_to(2.0 * kDeg).ok());
  EXPECT_TRUE(rig.settle().in_position);
}

// As ModbusEstop.StopDoesNotWaitForAPollWhoseReplyIsDropped, on the Applied Motion twin: a poll
// whose request the drive swallows waits out its 2 s timeout; SK pre-empts it as the link's
// urgent request and is confirmed long before (the bound proves what it did not wait for).
TEST_P(AppliedMotion, EmergencyStopDoesNotWaitForAPollWhoseReplyIsLost) {
  // Requests before the poll: configure 6 (40053, the poll block, AC, DE, VE, ME), move_to 3 (the
  // poll block, DI, FP): the 10th, the first poll, is swallowed.
  sim::Fault swallow;
  swallow.kind = sim::FaultKind::modbus_timeout;
  swallow.unit = 1;
  swallow.after = 9;
  AmRig rig(GetParam(), {swallow});
  LinkOptions o;
  o.response_timeout = std::chrono::milliseconds(2000);
  o.max_retries = 0;
  const std::string device = rig.link->name().substr(4);  // "rtu /dev/pts/N"
  rig.driver.reset();
  rig.link.reset();
  rig.link = GetParam() ? *ModbusLink::rtu({device, 115200, 'N', 8, 1}, o) : *ModbusLink::tcp({"127.0.0.1", rig.port}, o);
  AxisScale scale;
  scale.steps_per_degree = 1000.0;
  rig.driver = std::make_unique<ModbusAxis>(rig.link, 1, gonio::test::applied_motion(), scale);
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  ASSERT_TRUE(rig.driver->move_to(150.0 * kDeg).ok());
  std::thread poller([&] { (void)rig.driver->poll(); });
  // The poll's request has reached the drive and been swallowed (the script counts it).
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (rig.script.fired()[0] == 0 && std::chrono::steady_clock::now() < deadline) std::this_thread::yield();
  const bool swallowed = rig.script.fired()[0] == 1;
  const auto start = std::chrono::steady_clock::now();
  const Status st = rig.driver->emergency_stop();
  const auto took = std::chrono::steady_clock::now() - start;
  const bool moving = rig.axis.state().moving;
  poller.join();
  ASSERT_TRUE(swallowed) << "the poll never reached the drive";
  ASSERT_TRUE(st.ok()) << st.error().describe();
  EXPECT_LT(took, std::chrono::milliseconds(1000));
  EXPECT_FALSE(moving);
}

TEST_P(AppliedMotion, GonioDefaultDriverIsRefusedBeforeAnyMotion) {
  AmRig rig(GetParam(), {}, gonio::test::applied_motion(), gonio::test::gonio_default());
  auto st = rig.driver->configure(settings());
  ASSERT_FALSE(st.ok());
  // SPEED at 6-7 is the drive's read-only position: exception 12h (not writable).
  EXPECT_EQ(st.error().native_code, 0x12) << st.error().describe();
  EXPECT_NE(st.error().message.find("does not take profile 'gonio-default'"), std::string::npos) << st.error().message;
  EXPECT_EQ(rig.axis.state().move_count, 0);
}

TEST_P(AppliedMotion, AppliedMotionDriverOnAGonioDefaultControllerIsRefused) {
  AmRig rig(GetParam(), {}, gonio::test::gonio_default(), gonio::test::applied_motion());
  auto st = rig.driver->configure(settings());
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.error().message.find("does not speak profile 'applied-motion'"), std::string::npos) << st.error().message;
  EXPECT_NE(st.error().message.find("unit id"), std::string::npos) << st.error().message;
  EXPECT_EQ(rig.axis.state().move_count, 0);
}

TEST_P(AppliedMotion, StepsPerRevolutionMismatchNamesTheSetting) {
  auto twin = gonio::test::applied_motion();
  twin.settings["steps_per_rev"] = std::int64_t{25600};
  AmRig rig(GetParam(), {}, twin);
  auto st = rig.driver->configure(settings());
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.error().message.find("25600"), std::string::npos) << st.error().message;
  EXPECT_NE(st.error().message.find("steps_per_rev"), std::string::npos) << st.error().message;
  EXPECT_NE(rig.twin_register(kVelocity), 360);  // nothing written: VE is the drive's own
  EXPECT_FALSE(rig.axis.state().enabled);  // nothing written: no ME
}

TEST_P(AppliedMotion, SwappedModelIdsNameTheWordOrder) {
  // An STF checked by its model id registers: the twin set to PR 133 (low word first), the
  // driver to the profile's high_first.
  auto stf = gonio::test::applied_motion();
  stf.settings["model_id"] = std::int64_t{77};
  stf.settings["submodel_id"] = std::int64_t{3};
  auto twin = stf;
  twin.word_order = gpr::WordOrder::low_first;
  AmRig rig(GetParam(), {}, twin, stf);
  auto st = rig.driver->configure(settings());
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.error().message.find("word_order = \"low_first\""), std::string::npos) << st.error().message;
  EXPECT_NE(st.error().message.find("PR"), std::string::npos) << st.error().message;
  EXPECT_FALSE(rig.axis.state().enabled);

  AmRig same(GetParam(), {}, stf, stf);
  ASSERT_TRUE(same.driver->configure(settings()).ok());
  EXPECT_NE(same.driver->identity()->model.find("model id 77.3"), std::string::npos) << same.driver->identity()->model;
}

INSTANTIATE_TEST_SUITE_P(TcpAndRtu, AppliedMotion, ::testing::Values(false, true),
                         [](const auto& param_info) { return param_info.param ? "rtu" : "tcp"; });

// The twin's Modbus refusals, as the manual lists them (pp. 9-11), through libmodbus directly.
TEST(AppliedMotionTwin, ExceptionCodesAndTheFiftyRegisterLimit) {
  AmRig rig(false);
  modbus_t* ctx = modbus_new_tcp("127.0.0.1", rig.port);
  ASSERT_NE(ctx, nullptr);
  ASSERT_EQ(modbus_connect(ctx), 0);
  modbus_set_slave(ctx, 1);
  std::uint16_t words[60];
  EXPECT_EQ(modbus_read_registers(ctx, 0, 50, words), 50);
  EXPECT_EQ(modbus_read_registers(ctx, 0, 51, words), -1);
  EXPECT_EQ(errno, EMBXILVAL);  // 03: more than 50 registers
  EXPECT_EQ(modbus_read_input_registers(ctx, 0, 1, words), -1);
  EXPECT_EQ(errno, EMBXILFUN);  // 01: function 04 is not one of 03, 06, 16
  EXPECT_EQ(modbus_read_registers(ctx, 300, 1, words), -1);
  EXPECT_EQ(errno, EMBXILADD);  // 02: past the drive's last register (40200)
  EXPECT_EQ(modbus_write_register(ctx, 2, 1), -1);  // 40003: no register the manual documents
  EXPECT_EQ(errno, EMBXILADD);
  EXPECT_EQ(modbus_write_register(ctx, 124, 0x01), -1);  // no such opcode
  EXPECT_EQ(errno, EMBXILVAL);
  modbus_close(ctx);
  modbus_free(ctx);
  // The drive's own codes (libmodbus has no name for them: the driver's link keeps the code).
  auto st = rig.link->write_register(1, 1, 0);  // 40002, the status code, is read-only
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().native_code, 0x12) << st.error().describe();
  st = rig.link->write_register(1, kVelocity, 0);  // VE = 0 could never move
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().native_code, 0x13) << st.error().describe();
}

// The MDX+ map (applied-motion-mdx): 32-bit alarm and status words, the encoder at 40011-12, AC,
// DE, VE and DI further up; the same strategy and twin front end, another profile.
TEST(AppliedMotionMdx, ConfigureHomeMoveOnTheMdxMap) {
  const auto mdx = gonio::test::builtin("applied-motion-mdx");
  AmRig rig(false, {}, mdx, mdx);
  ASSERT_TRUE(rig.driver->configure(settings()).ok());
  // VE at 40349-50, 32-bit high word first: 30000 counts/s at 10000 counts/rev = 3 rev/s = 720.
  EXPECT_EQ(rig.twin_register(348), 0);
  EXPECT_EQ(rig.twin_register(349), 720);
  ASSERT_TRUE(rig.driver->home().ok());
  EXPECT_TRUE(rig.settle().homed);
  ASSERT_TRUE(rig.driver->move_to(-12.0 * kDeg).ok());
  EXPECT_EQ(static_cast<std::int16_t>(rig.twin_register(351)), -12000);  // DI low word at 40352
  const AxisState at = rig.settle();
  EXPECT_TRUE(at.in_position);
  EXPECT_NEAR(at.position, -12.0 * kDeg, 0.002 * kDeg);
}

// On the MDX+ map the 32-bit status word shows a wrong word order: its bits land in the high word,
// where the profile names none.
TEST(AppliedMotionMdx, AWrongWordOrderIsRefusedAtConnect) {
  const auto mdx = gonio::test::builtin("applied-motion-mdx");
  auto twin = mdx;
  twin.word_order = gpr::WordOrder::low_first;
  AmRig rig(false, {}, twin, mdx);
  auto st = rig.driver->configure(settings());
  ASSERT_FALSE(st.ok());
  EXPECT_NE(st.error().message.find("word order (SCL PR) is likely not the profile's"), std::string::npos)
      << st.error().message;
  EXPECT_FALSE(rig.axis.state().enabled);  // nothing written
}
