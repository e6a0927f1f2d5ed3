// The simulated detector's instrument model and command interpreter, without a wire.
#include <gtest/gtest.h>

#include <cmath>
#include <stdexcept>
#include <vector>

#include "gonio/drivers/scpi_detector.hpp"
#include "gonio/sim/detector.hpp"

using gonio::sim::FaultScript;
using gonio::sim::SimDetector;
using gonio::sim::SimDetectorConfig;
using gonio::sim::VirtualClock;

namespace {

SimDetectorConfig quiet_config() {
  SimDetectorConfig config;
  config.full_scale = {2e-9, 2e-8, 2e-7, 2e-6};
  config.range_settle = 0.05;
  config.shot_noise = false;
  return config;
}

struct Stats {
  double mean = 0, sigma = 0;
};

// n readings through the wire format, parsed by the driver's strict parser.
Stats sample(SimDetector& detector, int n, const char* command = "READ?") {
  std::vector<double> values;
  for (int i = 0; i < n; ++i) {
    auto reading = gonio::drivers::parse_reading(detector.handle(command), 4);
    EXPECT_TRUE(reading.ok());
    if (reading.ok()) values.push_back(reading->value);
  }
  Stats s;
  for (double v : values) s.mean += v;
  s.mean /= static_cast<double>(values.size());
  for (double v : values) s.sigma += (v - s.mean) * (v - s.mean);
  s.sigma = std::sqrt(s.sigma / static_cast<double>(values.size() - 1));
  return s;
}

constexpr int samples = 4000;  // relative standard error of a sample sigma: 1/sqrt(2n) = 1.1 %

}  // namespace

TEST(SimDetector, ShotNoiseIsSqrtTwoQIBWithBandwidthOneOverTwoT) {
  VirtualClock clock(1e6);  // integration time passes in microseconds of wall time
  FaultScript faults;
  SimDetectorConfig config = quiet_config();
  config.shot_noise = true;
  config.dark_current = 1e-10;
  SimDetector detector(config, clock, faults, [] { return 9e-10; }, nullptr, 11);
  detector.handle("CONF:RANGE 0");
  detector.handle("CONF:INT 1e-3");
  const double current = 1e-9, bandwidth = 1.0 / (2 * 1e-3);
  const double expected = std::sqrt(2 * 1.602176634e-19 * current * bandwidth);  // 4.0e-13 A
  const Stats s = sample(detector, samples);
  EXPECT_NEAR(s.sigma, expected, 0.05 * expected);
  EXPECT_NEAR(s.mean, current, 5 * expected / std::sqrt(samples));
}

TEST(SimDetector, ReadAndRelativeNoiseHaveTheirConfiguredRms) {
  VirtualClock clock(1e6);
  FaultScript faults;
  SimDetectorConfig config = quiet_config();
  config.read_noise = 5e-13;
  SimDetector reader(config, clock, faults, [] { return 1e-9; }, nullptr, 12);
  reader.handle("CONF:RANGE 0");
  EXPECT_NEAR(sample(reader, samples).sigma, 5e-13, 0.05 * 5e-13);

  config.read_noise = 0;
  config.relative_noise = 0.01;
  SimDetector flicker(config, clock, faults, [] { return 1e-7; }, nullptr, 13);
  flicker.handle("CONF:RANGE 2");
  EXPECT_NEAR(sample(flicker, samples).sigma, 1e-9, 0.05 * 1e-9);
}

TEST(SimDetector, ReadingsAreQuantisedToTheRangeAdcStep) {
  VirtualClock clock(1e6);
  FaultScript faults;
  SimDetectorConfig config = quiet_config();
  config.read_noise = 3e-11;
  config.adc_bits = 8;  // step = 2e-7 / 256
  SimDetector detector(config, clock, faults, [] { return 1e-7; }, nullptr, 14);
  detector.handle("CONF:RANGE 2");
  const double step = 2e-7 / 256;
  for (int i = 0; i < 50; ++i) {
    auto reading = gonio::drivers::parse_reading(detector.handle("READ?"), 4);
    ASSERT_TRUE(reading.ok());
    const double counts = reading->value / step;
    EXPECT_NEAR(counts, std::round(counts), 1e-3) << reading->value;  // %.6e keeps 7 digits
  }
}

TEST(SimDetector, SameSeedSameReadings) {
  VirtualClock clock(1e6);
  FaultScript faults;
  SimDetectorConfig config = quiet_config();
  config.shot_noise = true;
  config.read_noise = 1e-12;
  SimDetector a(config, clock, faults, [] { return 1e-8; }, nullptr, 99);
  SimDetector b(config, clock, faults, [] { return 1e-8; }, nullptr, 99);
  SimDetector c(config, clock, faults, [] { return 1e-8; }, nullptr, 100);
  bool any_differs = false;
  for (int i = 0; i < 10; ++i) {
    const std::string ra = a.handle("READ?"), rb = b.handle("READ?"), rc = c.handle("READ?");
    EXPECT_EQ(ra, rb);
    any_differs = any_differs || ra != rc;
  }
  EXPECT_TRUE(any_differs);
}

TEST(SimDetector, ClosedShutterAndDarkReadOnlyTheDarkCurrent) {
  VirtualClock clock(1e6);
  FaultScript faults;
  SimDetectorConfig config = quiet_config();
  config.dark_current = 3e-12;
  bool closed = true;
  SimDetector detector(config, clock, faults, [] { return 1e-8; }, [&closed] { return closed; }, 1);
  detector.handle("CONF:RANGE 1");
  auto shut = gonio::drivers::parse_reading(detector.handle("READ?"), 4);
  ASSERT_TRUE(shut.ok());
  EXPECT_NEAR(shut->value, 3e-12, 1e-13);
  closed = false;
  auto open = gonio::drivers::parse_reading(detector.handle("READ?"), 4);
  ASSERT_TRUE(open.ok());
  EXPECT_NEAR(open->value, 1e-8 + 3e-12, 1e-13);
  auto dark = gonio::drivers::parse_reading(detector.handle("DARK?"), 4);
  ASSERT_TRUE(dark.ok());
  EXPECT_NEAR(dark->value, 3e-12, 1e-13);
}

TEST(SimDetector, ReadingRightAfterARangeChangeIsUnsettled) {
  VirtualClock clock(1.0);  // real time: the settle is 50 ms
  FaultScript faults;
  SimDetector detector(quiet_config(), clock, faults, [] { return 1e-8; }, nullptr, 1);
  detector.handle("CONF:INT 1e-4");
  detector.handle("CONF:RANGE 1");
  EXPECT_EQ(detector.handle("STAT?").substr(0, 1), "1");  // settling
  auto early = gonio::drivers::parse_reading(detector.handle("READ?"), 4);
  ASSERT_TRUE(early.ok());
  EXPECT_EQ(detector.reads_during_settle(), 1);
  EXPECT_GT(std::abs(early->value - 1e-8), 0.01 * 2e-8);  // the switching transient
}

TEST(SimDetector, CommandsAnswerAsDocumentedAndErrorsQueue) {
  VirtualClock clock(1e6);
  FaultScript faults;
  SimDetector detector(quiet_config(), clock, faults, nullptr, nullptr, 1);
  EXPECT_EQ(detector.handle("*IDN?"), "GONIO,PD-300,SIM0001,0.1");
  EXPECT_EQ(detector.handle("RANGE:LIST?"), "2.000000e-09,2.000000e-08,2.000000e-07,2.000000e-06");
  EXPECT_EQ(detector.handle("RANGE?"), "3");  // *RST state: least sensitive
  EXPECT_EQ(detector.handle("range:auto on"), "");  // case-insensitive, no reply
  EXPECT_EQ(detector.handle("RANGE:AUTO?"), "1");
  EXPECT_EQ(detector.handle("CONF:INT 0.25"), "");
  EXPECT_EQ(detector.handle("INT?"), "2.500000e-01");
  EXPECT_EQ(detector.handle("SYST:ERR?"), "0,\"No error\"");
  EXPECT_EQ(detector.handle("FOO?"), "");  // unknown: no reply, an error queued
  EXPECT_EQ(detector.handle("CONF:RANGE 4"), "");
  EXPECT_EQ(detector.handle("CONF:INT -1"), "");
  EXPECT_EQ(detector.handle("SYST:ERR?"), "-113,\"Undefined header\"");
  EXPECT_EQ(detector.handle("SYST:ERR?"), "-222,\"Data out of range\"");
  EXPECT_EQ(detector.handle("SYST:ERR?"), "-222,\"Data out of range\"");
  EXPECT_EQ(detector.handle("SYST:ERR?"), "0,\"No error\"");
  EXPECT_EQ(detector.handle("*RST"), "");
  EXPECT_EQ(detector.handle("RANGE:AUTO?"), "0");
  EXPECT_EQ(detector.handle("INT?"), "1.000000e-01");
}

TEST(SimDetector, InvalidConfigIsRefusedNamingTheField) {
  VirtualClock clock;
  FaultScript faults;
  SimDetectorConfig config = quiet_config();
  config.full_scale = {2e-8, 2e-9};
  try {
    SimDetector detector(config, clock, faults, nullptr, nullptr, 1);
    FAIL() << "accepted decreasing full scales";
  } catch (const std::invalid_argument& error) {
    EXPECT_NE(std::string(error.what()).find("full_scale"), std::string::npos);
  }
  config = quiet_config();
  config.gains = {1.0};
  EXPECT_THROW(SimDetector(config, clock, faults, nullptr, nullptr, 1), std::invalid_argument);
}
