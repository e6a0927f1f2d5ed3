// The ScpiDetector driver against the simulated detector over a real wire. Each transport's test
// file defines a Wire (starts the server, makes the driver's transport) and instantiates this suite.
#pragma once

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <memory>
#include <thread>
#include <vector>

#include "gonio/drivers/scpi_detector.hpp"
#include "gonio/sim/detector.hpp"

namespace detector_test {

using gonio::drivers::DetectorReading;
using gonio::drivers::ErrorKind;
using gonio::drivers::ScpiDetector;
using gonio::drivers::ScpiDetectorOptions;
using gonio::sim::Fault;
using gonio::sim::FaultKind;
using gonio::sim::FaultScript;
using gonio::sim::SimDetector;
using gonio::sim::SimDetectorConfig;

inline SimDetectorConfig rig_config() {
  SimDetectorConfig config;  // the example rig's detector (rigs/single-interface.toml)
  config.identity = "GONIO,PD-300,SIM0001,0.1";
  config.full_scale = {2e-9, 2e-8, 2e-7, 2e-6, 2e-5, 2e-4, 2e-3};
  config.range_settle = 0.02;
  config.dark_current = 2e-12;
  config.read_noise = 5e-13;
  config.relative_noise = 0.0;
  config.shot_noise = true;
  return config;
}

// The driver's queries before a reading in these tests: configure (*IDN?, RANGE:LIST?, RANGE?,
// INT?) then set_integration (INT?) and set_range (RANGE?). Faults are scripted after them.
constexpr std::int64_t setup_queries = 6;

template <class Wire>
class DetectorWire : public ::testing::Test {
 protected:
  void start(std::vector<Fault> faults = {}) {
    faults_ = faults.empty() ? std::make_unique<FaultScript>()
                             : std::make_unique<FaultScript>(std::move(faults), 7);
    sim_ = std::make_unique<SimDetector>(rig_config(), clock_, *faults_,
                                         [this] { return current_.load(); }, nullptr, 42);
    wire_.start(*sim_);
    ScpiDetectorOptions options;
    options.identity_prefix = "GONIO,PD-300";
    options.range_settle = 0.02;
    options.timeout = 0.5;  // generous for a loaded CI machine; the truncation test waits it
    detector_ = std::make_unique<ScpiDetector>(wire_.transport(), options);
  }

  // configure + integration 1 ms + range 2 (2e-7 A full scale), as setup_queries counts.
  void set_up_driver() {
    auto info = detector_->configure();
    ASSERT_TRUE(info.ok()) << info.error().describe();
    ASSERT_TRUE(detector_->set_integration(1e-3).ok());
    ASSERT_TRUE(detector_->set_range(2).ok());
    ASSERT_EQ(sim_->queries(), setup_queries);
  }

  void TearDown() override {
    detector_.reset();
    wire_.stop();
  }

  gonio::sim::VirtualClock clock_{1.0};
  std::atomic<double> current_{1e-7};
  std::unique_ptr<FaultScript> faults_;
  std::unique_ptr<SimDetector> sim_;
  Wire wire_;
  std::unique_ptr<ScpiDetector> detector_;
};

TYPED_TEST_SUITE_P(DetectorWire);

TYPED_TEST_P(DetectorWire, ConfigureIdentifiesAndReadsTheRangeTable) {
  this->start();
  auto info = this->detector_->configure();
  ASSERT_TRUE(info.ok()) << info.error().describe();
  EXPECT_EQ(info->identity, "GONIO,PD-300,SIM0001,0.1");
  ASSERT_EQ(info->full_scale.size(), rig_config().full_scale.size());
  for (std::size_t i = 0; i < info->full_scale.size(); ++i)
    EXPECT_DOUBLE_EQ(info->full_scale[i], rig_config().full_scale[i]);
  EXPECT_EQ(this->detector_->range(), 6);  // *RST leaves the least sensitive range
}

TYPED_TEST_P(DetectorWire, ReadsTheCurrentOnAFixedRangeAfterSettling) {
  this->start();
  this->set_up_driver();
  // sigma: shot sqrt(q I / t) = 4e-12 A, read 5e-13 A; 1e-10 A is 25 sigma.
  for (int i = 0; i < 5; ++i) {
    auto reading = this->detector_->read();
    ASSERT_TRUE(reading.ok()) << reading.error().describe();
    EXPECT_NEAR(reading->value, 1e-7 + 2e-12, 1e-10);
    EXPECT_EQ(reading->range, 2);
    EXPECT_FALSE(reading->overload);
  }
  auto dark = this->detector_->read_dark();
  ASSERT_TRUE(dark.ok()) << dark.error().describe();
  EXPECT_NEAR(dark->value, 2e-12, 2e-12);  // dark + shot(dark) + read noise + 1 ADC step
  // The driver waited out the settle after its range change: no reading integrated across it.
  EXPECT_EQ(this->sim_->reads_during_settle(), 0);
}

TYPED_TEST_P(DetectorWire, AboveFullScaleReportsOverloadClipped) {
  this->start();
  this->set_up_driver();
  this->current_ = 5e-7;  // range 2 is 2e-7 A full scale
  auto reading = this->detector_->read();
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_TRUE(reading->overload);
  EXPECT_DOUBLE_EQ(reading->value, 2e-7);
}

TYPED_TEST_P(DetectorWire, AutoRangeSettlesOnTheMostSensitiveRangeThatFits) {
  this->start();
  this->set_up_driver();
  ASSERT_TRUE(this->detector_->set_auto_range(true).ok());
  const std::vector<double> scales = rig_config().full_scale;
  for (const double current : {3.3e-6, 1.5e-9, 7e-8, 1.2e-3}) {
    this->current_ = current;
    int expected = -1;
    for (std::size_t r = 0; r < scales.size() && expected < 0; ++r)
      if (current * 1.01 < scales[r]) expected = static_cast<int>(r);
    const auto settling_before = this->sim_->reads_during_settle();
    auto reading = this->detector_->read();
    ASSERT_TRUE(reading.ok()) << reading.error().describe();
    EXPECT_EQ(reading->range, expected) << "current " << current;
    EXPECT_FALSE(reading->overload);
    // The unsettled reading (5 % of full scale off) was discarded and read again.
    EXPECT_NEAR(reading->value, current + 2e-12,
                0.001 * scales[static_cast<std::size_t>(expected)]);
    EXPECT_EQ(this->sim_->reads_during_settle(), settling_before + 1);
  }
}

TYPED_TEST_P(DetectorWire, GarbledReplyIsAProtocolErrorAndTheNextReadWorks) {
  Fault fault;
  fault.kind = FaultKind::detector_garble;
  fault.after = setup_queries;
  this->start({fault});
  this->set_up_driver();
  auto bad = this->detector_->read();
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.error().kind, ErrorKind::protocol) << bad.error().describe();
  EXPECT_TRUE(bad.error().retryable);
  auto good = this->detector_->read();
  ASSERT_TRUE(good.ok()) << good.error().describe();
  EXPECT_NEAR(good->value, 1e-7, 1e-10);
}

TYPED_TEST_P(DetectorWire, TruncatedReplyIsAnErrorAndStaleBytesAreDropped) {
  Fault fault;
  fault.kind = FaultKind::detector_truncate;
  fault.after = setup_queries;
  this->start({fault});
  this->set_up_driver();
  auto bad = this->detector_->read();
  ASSERT_FALSE(bad.ok());
  // A byte stream waits for the missing terminator (timeout); a USBTMC message ends (EOM)
  // without it (protocol). Both name the truncation.
  EXPECT_TRUE(bad.error().kind == ErrorKind::timeout || bad.error().kind == ErrorKind::protocol)
      << bad.error().describe();
  EXPECT_NE(bad.error().message.find("truncated"), std::string::npos) << bad.error().message;
  auto good = this->detector_->read();
  ASSERT_TRUE(good.ok()) << good.error().describe();
  EXPECT_NEAR(good->value, 1e-7, 1e-10);
  EXPECT_EQ(good->range, 2);
}

TYPED_TEST_P(DetectorWire, SaturationFaultSetsTheOverloadFlag) {
  Fault fault;
  fault.kind = FaultKind::detector_saturate;
  fault.after = setup_queries;
  fault.count = 2;
  this->start({fault});
  this->set_up_driver();
  for (int i = 0; i < 2; ++i) {
    auto reading = this->detector_->read();
    ASSERT_TRUE(reading.ok()) << reading.error().describe();
    EXPECT_TRUE(reading->overload);
  }
  auto reading = this->detector_->read();
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_FALSE(reading->overload);
}

TYPED_TEST_P(DetectorWire, DisconnectIsReportedAndTheDriverReconnects) {
  Fault fault;
  fault.kind = FaultKind::detector_disconnect;
  fault.after = setup_queries;
  fault.duration = 0.3;  // rig seconds = wall seconds at time scale 1
  this->start({fault});
  this->set_up_driver();
  const auto lost_at = std::chrono::steady_clock::now();
  auto first = this->detector_->read();
  ASSERT_FALSE(first.ok());
  EXPECT_EQ(first.error().kind, ErrorKind::disconnected) << first.error().describe();
  EXPECT_TRUE(first.error().retryable);
  // Retrying with a short backoff, as goniod does, until the detector is back (bounded).
  gonio::drivers::Result<DetectorReading> again = first.error();
  int attempts = 0;
  while (!again.ok() && std::chrono::steady_clock::now() - lost_at < std::chrono::seconds(5)) {
    EXPECT_EQ(again.error().kind, ErrorKind::disconnected) << again.error().describe();
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // retry backoff, not readiness
    again = this->detector_->read();
    ++attempts;
  }
  ASSERT_TRUE(again.ok()) << again.error().describe();
  const double down = std::chrono::duration<double>(std::chrono::steady_clock::now() - lost_at).count();
  EXPECT_GE(down, 0.25);  // it stayed away for the fault's duration
  EXPECT_GT(attempts, 1);
  // The driver re-identified and re-applied its range after reconnecting.
  EXPECT_EQ(again->range, 2);
  EXPECT_NEAR(again->value, 1e-7, 1e-10);
}

REGISTER_TYPED_TEST_SUITE_P(DetectorWire, ConfigureIdentifiesAndReadsTheRangeTable,
                            ReadsTheCurrentOnAFixedRangeAfterSettling,
                            AboveFullScaleReportsOverloadClipped,
                            AutoRangeSettlesOnTheMostSensitiveRangeThatFits,
                            GarbledReplyIsAProtocolErrorAndTheNextReadWorks,
                            TruncatedReplyIsAnErrorAndStaleBytesAreDropped,
                            SaturationFaultSetsTheOverloadFlag,
                            DisconnectIsReportedAndTheDriverReconnects);

}  // namespace detector_test
