// goniod's start-up rig checks (daemon/goniod/rig_checks.hpp): two axes on one controller and unit
// are found however the endpoint is spelled, once names are resolved and links followed; other
// units on one controller, other ports and other devices are accepted. None of the cases needs
// IPv6 on the machine (no ::1 lookups): localhost resolves to 127.0.0.1 on every host (/etc/hosts).
#include "rig_checks.hpp"

#include <gtest/gtest.h>
#include <stdlib.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "gonio/protocol/rig.hpp"

namespace gp = gonio::protocol;
using gonio::goniod::check_distinct_controllers;

namespace {

const std::string kExample = std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml";

// The example rig (sample unit 1, detector unit 2 on one box) with both axes on these endpoints
// and units, edited in the struct: parse_rig would refuse two identical spellings before this.
gp::Rig two_axes(const std::string& sample_endpoint, int sample_unit, const std::string& detector_endpoint,
                 int detector_unit, gp::AxisDriver driver = gp::AxisDriver::modbus_tcp) {
  gp::Rig rig = gp::load_rig(kExample);
  rig.axes.at(0).driver = rig.axes.at(1).driver = driver;
  rig.axes.at(0).endpoint = sample_endpoint;
  rig.axes.at(0).unit = sample_unit;
  rig.axes.at(1).endpoint = detector_endpoint;
  rig.axes.at(1).unit = detector_unit;
  return rig;
}

void expect_contains(const std::string& text, const std::string& part) {
  EXPECT_NE(text.find(part), std::string::npos) << "'" << part << "' not in: " << text;
}

}  // namespace

TEST(RigChecks, TheExampleRigHasOneControllerPerAxisAndUnit) {
  EXPECT_EQ(check_distinct_controllers(gp::load_rig(kExample)), "");
}

TEST(RigChecks, LocalhostAndItsAddressWithOneUnitAreOneController) {
  const std::string message = check_distinct_controllers(two_axes("localhost:15020", 1, "127.0.0.1:15020", 1));
  ASSERT_NE(message, "") << "localhost:15020 and 127.0.0.1:15020 accepted as two controllers";
  expect_contains(message, kExample + ": axes 'sample' and 'detector' are both unit 1 on one controller");
  expect_contains(message, "\"localhost:15020\" and \"127.0.0.1:15020\"");
  expect_contains(message, "address 127.0.0.1, port 15020");
  expect_contains(message, "(give each axis on one controller its own unit id");
  EXPECT_EQ(message.back(), ')');
  EXPECT_EQ(message.find('\n'), std::string::npos) << "one clash, one line: " << message;
}

TEST(RigChecks, SpellingsOfOneEndpointAreOneController) {
  // Case, a trailing dot, a leading zero in the port, an IPv4-mapped IPv6 address.
  for (const char* spelling : {"LocalHost.:015020", "[::ffff:127.0.0.1]:15020", "127.0.0.1.:15020"}) {
    const std::string message = check_distinct_controllers(two_axes(spelling, 2, "127.0.0.1:15020", 2));
    expect_contains(message, "both unit 2");
    expect_contains(message, std::string("\"") + spelling + "\"");
  }
}

TEST(RigChecks, OtherUnitsPortsAndAddressesAreOtherControllers) {
  EXPECT_EQ(check_distinct_controllers(two_axes("localhost:15020", 1, "127.0.0.1:15020", 2)), "");
  EXPECT_EQ(check_distinct_controllers(two_axes("localhost:15020", 1, "127.0.0.1:15021", 1)), "");
  // 127.0.0.2 is loopback too, but another address: a server bound to 127.0.0.1 is not there.
  EXPECT_EQ(check_distinct_controllers(two_axes("127.0.0.2:15020", 1, "localhost:15020", 1)), "");
}

// A text parse_rig accepts (it cannot know that localhost is 127.0.0.1) and goniod's check refuses.
TEST(RigChecks, WhatParseRigCannotTellTheCheckFinds) {
  std::ifstream in(kExample);
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::string second = "endpoint = \"127.0.0.1:15020\"      # same";
  text.replace(text.find(second), second.size(), "endpoint = \"localhost:15020\"      # same");
  text.replace(text.find("unit = 2"), 8, "unit = 1");
  const gp::Rig rig = gp::parse_rig(text, "localhost.toml");
  expect_contains(check_distinct_controllers(rig), "localhost.toml: axes 'sample' and 'detector' are both unit 1");
}

class RigChecksOnDevices : public ::testing::Test {
 protected:
  void SetUp() override {
    std::string pattern = (std::filesystem::temp_directory_path() / "gonio-rig-checks-XXXXXX").string();
    ASSERT_NE(::mkdtemp(pattern.data()), nullptr);
    dir_ = pattern;
    std::ofstream(dir_ / "ttyUSB0").put('\n');  // stands in for the device node
    std::filesystem::create_symlink(dir_ / "ttyUSB0", dir_ / "gonio-arms");
  }
  void TearDown() override { std::filesystem::remove_all(dir_); }
  std::string path(const char* name) const { return (dir_ / name).string(); }
  std::filesystem::path dir_;
};

TEST_F(RigChecksOnDevices, ALinkToTheDeviceIsTheSameLine) {
  const std::string message = check_distinct_controllers(
      two_axes(path("gonio-arms"), 3, path("ttyUSB0"), 3, gp::AxisDriver::modbus_rtu));
  expect_contains(message, "axes 'sample' and 'detector' are both unit 3 on one serial line");
  expect_contains(message, "\"" + path("gonio-arms") + "\" and \"" + path("ttyUSB0") + "\"");
  expect_contains(message, "are the same device (" + std::filesystem::canonical(path("ttyUSB0")).string() + ")");
}

TEST_F(RigChecksOnDevices, APathThatDoesNotExistYetComparesToo) {
  EXPECT_NE(check_distinct_controllers(two_axes(path("later/../ttyACM0"), 1, path("ttyACM0"), 1,
                                                gp::AxisDriver::modbus_rtu)),
            "");
  EXPECT_EQ(check_distinct_controllers(two_axes(path("ttyACM0"), 1, path("ttyACM1"), 1, gp::AxisDriver::modbus_rtu)),
            "");
}

TEST_F(RigChecksOnDevices, OtherUnitsOnOneLineAreAccepted) {
  EXPECT_EQ(check_distinct_controllers(two_axes(path("gonio-arms"), 1, path("ttyUSB0"), 2, gp::AxisDriver::modbus_rtu)),
            "");
}
