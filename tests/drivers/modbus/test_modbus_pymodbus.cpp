// The driver against an independent Modbus implementation: pymodbus serving docs/devices/gonio-default.md
// for units 1 and 2 (pymodbus_axis_server.py), started as a child process, over ONE TCP link.
#include <gtest/gtest.h>

#include <sys/wait.h>

#include <fstream>
#include <numbers>
#include <sstream>

#include "child_process.hpp"  // tests/support
#include "gonio/drivers/modbus_axis.hpp"
#include "controller_profiles.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

AxisSettings settings(double speed_deg, double accel_deg) {
  AxisSettings s;
  s.speed = speed_deg * kDeg;
  s.acceleration = accel_deg * kDeg;
  s.soft_min = -185.0 * kDeg;
  s.soft_max = 185.0 * kDeg;
  s.backlash = 0.02 * kDeg;
  s.backlash_side = +1;
  s.in_position_window = 0.005 * kDeg;
  return s;
}

AxisState settle(ModbusAxis& axis) {
  AxisState s;
  for (int i = 0; i < 50; ++i) {
    auto r = axis.poll();
    EXPECT_TRUE(r.ok()) << (r.ok() ? "" : r.error().describe());
    if (!r.ok()) break;
    s = *r;
    if (!s.moving) return s;
  }
  ADD_FAILURE() << "still moving after 50 polls";
  return s;
}

std::int32_t read_i32(ModbusLink& link, int unit, std::uint16_t address) {
  auto r = link.read_registers(unit, address, 2);
  EXPECT_TRUE(r.ok());
  return r.ok() ? decode_i32((*r)[0], (*r)[1], WordOrder::high_first) : 0;
}

class ModbusPymodbus : public ::testing::Test {
 protected:
  void SetUp() override {
    child_ = std::make_unique<gonio::test::ChildProcess>(
        std::vector<std::string>{"/usr/bin/python3", GONIO_PYMODBUS_SERVER, "--port", "0",
                                 "--units", "1,2"});
    auto line = child_->wait_for_line("READY ", 30000);
    ASSERT_TRUE(line) << "pymodbus server did not print its ready line";
    port_ = std::stoi(line->substr(6));
    LinkOptions o;
    o.response_timeout = std::chrono::milliseconds(1000);
    auto link = ModbusLink::tcp({"127.0.0.1", port_}, o);
    ASSERT_TRUE(link.ok());
    link_ = *link;
  }
  void TearDown() override {
    link_.reset();
    if (child_) child_->terminate();
  }
  std::unique_ptr<gonio::test::ChildProcess> child_;
  int port_ = 0;
  std::shared_ptr<ModbusLink> link_;
};

}  // namespace

TEST_F(ModbusPymodbus, TwoUnitsOnOneLinkConfigureMovePollHomeStop) {
  ModbusAxis sample(link_, 1, gonio::test::gonio_default()), detector(link_, 2, gonio::test::gonio_default());
  ASSERT_TRUE(sample.configure(settings(30, 60)).ok());
  ASSERT_TRUE(detector.configure(settings(40, 80)).ok());
  // What configure wrote, read back through the peer.
  EXPECT_EQ(read_i32(*link_, 1, 6), 30000);
  EXPECT_EQ(read_i32(*link_, 1, 8), 60000);
  EXPECT_EQ(read_i32(*link_, 2, 6), 40000);
  EXPECT_EQ(read_i32(*link_, 2, 8), 80000);
  EXPECT_EQ((*link_->read_registers(2, 12, 1))[0], 5);
  EXPECT_EQ(sample.identity()->model, "GOAX-100");
  EXPECT_EQ(detector.identity()->firmware_text(), "1.03");

  // Power-up: the rebooted bit says position and homing are lost.
  auto s = sample.poll();
  ASSERT_TRUE(s.ok());
  EXPECT_FALSE(s->homed);
  EXPECT_TRUE(sample.last_status().rebooted);
  ASSERT_TRUE(sample.clear_faults().ok());
  ASSERT_TRUE(detector.clear_faults().ok());
  ASSERT_TRUE(sample.home().ok());
  ASSERT_TRUE(detector.home().ok());
  EXPECT_TRUE(settle(sample).homed);
  EXPECT_TRUE(settle(detector).homed);

  ASSERT_TRUE(sample.move_to(5.0 * kDeg).ok());
  ASSERT_TRUE(detector.move_to(-30.0 * kDeg).ok());  // from above: take-up leg first
  EXPECT_EQ(read_i32(*link_, 1, 2), 5000);
  EXPECT_EQ(read_i32(*link_, 2, 2), -30020);
  const auto at = settle(sample);
  EXPECT_TRUE(at.in_position);
  EXPECT_NEAR(at.position, 5.0 * kDeg, 1e-9);
  auto d = settle(detector);
  EXPECT_TRUE(d.in_position);
  EXPECT_NEAR(d.position, -30.0 * kDeg, 1e-9);
  EXPECT_EQ(read_i32(*link_, 2, 2), -30000);  // the final leg's target
  EXPECT_EQ((*link_->read_registers(2, 14, 1))[0], 2);  // MOVE_COUNT: two legs
  EXPECT_EQ((*link_->read_registers(1, 14, 1))[0], 1);

  ASSERT_TRUE(sample.move_to(100.0 * kDeg).ok());
  ASSERT_TRUE(sample.stop().ok());
  EXPECT_EQ((*link_->read_registers(1, 0, 1))[0], 3);
  s = sample.poll();
  ASSERT_TRUE(s.ok());
  EXPECT_FALSE(s->moving);
  ASSERT_TRUE(detector.emergency_stop().ok());
  EXPECT_EQ((*link_->read_registers(2, 0, 1))[0], 5);

  const auto stats = link_->stats();
  EXPECT_EQ(stats.failures, 0u);
  EXPECT_EQ(stats.errors_of(ErrorKind::timeout), 0u);
}

TEST_F(ModbusPymodbus, PeerExceptionsMapToCodes) {
  // A write to the read-only STATUS register: exception 02.
  auto st = link_->write_register(1, 1, 7);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().kind, ErrorKind::exception);
  EXPECT_EQ(st.error().native_code, 2);
  // An unknown CONTROL code: exception 03.
  st = link_->write_register(1, 0, 9);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().native_code, 3);
  // A move while homing: 06 busy, retryable.
  ModbusAxis axis(link_, 2, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings(30, 60)).ok());
  ASSERT_TRUE(axis.home().ok());
  st = axis.move_to(1.0 * kDeg);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().native_code, 6);
  EXPECT_TRUE(st.error().retryable);
}

// The mbpoll commands of docs/devices/gonio-default.md, run as written (port substituted) against the
// peer: the reads show what the page says, the writes make a move.
TEST_F(ModbusPymodbus, RegisterMapMbpollExamplesWork) {
  std::ifstream doc(std::string(GONIO_SOURCE_DIR) + "/docs/devices/gonio-default.md");
  ASSERT_TRUE(doc) << "docs/devices/gonio-default.md not found";
  std::vector<std::vector<std::string>> commands;
  for (std::string line; std::getline(doc, line);) {
    if (line.rfind("mbpoll -", 0) != 0) continue;  // the commands, not the prose
    line = line.substr(0, line.find('#'));
    std::istringstream words(line);
    std::vector<std::string> argv{"/usr/bin/mbpoll"};
    std::string word;
    words >> word;  // "mbpoll"
    while (words >> word) argv.push_back(word == "15020" ? std::to_string(port_) : word);
    commands.push_back(argv);
  }
  ASSERT_EQ(commands.size(), 6u) << "the page's mbpoll block changed: update this test";
  std::vector<std::string> outputs;
  for (auto& argv : commands) {
    gonio::test::ChildProcess mbpoll(argv);
    std::string text;
    for (const std::string& line : mbpoll.read_lines(10000)) text += line + "\n";
    outputs.push_back(text);
    const int status = mbpoll.wait(10000);
    EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0) << argv[3] << "\n" << outputs.back();
  }
  EXPECT_NE(outputs[0].find("[1]: \t512"), std::string::npos) << outputs[0];  // rebooted bit
  EXPECT_NE(outputs[1].find("[100]: \t18255"), std::string::npos) << outputs[1];  // "GO"
  EXPECT_NE(outputs[1].find("[104]: \t103"), std::string::npos) << outputs[1];
  EXPECT_NE(outputs[2].find("[4]: \t0"), std::string::npos) << outputs[2];
  EXPECT_EQ(read_i32(*link_, 1, 2), 5000);             // TARGET written by the page's command
  EXPECT_EQ((*link_->read_registers(1, 0, 1))[0], 1);  // CONTROL = 1: the move started
  ModbusAxis axis(link_, 1, gonio::test::gonio_default());
  const auto s = settle(axis);
  EXPECT_NEAR(s.position, 5.0 * kDeg, 1e-9);
  EXPECT_FALSE(axis.last_status().rebooted);  // cleared by the page's CONTROL = 4
}
