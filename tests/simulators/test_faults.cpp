// Fault scripts: parsing (FILE:LINE:COL errors from the one TOML reader), after/count and seeded probability, every Modbus
// fault kind seen on the wire by a raw libmodbus client, and the axis faults' status bits.
#include <gtest/gtest.h>
#include <modbus/modbus.h>

#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "gonio/sim/axis_model.hpp"
#include "gonio/sim/faults.hpp"
#include "gonio/sim/modbus_server.hpp"
#include "controller_profiles.hpp"

using namespace gonio::sim;
using namespace gonio::test::gonio_default_map;  // the map as docs/devices/gonio-default.md writes it

namespace {

std::string parse_error(const std::string& text) {
  try {
    FaultScript::parse(text, "faults.toml", 1);
  } catch (const FaultScriptError& error) {
    return error.what();
  }
  return "";
}

// Which of the first n events at (site, unit) fire.
std::vector<int> fired(FaultScript& script, FaultSite site, int unit, int n) {
  std::vector<int> out;
  for (int i = 1; i <= n; ++i)
    if (script.on_event(site, unit)) out.push_back(i);
  return out;
}

SimAxisConfig axis_config(int unit) {
  SimAxisConfig config;
  config.name = "axis" + std::to_string(unit);
  config.unit = unit;
  config.speed = 30.0;
  config.acceleration = 60.0;
  return config;
}

SimAxisState wait_at_rest(SimAxis& axis) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  for (;;) {
    const SimAxisState s = axis.state();
    if (!s.moving || std::chrono::steady_clock::now() > deadline) return s;
    std::this_thread::yield();
  }
}

struct Client {
  modbus_t* ctx;
  Client(modbus_t* context, int unit) : ctx(context) {
    modbus_set_slave(ctx, unit);
    modbus_set_response_timeout(ctx, 0, 200000);  // the timeout fault costs this much
    if (modbus_connect(ctx) != 0) ADD_FAILURE() << "connect: " << modbus_strerror(errno);
  }
  ~Client() {
    modbus_close(ctx);
    modbus_free(ctx);
  }
  int read(std::uint16_t* words) { return modbus_read_registers(ctx, 0, 6, words); }
};

}  // namespace

TEST(FaultScript, ParsesEveryField) {
  const FaultScript script = FaultScript::parse(R"(
[[fault]]
kind = "modbus.exception"
unit = 2
after = 5
count = 2
code = 6

[[fault]]
kind = "detector.disconnect"
probability = 0.25
duration = 3.5

[[fault]]
kind = "source.drift"
rate = 0.05
)", "inline", 1);
  ASSERT_EQ(script.faults().size(), 3u);
  const Fault& first = script.faults()[0];
  EXPECT_EQ(first.kind, FaultKind::modbus_exception);
  EXPECT_EQ(first.unit, 2);
  EXPECT_EQ(first.after, 5);
  EXPECT_EQ(first.count, 2);
  EXPECT_EQ(first.code, 6);
  EXPECT_DOUBLE_EQ(script.faults()[1].probability, 0.25);
  EXPECT_DOUBLE_EQ(script.faults()[1].duration, 3.5);
  EXPECT_DOUBLE_EQ(script.source_drift_rate(), 0.05);
  EXPECT_EQ(site_of(FaultKind::axis_stall), FaultSite::axis);
  for (FaultKind kind : {FaultKind::modbus_timeout, FaultKind::axis_reboot,
                         FaultKind::detector_truncate, FaultKind::source_drift})
    EXPECT_EQ(fault_kind_from_string(to_string(kind)), kind);
  EXPECT_TRUE(FaultScript::parse("", "empty", 1).faults().empty());
}

TEST(FaultScript, ErrorsNameFileLineAndTheBadKeyOrValue) {
  std::string error = parse_error("[[fault]]\nkind = \"modbus.timeout\"\nafter = 3\nbogus = 1\n");
  EXPECT_NE(error.find("faults.toml:4:1: unknown key 'bogus' in [fault 1] (known keys: kind, unit, after"),
            std::string::npos)
      << error;
  error = parse_error("[[fault]]\nkind = \"modbus.timeout\"\nafterr = 3\n");
  EXPECT_NE(error.find("faults.toml:3:1: unknown key 'afterr' in [fault 1] (did you mean 'after'?"), std::string::npos)
      << error;

  error = parse_error("\n\n[[fault]]\nkind = \"modbus.explode\"\n");
  EXPECT_NE(error.find("faults.toml:4:"), std::string::npos) << error;
  EXPECT_NE(error.find("modbus.explode"), std::string::npos) << error;
  EXPECT_NE(error.find("modbus.timeout"), std::string::npos) << error;  // lists the known kinds

  error = parse_error("[[fault]]\nkind = \"modbus.crc\"\nprobability = 1.5\n");
  EXPECT_NE(error.find("faults.toml:3:"), std::string::npos) << error;
  EXPECT_NE(error.find("probability"), std::string::npos) << error;

  error = parse_error("[[fault]]\nkind = \"axis.stall\"\ncount = \"two\"\n");
  EXPECT_NE(error.find("faults.toml:3:"), std::string::npos) << error;
  EXPECT_NE(error.find("count in [fault 1] is a string, expected an integer"), std::string::npos) << error;
  error = parse_error("[[fault]]\nkind = \"axis.stall\"\ncount = 2.0\n");  // a float is never an integer
  EXPECT_NE(error.find("faults.toml:3:9: count in [fault 1] is a float, expected an integer"), std::string::npos) << error;

  error = parse_error("[[fault]]\nkind = \"modbus.timeout\"\ncode = 3\n");
  EXPECT_NE(error.find("faults.toml:3:"), std::string::npos) << error;
  EXPECT_NE(error.find("code does not apply to modbus.timeout"), std::string::npos) << error;

  error = parse_error("[[fault]]\nkind = \"modbus.timeout\"\nafter = 1\nprobability = 0.5\n");
  EXPECT_NE(error.find("faults.toml:1:"), std::string::npos) << error;
  EXPECT_NE(error.find("probability replaces after/count"), std::string::npos) << error;

  error = parse_error("[[fault]]\nunit = 1\n");
  EXPECT_NE(error.find("faults.toml:1:1: missing key 'kind' in [fault 1] (give the fault's kind, one of modbus.timeout"),
            std::string::npos)
      << error;

  error = parse_error("seed = 4\n");
  EXPECT_NE(error.find("faults.toml:1:1: unknown table or key 'seed' at the top level (known tables: fault)"),
            std::string::npos)
      << error;

  error = parse_error("[[fault]]\nkind = \"modbus.timeout\"\nafter = = 2\n");  // TOML syntax
  EXPECT_NE(error.find("faults.toml:3:"), std::string::npos) << error;

  EXPECT_THROW(FaultScript::load("/nonexistent/faults.toml", 1), FaultScriptError);
}

TEST(FaultScript, LoadNamesThePath) {
  const std::string path = ::testing::TempDir() + "gonio_faults_bad.toml";
  {
    std::ofstream out(path);
    out << "[[fault]]\nkind = \"axis.stall\"\nafter = -1\n";
  }
  try {
    FaultScript::load(path, 1);
    ADD_FAILURE() << "a negative after was accepted";
  } catch (const std::runtime_error& error) {  // what gonio-sim and RigSim catch
    EXPECT_NE(std::string(error.what()).find(path + ":3:"), std::string::npos) << error.what();
  }
  std::remove(path.c_str());
}

TEST(FaultScript, AxisAlarmNamesAProfileAlarm) {
  const FaultScript script =
      FaultScript::parse("[[fault]]\nkind = \"axis.alarm\"\nunit = 2\nalarm = \"over_current\"\n", "inline", 1);
  ASSERT_EQ(script.faults().size(), 1u);
  EXPECT_EQ(script.faults()[0].kind, FaultKind::axis_alarm);
  EXPECT_EQ(script.faults()[0].alarm, "over_current");
  std::string error = parse_error("[[fault]]\nkind = \"axis.alarm\"\n");
  EXPECT_NE(error.find("axis.alarm needs the alarm it raises"), std::string::npos) << error;
  error = parse_error("[[fault]]\nkind = \"axis.stall\"\nalarm = \"over_current\"\n");
  EXPECT_NE(error.find("key alarm does not apply to axis.stall"), std::string::npos) << error;
}

TEST(FaultScript, AfterAndCountPerUnit) {
  FaultScript script = FaultScript::parse(
      "[[fault]]\nkind = \"modbus.timeout\"\nunit = 1\nafter = 2\ncount = 3\n", "inline", 1);
  // Unit 2 has its own counter and no fault.
  EXPECT_TRUE(fired(script, FaultSite::modbus, 2, 10).empty());
  EXPECT_EQ(fired(script, FaultSite::modbus, 1, 10), (std::vector<int>{3, 4, 5}));
  EXPECT_TRUE(fired(script, FaultSite::axis, 1, 10).empty());  // other sites do not count

  // Without a unit the fault counts every event of its site.
  FaultScript any = FaultScript::parse("[[fault]]\nkind = \"axis.stall\"\nafter = 1\n", "inline", 1);
  EXPECT_FALSE(any.on_event(FaultSite::axis, 1));
  const auto second = any.on_event(FaultSite::axis, 2);
  ASSERT_TRUE(second);
  EXPECT_EQ(second->kind, FaultKind::axis_stall);
  EXPECT_FALSE(any.on_event(FaultSite::axis, 1));
}

TEST(FaultScript, ProbabilityIsReproducibleWithASeed) {
  const std::string text = "[[fault]]\nkind = \"modbus.crc\"\nunit = 1\nprobability = 0.3\n"
                           "[[fault]]\nkind = \"modbus.crc\"\nunit = 2\nprobability = 0.3\n";
  FaultScript a = FaultScript::parse(text, "inline", 42);
  FaultScript b = FaultScript::parse(text, "inline", 42);
  FaultScript c = FaultScript::parse(text, "inline", 43);
  const std::vector<int> first = fired(a, FaultSite::modbus, 1, 2000);
  // b sees unit 2's events interleaved with unit 1's: unit 1's faults must not change.
  std::vector<int> interleaved;
  for (int i = 1; i <= 2000; ++i) {
    b.on_event(FaultSite::modbus, 2);
    if (b.on_event(FaultSite::modbus, 1)) interleaved.push_back(i);
  }
  EXPECT_EQ(first, interleaved);
  EXPECT_NE(first, fired(c, FaultSite::modbus, 1, 2000));
  // 2000 Bernoulli(0.3) draws: sd of the fraction is 0.010; allow 5 sd.
  EXPECT_NEAR(static_cast<double>(first.size()) / 2000.0, 0.3, 0.05);
}

TEST(FaultScript, ThreadSafeCounting) {
  FaultScript script = FaultScript::parse(
      "[[fault]]\nkind = \"modbus.drop\"\nafter = 999\ncount = 1000\n", "inline", 1);
  std::atomic<int> hits{0};
  std::vector<std::thread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      for (int i = 0; i < 1000; ++i)
        if (script.on_event(FaultSite::modbus, t + 1)) ++hits;
    });
  for (auto& thread : threads) thread.join();
  EXPECT_EQ(hits.load(), 1000);  // events 1000..1999 of 4000, whatever the interleaving
}

TEST(FaultsOnTheWire, TcpTimeoutGarbleExceptionAndDrop) {
  VirtualClock clock(1000.0);
  FaultScript script = FaultScript::parse(R"(
[[fault]]
kind = "modbus.timeout"
unit = 1
after = 1
[[fault]]
kind = "modbus.crc"
unit = 1
after = 3
[[fault]]
kind = "modbus.exception"
unit = 1
after = 5
code = 6
[[fault]]
kind = "modbus.drop"
unit = 1
after = 7
)", "inline", 1);
  SimAxis axis(axis_config(1), clock);
  ModbusServer server(clock, &script);
  const int port = server.add_tcp({&axis});
  Client client(modbus_new_tcp("127.0.0.1", port), 1);
  std::uint16_t words[6];
  EXPECT_EQ(client.read(words), 6);  // request 1
  EXPECT_EQ(client.read(words), -1);  // 2: swallowed
  EXPECT_EQ(errno, ETIMEDOUT);
  EXPECT_EQ(client.read(words), 6);  // 3
  EXPECT_EQ(client.read(words), -1);  // 4: garbled frame (wrong transaction id)
  EXPECT_EQ(errno, EMBBADDATA);
  EXPECT_EQ(client.read(words), 6);  // 5
  // 6: scripted exception 06, and the write is not executed.
  EXPECT_EQ(modbus_write_register(client.ctx, reg::window, 77), -1);
  EXPECT_EQ(errno, EMBXSBUSY);
  std::uint16_t window = 0;
  ASSERT_EQ(axis.read_registers(reg::window, 1, &window), 0);
  EXPECT_NE(window, 77);
  EXPECT_EQ(client.read(words), 6);  // 7
  EXPECT_EQ(client.read(words), -1);  // 8: the server closes the connection
  EXPECT_EQ(client.read(words), -1);  // still closed: a reconnect is needed
  modbus_close(client.ctx);
  ASSERT_EQ(modbus_connect(client.ctx), 0);
  EXPECT_EQ(client.read(words), 6);
  EXPECT_EQ(server.stats().faults, 4u);
}

// A lost reply: the write is carried out (the controller saw it) but the master hears nothing,
// unlike modbus.timeout, which swallows the request itself.
TEST(FaultsOnTheWire, ALostReplyIsCarriedOutButNotAnswered) {
  VirtualClock clock(1000.0);
  FaultScript script = FaultScript::parse("[[fault]]\nkind = \"modbus.lost_reply\"\nunit = 1\nafter = 1\n", "inline", 1);
  SimAxis axis(axis_config(1), clock);
  ModbusServer server(clock, &script);
  const int port = server.add_tcp({&axis});
  Client client(modbus_new_tcp("127.0.0.1", port), 1);
  std::uint16_t words[6];
  EXPECT_EQ(client.read(words), 6);                                    // request 1
  EXPECT_EQ(modbus_write_register(client.ctx, reg::window, 42), -1);  // 2: done, no reply
  EXPECT_EQ(errno, ETIMEDOUT);
  std::uint16_t window = 0;
  ASSERT_EQ(modbus_read_registers(client.ctx, reg::window, 1, &window), 1);
  EXPECT_EQ(window, 42) << "the lost reply's write was not carried out";
  EXPECT_EQ(server.stats().faults, 1u);
}

TEST(FaultsOnTheWire, RtuCrcAndTimeout) {
  VirtualClock clock(1000.0);
  FaultScript script = FaultScript::parse(
      "[[fault]]\nkind = \"modbus.crc\"\nunit = 3\nafter = 1\n"
      "[[fault]]\nkind = \"modbus.timeout\"\nunit = 3\nafter = 2\n", "inline", 1);
  SimAxis axis(axis_config(3), clock);
  ModbusServer server(clock, &script);
  const std::string pty = server.add_rtu(axis, 115200);
  Client client(modbus_new_rtu(pty.c_str(), 115200, 'N', 8, 1), 3);
  std::uint16_t words[6];
  EXPECT_EQ(client.read(words), 6);
  EXPECT_EQ(client.read(words), -1);
  EXPECT_EQ(errno, EMBBADCRC);
  EXPECT_EQ(client.read(words), -1);
  EXPECT_EQ(errno, ETIMEDOUT);
  EXPECT_EQ(client.read(words), 6);
}

TEST(AxisFaults, StallStopsMidMoveAndLatches) {
  VirtualClock clock(10000.0);
  FaultScript script =
      FaultScript::parse("[[fault]]\nkind = \"axis.stall\"\nunit = 1\nafter = 1\n", "inline", 1);
  SimAxis axis(axis_config(1), clock, nullptr, &script);
  ASSERT_EQ(axis.move_to(10.0), 0);  // move 1: clean
  EXPECT_NEAR(wait_at_rest(axis).position, 10.0, 1e-12);
  ASSERT_EQ(axis.move_to(30.0), 0);  // move 2: stalls halfway (symmetric profile: at 20 deg)
  const SimAxisState s = wait_at_rest(axis);
  EXPECT_NEAR(s.motor, 20.0, 1e-9);
  EXPECT_TRUE(s.status & status_bit::stall);
  EXPECT_TRUE(s.status & status_bit::fault_latched);
  EXPECT_FALSE(s.status & status_bit::in_position);
  EXPECT_EQ(s.fault_code, static_cast<std::uint16_t>(AxisFaultCode::stall));
  EXPECT_EQ(axis.move_to(30.0), modbus_exception::busy);
  ASSERT_EQ(axis.control(ControlCode::clear_faults), 0);
  ASSERT_EQ(axis.move_to(30.0), 0);  // move 3: clean again
  EXPECT_NEAR(wait_at_rest(axis).position, 30.0, 1e-12);
}

TEST(AxisFaults, RebootLosesPositionAndHomingOverTheWire) {
  VirtualClock clock(10000.0);
  FaultScript script =
      FaultScript::parse("[[fault]]\nkind = \"axis.reboot\"\nunit = 1\n", "inline", 1);
  SimAxisConfig config = axis_config(1);
  config.initial_position = 2.0;
  SimAxis axis(config, clock, nullptr, &script);
  ModbusServer server(clock);
  const int port = server.add_tcp({&axis});
  Client client(modbus_new_tcp("127.0.0.1", port), 1);
  ASSERT_EQ(modbus_write_register(client.ctx, reg::control, 2), 1);  // home first
  wait_at_rest(axis);
  std::uint16_t words[15];
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, 15, words), 15);
  EXPECT_TRUE(words[reg::status] & status_bit::homed);
  const std::uint16_t target[2] = {0, 20000};  // 20 deg
  ASSERT_EQ(modbus_write_registers(client.ctx, reg::target, 2, target), 2);
  ASSERT_EQ(modbus_write_register(client.ctx, reg::control, 1), 1);  // move 1: reboots halfway
  wait_at_rest(axis);
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, 15, words), 15);
  EXPECT_TRUE(words[reg::status] & status_bit::rebooted);
  EXPECT_TRUE(words[reg::status] & status_bit::fault_latched);
  EXPECT_FALSE(words[reg::status] & status_bit::homed);
  EXPECT_FALSE(words[reg::status] & status_bit::moving);
  EXPECT_EQ(words[reg::fault_code], 5);
  EXPECT_EQ(words[reg::position], 0);  // the encoder counts from zero again
  EXPECT_EQ(words[reg::position + 1], 0);
  EXPECT_EQ(words[reg::move_count], 0);
  EXPECT_NEAR(axis.state().motor, 10.0, 1e-9);  // physically halfway, where the power failed
  EXPECT_EQ(modbus_write_register(client.ctx, reg::control, 1), -1);
  EXPECT_EQ(errno, EMBXSBUSY);
  ASSERT_EQ(modbus_write_register(client.ctx, reg::control, 4), 1);
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, 15, words), 15);
  EXPECT_FALSE(words[reg::status] & status_bit::rebooted);
  EXPECT_FALSE(words[reg::status] & status_bit::fault_latched);
}

TEST(AxisFaults, LimitTripsMidMove) {
  VirtualClock clock(10000.0);
  FaultScript script = FaultScript::parse(
      "[[fault]]\nkind = \"axis.limit\"\nunit = 1\nafter = 0\ncount = 2\n", "inline", 1);
  SimAxis axis(axis_config(1), clock, nullptr, &script);
  ASSERT_EQ(axis.move_to(40.0), 0);
  SimAxisState s = wait_at_rest(axis);
  EXPECT_NEAR(s.motor, 20.0, 1e-9);
  EXPECT_TRUE(s.status & status_bit::limit_high);
  EXPECT_FALSE(s.status & status_bit::limit_low);
  EXPECT_EQ(s.fault_code, static_cast<std::uint16_t>(AxisFaultCode::limit_high));
  ASSERT_EQ(axis.control(ControlCode::clear_faults), 0);
  EXPECT_FALSE(axis.state().status & status_bit::limit_high);  // the scripted switch released
  ASSERT_EQ(axis.move_to(0.0), 0);  // moving down: the low switch trips
  s = wait_at_rest(axis);
  EXPECT_NEAR(s.motor, 10.0, 1e-9);
  EXPECT_TRUE(s.status & status_bit::limit_low);
  EXPECT_EQ(s.fault_code, static_cast<std::uint16_t>(AxisFaultCode::limit_low));
}

// The meters' own faults: a power cycle takes a duration, a lost zero does not.
TEST(FaultScript, TheMetersFaultsParseAndDurationBelongsToThoseThatLast) {
  const FaultScript script = FaultScript::parse(
      "[[fault]]\nkind = \"detector.power_cycle\"\nafter = 4\nduration = 0.5\n\n"
      "[[fault]]\nkind = \"detector.zero_lost\"\nafter = 7\n",
      "faults.toml", 1);
  ASSERT_EQ(script.faults().size(), 2u);
  EXPECT_EQ(script.faults()[0].kind, FaultKind::detector_power_cycle);
  EXPECT_DOUBLE_EQ(script.faults()[0].duration, 0.5);
  EXPECT_EQ(script.faults()[1].kind, FaultKind::detector_zero_lost);
  const std::string error = parse_error("[[fault]]\nkind = \"detector.zero_lost\"\nduration = 2.0\n");
  EXPECT_NE(error.find("does not apply to detector.zero_lost"), std::string::npos) << error;
  EXPECT_NE(error.find("only to detector.disconnect and detector.power_cycle"), std::string::npos) << error;
}
