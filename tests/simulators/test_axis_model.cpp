// SimAxis physics and registers: trapezoid times against the closed form, backlash, limits, homing.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>

#include "gonio/sim/axis_model.hpp"
#include "controller_profiles.hpp"

using namespace gonio::sim;
using namespace gonio::test::gonio_default_map;  // the map as docs/devices/gonio-default.md writes it

namespace {

SimAxisConfig quiet_config() {
  SimAxisConfig config;
  config.name = "sample";
  config.unit = 1;
  config.steps_per_degree = 1000.0;
  config.speed = 30.0;
  config.acceleration = 60.0;
  config.hard_min = -190.0;
  config.hard_max = 190.0;
  config.home_position = 0.0;
  config.backlash = 0.0;
  config.encoder_noise = 0.0;
  config.following_error = 0.0;
  return config;
}

// Rest-to-rest time over distance d (the header's closed form).
double trapezoid_time(double d, double v, double a) {
  return d >= v * v / a ? d / v + v / a : 2.0 * std::sqrt(d / a);
}

// Polls the model until it is at rest (the virtual clock runs fast); fails after 5 s of wall time.
SimAxisState wait_at_rest(SimAxis& axis) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  for (;;) {
    const SimAxisState s = axis.state();
    if (!s.moving) return s;
    if (std::chrono::steady_clock::now() > deadline) {
      ADD_FAILURE() << "axis still moving after 5 s wall";
      return s;
    }
    std::this_thread::yield();
  }
}

std::int32_t read_i32(SimAxis& axis, int address) {
  std::uint16_t words[2];
  EXPECT_EQ(axis.read_registers(address, 2, words), 0);
  return static_cast<std::int32_t>((static_cast<std::uint32_t>(words[0]) << 16) | words[1]);
}

}  // namespace

TEST(SimAxis, TrapezoidalMoveTakesTheClosedFormTime) {
  VirtualClock clock(1.0);
  SimAxis axis(quiet_config(), clock);
  ASSERT_EQ(axis.move_to(20.0), 0);
  const SimAxisState s = axis.state();
  const double T = trapezoid_time(20.0, 30.0, 60.0);  // 20/30 + 30/60 = 1.1667 s
  EXPECT_NEAR(s.motion_end - s.motion_start, T, 1e-9);
  EXPECT_NEAR(T, 20.0 / 30.0 + 0.5, 1e-12);
  // Mid-move: symmetric profile, halfway in space. Accel phase: x = a t^2 / 2.
  EXPECT_NEAR(axis.state_at(s.motion_start + T / 2).motor, 10.0, 1e-9);
  EXPECT_NEAR(axis.state_at(s.motion_start + 0.25).motor, 0.5 * 60.0 * 0.25 * 0.25, 1e-9);
  EXPECT_NEAR(axis.state_at(s.motion_start + 0.6).velocity, 30.0, 1e-9);  // cruising 0.5..0.667 s
  EXPECT_TRUE(axis.state_at(s.motion_start + T / 2).moving);
  const SimAxisState end = axis.state_at(s.motion_end + 1e-6);
  EXPECT_FALSE(end.moving);
  EXPECT_TRUE(end.in_position);
  EXPECT_DOUBLE_EQ(end.position, 20.0);
}

TEST(SimAxis, TriangularMoveTakesTheClosedFormTime) {
  VirtualClock clock(1.0);
  SimAxis axis(quiet_config(), clock);
  ASSERT_EQ(axis.move_to(-5.0), 0);  // 5 < v^2/a = 15: never reaches full speed
  const SimAxisState s = axis.state();
  const double T = trapezoid_time(5.0, 30.0, 60.0);
  EXPECT_NEAR(s.motion_end - s.motion_start, 2.0 * std::sqrt(5.0 / 60.0), 1e-9);
  EXPECT_NEAR(s.motion_end - s.motion_start, T, 1e-9);
  const SimAxisState mid = axis.state_at(s.motion_start + T / 2);
  EXPECT_NEAR(mid.motor, -2.5, 1e-9);
  EXPECT_NEAR(mid.velocity, -60.0 * T / 2, 1e-9);  // peak speed below the 30 deg/s maximum
  EXPECT_LT(std::abs(mid.velocity), 30.0);
}

TEST(SimAxis, SpeedAndAccelRegistersChangeTheProfile) {
  VirtualClock clock(1.0);
  SimAxis axis(quiet_config(), clock);
  const std::uint16_t speed[2] = {0, 10000};   // 10 deg/s
  const std::uint16_t accel[2] = {0, 40000};   // 40 deg/s^2
  ASSERT_EQ(axis.write_registers(reg::speed, 2, speed), 0);
  ASSERT_EQ(axis.write_registers(reg::accel, 2, accel), 0);
  ASSERT_EQ(axis.move_to(30.0), 0);
  const SimAxisState s = axis.state();
  EXPECT_NEAR(s.motion_end - s.motion_start, trapezoid_time(30.0, 10.0, 40.0), 1e-9);
}

TEST(SimAxis, RetargetWhileMovingReversesThroughRest) {
  VirtualClock clock(1.0);
  SimAxis axis(quiet_config(), clock);
  ASSERT_EQ(axis.move_to(100.0), 0);
  const SimAxisState first = axis.state();
  ASSERT_EQ(axis.move_to(0.0), 0);  // the axis is moving up: it must stop, then come back
  const SimAxisState second = axis.state();
  EXPECT_GE(second.motion_start, first.motion_start);
  const SimAxisState end = axis.state_at(second.motion_end + 1e-6);
  EXPECT_DOUBLE_EQ(end.motor, 0.0);
  EXPECT_FALSE(end.moving);
}

TEST(SimAxis, BacklashLagsTheLoadOnReversal) {
  VirtualClock clock(10000.0);
  SimAxisConfig config = quiet_config();
  config.backlash = 0.02;
  SimAxis axis(config, clock);
  ASSERT_EQ(axis.move_to(10.0), 0);
  SimAxisState s = wait_at_rest(axis);
  EXPECT_NEAR(s.position, 10.0, 1e-9);  // approached from below: engaged, load on target
  EXPECT_EQ(read_i32(axis, reg::position), 10000);
  EXPECT_TRUE(s.in_position);

  ASSERT_EQ(axis.move_to(5.0), 0);  // reversal: the load trails the motor by the play
  s = wait_at_rest(axis);
  EXPECT_NEAR(s.motor, 5.0, 1e-9);
  EXPECT_NEAR(s.position, 5.02, 1e-9);
  EXPECT_EQ(read_i32(axis, reg::position), 5020);
  EXPECT_FALSE(s.in_position);  // 20 steps off, window 5 steps

  ASSERT_EQ(axis.move_to(5.01), 0);  // reversal smaller than the play: the load does not move
  s = wait_at_rest(axis);
  EXPECT_NEAR(s.position, 5.02, 1e-9);

  ASSERT_EQ(axis.move_to(6.0), 0);  // take-up done, engaged again
  s = wait_at_rest(axis);
  EXPECT_NEAR(s.position, 6.0, 1e-9);
}

TEST(SimAxis, HardLimitStopsOnTheSwitchAndLatches) {
  VirtualClock clock(10000.0);
  SimAxisConfig config = quiet_config();
  config.hard_max = 10.0;
  SimAxis axis(config, clock);
  ASSERT_EQ(axis.move_to(20.0), 0);
  const SimAxisState planned = axis.state();
  // Reaches 10 deg at the time of x(t) = 10 on the 20 deg trapezoid: a t1^2/2 = 7.5 at t1 = 0.5,
  // then cruise at 30 deg/s for the remaining 2.5 deg.
  EXPECT_NEAR(planned.motion_end - planned.motion_start, 0.5 + 2.5 / 30.0, 1e-9);
  const SimAxisState s = wait_at_rest(axis);
  EXPECT_DOUBLE_EQ(s.motor, 10.0);
  EXPECT_TRUE(s.status & status_bit::limit_high);
  EXPECT_TRUE(s.status & status_bit::fault_latched);
  EXPECT_FALSE(s.status & status_bit::limit_low);
  EXPECT_EQ(s.fault_code, static_cast<std::uint16_t>(AxisFaultCode::limit_high));
  EXPECT_EQ(axis.move_to(0.0), modbus_exception::busy);  // refused until CONTROL = 4
  ASSERT_EQ(axis.control(ControlCode::clear_faults), 0);
  EXPECT_TRUE(axis.state().status & status_bit::limit_high);  // still on the switch
  ASSERT_EQ(axis.move_to(0.0), 0);
  const SimAxisState back = wait_at_rest(axis);
  EXPECT_DOUBLE_EQ(back.motor, 0.0);
  EXPECT_EQ(back.status & (status_bit::limit_high | status_bit::fault_latched), 0);
}

TEST(SimAxis, LowLimitLatchesLimitLow) {
  VirtualClock clock(10000.0);
  SimAxisConfig config = quiet_config();
  config.hard_min = -3.0;
  SimAxis axis(config, clock);
  ASSERT_EQ(axis.move_to(-50.0), 0);
  const SimAxisState s = wait_at_rest(axis);
  EXPECT_DOUBLE_EQ(s.motor, -3.0);
  EXPECT_TRUE(s.status & status_bit::limit_low);
  EXPECT_EQ(s.fault_code, static_cast<std::uint16_t>(AxisFaultCode::limit_low));
}

TEST(SimAxis, HomingFindsTheSwitchAndSetsHomeOffset) {
  VirtualClock clock(10.0);  // homing takes 37 ms of wall time: long enough to see it busy
  SimAxisConfig config = quiet_config();
  config.initial_position = 3.0;
  config.home_position = 1.0;
  SimAxis axis(config, clock);
  EXPECT_EQ(read_i32(axis, reg::home_offset), 1000);  // power-up: the home position in steps
  const std::uint16_t offset[2] = {0, 500};
  ASSERT_EQ(axis.write_registers(reg::home_offset, 2, offset), 0);
  EXPECT_FALSE(axis.state().homed);
  ASSERT_EQ(axis.control(ControlCode::home), 0);
  EXPECT_TRUE(axis.state().homing);
  EXPECT_EQ(axis.move_to(2.0), modbus_exception::busy);  // no move while homing
  const SimAxisState s = wait_at_rest(axis);
  EXPECT_TRUE(s.homed);
  EXPECT_FALSE(s.homing);
  EXPECT_DOUBLE_EQ(s.motor, 1.0);                       // physically on the switch
  EXPECT_NEAR(s.position, 0.5, 1e-12);                  // reads HOME_OFFSET there
  EXPECT_EQ(read_i32(axis, reg::position), 500);
  EXPECT_EQ(read_i32(axis, reg::target), 500);
  EXPECT_TRUE(s.status & status_bit::homed);
  EXPECT_TRUE(s.status & status_bit::home_switch);
  EXPECT_TRUE(s.status & status_bit::in_position);
  // Controller coordinates now: 1.5 deg commanded is physical 2.0.
  ASSERT_EQ(axis.move_to(1.5), 0);
  const SimAxisState moved = wait_at_rest(axis);
  EXPECT_NEAR(moved.motor, 2.0, 1e-12);
  EXPECT_FALSE(moved.status & status_bit::home_switch);
}

TEST(SimAxis, StopDeceleratesAndEstopIsImmediate) {
  VirtualClock clock(20.0);
  SimAxis axis(quiet_config(), clock);
  auto wait_for_speed = [&](double speed) {
    const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
    while (std::abs(axis.state().velocity) < speed && std::chrono::steady_clock::now() < deadline)
      std::this_thread::yield();
  };
  ASSERT_EQ(axis.move_to(100.0), 0);
  wait_for_speed(20.0);
  ASSERT_EQ(axis.control(ControlCode::stop), 0);
  const SimAxisState s = axis.state();
  const SimAxisState at_stop = axis.state_at(s.motion_start);
  const double v = at_stop.velocity;
  ASSERT_GT(v, 19.0);
  // From speed v: at rest after v/a seconds, v^2/(2a) further on.
  EXPECT_NEAR(s.motion_end - s.motion_start, v / 60.0, 1e-9);
  const SimAxisState stopped = axis.state_at(s.motion_end + 1e-6);
  EXPECT_NEAR(stopped.motor, at_stop.motor + v * v / 120.0, 1e-9);
  EXPECT_LT(stopped.motor, 100.0);
  EXPECT_FALSE(stopped.in_position);
  wait_at_rest(axis);

  ASSERT_EQ(axis.move_to(-100.0), 0);
  wait_for_speed(20.0);
  ASSERT_EQ(axis.control(ControlCode::estop), 0);
  const SimAxisState e = axis.state();
  EXPECT_FALSE(e.moving);
  EXPECT_DOUBLE_EQ(e.velocity, 0.0);
  EXPECT_DOUBLE_EQ(axis.state_at(e.rig_time + 10.0).motor, e.motor);
}

TEST(SimAxis, RegistersIdentityAndExceptions) {
  VirtualClock clock(1.0);
  SimAxis axis(quiet_config(), clock);
  std::uint16_t ident[5];
  ASSERT_EQ(axis.read_registers(reg::ident, 5, ident), 0);
  std::string model;
  for (int i = 0; i < 4; ++i) {
    model += static_cast<char>(ident[i] >> 8);
    model += static_cast<char>(ident[i] & 0xff);
  }
  EXPECT_EQ(model, "GOAX-100");
  EXPECT_EQ(ident[4], 103);
  std::uint16_t words[20];
  EXPECT_EQ(axis.read_registers(0, 15, words), 0);
  EXPECT_EQ(axis.read_registers(0, 16, words), modbus_exception::illegal_address);
  EXPECT_EQ(axis.read_registers(99, 2, words), modbus_exception::illegal_address);
  EXPECT_EQ(axis.read_registers(104, 2, words), modbus_exception::illegal_address);
  const std::uint16_t one = 1;
  EXPECT_EQ(axis.write_registers(reg::status, 1, &one), modbus_exception::illegal_address);
  EXPECT_EQ(axis.write_registers(reg::position, 1, &one), modbus_exception::illegal_address);
  EXPECT_EQ(axis.write_registers(reg::ident, 1, &one), modbus_exception::illegal_address);
  const std::uint16_t nine = 9;
  EXPECT_EQ(axis.write_registers(reg::control, 1, &nine), modbus_exception::illegal_value);
  const std::uint16_t zero[2] = {0, 0};
  EXPECT_EQ(axis.write_registers(reg::speed, 2, zero), modbus_exception::illegal_value);
  EXPECT_EQ(read_i32(axis, reg::speed), 30000);  // refused write left SPEED alone
  EXPECT_EQ(axis.read_registers(reg::move_count, 1, words), 0);
  EXPECT_EQ(words[0], 0);
  ASSERT_EQ(axis.move_to(1.0), 0);
  EXPECT_EQ(axis.read_registers(reg::move_count, 1, words), 0);
  EXPECT_EQ(words[0], 1);
}

TEST(SimAxis, LowFirstWordOrder) {
  VirtualClock clock(10000.0);
  SimAxisConfig config = quiet_config();
  config.profile.word_order = gonio::profile::WordOrder::low_first;
  SimAxis axis(config, clock);
  const std::int32_t target = -70000;  // -70 deg: both words matter
  const auto raw = static_cast<std::uint32_t>(target);
  const std::uint16_t words[2] = {static_cast<std::uint16_t>(raw & 0xffff),
                                  static_cast<std::uint16_t>(raw >> 16)};
  ASSERT_EQ(axis.write_registers(reg::target, 2, words), 0);
  ASSERT_EQ(axis.control(ControlCode::move), 0);
  wait_at_rest(axis);
  std::uint16_t read[2];
  ASSERT_EQ(axis.read_registers(reg::position, 2, read), 0);
  EXPECT_EQ(static_cast<std::int32_t>((static_cast<std::uint32_t>(read[1]) << 16) | read[0]),
            target);
}

TEST(SimAxis, EncoderNoiseIsSeededWithTheConfiguredRms) {
  auto sample = [](std::uint64_t seed) {
    VirtualClock clock(1.0);
    SimAxisConfig config = quiet_config();
    config.encoder_noise = 0.01;  // 10 steps rms
    config.seed = seed;
    SimAxis axis(config, clock);
    std::vector<double> reads;
    for (int i = 0; i < 4000; ++i) reads.push_back(read_i32(axis, reg::position));
    return reads;
  };
  const auto a = sample(7), b = sample(7), c = sample(8);
  EXPECT_EQ(a, b);
  EXPECT_NE(a, c);
  double sum = 0, sum2 = 0;
  for (double x : a) {
    sum += x;
    sum2 += x * x;
  }
  const double mean = sum / static_cast<double>(a.size());
  const double rms = std::sqrt(sum2 / static_cast<double>(a.size()) - mean * mean);
  // 4000 draws: the rms estimate is within ~1.1% (1 sigma); rounding to steps adds 1/12 step^2.
  EXPECT_NEAR(rms, std::sqrt(100.0 + 1.0 / 12.0), 0.5);
  EXPECT_NEAR(mean, 0.0, 1.0);
}

TEST(SimAxis, EveryCommandGoesToTheCommandLog) {
  const std::string path = ::testing::TempDir() + "sim_axis_command_log.csv";
  {
    VirtualClock clock(10000.0);
    CommandLog log(path);
    SimAxis axis(quiet_config(), clock, &log);
    ASSERT_EQ(axis.move_to(12.5), 0);
    ASSERT_EQ(axis.control(ControlCode::stop), 0);
    ASSERT_EQ(axis.control(ControlCode::home), 0);
    wait_at_rest(axis);
    ASSERT_EQ(axis.control(ControlCode::estop), 0);
  }
  std::ifstream in(path);
  std::string line;
  std::vector<std::string> kinds;
  std::getline(in, line);
  EXPECT_EQ(line, "rig_time,axis,unit,target_deg,kind");
  double first_target = 0;
  while (std::getline(in, line)) {
    std::stringstream fields(line);
    std::string time, name, unit, target, kind;
    std::getline(fields, time, ',');
    std::getline(fields, name, ',');
    std::getline(fields, unit, ',');
    std::getline(fields, target, ',');
    std::getline(fields, kind, ',');
    EXPECT_EQ(name, "sample");
    EXPECT_EQ(unit, "1");
    if (kinds.empty()) first_target = std::stod(target);
    kinds.push_back(kind);
  }
  EXPECT_EQ(kinds, (std::vector<std::string>{"move", "stop", "home", "estop"}));
  EXPECT_DOUBLE_EQ(first_target, 12.5);
  std::remove(path.c_str());
}

TEST(SimAxis, ConfigValidationNamesTheField) {
  SimAxisConfig config = quiet_config();
  config.speed = 0.0;
  config.hard_min = 5.0;
  config.hard_max = 1.0;
  const std::string error = config.validate().value_or("");
  EXPECT_NE(error.find("speed"), std::string::npos) << error;
  EXPECT_NE(error.find("hard_limits"), std::string::npos) << error;
  VirtualClock clock;
  EXPECT_THROW((SimAxis{config, clock}), std::invalid_argument);
  EXPECT_FALSE(quiet_config().validate()) << quiet_config().validate().value_or("");
}
