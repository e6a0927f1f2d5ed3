// The rig file: the example parses with the right values (in SI inside), bad files are refused
// with their place and a message saying what to do, and to_toml round-trips.
#include "gonio/protocol/rig.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <fstream>
#include <numbers>
#include <sstream>
#include <string>

#include <nlohmann/json.hpp>

namespace gp = gonio::protocol;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;

std::string example_path() { return std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml"; }

std::string example_text() {
  std::ifstream in(example_path());
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

// Replaces the first occurrence of `from` (which must exist) by `to`.
std::string replaced(std::string text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  EXPECT_NE(at, std::string::npos) << "the example no longer contains: " << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  return text;
}

// 1-based line of the first occurrence of `needle` after `after` (the n-th [[axis]] etc.).
int line_of(const std::string& text, const std::string& needle, std::size_t occurrence = 1) {
  std::size_t at = std::string::npos;
  std::size_t from = 0;
  for (std::size_t i = 0; i < occurrence; ++i) {
    at = text.find(needle, from);
    if (at == std::string::npos) return -1;
    from = at + 1;
  }
  return 1 + static_cast<int>(std::count(text.begin(), text.begin() + static_cast<long>(at), '\n'));
}

struct Refusal {
  int line = 0;
  std::string message;
};

Refusal refusal(const std::string& text) {
  try {
    gp::parse_rig(text, "bad.toml");
  } catch (const gp::RigError& error) {
    return {error.line(), error.what()};
  }
  ADD_FAILURE() << "the rig was accepted";
  return {};
}

// Numbers compared to a relative 1e-12 (the degree conversions round), all else exactly.
void expect_same(const nlohmann::json& a, const nlohmann::json& b, const std::string& path = "") {
  if (a.is_number() && b.is_number()) {
    const double x = a.get<double>(), y = b.get<double>();
    EXPECT_LE(std::abs(x - y), 1e-12 * std::max(std::abs(x), std::abs(y))) << path;
    return;
  }
  ASSERT_EQ(a.type(), b.type()) << path;
  if (a.is_object()) {
    ASSERT_EQ(a.size(), b.size()) << path;
    for (const auto& [key, value] : a.items()) {
      ASSERT_TRUE(b.contains(key)) << path << "/" << key;
      expect_same(value, b[key], path + "/" + key);
    }
  } else if (a.is_array()) {
    ASSERT_EQ(a.size(), b.size()) << path;
    for (std::size_t i = 0; i < a.size(); ++i) expect_same(a[i], b[i], path + "/" + std::to_string(i));
  } else {
    EXPECT_EQ(a, b) << path;
  }
}

}  // namespace

TEST(RigFile, ExampleParsesWithItsValuesInSI) {
  const gp::Rig rig = gp::load_rig(example_path());
  EXPECT_EQ(rig.name, "single-interface transmission rig");
  EXPECT_EQ(rig.kinematics, gp::Kinematics::in_plane);
  ASSERT_EQ(rig.axes.size(), 2u);
  const gp::AxisConfig* sample = rig.axis(gp::AxisRole::sample_rotation);
  const gp::AxisConfig* detector = rig.axis(gp::AxisRole::detector_arm);
  ASSERT_NE(sample, nullptr);
  ASSERT_NE(detector, nullptr);
  EXPECT_EQ(sample->name, "sample");
  EXPECT_EQ(rig.axis_named("detector"), detector);
  EXPECT_EQ(sample->driver, gp::AxisDriver::modbus_tcp);
  EXPECT_EQ(sample->endpoint, "127.0.0.1:15020");
  EXPECT_EQ(sample->unit, 1);
  EXPECT_EQ(detector->unit, 2);
  EXPECT_EQ(sample->profile, "gonio-default");
  EXPECT_DOUBLE_EQ(sample->steps_per_radian, 1000.0 / kDeg);
  EXPECT_DOUBLE_EQ(sample->speed, 30.0 * kDeg);
  EXPECT_DOUBLE_EQ(detector->acceleration, 80.0 * kDeg);
  EXPECT_DOUBLE_EQ(sample->soft_limits.min, -185.0 * kDeg);
  EXPECT_DOUBLE_EQ(detector->hard_limits.max, 275.0 * kDeg);
  EXPECT_DOUBLE_EQ(sample->backlash, 0.02 * kDeg);
  EXPECT_EQ(sample->backlash_side, gp::BacklashSide::below);
  EXPECT_DOUBLE_EQ(sample->in_position_window, 0.005 * kDeg);
  EXPECT_DOUBLE_EQ(sample->settle, 0.1);
  EXPECT_FALSE(sample->absolute_encoder);

  ASSERT_EQ(rig.forbidden.size(), 2u);
  EXPECT_EQ(rig.forbidden[0].kind, gp::ForbiddenKind::detector_near_source);
  EXPECT_DOUBLE_EQ(rig.forbidden[0].min_separation, 6.0 * kDeg);
  EXPECT_EQ(rig.forbidden[1].kind, gp::ForbiddenKind::sample_grazing);
  EXPECT_DOUBLE_EQ(rig.forbidden[1].margin, 2.0 * kDeg);

  EXPECT_EQ(rig.detector.transport, gp::DetectorTransport::tcp);
  EXPECT_EQ(rig.detector.identity, "GONIO,PD-300");
  ASSERT_EQ(rig.detector.ranges.size(), 7u);
  EXPECT_DOUBLE_EQ(rig.detector.ranges.front(), 2e-9);
  EXPECT_DOUBLE_EQ(rig.detector.ranges.back(), 2e-3);
  EXPECT_EQ(rig.detector.gains.size(), 7u);
  EXPECT_DOUBLE_EQ(rig.detector.range_settle, 0.05);

  EXPECT_DOUBLE_EQ(rig.aperture.detector_radius, 2e-3);
  EXPECT_DOUBLE_EQ(rig.aperture.detector_distance, 0.229);
  EXPECT_NEAR(rig.aperture.half_angle() / kDeg, 0.50, 0.005);  // the file's comment

  EXPECT_DOUBLE_EQ(rig.sample.index, 1.51);
  EXPECT_EQ(rig.sample.lit_from, gp::LitFrom::air);
  EXPECT_EQ(rig.sample.detector_mode, gp::DetectorMode::power);
  EXPECT_EQ(rig.sample.btdf_convention, gp::BtdfConvention::incident);
  EXPECT_NEAR(rig.sample.wavelength, 633e-9, 1e-18);
  EXPECT_TRUE(rig.sample.isotropic);
  EXPECT_EQ(rig.storage.path, "gonio.db");
  EXPECT_EQ(rig.api.listen, "127.0.0.1:8750");
  EXPECT_EQ(rig.planner.max_points, 20000u);  // the default: the example has no [planner]
}

TEST(RigFile, RoundTripsThroughToToml) {
  const gp::Rig rig = gp::load_rig(example_path());
  const std::string text = gp::to_toml(rig);
  const gp::Rig again = gp::parse_rig(text, "written.toml");
  expect_same(gp::to_json(rig), gp::to_json(again));
  // Writing again gives the same text: nothing drifts from one generation to the next.
  EXPECT_EQ(gp::to_toml(again), gp::to_toml(gp::parse_rig(gp::to_toml(again), "again.toml")));
}

TEST(RigFile, RoundTripsEveryOptionalValue) {
  std::string text = example_text();
  text = replaced(text, "kinematics = \"in-plane\"", "kinematics = \"out-of-plane\"");
  text = replaced(text, "[[forbidden]]",
                  "[[axis]]\nname = \"elevation\"\nrole = \"detector_elevation\"\ndriver = \"modbus-rtu\"\n"
                  "endpoint = \"/dev/ttyUSB0\"\nbaud = 57600\nunit = 3\nword_order = \"low_first\"\n"
                  "steps_per_degree = 200\nspeed = 10\nacceleration = 20\nsoft_limits = [-80, 80]\n"
                  "hard_limits = [-85, 85]\nabsolute_encoder = true\nbacklash_side = \"above\"\n\n"
                  "[[axis]]\nname = \"azimuth\"\nrole = \"sample_azimuth\"\ndriver = \"modbus-rtu\"\n"
                  "endpoint = \"/dev/ttyUSB1\"\nbaud = 57600\nunit = 1\nsteps_per_degree = 100\n"
                  "speed = 10\nacceleration = 20\nsoft_limits = [-180, 180]\nhard_limits = [-190, 190]\n\n"
                  "[[forbidden]]\nname = \"arms\"\nkind = \"arm_collision\"\naxes = [\"detector\", \"sample\"]\n"
                  "min_separation = 15.0\noffset = 180.0\n\n[[forbidden]]");
  text = replaced(text, "relative_noise = 0.002", "relative_noise = 0.002\nmodel = \"beckmann\"\nalpha = 0.023\neta = 1.5\nlit_from = \"glass\"");
  text = replaced(text, "transport = \"tcp\"", "transport = \"serial\"\nbaud = 9600");
  text = replaced(text, "[storage]", "[planner]\nmax_points = 500\n\n[storage]");
  // The example has a [monitor] over TCP; this test writes its own.
  text = text.substr(0, text.find("\n# The beam monitor")) + text.substr(text.find("\n[aperture]"));
  text = replaced(text, "[aperture]", "[monitor]\ntransport = \"tcp\"\nendpoint = \"127.0.0.1:0\"\nranges = [1e-6, 1e-5]\nratio = 0.01\n\n[aperture]");
  text = replaced(text, "endpoint = \"127.0.0.1:15025\"", "endpoint = \"/dev/ttyS0\"");
  const gp::Rig rig = gp::parse_rig(text, "full.toml");
  ASSERT_EQ(rig.axes.size(), 4u);
  EXPECT_EQ(rig.axes[2].word_order, gp::WordOrder::low_first);
  EXPECT_EQ(rig.axes[2].baud, 57600);
  EXPECT_EQ(rig.forbidden[0].kind, gp::ForbiddenKind::arm_collision);
  EXPECT_DOUBLE_EQ(rig.forbidden[0].offset, 180.0 * kDeg);
  EXPECT_EQ(rig.planner.max_points, 500u);
  EXPECT_EQ(rig.detector.baud, 9600);
  ASSERT_TRUE(rig.monitor.has_value());
  EXPECT_DOUBLE_EQ(rig.monitor->ratio, 0.01);
  EXPECT_EQ(rig.monitor->instrument.gains.size(), 2u);
  const gp::Rig again = gp::parse_rig(gp::to_toml(rig), "written.toml");
  expect_same(gp::to_json(rig), gp::to_json(again));
}

TEST(RigFile, ToJsonUsesTheFileUnits) {
  const nlohmann::json j = gp::to_json(gp::load_rig(example_path()));
  EXPECT_NEAR(j["axis"][0]["speed"].get<double>(), 30.0, 1e-12);
  EXPECT_NEAR(j["aperture"]["detector_distance"].get<double>(), 229.0, 1e-9);
  EXPECT_NEAR(j["sample"]["wavelength"].get<double>(), 633.0, 1e-9);
  EXPECT_EQ(j["axis"][1]["role"], "detector_arm");
}

TEST(RigFile, MissingFileIsARigError) {
  EXPECT_THROW(gp::load_rig("/nonexistent/rig.toml"), gp::RigError);
  try {
    gp::load_rig(GONIO_SOURCE_DIR);
    ADD_FAILURE() << "a folder was accepted";
  } catch (const gp::RigError& error) {
    EXPECT_NE(std::string(error.what()).find("is a folder"), std::string::npos) << error.what();
  }
}

// [simulator] is gonio-sim's (sim_config.hpp): goniod neither reads nor checks it, and the
// rig goniod stores with every run has none.
TEST(RigFile, TheSimulatorTableIsAcceptedUnreadAndNotWritten) {
  const std::string text = replaced(example_text(), "source_power = 1.0e-3", "source_power = -1.0\nnot_a_key = 3");
  const gp::Rig rig = gp::parse_rig(text, "with-sim.toml");
  EXPECT_EQ(gp::to_json(rig), gp::to_json(gp::load_rig(example_path())));
  const std::string written = gp::to_toml(rig);
  EXPECT_EQ(written.find("[simulator]"), std::string::npos) << written;
  EXPECT_EQ(written.find("source_power"), std::string::npos) << written;
  EXPECT_NE(written.find("\n[planner]\nmax_points = 20000\n"), std::string::npos) << written;
}

TEST(RigFile, PlannerMaxPointsIsAnIntegerInRange) {
  const std::string base = replaced(example_text(), "[storage]", "[planner]\nmax_points = 123\n\n[storage]");
  EXPECT_EQ(gp::parse_rig(base, "p.toml").planner.max_points, 123u);
  const std::string zero = replaced(base, "max_points = 123", "max_points = 0");
  const Refusal r = refusal(zero);
  EXPECT_EQ(r.line, line_of(zero, "max_points = 0"));
  EXPECT_NE(r.message.find("max_points = 0 in [planner] is outside [1, 1000000000]"), std::string::npos) << r.message;
  const std::string fractional = replaced(base, "max_points = 123", "max_points = 1e4");
  EXPECT_NE(refusal(fractional).message.find("max_points in [planner] is a float, expected an integer"),
            std::string::npos);
}

// One controller and unit spelled two ways, without the network or the file system: host names
// in any case and with a trailing dot, ports with a leading zero, doubled slashes in device paths.
TEST(RigFile, TwoSpellingsOfOneEndpointAndUnitAreRefused) {
  const std::string tcp = replaced(replaced(example_text(), "unit = 2", "unit = 1"),
                                   "endpoint = \"127.0.0.1:15020\"      # same", "endpoint = \"127.0.0.1.:015020\"      # same");
  Refusal r = refusal(tcp);
  EXPECT_EQ(r.line, line_of(tcp, "127.0.0.1.:015020"));
  EXPECT_NE(r.message.find("axes 'sample' and 'detector' share one endpoint (127.0.0.1:15020 and 127.0.0.1.:015020) and unit 1"),
            std::string::npos)
      << r.message;
  const std::string names = replaced(replaced(tcp, "127.0.0.1.:015020", "LocalHost.:15020"), "\"127.0.0.1:15020\"",
                                     "\"localhost:15020\"");
  EXPECT_NE(refusal(names).message.find("(localhost:15020 and LocalHost.:15020) and unit 1"), std::string::npos);
  // Another unit on the same box is what the example does; another port is another controller.
  EXPECT_NO_THROW(gp::parse_rig(replaced(tcp, "unit = 1\nprofile = \"gonio-default\"\nsteps_per_degree = 1000.0\nspeed = 40.0",
                                         "unit = 2\nprofile = \"gonio-default\"\nsteps_per_degree = 1000.0\nspeed = 40.0"),
                                "ok.toml"));
  EXPECT_NO_THROW(gp::parse_rig(replaced(tcp, "127.0.0.1.:015020", "127.0.0.1:15021"), "ok.toml"));

  EXPECT_EQ(gp::normalised_endpoint(gp::AxisDriver::modbus_tcp, "LocalHost..:0502"), "localhost:502");
  EXPECT_EQ(gp::normalised_endpoint(gp::AxisDriver::modbus_tcp, "[::1]:502"), "::1:502");
  EXPECT_EQ(gp::normalised_endpoint(gp::AxisDriver::modbus_rtu, "/dev//serial/./ttyUSB0"), "/dev/serial/ttyUSB0");
  EXPECT_NE(gp::normalised_endpoint(gp::AxisDriver::modbus_rtu, "/dev/ttyUSB0"),
            gp::normalised_endpoint(gp::AxisDriver::modbus_rtu, "/dev/ttyUSB1"));
}

// The detector on an axis's Modbus port, however the port is written.
// Both example axes on one RTU line: they share its settings, so they must agree on them.
std::string rtu_line_rig(const std::string& second_axis_extra) {
  std::string text = example_text();
  for (int i = 0; i < 2; ++i) text = replaced(text, "driver = \"modbus-tcp\"", "driver = \"modbus-rtu\"");
  text = replaced(text, "endpoint = \"127.0.0.1:15020\"", "endpoint = \"/dev/ttyUSB0\"\nbaud = 115200");
  text = replaced(text, "endpoint = \"127.0.0.1:15020\"", "endpoint = \"/dev/ttyUSB0\"\nbaud = 115200" + second_axis_extra);
  return text;
}

TEST(RigFile, AxesOnOneRtuLineMustAgreeOnItsSettings) {
  const gp::Rig rig = gp::parse_rig(rtu_line_rig("\nparity = \"none\""), "line.toml");
  ASSERT_EQ(rig.axes.size(), 2u);
  EXPECT_EQ(rig.axes[1].parity, 'N');
  for (const auto& [extra, key] : std::vector<std::pair<std::string, std::string>>{
           {"\nparity = \"even\"", "parity"}, {"\nstop_bits = 2", "stop_bits"}, {"\nframe_gap = 0.004", "frame_gap"},
           {"\nresponse_timeout = 0.5", "response_timeout"}}) {
    const Refusal r = refusal(rtu_line_rig(extra));
    EXPECT_NE(r.message.find("share the link /dev/ttyUSB0 but " + key + " differs"), std::string::npos) << r.message;
    EXPECT_NE(r.message.find("'sample' and 'detector'"), std::string::npos) << r.message;
  }
}

TEST(RigFile, AnAppliedMotionAxisTakesItsProfileAndOverrides) {
  std::string text = replaced(example_text(), "profile = \"gonio-default\"", "profile = \"applied-motion\"");
  const auto at = text.find("[[axis]]", text.find("name = \"sample\""));
  text.insert(at, "[axis.overrides]\nword_order = \"low_first\"\nsettings.steps_per_rev = 25600\n"
                  "registers.position = { address = 4 }\nalarm_bits.cw_limit = { fatal = true }\n\n");
  const gp::Rig rig = gp::parse_rig(text, "am.toml");
  const gp::AxisConfig& sample = rig.axes[0];
  EXPECT_EQ(sample.profile, "applied-motion");
  EXPECT_EQ(sample.controller.family, "applied-motion");
  EXPECT_EQ(sample.controller.word_order, gp::WordOrder::low_first);
  EXPECT_EQ(sample.word_order, gp::WordOrder::low_first);
  EXPECT_EQ(sample.controller.integer("steps_per_rev"), 25600);
  EXPECT_EQ(sample.controller.find_register("position")->address, 4);
  EXPECT_EQ(sample.controller.find_register("position")->words, 2);  // kept: only the address changed
  EXPECT_TRUE(sample.controller.alarm_bits.at("cw_limit").fatal);
  EXPECT_EQ(sample.controller.alarm_bits.at("cw_limit").text, "CW limit");
  EXPECT_EQ(rig.axes[1].controller.family, "gonio-default");
  // The overrides survive the rig writer (gonio-sim --write-rig) as dotted keys.
  const gp::Rig again = gp::parse_rig(gp::to_toml(rig), "again.toml");
  EXPECT_EQ(again.axes[0].controller, sample.controller);
  EXPECT_EQ(again.axes[0].overrides, sample.overrides);
}

TEST(RigFile, TheDetectorOnAnAxisEndpointIsRefused) {
  const std::string text = replaced(example_text(), "endpoint = \"127.0.0.1:15025\"", "endpoint = \"127.0.0.1:015020\"");
  const Refusal r = refusal(text);
  EXPECT_EQ(r.line, line_of(text, "127.0.0.1:015020"));
  EXPECT_NE(r.message.find("detector endpoint 127.0.0.1:015020 is also axis 'sample's Modbus endpoint"),
            std::string::npos)
      << r.message;
}

// Each bad file: the place (line) and the words of the message.
struct BadCase {
  const char* title;
  std::string from, to;  // edit of the example
  std::string line_needle;  // the refusal points at the line holding this (after the edit)
  std::size_t occurrence;
  std::vector<std::string> words;  // all must appear in the message
};

class BadRig : public ::testing::TestWithParam<BadCase> {};

TEST_P(BadRig, IsRefusedWithPlaceAndAdvice) {
  const BadCase& c = GetParam();
  const std::string text = replaced(example_text(), c.from, c.to);
  const Refusal r = refusal(text);
  const int expected_line = line_of(text, c.line_needle, c.occurrence);
  ASSERT_GT(expected_line, 0) << c.line_needle;
  EXPECT_EQ(r.line, expected_line) << r.message;
  EXPECT_EQ(r.message.rfind("bad.toml:" + std::to_string(expected_line) + ":", 0), 0u) << r.message;
  for (const auto& word : c.words) EXPECT_NE(r.message.find(word), std::string::npos) << "'" << word << "' not in: " << r.message;
  // Every message says what to do, in parentheses at the end.
  EXPECT_EQ(r.message.back(), ')') << r.message;
}

INSTANTIATE_TEST_SUITE_P(
    Refusals, BadRig,
    ::testing::Values(
        BadCase{"unknown_key", "speed = 30.0", "sped = 30.0", "sped", 1,
                {"unknown key 'sped'", "[axis 1]", "did you mean 'speed'"}},
        BadCase{"unknown_table", "[aperture]", "[apperture]", "[apperture]", 1,
                {"unknown table or key 'apperture'", "did you mean 'aperture'"}},
        BadCase{"missing_value", "steps_per_degree = 1000.0\nspeed = 40.0", "speed = 40.0", "[[axis]]", 2,
                {"missing key 'steps_per_degree'", "[axis 2]"}},
        BadCase{"wrong_type", "unit = 2", "unit = \"2\"", "unit = \"2\"", 1,
                {"unit in [axis 2] is a string, expected an integer"}},
        BadCase{"soft_outside_hard", "soft_limits = [-270.0, 270.0]", "soft_limits = [-270.0, 280.0]",
                "soft_limits = [-270.0, 280.0]", 1, {"axis 'detector'", "soft_limits lie outside the hard_limits"}},
        BadCase{"min_not_below_max", "hard_limits = [-190.0, 190.0]", "hard_limits = [190.0, -190.0]",
                "hard_limits = [190.0, -190.0]", 1, {"min >= max"}},
        BadCase{"zero_speed", "speed = 30.0", "speed = 0.0", "speed = 0.0", 1, {"speed = 0.0", "must be positive"}},
        BadCase{"negative_acceleration", "acceleration = 80.0", "acceleration = -80.0", "acceleration = -80.0", 1,
                {"acceleration", "must be positive"}},
        BadCase{"zero_steps", "steps_per_degree = 1000.0", "steps_per_degree = 0", "steps_per_degree = 0", 1,
                {"steps_per_degree", "must be positive"}},
        BadCase{"duplicate_name", "name = \"detector\"", "name = \"sample\"", "name = \"sample\"", 2,
                {"duplicate axis name 'sample'"}},
        BadCase{"duplicate_role", "role = \"detector_arm\"", "role = \"sample_rotation\"", "role = \"sample_rotation\"", 2,
                {"both have role sample_rotation"}},
        BadCase{"same_endpoint_and_unit", "unit = 2", "unit = 1", "endpoint = \"127.0.0.1:15020\"", 2,
                {"share endpoint 127.0.0.1:15020 and unit 1", "own unit id"}},
        BadCase{"out_of_plane_roles", "kinematics = \"in-plane\"", "kinematics = \"out-of-plane\"", "[[axis]]", 1,
                {"out-of-plane kinematics needs an axis with role detector_elevation"}},
        BadCase{"gains_length", "gains = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]", "gains = [1.0, 1.0]", "gains =", 1,
                {"gains has 2 elements but ranges has 7"}},
        BadCase{"ranges_not_increasing", "2e-6, 2e-5", "2e-5, 2e-6", "ranges =", 1,
                {"ranges are not increasing at range 4"}},
        BadCase{"index_below_one", "index = 1.51", "index = 0.9", "index = 0.9", 1, {"index = 0.9 is below 1"}},
        BadCase{"distance_inside_radius", "detector_distance = 229.0", "detector_distance = 1.5",
                "detector_distance = 1.5", 1, {"not larger than detector_radius"}},
        BadCase{"hemisphere_not_matched", "hemisphere_index = 1.51", "hemisphere_index = 1.46",
                "hemisphere_index = 1.46", 1, {"differs from index", "index-matched"}},
        BadCase{"bad_choice", "driver = \"modbus-tcp\"", "driver = \"modbus-udp\"", "driver = \"modbus-udp\"", 1,
                {"is not one of modbus-tcp | modbus-rtu", "did you mean \"modbus-tcp\""}},
        BadCase{"rtu_needs_baud", "driver = \"modbus-tcp\"\nendpoint = \"127.0.0.1:15020\"      # same",
                "driver = \"modbus-rtu\"\nendpoint = \"/dev/ttyUSB0\"      # same", "[[axis]]", 2,
                {"missing key 'baud'", "baud rate"}},
        BadCase{"syntax", "unit = 1", "unit = = 1", "unit = = 1", 1, {"TOML syntax"}},
        BadCase{"bad_endpoint", "endpoint = \"127.0.0.1:15025\"", "endpoint = \"127.0.0.1\"",
                "endpoint = \"127.0.0.1\"", 1, {"is not host:port"}},
        BadCase{"unknown_forbidden_key", "margin = 2.0", "min_separation = 2.0", "min_separation = 2.0", 1,
                {"unknown key 'min_separation'", "sample_grazing", "did you mean 'margin'"}},
        BadCase{"broadcast_unit", "unit = 2", "unit = 0", "unit = 0", 1, {"unit = 0", "broadcast", "never replies"}},
        BadCase{"unknown_profile", "profile = \"gonio-default\"", "profile = \"applied-motoin\"",
                "profile = \"applied-motoin\"", 1,
                {"unknown controller profile \"applied-motoin\"", "did you mean \"applied-motion\"", "profile_file"}},
        BadCase{"misspelt_override", "settle = 0.1\n\n# Zones", "settle = 0.1\n[axis.overrides]\nsettings.modle = \"X\"\n\n# Zones",
                "settings.modle", 1, {"modle", "did you mean 'model'"}},
        BadCase{"override_breaks_the_family", "settle = 0.1\n\n# Zones",
                "settle = 0.1\n[axis.overrides]\nstatus_bits.moving = 16\n\n# Zones", "status_bits.moving", 1,
                {"moving", "does not fit the 16-bit word"}},
        BadCase{"rtu_key_on_tcp", "unit = 2", "unit = 2\nparity = \"even\"", "parity = \"even\"", 1,
                {"parity applies to modbus-rtu axes only"}}),
    [](const ::testing::TestParamInfo<BadCase>& param_info) { return std::string(param_info.param.title); });
