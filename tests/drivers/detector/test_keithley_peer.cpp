// The Keithley 6485 driver against an independent peer: keithley_peer.py, a small Python meter
// written from real-devices.md's command lists (not from the driver or its twin), on a pty. The
// driver is wired from a rig file's [detector] as goniod wires it (meter_fixture.hpp), through
// libserialport with the pty shim preloaded. Driver and twin cannot agree here on a shared mistake.
#include <cmath>

#include "child_process.hpp"
#include "meter_fixture.hpp"

namespace meter_test {
namespace {

const std::string kRig =
    "model = \"keithley-6485\"\ntransport = \"serial\"\nendpoint = \"/dev/ttyUSB0\"\nline_frequency = 50\n"
    "timeout = 1.0\n";

class KeithleyPeer : public ::testing::Test {
 protected:
  // Starts the peer with `args` and the driver on its pty.
  void start(std::vector<std::string> args) {
    std::vector<std::string> argv{"/usr/bin/python3", GONIO_KEITHLEY_PEER};
    argv.insert(argv.end(), args.begin(), args.end());
    peer_ = std::make_unique<gonio::test::ChildProcess>(argv);
    const auto line = peer_->wait_for_line("PTY ", 10000);
    ASSERT_TRUE(line.has_value()) << "keithley_peer.py did not open its pty";
    rig_ = rig_with(kRig);
    rig_.detector.endpoint = line->substr(4);
    driver_ = gonio::goniod::make_detector(rig_.detector, rig_, 1.0, "[detector]");
    ASSERT_NE(driver_, nullptr);
  }
  // The peer received `command` after the commands already waited for.
  void expect_sent(const std::string& command) {
    EXPECT_TRUE(peer_->wait_for_line("CMD " + command, 2000).has_value()) << command << " not sent (in this order)";
  }
  void TearDown() override {
    driver_.reset();
    if (peer_) peer_->terminate();
  }
  std::unique_ptr<gonio::test::ChildProcess> peer_;
  gp::Rig rig_;
  std::unique_ptr<gd::Detector> driver_;
};

TEST_F(KeithleyPeer, ConnectReadingAndOverflowOnAHigherRange) {
  start({"--current", "5e-7", "--offset", "3e-12"});
  auto info = driver_->configure();
  ASSERT_TRUE(info.ok()) << info.error().describe();
  EXPECT_EQ(info->identity, "KEITHLEY INSTRUMENTS INC.,MODEL 6485,4038279,C01   Jun 23 2010 12:22:00/A02  /H");
  // The connect sequence of real-devices.md, in its order (other commands may come between).
  for (const char* command : {"*IDN?", "*RST", "FORM:ELEM READ", "SYST:ZCH ON", "SENS:CURR:RANG 2e-09", "SYST:ZCOR:ACQ",
                              "SYST:ZCH OFF", "SYST:ZCOR ON", "SYST:ERR?"})
    expect_sent(command);
  auto integration = driver_->set_integration(0.02);  // 1 PLC at 50 Hz
  ASSERT_TRUE(integration.ok()) << integration.error().describe();
  EXPECT_DOUBLE_EQ(*integration, 0.02);
  expect_sent("SENS:CURR:NPLC 1");
  // 200 nA range: the peer's 500 nA reads +9.9E37 there; the driver reads again one range up.
  ASSERT_TRUE(driver_->set_range(2).ok());
  auto reading = driver_->read();
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_EQ(reading->range, 3);
  EXPECT_FALSE(reading->overload);
  EXPECT_NEAR(reading->value, 5e-7, 1e-13);  // the offset cancelled by the zero correction
  expect_sent("SENS:CURR:RANG 2e-06");
}

TEST_F(KeithleyPeer, ReadingsWithTheUnitSuffixAndExtraElementsAreParsed) {
  start({"--current", "1.234e-3", "--elements"});
  ASSERT_TRUE(driver_->configure().ok());
  ASSERT_TRUE(driver_->set_auto_range(true).ok());
  auto reading = driver_->read();  // "+1.234000E-03A,<time>,0"
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_DOUBLE_EQ(reading->value, 1.234e-3);
  EXPECT_EQ(reading->range, 6);  // 2 mA, from the peer's "2.100000E-03"
  EXPECT_FALSE(reading->overload);
}

TEST_F(KeithleyPeer, AboveTheTopRangeIsOverload) {
  start({"--current", "0.05"});
  ASSERT_TRUE(driver_->configure().ok());
  ASSERT_TRUE(driver_->set_range(7).ok());
  auto reading = driver_->read();
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_TRUE(reading->overload);
  EXPECT_EQ(reading->range, 7);
}

}  // namespace
}  // namespace meter_test
