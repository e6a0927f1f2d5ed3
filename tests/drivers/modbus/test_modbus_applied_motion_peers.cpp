// The Applied Motion strategy and twin against an independent Modbus implementation, so that
// driver and twin cannot agree on a shared mistake: pymodbus playing the drive from the tables of
// real-devices.md (pymodbus_applied_motion_server.py) drives the strategy through configure, a
// homing, a move, a stop, an alarm and an emergency stop; pymodbus as the master
// (pymodbus_applied_motion_client.py) drives gonio-sim's twin.
#include <gtest/gtest.h>

#include <chrono>
#include <numbers>

#include "child_process.hpp"  // tests/support
#include "controller_profiles.hpp"
#include "gonio/drivers/modbus_axis.hpp"
#include "gonio/sim/axis_model.hpp"
#include "gonio/sim/modbus_server.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;
namespace sim = gonio::sim;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
const std::string kScripts = std::string(GONIO_SOURCE_DIR) + "/tests/drivers/modbus/";

AxisSettings settings() {
  AxisSettings s;
  s.speed = 30.0 * kDeg;
  s.acceleration = 60.0 * kDeg;
  s.soft_min = -185.0 * kDeg;
  s.soft_max = 185.0 * kDeg;
  s.in_position_window = 0.005 * kDeg;
  return s;
}

}  // namespace

TEST(AppliedMotionPeer, PymodbusDriveRunsTheStrategy) {
  // The third FP move raises alarm bit 7 (over-current) instead of finishing.
  gonio::test::ChildProcess peer({"/usr/bin/python3", kScripts + "pymodbus_applied_motion_server.py", "--port", "0",
                                  "--units", "1", "--alarm-on-move", "3:7"});
  auto ready = peer.wait_for_line("READY ", 30000);
  ASSERT_TRUE(ready) << "the pymodbus drive did not start";
  LinkOptions o;
  o.response_timeout = std::chrono::milliseconds(1000);
  auto link = ModbusLink::tcp({"127.0.0.1", std::stoi(ready->substr(6))}, o);
  ASSERT_TRUE(link.ok());
  AxisScale scale;
  scale.steps_per_degree = 1000.0;
  ModbusAxis axis(*link, 1, gonio::test::applied_motion(), scale);
  auto opcode = [&](const std::string& line) {
    auto got = peer.wait_for_line(line, 5000);
    EXPECT_TRUE(got) << "the drive never saw \"" << line << "\"";
  };
  auto read = [&](std::uint16_t address) { return (*(*link)->read_registers(1, address, 1))[0]; };
  auto settle = [&]() -> Result<AxisState> {
    for (int i = 0; i < 50; ++i) {
      auto r = axis.poll();
      if (!r.ok() || !r->moving) return r;
    }
    ADD_FAILURE() << "still moving after 50 polls";
    return axis.poll();
  };

  ASSERT_TRUE(axis.configure(settings()).ok());
  EXPECT_EQ(read(29), 360);  // VE: 1.5 rev/s in 1/240 rev/s
  EXPECT_EQ(read(27), 18);   // AC: 3 rev/s^2 in 1/6 rev/s^2
  EXPECT_EQ(read(28), 18);   // DE
  opcode("OPCODE 1 0x9F");   // ME

  ASSERT_TRUE(axis.home().ok());
  opcode("OPCODE 1 0x6E 49 76 ");  // SH with input '1' and condition 'L', ASCII
  auto s = settle();
  ASSERT_TRUE(s.ok()) << s.error().describe();
  EXPECT_TRUE(s->homed);

  ASSERT_TRUE(axis.move_to(5.0 * kDeg).ok());
  opcode("OPCODE 1 0x67");  // FP
  EXPECT_EQ(read(31), 5000);  // DI low word
  s = settle();
  ASSERT_TRUE(s.ok()) << s.error().describe();
  EXPECT_TRUE(s->in_position);
  EXPECT_NEAR(s->position, 5.0 * kDeg, 1e-9);

  ASSERT_TRUE(axis.move_to(50.0 * kDeg).ok());
  opcode("OPCODE 1 0x67");
  ASSERT_TRUE(axis.stop().ok());
  opcode("OPCODE 1 0xE2");  // SKD
  s = settle();
  ASSERT_TRUE(s.ok()) << s.error().describe();
  EXPECT_FALSE(s->moving);

  ASSERT_TRUE(axis.move_to(8.0 * kDeg).ok());  // the drive's third move: over-current
  s = settle();
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.error().kind, ErrorKind::device_fault);
  EXPECT_NE(s.error().message.find("over-current"), std::string::npos) << s.error().message;
  EXPECT_FALSE(s.error().retryable);

  ASSERT_TRUE(axis.emergency_stop().ok());
  opcode("OPCODE 1 0xE1");  // SK
  axis.release_emergency_stop();
  ASSERT_TRUE(axis.clear_faults().ok());
  opcode("OPCODE 1 0xBA");  // AX
  opcode("OPCODE 1 0x9F");  // ME
  s = axis.poll();
  ASSERT_TRUE(s.ok()) << s.error().describe();
  EXPECT_FALSE(s->homed);  // an over-current: the position is not trusted until homed again
  EXPECT_EQ((*link)->stats().errors_of(ErrorKind::timeout), 0u);
}

TEST(AppliedMotionPeer, PymodbusMasterDrivesTheTwin) {
  sim::VirtualClock clock(10.0);
  sim::SimAxisConfig config;
  config.name = "sample";
  config.unit = 1;
  config.speed = 30.0;
  config.acceleration = 60.0;
  config.profile = gonio::test::applied_motion();
  sim::SimAxis twin(config, clock);
  sim::ModbusServer server(clock);
  const int port = server.add_tcp({&twin});
  gonio::test::ChildProcess client({"/usr/bin/python3", kScripts + "pymodbus_applied_motion_client.py", "--port",
                                    std::to_string(port), "--distance", "20000"});
  const auto lines = client.read_lines(30000);
  ASSERT_FALSE(lines.empty()) << "the pymodbus client printed nothing";
  EXPECT_EQ(lines.back(), "PASS");
  EXPECT_EQ(client.wait(5000), 0);
  EXPECT_NEAR(twin.state().position, 20.0, 1e-9);  // 20000 counts at 1000 a degree
}
