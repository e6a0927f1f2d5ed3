// The Thorlabs PM100 driver against its twin on the transport the meter has: USBTMC through libusb,
// the twin presented as a USB device at Thorlabs' VID:PID by umockdev (tests/support/usbtmc_device).
// Wired from a rig file's [detector] as goniod and gonio-sim wire it (meter_fixture.hpp). Runs under
// umockdev-wrapper.
#include <chrono>
#include <cmath>
#include <thread>

#include "meter_fixture.hpp"
#include "usbtmc_device.hpp"

namespace meter_test {
namespace {

using gd::ErrorKind;
using gs::Fault;
using gs::FaultKind;

// A PM100D without its DFU interface (PID 0x8078); six decade ranges, 100 nW to 10 mW.
constexpr std::uint16_t kPm100d = 0x8078;
const std::string kPm100 =
    "model = \"thorlabs-pm100\"\ntransport = \"usbtmc\"\nendpoint = \"1313:8078:SIM0001\"\n"  // the wire sets its own
    "ranges = [1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2]\ntimeout = 0.5\n";

// The twin at a VID:PID (and serial SIM0001), reached as transport = "usbtmc".
struct UsbtmcWire {
  static constexpr const char* transport = "usbtmc";
  std::uint16_t product_id = kPm100d;
  std::unique_ptr<gonio::test::UsbtmcSimDevice> device;
  std::string start(gs::SimDetector& sim) {
    gonio::test::UsbtmcDeviceOptions options;
    options.vendor_id = 0x1313;
    options.product_id = product_id;
    options.serial = "SIM0001";
    device = std::make_unique<gonio::test::UsbtmcSimDevice>(sim, options);
    char endpoint[32];
    std::snprintf(endpoint, sizeof endpoint, "1313:%04x:SIM0001", product_id);
    return endpoint;
  }
  void stop() { device.reset(); }
};

class Thorlabs : public ::testing::Test {
 protected:
  void start(std::vector<Fault> faults = {}) { m_.start(kPm100, std::move(faults)); }
  template <class Edit>
  void start_edited(Edit edit) {
    m_.start(kPm100, {}, edit);
  }
  gd::ThorlabsPowerMeter& meter() { return dynamic_cast<gd::ThorlabsPowerMeter&>(*m_.driver); }
  // Connect and average 10 samples (30 ms at 3 ms a sample); the queries this makes, counted.
  std::int64_t setup() {
    auto info = m_.driver->configure();
    EXPECT_TRUE(info.ok()) << info.error().describe();
    auto integration = m_.driver->set_integration(0.03);
    EXPECT_TRUE(integration.ok()) << integration.error().describe();
    return m_.twin->queries();
  }
  // The twin's state, asked after the driver's last reply (its last commands may have no reply).
  std::string twin(const std::string& query) { return m_.twin->handle(query); }
  void TearDown() override { m_.stop(); }
  MeterOnWire<UsbtmcWire> m_;
};

TEST_F(Thorlabs, ConnectIdentifiesSetsTheWavelengthAndRecordsTheSensor) {
  start();
  auto info = m_.driver->configure();
  ASSERT_TRUE(info.ok()) << info.error().describe();
  EXPECT_EQ(info->identity, "Thorlabs,PM100D,SIM0001,2.8.0");
  EXPECT_EQ(info->model, "thorlabs-pm100");
  EXPECT_EQ(info->unit, "W");
  EXPECT_EQ(info->sensor, "S120C,SIM00001,12-Mar-2021,1,18,289");
  EXPECT_NE(info->notes.find("wavelength correction 633 nm"), std::string::npos) << info->notes;
  ASSERT_EQ(info->full_scale.size(), 6u);
  // The meter as the connect left it: watts, the rig's 633 nm (the meter had 1064 stored), auto range.
  EXPECT_EQ(twin("SENS:POW:UNIT?"), "W");
  EXPECT_NEAR(std::stod(twin("SENS:CORR:WAV?")), 633.0, 1e-9);
  EXPECT_EQ(twin("SENS:POW:RANG:AUTO?"), "1");
  EXPECT_EQ(twin("SYST:ERR?"), "0,\"No error\"");
}

TEST_F(Thorlabs, ReadsWattsAveragingTheIntegrationTime) {
  start();
  setup();
  EXPECT_EQ(meter().average_count(), 10);
  EXPECT_EQ(twin("SENS:AVER:COUN?"), "10");
  ASSERT_TRUE(m_.driver->set_range(2).ok());  // 10 uW
  m_.input = 3.3e-6;
  for (int i = 0; i < 3; ++i) {
    const double before = m_.clock.now();
    auto reading = m_.driver->read();
    ASSERT_TRUE(reading.ok()) << reading.error().describe();
    EXPECT_GE(m_.clock.now() - before, 0.03);  // 10 samples of 3 ms on the twin's clock
    EXPECT_NEAR(reading->value, 3.3e-6, 1e-10);  // read noise 5e-13 W, no shot noise in watts
    EXPECT_EQ(reading->range, 2);
    EXPECT_FALSE(reading->overload);
  }
  // Integration steps of 3 ms, at least one sample: the applied time is reported.
  auto applied = m_.driver->set_integration(0.0100);
  ASSERT_TRUE(applied.ok());
  EXPECT_NEAR(*applied, 0.009, 1e-12);
  auto least = m_.driver->set_integration(1e-4);
  ASSERT_TRUE(least.ok());
  EXPECT_NEAR(*least, 0.003, 1e-12);
  EXPECT_EQ(twin("SENS:AVER:COUN?"), "1");
}

TEST_F(Thorlabs, AutoRangeWaitsOutTheRangeChangeInterruption) {
  start();
  setup();
  ASSERT_TRUE(m_.driver->set_auto_range(true).ok());
  const std::pair<double, int> cases[] = {{4e-5, 3}, {2e-8, 0}, {5e-7, 1}, {7e-3, 5}};
  for (const auto& [watts, range] : cases) {
    m_.input = watts;
    auto reading = m_.driver->read();
    ASSERT_TRUE(reading.ok()) << reading.error().describe();
    EXPECT_EQ(reading->range, range) << watts;
    // A reading across the interruption is 5 % short on the twin: the driver read again.
    EXPECT_NEAR(reading->value, watts, 1e-3 * watts + 1e-11) << watts;
    EXPECT_FALSE(reading->overload);
  }
  EXPECT_GE(m_.twin->auto_range_changes(), 4);
  EXPECT_GE(m_.twin->reads_during_settle(), 4);  // each change was seen mid-interruption, and re-read
}

TEST_F(Thorlabs, AboveAFixedRangeIsOverload) {
  start();
  setup();
  ASSERT_TRUE(m_.driver->set_range(1).ok());  // 1 uW
  EXPECT_EQ(twin("SENS:POW:RANG:AUTO?"), "0");
  m_.input = 4e-6;
  auto reading = m_.driver->read();
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_TRUE(reading->overload);
  EXPECT_EQ(reading->range, 1);
  EXPECT_DOUBLE_EQ(reading->value, 1e-6);
}

TEST_F(Thorlabs, TheOverRangeCodeIsOverload) {
  start();
  setup();
  ASSERT_TRUE(m_.driver->set_range(3).ok());
  const std::int64_t queries = m_.twin->queries();
  m_.stop();
  Fault fault;
  fault.kind = FaultKind::detector_saturate;  // the twin answers 9.9E37
  fault.after = queries;
  start({fault});
  setup();
  ASSERT_TRUE(m_.driver->set_range(3).ok());
  ASSERT_EQ(m_.twin->queries(), queries);
  m_.input = 5e-5;  // within the 100 uW range: only the code says overload
  auto reading = m_.driver->read();
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_TRUE(reading->overload);
  EXPECT_DOUBLE_EQ(reading->value, 1e-4);
  auto next = m_.driver->read();
  ASSERT_TRUE(next.ok()) << next.error().describe();
  EXPECT_FALSE(next->overload);
  EXPECT_NEAR(next->value, 5e-5, 1e-9);
}

TEST_F(Thorlabs, ADarkReadsTheMetersOwnZero) {
  start();
  setup();
  m_.input = 2e-6;
  const std::int64_t before = m_.twin->queries();
  auto dark = m_.driver->read_dark();
  ASSERT_TRUE(dark.ok()) << dark.error().describe();
  EXPECT_EQ(dark->value, 0.0);
  EXPECT_EQ(m_.twin->queries(), before);  // nothing asked: the meter subtracts its own zero
}

TEST_F(Thorlabs, AWavelengthOutsideTheSensorsCalibrationIsRefused) {
  start_edited([](gs::SimDetectorConfig& config) {
    config.wavelength_min = 700.0;  // an infrared sensor head
    config.wavelength_max = 1800.0;
  });
  auto info = m_.driver->configure();
  ASSERT_FALSE(info.ok());
  EXPECT_EQ(info.error().kind, ErrorKind::invalid_argument) << info.error().describe();
  EXPECT_NE(info.error().message.find("calibrated from 700 to 1800 nm"), std::string::npos) << info.error().message;
  EXPECT_NE(info.error().message.find("[sample] wavelength 633 nm"), std::string::npos) << info.error().message;
}

TEST_F(Thorlabs, AMeterThatIsNotAThorlabsAtTheVidPidIsRefusedNamingTheModel) {
  const gp::Rig keithley = rig_with("model = \"keithley-6485\"\ntransport = \"tcp\"\nendpoint = \"127.0.0.1:1\"\nline_frequency = 50\n");
  start_edited([&](gs::SimDetectorConfig& config) {
    config.identity = gs::twin_config(keithley.detector, keithley, quiet_simulator(), "SIM0009").identity;
  });
  auto info = m_.driver->configure();
  ASSERT_FALSE(info.ok());
  EXPECT_EQ(info.error().kind, ErrorKind::protocol);
  EXPECT_FALSE(info.error().retryable);
  EXPECT_NE(info.error().message.find("MODEL 6485"), std::string::npos) << info.error().message;
  EXPECT_NE(info.error().message.find("that is a keithley-6485: set [detector] model = \"keithley-6485\""),
            std::string::npos)
      << info.error().message;
  EXPECT_NEAR(std::stod(twin("SENS:CORR:WAV?")), 1064.0, 1e-9);  // nothing was sent to the wrong meter
}

TEST_F(Thorlabs, AThorlabsThatIsNoPowerMeterOfThisDialectIsRefused) {
  start_edited([](gs::SimDetectorConfig& config) { config.identity = "Thorlabs,PM160,SIM0001,1.0.0"; });
  auto info = m_.driver->configure();
  ASSERT_FALSE(info.ok());
  EXPECT_NE(info.error().message.find("one of PM100D, PM100A, PM100USB, PM400"), std::string::npos)
      << info.error().message;
  EXPECT_NE(info.error().message.find("[detector] model and endpoint (VID:PID)"), std::string::npos)
      << info.error().message;
}

TEST_F(Thorlabs, TheProductIdTablesDisagreementIsNotedNotRefused) {
  // 0x8079 is a PM100A in Thorlabs' table; other code calls it otherwise. The meter's *IDN? rules.
  m_.wire.product_id = 0x8079;
  start();
  auto info = m_.driver->configure();
  ASSERT_TRUE(info.ok()) << info.error().describe();
  EXPECT_NE(info->notes.find("the USB product id names a PM100A but the meter says PM100D"), std::string::npos)
      << info->notes;
}

TEST_F(Thorlabs, GarbledReplyIsAProtocolErrorAndTheNextReadWorks) {
  start();
  const std::int64_t queries = setup();
  m_.stop();
  Fault fault;
  fault.kind = FaultKind::detector_garble;
  fault.after = queries;
  start({fault});
  ASSERT_EQ(setup(), queries);
  m_.input = 2e-6;
  auto bad = m_.driver->read();
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.error().kind, ErrorKind::protocol) << bad.error().describe();
  EXPECT_TRUE(bad.error().retryable);
  auto good = m_.driver->read();
  ASSERT_TRUE(good.ok()) << good.error().describe();
  EXPECT_NEAR(good->value, 2e-6, 1e-10);
}

TEST_F(Thorlabs, APowerCycleReEnumeratesAndTheConnectRunsAgain) {
  start();
  setup();
  ASSERT_TRUE(m_.driver->set_range(3).ok());
  const std::int64_t queries = m_.twin->queries();
  m_.stop();
  Fault fault;
  fault.kind = FaultKind::detector_power_cycle;
  fault.after = queries;  // the first reading
  fault.duration = 0.3;   // rig seconds = wall seconds here
  start({fault});
  setup();
  ASSERT_TRUE(m_.driver->set_range(3).ok());
  ASSERT_EQ(m_.twin->queries(), queries);
  m_.input = 5e-5;
  const auto lost_at = std::chrono::steady_clock::now();
  auto first = m_.driver->read();
  ASSERT_FALSE(first.ok());
  EXPECT_TRUE(first.error().retryable) << first.error().describe();
  gd::Result<gd::DetectorReading> again = first.error();
  while (!again.ok() && std::chrono::steady_clock::now() - lost_at < std::chrono::seconds(5)) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // retry backoff, as goniod's, not readiness
    again = m_.driver->read();
  }
  ASSERT_TRUE(again.ok()) << again.error().describe();
  EXPECT_EQ(m_.twin->power_cycles(), 1);
  EXPECT_EQ(m_.wire.device->counters().enumerations.load(), 2);  // it left the bus and came back
  // The meter booted with its power-on settings; the driver put back what it had been asked for.
  EXPECT_EQ(again->range, 3);
  EXPECT_NEAR(again->value, 5e-5, 1e-9);
  EXPECT_EQ(twin("SENS:AVER:COUN?"), "10");
  EXPECT_EQ(twin("SENS:POW:RANG:AUTO?"), "0");
  EXPECT_NEAR(std::stod(twin("SENS:CORR:WAV?")), 633.0, 1e-9);
}

}  // namespace
}  // namespace meter_test
