// The Keithley 6485 / 6487 driver against its twin, on each transport the model has: RS-232 (a pty
// through libserialport, the pty shim preloaded) and a serial device server (raw TCP). Wired from
// a rig file's [detector] as goniod and gonio-sim wire it (meter_fixture.hpp).
#include <chrono>
#include <cmath>
#include <thread>

#include "meter_fixture.hpp"

namespace meter_test {
namespace {

using gd::ErrorKind;
using gs::Fault;
using gs::FaultKind;

const std::string kKeithley6485 =
    "model = \"keithley-6485\"\ntransport = \"TRANSPORT\"\nendpoint = \"ENDPOINT\"\nline_frequency = 50\ntimeout = 0.5\n";

// The driver's queries of a connect: *IDN?, SYST:ERR? (after the sequence), the NPLC.
constexpr std::int64_t kConnectQueries = 3;

template <class Wire>
class KeithleyWire : public ::testing::Test {
 protected:
  std::string keys(const std::string& model = "keithley-6485", const std::string& extra = "") const {
    std::string text = kKeithley6485;
    text.replace(text.find("keithley-6485"), 13, model);
    text.replace(text.find("TRANSPORT"), 9, Wire::transport);
    text.replace(text.find("ENDPOINT"), 8, std::string(Wire::transport) == "tcp" ? "127.0.0.1:0" : "/dev/gonio-keithley");
    return text + extra;
  }
  void start(std::vector<Fault> faults = {}) { m_.start(keys(), std::move(faults)); }
  gd::KeithleyPicoammeter& keithley() { return dynamic_cast<gd::KeithleyPicoammeter&>(*m_.driver); }
  // Connect, 1 PLC (20 ms at 50 Hz), a fixed range: the queries this makes are counted in setup().
  std::int64_t setup(int range) {
    auto info = m_.driver->configure();
    EXPECT_TRUE(info.ok()) << info.error().describe();
    auto integration = m_.driver->set_integration(0.02);
    EXPECT_TRUE(integration.ok()) << integration.error().describe();
    auto ranged = m_.driver->set_range(range);
    EXPECT_TRUE(ranged.ok()) << ranged.error().describe();
    return m_.twin->queries();
  }
  void TearDown() override { m_.stop(); }
  MeterOnWire<Wire> m_;
};

TYPED_TEST_SUITE_P(KeithleyWire);

TYPED_TEST_P(KeithleyWire, ConnectIdentifiesResetsAndAcquiresTheZero) {
  this->start();
  auto info = this->m_.driver->configure();
  ASSERT_TRUE(info.ok()) << info.error().describe();
  EXPECT_EQ(info->identity.rfind("KEITHLEY INSTRUMENTS INC.,MODEL 6485,SIM0001,", 0), 0u) << info->identity;
  EXPECT_EQ(info->model, "keithley-6485");
  EXPECT_EQ(info->unit, "A");
  ASSERT_EQ(info->full_scale.size(), 8u);
  EXPECT_EQ(this->m_.twin->queries(), kConnectQueries);
  EXPECT_EQ(this->m_.twin->zero_acquisitions(), 1);
  EXPECT_EQ(this->keithley().zero_acquisitions(), 1);
  // The meter as the connect sequence left it (asked on the twin's side, not through the driver).
  EXPECT_EQ(this->m_.twin->handle("SYST:ZCH?"), "0");
  EXPECT_EQ(this->m_.twin->handle("SYST:ZCOR?"), "1");
  EXPECT_EQ(this->m_.twin->handle("FORM:ELEM?"), "READ");
  EXPECT_EQ(this->m_.twin->handle("SYST:LFR?"), "50");
  EXPECT_EQ(this->m_.twin->handle("SYST:ERR?"), "0,\"No error\"");
}

TYPED_TEST_P(KeithleyWire, ReadsTheCurrentIntegratingNplcLineCycles) {
  this->start();
  this->setup(3);  // 2 uA
  this->m_.input = 1e-6;
  for (int i = 0; i < 3; ++i) {
    const double before = this->m_.clock.now();
    auto reading = this->m_.driver->read();
    ASSERT_TRUE(reading.ok()) << reading.error().describe();
    // 1 PLC at 50 Hz: the twin integrates 20 ms of rig time.
    EXPECT_GE(this->m_.clock.now() - before, 0.02);
    // Shot noise sqrt(q I / t) = 2.8e-12 A, read noise 5e-13 A: 1e-10 A is 30 sigma.
    EXPECT_NEAR(reading->value, 1e-6 + 2e-12, 1e-10);
    EXPECT_EQ(reading->range, 3);
    EXPECT_FALSE(reading->overload);
  }
}

TYPED_TEST_P(KeithleyWire, IntegrationIsNplcClampedToTheModelsLimits) {
  this->start();
  ASSERT_TRUE(this->m_.driver->configure().ok());
  // 50 Hz: NPLC = t x 50, in 0.01 .. 5.
  const std::pair<double, double> cases[] = {{0.1, 0.1}, {0.02, 0.02}, {1.0, 0.1}, {1e-5, 0.0002}, {0.0333, 0.0334}};
  for (const auto& [asked, applied] : cases) {
    auto effective = this->m_.driver->set_integration(asked);
    ASSERT_TRUE(effective.ok()) << effective.error().describe();
    EXPECT_NEAR(*effective, applied, 1e-12) << asked;
    EXPECT_NEAR(std::stod(this->m_.twin->handle("SENS:CURR:NPLC?")), applied * 50, 1e-9) << asked;
  }
}

TYPED_TEST_P(KeithleyWire, AutoRangeReportsTheRangeTheMeterChose) {
  this->start();
  this->setup(7);
  ASSERT_TRUE(this->m_.driver->set_auto_range(true).ok());
  EXPECT_EQ(this->m_.twin->handle("SENS:CURR:RANG:AUTO?"), "1");
  const std::pair<double, int> cases[] = {{3.3e-6, 4}, {1.5e-9, 0}, {7e-8, 2}, {1.2e-3, 6}, {2.05e-8, 1}};
  for (const auto& [current, range] : cases) {
    this->m_.input = current;
    auto reading = this->m_.driver->read();
    ASSERT_TRUE(reading.ok()) << reading.error().describe();
    EXPECT_EQ(reading->range, range) << current;
    EXPECT_NEAR(reading->value, current, 1e-3 * current + 2e-11) << current;
    EXPECT_FALSE(reading->overload);
  }
  EXPECT_GE(this->m_.twin->auto_range_changes(), 4);
}

TYPED_TEST_P(KeithleyWire, OverflowOnAFixedRangeIsReadAgainOneRangeUp) {
  this->start();
  this->setup(2);  // 200 nA
  this->m_.input = 5e-7;
  auto reading = this->m_.driver->read();
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_EQ(reading->range, 3);
  EXPECT_FALSE(reading->overload);
  EXPECT_NEAR(reading->value, 5e-7, 1e-9);
  EXPECT_EQ(this->keithley().range(), 3);  // the driver stays on the range that held it
  // Beyond the top range (20 mA, 105 %): overload at its full scale.
  ASSERT_TRUE(this->m_.driver->set_range(7).ok());
  this->m_.input = 3e-2;
  auto over = this->m_.driver->read();
  ASSERT_TRUE(over.ok()) << over.error().describe();
  EXPECT_TRUE(over->overload);
  EXPECT_EQ(over->range, 7);
  EXPECT_DOUBLE_EQ(over->value, 2e-2);
}

TYPED_TEST_P(KeithleyWire, ScriptedOverflowIsRetriedOnAHigherRange) {
  Fault fault;
  fault.kind = FaultKind::detector_saturate;
  fault.after = 0;  // counted from the start; setup's queries come first
  this->m_.start(this->keys(), {});
  const std::int64_t queries = this->setup(3);
  // A second twin with the fault scripted at the first reading.
  this->m_.stop();
  fault.after = queries;
  this->m_.start(this->keys(), {fault});
  ASSERT_EQ(this->setup(3), queries);
  this->m_.input = 1e-6;
  auto reading = this->m_.driver->read();
  ASSERT_TRUE(reading.ok()) << reading.error().describe();
  EXPECT_EQ(reading->range, 4);  // the +9.9E37 moved it up one range
  EXPECT_FALSE(reading->overload);
  EXPECT_NEAR(reading->value, 1e-6, 1e-9);
}

TYPED_TEST_P(KeithleyWire, ALostZeroIsNoticedAtTheDarkAndAcquiredAgain) {
  this->m_.start(this->keys(), {});
  const std::int64_t queries = this->setup(0);
  this->m_.stop();
  Fault fault;
  fault.kind = FaultKind::detector_zero_lost;
  fault.after = queries;  // the first reading
  this->m_.start(this->keys(), {fault});
  ASSERT_EQ(this->setup(0), queries);
  this->m_.input = 1e-9;
  auto offset = this->m_.driver->read();
  ASSERT_TRUE(offset.ok()) << offset.error().describe();
  // The twin's input offset moved by 2e-10 A: the correction no longer cancels it.
  EXPECT_NEAR(offset->value, 1e-9 + 2e-12 + 2e-10, 2e-11);
  auto dark = this->m_.driver->read_dark();
  ASSERT_TRUE(dark.ok()) << dark.error().describe();
  EXPECT_LT(std::abs(dark->value), 1e-11);  // read again after the new zero
  EXPECT_EQ(this->m_.twin->zero_acquisitions(), 2);
  EXPECT_EQ(this->keithley().zero_acquisitions(), 2);
  auto after = this->m_.driver->read();
  ASSERT_TRUE(after.ok()) << after.error().describe();
  EXPECT_NEAR(after->value, 1e-9 + 2e-12, 2e-11);
  EXPECT_EQ(after->range, 0);
  // Zero check is off again. Asked after a query: the driver's last commands have no reply, so
  // only a later reply proves the twin has taken them off the wire.
  EXPECT_EQ(this->m_.twin->handle("SYST:ZCH?"), "0");
}

TYPED_TEST_P(KeithleyWire, TheDarkIsAZeroCheckReading) {
  this->start();
  this->setup(0);
  this->m_.input = 1.5e-9;  // the beam is on: a zero-check reading does not see it
  auto dark = this->m_.driver->read_dark();
  ASSERT_TRUE(dark.ok()) << dark.error().describe();
  EXPECT_LT(std::abs(dark->value), 1e-11);
  EXPECT_EQ(this->m_.twin->zero_acquisitions(), 1);  // the zero held: not acquired again
  auto reading = this->m_.driver->read();
  ASSERT_TRUE(reading.ok());
  EXPECT_NEAR(reading->value, 1.5e-9 + 2e-12, 2e-11);
  EXPECT_EQ(this->m_.twin->handle("SYST:ZCH?"), "0");  // after a reply: SYST:ZCH OFF has arrived
}

TYPED_TEST_P(KeithleyWire, GarbledReplyIsAProtocolErrorAndTheNextReadWorks) {
  this->m_.start(this->keys(), {});
  const std::int64_t queries = this->setup(3);
  this->m_.stop();
  Fault fault;
  fault.kind = FaultKind::detector_garble;
  fault.after = queries;
  this->m_.start(this->keys(), {fault});
  this->setup(3);
  this->m_.input = 1e-6;
  auto bad = this->m_.driver->read();
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.error().kind, ErrorKind::protocol) << bad.error().describe();
  EXPECT_TRUE(bad.error().retryable);
  auto good = this->m_.driver->read();
  ASSERT_TRUE(good.ok()) << good.error().describe();
  EXPECT_NEAR(good->value, 1e-6, 1e-9);
}

TYPED_TEST_P(KeithleyWire, APowerCycleGoesQuietAndTheConnectSequenceRunsAgain) {
  this->m_.start(this->keys(), {});
  const std::int64_t queries = this->setup(3);
  this->m_.stop();
  Fault fault;
  fault.kind = FaultKind::detector_power_cycle;
  fault.after = queries;
  fault.duration = 0.3;  // rig seconds = wall seconds here
  this->m_.start(this->keys(), {fault});
  this->setup(3);
  this->m_.input = 1e-6;
  const auto lost_at = std::chrono::steady_clock::now();
  auto first = this->m_.driver->read();
  ASSERT_FALSE(first.ok());
  EXPECT_EQ(first.error().kind, ErrorKind::timeout) << first.error().describe();
  EXPECT_TRUE(first.error().retryable);
  gd::Result<gd::DetectorReading> again = first.error();
  while (!again.ok() && std::chrono::steady_clock::now() - lost_at < std::chrono::seconds(5)) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));  // retry backoff, as goniod's, not readiness
    again = this->m_.driver->read();
  }
  ASSERT_TRUE(again.ok()) << again.error().describe();
  EXPECT_EQ(this->m_.twin->power_cycles(), 1);
  // The meter came back with its power-on settings; the driver ran the connect sequence and put
  // back what it had been asked for.
  EXPECT_EQ(this->keithley().zero_acquisitions(), 2);
  EXPECT_EQ(this->m_.twin->zero_acquisitions(), 2);  // the twin saw the zero acquired again after power-on
  EXPECT_EQ(this->m_.twin->handle("SYST:ZCH?"), "0");
  EXPECT_EQ(this->m_.twin->handle("FORM:ELEM?"), "READ");
  EXPECT_NEAR(std::stod(this->m_.twin->handle("SENS:CURR:NPLC?")), 1.0, 1e-9);
  EXPECT_EQ(again->range, 3);
  EXPECT_NEAR(again->value, 1e-6, 1e-9);
}

TYPED_TEST_P(KeithleyWire, A6487WhereTheRigSays6485IsRefusedNamingTheModel) {
  gp::Rig rig6487 = rig_with(this->keys("keithley-6487"));
  this->m_.start(this->keys(), {}, [&](gs::SimDetectorConfig& config) {
    config = gs::twin_config(rig6487.detector, rig6487, quiet_simulator(), "SIM0002");
  });
  auto info = this->m_.driver->configure();
  ASSERT_FALSE(info.ok());
  EXPECT_EQ(info.error().kind, ErrorKind::protocol);
  EXPECT_FALSE(info.error().retryable);
  EXPECT_NE(info.error().message.find("MODEL 6487"), std::string::npos) << info.error().message;
  EXPECT_NE(info.error().message.find("that is a keithley-6487: set [detector] model = \"keithley-6487\""),
            std::string::npos)
      << info.error().message;
  EXPECT_EQ(this->m_.twin->handle("SYST:ZCOR?"), "0");  // nothing was sent to the wrong meter
}

TYPED_TEST_P(KeithleyWire, The6487sVoltageSourceIsSwitchedOffAtConnect) {
  this->m_.start(this->keys("keithley-6487"), {});
  this->m_.twin->handle("SOUR:VOLT:STAT ON");
  ASSERT_EQ(this->m_.twin->handle("SOUR:VOLT:STAT?"), "1");
  auto info = this->m_.driver->configure();
  ASSERT_TRUE(info.ok()) << info.error().describe();
  EXPECT_NE(info->identity.find("MODEL 6487"), std::string::npos);
  EXPECT_EQ(this->m_.twin->handle("SOUR:VOLT:STAT?"), "0");
}

TYPED_TEST_P(KeithleyWire, AnotherTerminatorOnTheMeterIsNamedInTheTimeout) {
  this->m_.start(this->keys(), {}, [](gs::SimDetectorConfig& config) { config.terminator = "\r"; });
  auto info = this->m_.driver->configure();
  ASSERT_FALSE(info.ok());
  EXPECT_EQ(info.error().kind, ErrorKind::timeout) << info.error().describe();
  EXPECT_NE(info.error().message.find("without the line terminator LF"), std::string::npos) << info.error().message;
  EXPECT_NE(info.error().message.find("[detector] terminator"), std::string::npos) << info.error().message;
  // The same meter with the rig's terminator set to its CR works.
  this->m_.stop();
  this->m_.start(this->keys("keithley-6485", "terminator = \"CR\"\n"), {},
                 [](gs::SimDetectorConfig& config) { EXPECT_EQ(config.terminator, "\r"); });
  auto ok = this->m_.driver->configure();
  EXPECT_TRUE(ok.ok()) << ok.error().describe();
}

REGISTER_TYPED_TEST_SUITE_P(KeithleyWire, ConnectIdentifiesResetsAndAcquiresTheZero,
                            ReadsTheCurrentIntegratingNplcLineCycles, IntegrationIsNplcClampedToTheModelsLimits,
                            AutoRangeReportsTheRangeTheMeterChose, OverflowOnAFixedRangeIsReadAgainOneRangeUp,
                            ScriptedOverflowIsRetriedOnAHigherRange, ALostZeroIsNoticedAtTheDarkAndAcquiredAgain,
                            TheDarkIsAZeroCheckReading, GarbledReplyIsAProtocolErrorAndTheNextReadWorks,
                            APowerCycleGoesQuietAndTheConnectSequenceRunsAgain,
                            A6487WhereTheRigSays6485IsRefusedNamingTheModel,
                            The6487sVoltageSourceIsSwitchedOffAtConnect,
                            AnotherTerminatorOnTheMeterIsNamedInTheTimeout);

INSTANTIATE_TYPED_TEST_SUITE_P(Serial, KeithleyWire, PtyWire);
INSTANTIATE_TYPED_TEST_SUITE_P(Tcp, KeithleyWire, TcpWire);

}  // namespace
}  // namespace meter_test
