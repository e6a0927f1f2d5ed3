// Meter profiles (profiles/meters/*.toml, compiled in) and the [detector] / [monitor] keys they
// give defaults to: every shipped profile parses with the facts of real-devices.md, a bad profile
// is refused with its place, and a rig that names a model gets that model's defaults, refusals
// naming the setting to change, and a round trip through to_toml.
#include "gonio/protocol/meter_profile.hpp"
#include "gonio/protocol/rig.hpp"

#include <gtest/gtest.h>

#include <fstream>
#include <sstream>
#include <string>

namespace gp = gonio::protocol;

namespace {

std::string example_text() {
  std::ifstream in(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

// The example rig with its [detector] table replaced by `detector` (keys only, no header).
std::string rig_with_detector(const std::string& detector) {
  std::string text = example_text();
  const auto start = text.find("[detector]");
  const auto end = text.find("\n# The beam monitor");
  EXPECT_NE(start, std::string::npos);
  EXPECT_NE(end, std::string::npos);
  return text.substr(0, start) + "[detector]\n" + detector + "\n" + text.substr(end);
}

std::string refusal(const std::string& text) {
  try {
    gp::parse_rig(text, "bad.toml");
  } catch (const gp::RigError& error) {
    return error.what();
  }
  ADD_FAILURE() << "the rig was accepted";
  return {};
}

std::string profile_refusal(const std::string& text) {
  try {
    gp::parse_meter_profile(text, "bad-meter.toml");
  } catch (const gp::MeterProfileError& error) {
    return error.what();
  }
  ADD_FAILURE() << "the profile was accepted";
  return {};
}

const char* kKeithley = "model = \"keithley-6485\"\ntransport = \"serial\"\nendpoint = \"/dev/ttyUSB0\"\nline_frequency = 50\n";

}  // namespace

TEST(MeterProfiles, EveryShippedProfileParses) {
  const auto& names = gp::meter_profile_names();
  for (const char* name : {"gonio-pd300", "keithley-6485", "keithley-6487", "thorlabs-pm100"})
    EXPECT_NE(std::find(names.begin(), names.end(), name), names.end()) << name;
  for (const std::string& name : names) {
    const gp::MeterProfile* p = gp::find_meter_profile(name);
    ASSERT_NE(p, nullptr) << name;
    EXPECT_EQ(p->idn.rfind(p->identity, 0), 0u) << name;
    EXPECT_FALSE(p->units.empty()) << name;
  }
  EXPECT_EQ(gp::find_meter_profile("keithley-6458"), nullptr);
}

TEST(MeterProfiles, TheKeithleysHaveTheirPublishedFacts) {
  for (const char* name : {"keithley-6485", "keithley-6487"}) {
    const gp::MeterProfile& p = *gp::find_meter_profile(name);
    EXPECT_EQ(p.dialect, gp::MeterDialect::keithley_picoammeter);
    ASSERT_EQ(p.ranges.size(), 8u) << "2 nA to 20 mA in decades";
    EXPECT_DOUBLE_EQ(p.ranges.front(), 2e-9);
    EXPECT_DOUBLE_EQ(p.ranges.back(), 2e-2);
    EXPECT_EQ(p.baud, 9600);
    EXPECT_EQ(p.terminator, gp::LineTerminator::lf);
    EXPECT_DOUBLE_EQ(*p.overflow, 9.9e37);
    EXPECT_DOUBLE_EQ(p.nplc_min, 0.01);
    EXPECT_DOUBLE_EQ(p.nplc_max_50hz, 5.0);
    EXPECT_DOUBLE_EQ(p.nplc_max_60hz, 6.0);
    EXPECT_EQ(p.command("format"), "FORM:ELEM READ");
    EXPECT_EQ(p.command("range", "2e-09"), "SENS:CURR:RANG 2e-09");
    EXPECT_EQ(p.units, std::vector<gp::SignalUnit>{gp::SignalUnit::ampere});
  }
  EXPECT_FALSE(gp::find_meter_profile("keithley-6485")->has_command("source_off"));
  EXPECT_EQ(gp::find_meter_profile("keithley-6487")->command("source_off"), "SOUR:VOLT:STAT OFF");
  EXPECT_NE(gp::find_meter_profile("keithley-6487")->idn.find("MODEL 6487"), std::string::npos);
}

TEST(MeterProfiles, TheThorlabsTableHasEveryPublishedProductId) {
  const gp::MeterProfile& p = *gp::find_meter_profile("thorlabs-pm100");
  EXPECT_EQ(p.dialect, gp::MeterDialect::thorlabs_power_meter);
  EXPECT_EQ(*p.usb_vendor_id, 0x1313);
  const std::pair<std::uint16_t, const char*> table[] = {
      {0x8070, "PM100D"}, {0x8078, "PM100D"}, {0x8071, "PM100A"}, {0x8079, "PM100A"}, {0x8072, "PM100USB"},
      {0x8073, "PM160"},  {0x807B, "PM160"},  {0x8074, "PM160T"}, {0x807C, "PM160T"}, {0x8075, "PM400"},
      {0x807D, "PM400"},  {0x8076, "PM101"},  {0x8077, "PM102"},  {0x807A, "PM103"},  {0x80B0, "PM200"}};
  EXPECT_EQ(p.usb_products.size(), std::size(table));
  for (const auto& [pid, name] : table) {
    const gp::UsbProduct* product = p.usb_product(pid);
    ASSERT_NE(product, nullptr) << std::hex << pid;
    EXPECT_EQ(product->name, name);
  }
  EXPECT_TRUE(p.usb_product(0x8070)->dfu);
  EXPECT_FALSE(p.usb_product(0x8078)->dfu);
  EXPECT_DOUBLE_EQ(p.average_sample_time, 3e-3);
  EXPECT_DOUBLE_EQ(p.range_settle, 0.01);
  EXPECT_EQ(p.command("read"), "MEAS:POW?");
  EXPECT_EQ(p.command("wavelength", "633"), "SENS:CORR:WAV 633");
  EXPECT_EQ(p.units, std::vector<gp::SignalUnit>{gp::SignalUnit::watt});
}

TEST(MeterProfiles, ABadProfileIsRefusedWithItsPlace) {
  const std::string good =
      "[meter]\nname = \"x\"\ndialect = \"gonio-scpi\"\nunits = [\"A\"]\ntransports = [\"tcp\"]\n"
      "identity = \"X,\"\nidn = \"X,1\"\n";
  EXPECT_NO_THROW(gp::parse_meter_profile(good, "good.toml"));
  EXPECT_NE(profile_refusal(good + "colour = 1\n").find("bad-meter.toml:8:"), std::string::npos);
  EXPECT_NE(profile_refusal(good + "[commands]\nread = \"READ?\"\n").find("unknown key 'read'"), std::string::npos);
  EXPECT_NE(profile_refusal(std::string(good).replace(good.find("X,1"), 3, "Y,1")).find("idn does not start with identity"),
            std::string::npos);
  std::string keithley = std::string(good).replace(good.find("gonio-scpi"), 10, "keithley-picoammeter");
  EXPECT_NE(profile_refusal(keithley).find("dialect keithley-picoammeter needs the command 'reset'"), std::string::npos);
}

TEST(MeterRig, ThePd300IsTheDefaultModel) {
  const gp::Rig rig = gp::parse_rig(example_text(), "example.toml");
  EXPECT_EQ(rig.detector.model, "gonio-pd300");
  EXPECT_EQ(rig.detector.unit, gp::SignalUnit::ampere);
  EXPECT_EQ(rig.detector.terminator, gp::LineTerminator::lf);
  EXPECT_EQ(rig.detector.line_frequency, 0);
}

TEST(MeterRig, AKeithleyTakesItsModelsDefaults) {
  const gp::Rig rig = gp::parse_rig(rig_with_detector(kKeithley), "keithley.toml");
  const gp::DetectorConfig& d = rig.detector;
  EXPECT_EQ(d.model, "keithley-6485");
  EXPECT_EQ(d.baud, 9600);
  EXPECT_EQ(d.terminator, gp::LineTerminator::lf);
  EXPECT_EQ(d.unit, gp::SignalUnit::ampere);
  EXPECT_EQ(d.identity, "KEITHLEY INSTRUMENTS INC.,MODEL 6485,");
  ASSERT_EQ(d.ranges.size(), 8u);
  EXPECT_EQ(d.gains, std::vector<double>(8, 1.0));
  EXPECT_DOUBLE_EQ(d.range_settle, 0.0);
  EXPECT_EQ(d.line_frequency, 50);
  // The front-panel settings are the rig's to change.
  const gp::Rig other = gp::parse_rig(
      rig_with_detector(std::string(kKeithley) + "baud = 38400\nterminator = \"CRLF\"\n"), "keithley.toml");
  EXPECT_EQ(other.detector.baud, 38400);
  EXPECT_EQ(other.detector.terminator, gp::LineTerminator::crlf);
}

TEST(MeterRig, RefusalsNameTheSettingToChange) {
  // A 6487's identity on a rig that says 6485: the model to set is named.
  EXPECT_NE(refusal(rig_with_detector(std::string(kKeithley) + "identity = \"KEITHLEY INSTRUMENTS INC.,MODEL 6487,\"\n"))
                .find("that is a keithley-6487: set model = \"keithley-6487\""),
            std::string::npos);
  EXPECT_NE(refusal(rig_with_detector("model = \"keithley-6458\"\ntransport = \"serial\"\nendpoint = \"/dev/ttyS0\"\n"))
                .find("did you mean \"keithley-6485\"?"),
            std::string::npos);
  EXPECT_NE(refusal(rig_with_detector("model = \"keithley-6485\"\ntransport = \"serial\"\nendpoint = \"/dev/ttyS0\"\n"))
                .find("line_frequency = 50 or 60"),
            std::string::npos);
  std::string at55 = kKeithley;
  at55.replace(at55.find("= 50"), 4, "= 55");
  EXPECT_NE(refusal(rig_with_detector(at55)).find("line_frequency = 55 is not 50 or 60"), std::string::npos);
  EXPECT_NE(refusal(rig_with_detector(std::string(kKeithley) + "unit = \"W\"\n"))
                .find("does not read in W (use unit = A)"),
            std::string::npos);
  EXPECT_NE(refusal(rig_with_detector("model = \"keithley-6485\"\ntransport = \"usbtmc\"\nendpoint = \"05e6:6485\"\nline_frequency = 50\n"))
                .find("has no usbtmc transport"),
            std::string::npos);
  EXPECT_NE(refusal(rig_with_detector(std::string(kKeithley) + "ranges = [2e-9, 2e-8]\n")).find("has the ranges [2e-09"),
            std::string::npos);
  // Keys of another model's dialect.
  std::string pd300 = example_text();
  pd300.replace(pd300.find("timeout = 2.0"), 13, "timeout = 2.0\nline_frequency = 50");
  EXPECT_NE(refusal(pd300).find("line_frequency does not apply to detector model gonio-pd300"), std::string::npos) << refusal(pd300);
  // A meter that is not a Thorlabs at the VID.
  EXPECT_NE(refusal(rig_with_detector("model = \"thorlabs-pm100\"\ntransport = \"usbtmc\"\nendpoint = \"05e6:8078\"\nranges = [1e-6, 1e-5]\n"))
                .find("vendor 05e6 is not"),
            std::string::npos);
  EXPECT_NE(refusal(rig_with_detector("model = \"thorlabs-pm100\"\ntransport = \"usbtmc\"\nendpoint = \"1313:8078\"\n"))
                .find("list the full scale of every range in W"),
            std::string::npos);
  EXPECT_NE(refusal(rig_with_detector("model = \"thorlabs-pm100\"\ntransport = \"usbtmc\"\nendpoint = \"1313:8078\"\n"
                                      "ranges = [1e-6]\nterminator = \"LF\"\n"))
                .find("terminator applies to serial and tcp instruments"),
            std::string::npos);
}

TEST(MeterRig, MixedUnitsRoundTripAndTheRatioNamesBoth) {
  std::string text = rig_with_detector(kKeithley);
  const auto monitor = text.find("\n[monitor]") + 1;
  const auto aperture = text.find("\n[aperture]") + 1;
  text = text.substr(0, monitor) +
         "[monitor]\nmodel = \"thorlabs-pm100\"\ntransport = \"usbtmc\"\nendpoint = \"1313:8072:M0001\"\n"
         "ranges = [1e-7, 1e-6, 1e-5, 1e-4, 1e-3]\naverage_sample_time = 0.004\nratio = 2.5\n\n" +
         text.substr(aperture);
  const gp::Rig rig = gp::parse_rig(text, "mixed.toml");
  ASSERT_TRUE(rig.monitor);
  EXPECT_EQ(rig.monitor->instrument.unit, gp::SignalUnit::watt);
  EXPECT_DOUBLE_EQ(rig.monitor->instrument.average_sample_time, 0.004);
  EXPECT_DOUBLE_EQ(rig.monitor->instrument.range_settle, 0.01);
  const gp::Rig again = gp::parse_rig(gp::to_toml(rig), "written.toml");
  EXPECT_EQ(again.detector, rig.detector);
  EXPECT_EQ(again.monitor->instrument, rig.monitor->instrument);
  EXPECT_EQ(gp::to_toml(again), gp::to_toml(rig));
  const std::string bad = text.replace(text.find("ratio = 2.5"), 11, "ratio = 0.0");
  EXPECT_NE(refusal(bad).find("(monitor W per detector A)"), std::string::npos);
}
