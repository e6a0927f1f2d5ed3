// The meter dialects' pure parts: the tolerant reading parser on the replies real-devices.md
// quotes, the range lookup, the Thorlabs sensor reply, and every shipped profile as the drivers
// take it (goniod's meter_model) passing the model check.
#include <gtest/gtest.h>

#include <string>

#include "gonio/drivers/meters.hpp"
#include "gonio/protocol/meter_profile.hpp"
#include "hardware.hpp"

namespace gd = gonio::drivers;
namespace gp = gonio::protocol;

TEST(MeterValue, TheKeithleyRepliesOfTheSources) {
  // InstrumentKit's test: every element, the reading with its unit suffix, then time and status.
  auto all = gd::parse_meter_value("1.234E-3A,567,89", "A");
  ASSERT_TRUE(all.ok()) << all.error().describe();
  EXPECT_DOUBLE_EQ(*all, 1.234e-3);
  // STARS' minimal recipe (FORM:ELEM READ): the bare reading with its sign.
  auto bare = gd::parse_meter_value("+5.855276E-13", "A");
  ASSERT_TRUE(bare.ok()) << bare.error().describe();
  EXPECT_DOUBLE_EQ(*bare, 5.855276e-13);
  // The overflow reading parses; what it means is the dialect's (9.9E37 = over range).
  auto overflow = gd::parse_meter_value("+9.9E37", "A");
  ASSERT_TRUE(overflow.ok());
  EXPECT_DOUBLE_EQ(*overflow, 9.9e37);
  auto overflow_with_unit = gd::parse_meter_value("+9.900000E+37A,+1.2E+01,+8.0E+00", "A");
  ASSERT_TRUE(overflow_with_unit.ok());
  EXPECT_DOUBLE_EQ(*overflow_with_unit, 9.9e37);
  // The unit suffix is optional, blanks around an element are allowed, extra elements ignored.
  for (const char* reply : {"-1.5E-09", "-1.5E-09A", " -1.5E-09A ", "-1.5E-09,0", "-1.5E-09A,+3.1E+02,+0.0E+00"}) {
    auto value = gd::parse_meter_value(reply, "A");
    ASSERT_TRUE(value.ok()) << reply << ": " << value.error().describe();
    EXPECT_DOUBLE_EQ(*value, -1.5e-9) << reply;
  }
  // A Thorlabs MEAS:POW? reply in watts.
  auto watts = gd::parse_meter_value("1.234567E-04", "W");
  ASSERT_TRUE(watts.ok());
  EXPECT_DOUBLE_EQ(*watts, 1.234567e-4);
}

TEST(MeterValue, AGarbledReadingIsARetryableProtocolError) {
  for (const char* reply : {"", "A", ",1,2", "1.2.3E-3A", "1.234E-3V", "nan", "inf", "0x1p-3", "1.2 E-3", "1.234E-3AA",
                            "+-1", "1e999"}) {
    auto value = gd::parse_meter_value(reply, "A");
    ASSERT_FALSE(value.ok()) << "accepted \"" << reply << "\"";
    EXPECT_EQ(value.error().kind, gd::ErrorKind::protocol) << reply;
    EXPECT_TRUE(value.error().retryable) << reply;
    EXPECT_NE(value.error().message.find("is not valid"), std::string::npos) << value.error().message;
  }
}

TEST(MeterRange, TheRangeQueryNamesOneRangeOrTheSettingToFix) {
  const std::vector<double> ranges = {2e-9, 2e-8, 2e-7, 2e-6, 2e-5, 2e-4, 2e-3, 2e-2};
  // The nominal full scale or its 5 % over-range, as the Keithleys write it.
  for (std::size_t i = 0; i < ranges.size(); ++i) {
    EXPECT_EQ(*gd::range_index(ranges[i], ranges, "[detector]"), static_cast<int>(i));
    EXPECT_EQ(*gd::range_index(1.05 * ranges[i], ranges, "[detector]"), static_cast<int>(i));
  }
  auto none = gd::range_index(5e-9, ranges, "[monitor]");
  ASSERT_FALSE(none.ok());
  EXPECT_EQ(none.error().kind, gd::ErrorKind::protocol);
  EXPECT_NE(none.error().message.find("none of [monitor] ranges"), std::string::npos) << none.error().message;
}

TEST(ThorlabsSensor, TheSensorReplyGivesNameSerialAndFlags) {
  auto sensor = gd::parse_thorlabs_sensor("S120C,12345678,12-Mar-2021,1,18,289");
  ASSERT_TRUE(sensor.ok()) << sensor.error().describe();
  EXPECT_EQ(sensor->name, "S120C");
  EXPECT_EQ(sensor->serial, "12345678");
  EXPECT_EQ(sensor->calibration, "12-Mar-2021");
  EXPECT_EQ(sensor->type, 1);
  EXPECT_EQ(sensor->subtype, 18);
  EXPECT_TRUE(sensor->power());                // flag 1
  EXPECT_TRUE(sensor->wavelength_settable());  // flag 32
  EXPECT_EQ(sensor->describe(), "S120C serial 12345678 (calibrated 12-Mar-2021)");
  auto energy = gd::parse_thorlabs_sensor("ES111C,1,1-Jan-2020,2,1,2");
  ASSERT_TRUE(energy.ok());
  EXPECT_FALSE(energy->power());
  for (const char* bad : {"", "S120C,1,2,3,4", "S120C,1,x,a,18,289", ",1,x,1,18,289", "S120C,1,x,1,18,-1"})
    EXPECT_FALSE(gd::parse_thorlabs_sensor(bad).ok()) << bad;
}

TEST(MeterModels, EveryShippedProfileIsAValidDriverModel) {
  for (const std::string& name : gp::meter_profile_names()) {
    const gd::MeterModel model = gonio::goniod::meter_model(*gp::find_meter_profile(name));
    EXPECT_FALSE(model.validate()) << name << ": " << model.validate().value_or("");
    EXPECT_EQ(model.name, name);
  }
  const gd::MeterModel keithley = gonio::goniod::meter_model(*gp::find_meter_profile("keithley-6485"));
  EXPECT_EQ(keithley.dialect, gd::MeterDialect::keithley_picoammeter);
  EXPECT_EQ(keithley.command("nplc", "0.5"), "SENS:CURR:NPLC 0.5");
  EXPECT_EQ(keithley.command("source_off"), "");  // the 6485 has no voltage source
  gd::MeterModel broken = keithley;
  broken.commands.erase("zero_acquire");
  EXPECT_NE(broken.validate().value_or("").find("zero_acquire"), std::string::npos);
}
