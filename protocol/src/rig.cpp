// Rig file parser, validator and writer (docs/rig-file.md), on the one TOML reader.
#include "gonio/protocol/rig.hpp"
#include "instrument.hpp"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <numbers>
#include <sstream>

#include <nlohmann/json.hpp>

#include "gonio/profile/families.hpp"

namespace gonio::protocol {
namespace {

constexpr double kDegree = std::numbers::pi / 180.0;
constexpr double kMillimetre = 1e-3;
constexpr double kNanometre = 1e-9;
// Hemisphere and sample must be index-matched: beyond this the hemisphere refracts.
constexpr double kIndexMatchTolerance = 0.02;
constexpr std::int64_t kMaxBaud = 4'000'000;

std::string join(const std::vector<std::string>& words, const char* separator = ", ") {
  std::string out;
  for (const auto& word : words) {
    if (!out.empty()) out += separator;
    out += word;
  }
  return out;
}

const Names<Kinematics> kKinematics = {{"in-plane", Kinematics::in_plane},
                                       {"out-of-plane", Kinematics::out_of_plane}};
const Names<AxisRole> kRoles = {{"sample_rotation", AxisRole::sample_rotation},
                                {"detector_arm", AxisRole::detector_arm},
                                {"detector_elevation", AxisRole::detector_elevation},
                                {"sample_azimuth", AxisRole::sample_azimuth}};
const Names<AxisDriver> kDrivers = {{"modbus-tcp", AxisDriver::modbus_tcp},
                                    {"modbus-rtu", AxisDriver::modbus_rtu}};
const Names<BacklashSide> kBacklashSides = {{"below", BacklashSide::below}, {"above", BacklashSide::above}};
const Names<WordOrder> kWordOrders = {{"high_first", WordOrder::high_first}, {"low_first", WordOrder::low_first}};
const Names<ForbiddenKind> kForbiddenKinds = {{"detector_near_source", ForbiddenKind::detector_near_source},
                                              {"sample_grazing", ForbiddenKind::sample_grazing},
                                              {"arm_collision", ForbiddenKind::arm_collision}};
const Names<LitFrom> kLitFrom = {{"air", LitFrom::air}, {"glass", LitFrom::glass}};
const Names<DetectorMode> kDetectorModes = {{"power", DetectorMode::power}, {"radiance", DetectorMode::radiance}};
const Names<BtdfConvention> kConventions = {{"incident", BtdfConvention::incident},
                                            {"transmitted", BtdfConvention::transmitted}};
const Names<char> kParities = {{"none", 'N'}, {"even", 'E'}, {"odd", 'O'}};

const std::vector<std::string> kTopLevel = {"rig",    "axis",    "forbidden", "detector", "monitor", "aperture",
                                            "sample", "storage", "api",       "planner",  "simulator"};
const std::vector<std::string> kAxisKeys = {
    "name",        "role",         "driver",      "endpoint",      "baud",           "unit",
    "profile",     "word_order",   "steps_per_degree", "speed",    "acceleration",   "soft_limits",
    "hard_limits", "home_position", "absolute_encoder", "backlash", "backlash_side", "in_position_window",
    "settle",      "parity",       "data_bits",   "stop_bits",     "frame_gap",      "response_timeout",
    "profile_file", "overrides"};
// Line settings only an RTU line has.
const std::vector<std::string> kRtuOnlyKeys = {"baud", "parity", "data_bits", "stop_bits", "frame_gap"};

template <typename Enum>
const char* name_of(const Names<Enum>& choices, Enum value) {
  for (const auto& [choice_name, choice_value] : choices)
    if (choice_value == value) return choice_name.c_str();
  return "?";
}

bool valid_host_port(const std::string& endpoint) {
  try {
    split_host_port(endpoint);
    return true;
  } catch (const std::invalid_argument&) {
    return false;
  }
}

const IntRange kBaudRange{1, kMaxBaud};

// Places of an axis's keys, kept for the checks across axes.
struct AxisPlaces {
  SourcePlace name, role, endpoint;
};

// Where a family problem of an axis's profile points: the override that caused it, else the
// axis's profile_file or profile key.
SourcePlace controller_place(const TomlTable& in, const profile::ProfileProblem& problem) {
  if (const auto o = in.open_table("overrides")) {
    if (problem.section == "profile" && o->has(problem.key)) return o->place(problem.key);
    if (const auto s = o->open_table(problem.section)) {
      if (!problem.key.empty() && s->has(problem.key)) return s->place(problem.key);
    }
  }
  return in.has("profile_file") ? in.place("profile_file") : in.place("profile");
}

// The axis's controller profile: built in or its own file, then word_order and the overrides.
void read_controller(const TomlTable& in, const std::string& where, AxisConfig& axis) {
  const auto name = in.string("profile");
  profile::ControllerProfile base;
  if (const auto path_text = in.string("profile_file")) {
    if (path_text->empty()) in.fail("profile_file", where + ": empty profile_file", "give the profile file's path");
    std::filesystem::path path(*path_text);
    if (path.is_relative()) path = std::filesystem::path(in.file()).parent_path() / path;
    path = std::filesystem::absolute(path).lexically_normal();
    std::error_code error;
    if (!std::filesystem::is_regular_file(path, error))
      in.fail("profile_file", where + ": profile_file \"" + *path_text + "\" is not a file (looked for " +
                                  path.string() + ")",
              "give the path of the profile file, relative to the rig file's folder");
    axis.profile_file = path.string();
    base = load_profile(axis.profile_file);  // its own FILE:LINE:COL when it is wrong
    if (name && *name != base.name)
      in.fail("profile", where + ": profile = \"" + *name + "\" but profile_file defines profile \"" + base.name + "\"",
              "make them agree, or leave profile out");
  } else {
    const std::string wanted = name.value_or("gonio-default");
    auto builtin = builtin_profile(wanted);
    if (!builtin) {
      const auto known = builtin_profile_names();
      const std::string suggestion = closest_name(wanted, known);
      in.fail("profile", where + ": unknown controller profile \"" + wanted + "\"",
              (suggestion.empty() ? "" : "did you mean \"" + suggestion + "\"? ") + "built-in profiles: " + join(known) +
                  " (docs/devices/); for a profile of your own give profile_file = PATH");
    }
    base = std::move(*builtin);
  }
  axis.profile = base.name;
  if (const auto table = in.open_table("overrides")) axis.overrides = read_profile_overrides(*table, base);
  axis.controller = base;
  apply_overrides(axis.overrides, axis.controller);
  if (const auto order = in.choice("word_order", kWordOrders)) {
    if (axis.overrides.word_order && *axis.overrides.word_order != *order)
      in.fail("word_order", where + ": word_order and overrides.word_order disagree", "give word_order once");
    axis.controller.word_order = *order;
  }
  axis.word_order = axis.controller.word_order;
  if (const auto problem = profile::check_profile(axis.controller))
    in.fail_at(controller_place(in, *problem),
               where + ": profile '" + axis.profile + "' " + describe_problem(problem->section, problem->key, problem->what),
               "fix the axis's overrides or its profile file (docs/adding-a-device.md)");
  if (const auto max_unit = axis.controller.integer("max_unit"); max_unit && axis.unit > *max_unit)
    in.fail("unit", where + ": unit = " + std::to_string(axis.unit) + " is beyond the addresses profile '" +
                        axis.profile + "' drives accept (1.." + std::to_string(*max_unit) + ")",
            "give the address set on the drive");
}

AxisConfig read_axis(const TomlTable& in, AxisPlaces& places) {
  AxisConfig axis;
  axis.name = in.string("name", Required("give every axis a unique name, e.g. name = \"sample\""));
  if (axis.name.empty()) in.fail("name", "empty axis name in [" + in.name() + "]", "name the axis");
  const std::string where = "axis '" + axis.name + "'";
  axis.role = in.choice("role", kRoles, Required("say what the axis moves: role = \"sample_rotation\""));
  axis.driver = in.choice("driver", kDrivers, Required("driver = \"modbus-tcp\" or \"modbus-rtu\""));
  axis.endpoint = in.string("endpoint", Required("modbus-tcp: endpoint = \"host:port\"; modbus-rtu: a device path"));
  places = {in.place("name"), in.place("role"), in.place("endpoint")};
  if (axis.driver == AxisDriver::modbus_tcp) {
    if (!valid_host_port(axis.endpoint))
      in.fail("endpoint", where + ": endpoint \"" + axis.endpoint + "\" is not host:port",
              "write it as \"127.0.0.1:502\" (port 0 lets gonio-sim pick a free port)");
    for (const std::string& key : kRtuOnlyKeys)
      if (in.has(key)) in.fail(key, where + ": " + key + " applies to modbus-rtu axes only", "remove " + key);
  } else {
    if (axis.endpoint.empty())
      in.fail("endpoint", where + ": empty device path", "give the serial device, e.g. \"/dev/ttyUSB0\"");
    axis.baud = static_cast<int>(
        in.integer("baud", Required("a modbus-rtu axis needs the line's baud rate, e.g. baud = 115200"), kBaudRange));
    axis.parity = in.choice("parity", kParities, 'N');
    axis.data_bits = static_cast<int>(in.integer("data_bits", 8, IntRange{7, 8}));
    axis.stop_bits = static_cast<int>(in.integer("stop_bits", 1, IntRange{1, 2}));
    axis.frame_gap = in.number("frame_gap", Range{.min = 0, .min_open = true, .max = 1, .unit = "seconds"});
  }
  // At least the emergency stop's own reply wait (25 ms, modbus_link.hpp urgent_response_timeout).
  axis.response_timeout = in.number("response_timeout", 0.2, Range{.min = 0.025, .max = 30, .unit = "seconds"});
  if (in.kind("unit") == TomlTable::Kind::integer && *in.integer("unit") == 0)
    in.fail("unit", where + ": unit = 0 is the Modbus broadcast address",
            "a controller never replies to a broadcast, so goniod could not confirm any command: give the "
            "controller's own address, 1..247");
  axis.unit = static_cast<int>(in.integer("unit", Required("give the Modbus unit id of the axis, 1..247"), IntRange{1, 247}));
  read_controller(in, where, axis);

  const double steps_per_degree = in.number(
      "steps_per_degree", Required("give the controller's steps per degree, e.g. 1000.0"), Range::positive("steps per degree"));
  axis.steps_per_radian = steps_per_degree / kDegree;
  axis.speed = in.number("speed", Required("give the maximum speed in deg/s"), Range::positive("deg/s")) * kDegree;
  axis.acceleration =
      in.number("acceleration", Required("give the acceleration in deg/s^2"), Range::positive("deg/s^2")) * kDegree;

  const Range degrees{.unit = "degrees"};
  const auto hard = in.interval(
      "hard_limits", Required("give where the limit switches sit: hard_limits = [min, max] in degrees"), degrees);
  const auto soft = in.interval(
      "soft_limits", Required("give the travel goniod may use: soft_limits = [min, max] in degrees"), degrees);
  axis.hard_limits = {hard.first * kDegree, hard.second * kDegree};
  axis.soft_limits = {soft.first * kDegree, soft.second * kDegree};
  if (axis.soft_limits.min < axis.hard_limits.min || axis.soft_limits.max > axis.hard_limits.max)
    in.fail("soft_limits", where + ": soft_limits lie outside the hard_limits",
            "keep the soft limits inside the limit switches");
  // The controller holds positions as signed 32-bit steps.
  const double reach = std::max(std::abs(axis.hard_limits.min), std::abs(axis.hard_limits.max));
  if (reach * axis.steps_per_radian > 2147483647.0)
    in.fail("hard_limits", where + ": hard_limits exceed the controller's 32-bit step range",
            "lower steps_per_degree or the limits");
  axis.home_position = in.number("home_position", 0.0) * kDegree;
  if (!axis.hard_limits.contains(axis.home_position))
    in.fail("home_position", where + ": home_position lies outside the hard_limits",
            "put the home switch between the limit switches");
  axis.absolute_encoder = in.boolean("absolute_encoder", false);
  // The Applied Motion map has no homed flag: the strategy knows a drive is homed only after a
  // homing it commanded, which goniod skips for an absolute-encoder axis.
  if (axis.absolute_encoder && axis.controller.family == "applied-motion")
    in.fail("absolute_encoder", where + ": absolute_encoder = true with the applied-motion family",
            "the drive reports no homed state, so goniod homes it: set absolute_encoder = false");
  axis.backlash = in.number("backlash", 0.0, Range::non_negative("degrees")) * kDegree;
  axis.backlash_side = in.choice("backlash_side", kBacklashSides, BacklashSide::below);
  // Default: 0.005 deg, but never less than the one step the window register can hold.
  const double window =
      in.number("in_position_window", std::max(0.005, 1.0 / steps_per_degree), Range::positive("degrees"));
  // The window register counts whole steps (docs/devices/gonio-default.md).
  if (window * steps_per_degree < 1.0 || window * steps_per_degree > 65535.0)
    in.fail("in_position_window",
            where + ": in_position_window = " + format_number(window) + " deg is " +
                format_number(window * steps_per_degree) + " steps",
            "give a window between 1 and 65535 steps; one step is " + format_number(1.0 / steps_per_degree) + " deg");
  axis.in_position_window = window * kDegree;
  axis.settle = in.number("settle", 0.0, Range::non_negative("seconds"));
  return axis;
}

ForbiddenZone read_forbidden(const TomlTable& table, const std::vector<AxisConfig>& axes) {
  ForbiddenZone zone;
  zone.kind = table.choice("kind", kForbiddenKinds,
                           Required("kind = \"detector_near_source\", \"sample_grazing\" or \"arm_collision\""));
  // Keys of another kind are refused: a zone that names them means something else than it says.
  std::vector<std::string> known = {"name", "kind"};
  switch (zone.kind) {
    case ForbiddenKind::detector_near_source: known.push_back("min_separation"); break;
    case ForbiddenKind::sample_grazing: known.push_back("margin"); break;
    case ForbiddenKind::arm_collision: known.insert(known.end(), {"axes", "min_separation", "offset"}); break;
  }
  const TomlTable in = table.renamed(table.name() + " of kind " + to_string(zone.kind));
  for (const std::string& key : in.keys())
    if (std::find(known.begin(), known.end(), key) == known.end()) {
      // A key of another kind: the kind's own keys are what the operator meant, however far.
      std::vector<std::string> own(known.begin() + 2, known.end());
      std::string suggestion = closest_name(key, own);
      if (suggestion.empty()) suggestion = own.front();
      in.fail_at(in.place(key), "unknown key '" + key + "' in [" + in.name() + "]",
                 "did you mean '" + suggestion + "'? known keys: " + join(known));
    }
  zone.name = in.string("name", std::string(to_string(zone.kind)));
  switch (zone.kind) {
    case ForbiddenKind::detector_near_source:
      zone.min_separation = in.number("min_separation",
                                      Required("give the detector's closest approach to the source in degrees"),
                                      Range{.min = 0, .min_open = true, .max = 180, .max_open = true, .unit = "degrees"}) *
                            kDegree;
      break;
    case ForbiddenKind::sample_grazing:
      zone.margin = in.number("margin", Required("give the margin from grazing in degrees"),
                              Range{.min = 0, .max = 90, .max_open = true, .unit = "degrees"}) *
                    kDegree;
      break;
    case ForbiddenKind::arm_collision: {
      const auto names = in.strings("axes", Count::exactly(2));
      if (!names) in.missing("axes", "name the two arms: axes = [\"sample\", \"detector\"]");
      if ((*names)[0] == (*names)[1])
        in.fail("axes", "axes of an arm_collision zone must name two different axes",
                "write axes = [\"first\", \"second\"]");
      for (std::size_t i = 0; i < names->size(); ++i) {
        const std::string& axis_name = (*names)[i];
        const bool found = std::any_of(axes.begin(), axes.end(),
                                       [&](const AxisConfig& axis) { return axis.name == axis_name; });
        if (!found) {
          std::vector<std::string> axis_names;
          for (const auto& axis : axes) axis_names.push_back(axis.name);
          const std::string suggestion = closest_name(axis_name, axis_names);
          in.fail_at(in.place("axes", i), "arm_collision names an unknown axis '" + axis_name + "'",
                     (suggestion.empty() ? "" : "did you mean '" + suggestion + "'? ") + "known axes: " + join(axis_names));
        }
      }
      zone.axes = *names;
      zone.min_separation = in.number("min_separation", Required("give the closest the two arms may come, in degrees"),
                                      Range::positive("degrees")) *
                            kDegree;
      zone.offset = in.number("offset", 0.0) * kDegree;
      break;
    }
  }
  return zone;
}

// Endpoint identity for the checks across tables: two spellings of one link compare equal.
std::string same_link(AxisDriver driver, const std::string& endpoint) { return normalised_endpoint(driver, endpoint); }
std::string same_tcp(const std::string& endpoint) { return normalised_endpoint(AxisDriver::modbus_tcp, endpoint); }
std::string same_path(const std::string& endpoint) { return normalised_endpoint(AxisDriver::modbus_rtu, endpoint); }

// Two axes on one link (one RTU line, one TCP connection) share its settings: they must agree.
void check_same_line(const TomlTable& in, const AxisConfig& first, const AxisConfig& second) {
  auto refuse = [&](const char* key, const std::string& a, const std::string& b) {
    in.fail(in.has(key) ? key : "endpoint",
            "axes '" + first.name + "' and '" + second.name + "' share the link " + second.endpoint + " but " + key +
                " differs (" + a + " and " + b + ")",
            std::string("one link has one ") + key + ": give both axes the same");
  };
  auto seconds = [](std::optional<double> v) { return v ? format_number(*v) + " s" : std::string("the default"); };
  if (first.response_timeout != second.response_timeout)
    refuse("response_timeout", seconds(first.response_timeout), seconds(second.response_timeout));
  if (first.driver != AxisDriver::modbus_rtu) return;
  if (first.baud != second.baud) refuse("baud", std::to_string(first.baud), std::to_string(second.baud));
  if (first.parity != second.parity)
    refuse("parity", name_of(kParities, first.parity), name_of(kParities, second.parity));
  if (first.data_bits != second.data_bits)
    refuse("data_bits", std::to_string(first.data_bits), std::to_string(second.data_bits));
  if (first.stop_bits != second.stop_bits)
    refuse("stop_bits", std::to_string(first.stop_bits), std::to_string(second.stop_bits));
  if (first.frame_gap != second.frame_gap) refuse("frame_gap", seconds(first.frame_gap), seconds(second.frame_gap));
}

Rig read_rig(const TomlTable& root) {
  Rig rig;
  rig.source_name = root.file();
  root.refuse_unknown_keys(kTopLevel);

  {
    const TomlTable in = root.table("rig", {"name", "kinematics"}, Required("add [rig] with name and kinematics"));
    rig.name = in.string("name", Required("give the rig a name"));
    rig.kinematics = in.choice("kinematics", kKinematics, Required("kinematics = \"in-plane\" or \"out-of-plane\""));
  }

  // Axes, then the checks across them.
  const auto axis_tables = root.tables("axis", kAxisKeys);
  if (axis_tables.empty())
    root.fail("no [[axis]] tables", "describe every motorised axis in an [[axis]] table");
  std::vector<AxisPlaces> places;
  for (std::size_t i = 0; i < axis_tables.size(); ++i) {
    AxisPlaces axis_places;
    rig.axes.push_back(read_axis(axis_tables[i], axis_places));
    places.push_back(axis_places);
    const AxisConfig& axis = rig.axes.back();
    for (std::size_t j = 0; j < i; ++j) {
      const AxisConfig& other = rig.axes[j];
      if (other.name == axis.name)
        root.fail_at(axis_places.name, "duplicate axis name '" + axis.name + "'",
                     "axis names must be unique (the first is at line " + std::to_string(places[j].name.line) + ")");
      if (other.role == axis.role)
        root.fail_at(axis_places.role,
                     std::string("axes '") + other.name + "' and '" + axis.name + "' both have role " +
                         to_string(axis.role),
                     "give each role to one axis");
      if (other.driver == axis.driver && other.unit == axis.unit &&
          same_link(other.driver, other.endpoint) == same_link(axis.driver, axis.endpoint)) {
        const std::string spelled = other.endpoint == axis.endpoint
                                        ? "endpoint " + axis.endpoint
                                        : "one endpoint (" + other.endpoint + " and " + axis.endpoint + ")";
        root.fail_at(axis_places.endpoint,
                     "axes '" + other.name + "' and '" + axis.name + "' share " + spelled + " and unit " +
                         std::to_string(axis.unit),
                     "give each axis on one controller link its own unit id");
      }
      if (other.driver == axis.driver && same_link(other.driver, other.endpoint) == same_link(axis.driver, axis.endpoint))
        check_same_line(axis_tables[i], other, axis);
    }
  }
  std::vector<AxisRole> required = {AxisRole::sample_rotation, AxisRole::detector_arm};
  if (rig.kinematics == Kinematics::out_of_plane)
    required.insert(required.end(), {AxisRole::detector_elevation, AxisRole::sample_azimuth});
  for (AxisRole role : required)
    if (!rig.axis(role))
      axis_tables.front().fail(
          std::string(to_string(rig.kinematics)) + " kinematics needs an axis with role " + to_string(role),
          std::string("add an [[axis]] with role = \"") + to_string(role) + "\"");
  if (rig.kinematics == Kinematics::in_plane)
    for (std::size_t i = 0; i < rig.axes.size(); ++i)
      if (std::find(required.begin(), required.end(), rig.axes[i].role) == required.end())
        root.fail_at(places[i].role,
                     std::string("role ") + to_string(rig.axes[i].role) + " of axis '" + rig.axes[i].name +
                         "' needs out-of-plane kinematics",
                     "set kinematics = \"out-of-plane\" in [rig] or remove the axis");

  for (const TomlTable& zone : root.tables("forbidden", {"name", "kind", "min_separation", "margin", "axes", "offset"}))
    rig.forbidden.push_back(read_forbidden(zone, rig.axes));

  {
    const TomlTable in =
        root.table("detector", detail::kInstrumentKeys, Required("add [detector] with transport, endpoint and ranges"));
    rig.detector = detail::read_instrument(in);
    if (rig.detector.transport == DetectorTransport::tcp && split_host_port(rig.detector.endpoint).port != 0) {
      const std::string detector_at = same_tcp(rig.detector.endpoint);
      for (const auto& axis : rig.axes)
        if (axis.driver == AxisDriver::modbus_tcp && same_link(axis.driver, axis.endpoint) == detector_at)
          in.fail("endpoint",
                  "detector endpoint " + rig.detector.endpoint + " is also axis '" + axis.name +
                      "'s Modbus endpoint (" + axis.endpoint + ")",
                  "give the detector its own port");
    }
  }

  std::vector<std::string> monitor_keys = detail::kInstrumentKeys;
  monitor_keys.push_back("ratio");
  if (const auto in = root.table("monitor", monitor_keys)) {
    MonitorConfig monitor;
    monitor.instrument = detail::read_instrument(*in);
    // Monitor units per detector unit: the conversion between two units lives in it.
    const std::string per = std::string("(monitor ") + to_string(monitor.instrument.unit) + " per detector " +
                            to_string(rig.detector.unit) + ")";
    monitor.ratio = in->number(
        "ratio",
        Required("give the monitor's reading per " + std::string(to_string(rig.detector.unit)) +
                 " of direct beam at the detector (calibrated without sample)"),
        Range::positive(per));
    const DetectorConfig& a = rig.detector;
    const DetectorConfig& b = monitor.instrument;
    const bool tcp = b.transport == DetectorTransport::tcp;
    const bool any_port = tcp && split_host_port(b.endpoint).port == 0;
    const auto link = [tcp](const std::string& endpoint) { return tcp ? same_tcp(endpoint) : same_path(endpoint); };
    if (a.transport == b.transport && !any_port &&
        (b.transport == DetectorTransport::usbtmc ? a.endpoint == b.endpoint : link(a.endpoint) == link(b.endpoint)))
      in->fail("endpoint", "the monitor's endpoint " + b.endpoint + " is the detector's",
               "the monitor is a second instrument: give it its own endpoint");
    rig.monitor = monitor;
  }

  {
    const TomlTable in = root.table("aperture", {"detector_radius", "detector_distance", "source_divergence"},
                                    Required("add [aperture] with detector_radius and detector_distance in mm"));
    const double radius = in.number("detector_radius",
                                    Required("give the radius of the detector's limiting aperture in mm"),
                                    Range::positive("mm"));
    const double distance =
        in.number("detector_distance", Required("give the aperture's distance from the sample in mm"));
    if (!(distance > radius))
      in.fail("detector_distance",
              "detector_distance = " + format_number(distance) + " mm is not larger than detector_radius = " +
                  format_number(radius) + " mm",
              "the aperture must sit farther from the sample than its radius; check the units (mm)");
    const double divergence =
        in.number("source_divergence", 0.0, Range{.min = 0, .max = 10, .max_open = true, .unit = "degrees"});
    rig.aperture = {radius * kMillimetre, distance * kMillimetre, divergence * kDegree};
  }

  {
    const TomlTable in = root.table("sample",
                                    {"name", "index", "lit_from", "hemisphere_index", "detector_mode",
                                     "btdf_convention", "wavelength", "isotropic"},
                                    Required("add [sample] with name and index"));
    SampleConfig& sample = rig.sample;
    sample.name = in.string("name", Required("name the sample"));
    sample.index = in.number("index", Required("give the sample's refractive index, e.g. index = 1.51"));
    if (!(sample.index >= 1.0))
      in.fail("index", "index = " + format_number(sample.index) + " is below 1",
              "give the refractive index (>= 1) of the sample");
    sample.lit_from = in.choice("lit_from", kLitFrom, LitFrom::air);
    sample.hemisphere_index = in.number("hemisphere_index", sample.index);
    if (std::abs(sample.hemisphere_index - sample.index) > kIndexMatchTolerance)
      in.fail("hemisphere_index",
              "hemisphere_index = " + format_number(sample.hemisphere_index) + " differs from index = " +
                  format_number(sample.index) + " by more than " + format_number(kIndexMatchTolerance),
              "the hemisphere must be index-matched to the sample: use a hemisphere of the sample's glass");
    sample.detector_mode = in.choice("detector_mode", kDetectorModes, DetectorMode::power);
    sample.btdf_convention = in.choice("btdf_convention", kConventions, BtdfConvention::incident);
    sample.wavelength = in.number("wavelength", 633.0, Range{.min = 100, .max = 20000, .unit = "nm"}) * kNanometre;
    sample.isotropic = in.boolean("isotropic", true);
  }

  if (const auto in = root.table("storage", {"path"})) {
    rig.storage.path = in->string("path", rig.storage.path);
    if (rig.storage.path.empty()) in->fail("path", "empty storage path", "give the SQLite database file");
  }

  if (const auto in = root.table("api", {"listen", "token_file", "estop_needs_token"})) {
    rig.api.listen = in->string("listen", rig.api.listen);
    if (!valid_host_port(rig.api.listen))
      in->fail("listen", "listen = \"" + rig.api.listen + "\" is not host:port", "write it as \"127.0.0.1:8750\"");
    rig.api.token_file = in->string("token_file", rig.api.token_file);
    if (rig.api.token_file.empty()) in->fail("token_file", "empty token_file", "give the bearer token's file");
    rig.api.estop_needs_token = in->boolean("estop_needs_token", rig.api.estop_needs_token);
  }

  if (const auto in = root.table("planner", {"max_points"})) {
    // Up to 10^9: beyond that one run's points alone would not fit in memory.
    rig.planner.max_points = static_cast<std::uint64_t>(
        in->integer("max_points", static_cast<std::int64_t>(rig.planner.max_points), IntRange{1, 1'000'000'000}));
  }
  // [simulator] is gonio-sim's: it reads and checks the table at its start (sim_config.hpp).
  return rig;
}

// ---- writing -------------------------------------------------------------------------------

// Back to the file's units, rounded to 15 significant digits so that a conversion's last-bit
// artefact (29.999999999999996) is written as the operator wrote it (30.0).
double clean(double value) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.15g", value);
  return std::strtod(buffer, nullptr);
}
double degrees(double radians) { return clean(radians / kDegree); }

nlohmann::ordered_json axis_json(const AxisConfig& axis) {
  nlohmann::ordered_json j;
  j["name"] = axis.name;
  j["role"] = to_string(axis.role);
  j["driver"] = to_string(axis.driver);
  j["endpoint"] = axis.endpoint;
  if (axis.driver == AxisDriver::modbus_rtu) {
    j["baud"] = axis.baud;
    j["parity"] = name_of(kParities, axis.parity);
    j["data_bits"] = axis.data_bits;
    j["stop_bits"] = axis.stop_bits;
    if (axis.frame_gap) j["frame_gap"] = *axis.frame_gap;
  }
  j["response_timeout"] = axis.response_timeout;
  j["unit"] = axis.unit;
  j["profile"] = axis.profile;
  if (!axis.profile_file.empty()) j["profile_file"] = axis.profile_file;
  j["word_order"] = to_string(axis.word_order);
  j["steps_per_degree"] = clean(axis.steps_per_radian * kDegree);
  j["speed"] = degrees(axis.speed);
  j["acceleration"] = degrees(axis.acceleration);
  j["soft_limits"] = {degrees(axis.soft_limits.min), degrees(axis.soft_limits.max)};
  j["hard_limits"] = {degrees(axis.hard_limits.min), degrees(axis.hard_limits.max)};
  j["home_position"] = degrees(axis.home_position);
  j["absolute_encoder"] = axis.absolute_encoder;
  j["backlash"] = degrees(axis.backlash);
  j["backlash_side"] = to_string(axis.backlash_side);
  j["in_position_window"] = degrees(axis.in_position_window);
  j["settle"] = axis.settle;
  if (!axis.overrides.empty()) j["overrides"] = to_json(axis.overrides);
  return j;
}

nlohmann::ordered_json rig_json(const Rig& rig) {
  nlohmann::ordered_json j;
  j["rig"] = {{"name", rig.name}, {"kinematics", to_string(rig.kinematics)}};
  j["axis"] = nlohmann::ordered_json::array();
  for (const auto& axis : rig.axes) j["axis"].push_back(axis_json(axis));
  j["forbidden"] = nlohmann::ordered_json::array();
  for (const auto& zone : rig.forbidden) {
    nlohmann::ordered_json z;
    z["name"] = zone.name;
    z["kind"] = to_string(zone.kind);
    switch (zone.kind) {
      case ForbiddenKind::detector_near_source: z["min_separation"] = degrees(zone.min_separation); break;
      case ForbiddenKind::sample_grazing: z["margin"] = degrees(zone.margin); break;
      case ForbiddenKind::arm_collision:
        z["axes"] = zone.axes;
        z["min_separation"] = degrees(zone.min_separation);
        z["offset"] = degrees(zone.offset);
        break;
    }
    j["forbidden"].push_back(z);
  }
  const nlohmann::ordered_json detector = detail::instrument_json(rig.detector);
  j["detector"] = detector;
  if (rig.monitor) {
    nlohmann::ordered_json monitor = detail::instrument_json(rig.monitor->instrument);
    monitor["ratio"] = rig.monitor->ratio;
    j["monitor"] = monitor;
  }
  j["aperture"] = {{"detector_radius", clean(rig.aperture.detector_radius / kMillimetre)},
                   {"detector_distance", clean(rig.aperture.detector_distance / kMillimetre)},
                   {"source_divergence", degrees(rig.aperture.source_divergence)}};
  nlohmann::ordered_json sample;
  sample["name"] = rig.sample.name;
  sample["index"] = rig.sample.index;
  sample["lit_from"] = to_string(rig.sample.lit_from);
  sample["hemisphere_index"] = rig.sample.hemisphere_index;
  sample["detector_mode"] = to_string(rig.sample.detector_mode);
  sample["btdf_convention"] = to_string(rig.sample.btdf_convention);
  sample["wavelength"] = clean(rig.sample.wavelength / kNanometre);
  sample["isotropic"] = rig.sample.isotropic;
  j["sample"] = sample;
  j["storage"] = {{"path", rig.storage.path}};
  j["api"] = {{"listen", rig.api.listen}, {"token_file", rig.api.token_file},
              {"estop_needs_token", rig.api.estop_needs_token}};
  j["planner"] = {{"max_points", rig.planner.max_points}};
  return j;
}

std::string toml_string(const std::string& text) {
  std::string out = "\"";
  for (char c : text) {
    switch (c) {
      case '"': out += "\\\""; break;
      case '\\': out += "\\\\"; break;
      case '\n': out += "\\n"; break;
      case '\t': out += "\\t"; break;
      case '\r': out += "\\r"; break;
      default:
        if (static_cast<unsigned char>(c) < 0x20) {
          char escape[8];
          std::snprintf(escape, sizeof escape, "\\u%04x", static_cast<unsigned>(c));
          out += escape;
        } else {
          out += c;
        }
    }
  }
  return out + "\"";
}

std::string toml_value(const nlohmann::ordered_json& value) {
  if (value.is_string()) return toml_string(value.get<std::string>());
  if (value.is_boolean()) return value.get<bool>() ? "true" : "false";
  if (value.is_number_integer()) return std::to_string(value.get<std::int64_t>());
  if (value.is_number()) return format_number(value.get<double>());
  if (value.is_array()) {
    std::string out = "[";
    for (std::size_t i = 0; i < value.size(); ++i) out += (i ? ", " : "") + toml_value(value[i]);
    return out + "]";
  }
  return "\"?\"";
}

// Nested objects (an axis's overrides) become dotted keys: overrides.registers.position.address = 6.
void write_table(std::ostringstream& out, const nlohmann::ordered_json& table, const std::string& prefix = "") {
  for (const auto& [key, value] : table.items()) {
    if (value.is_object()) write_table(out, value, prefix + key + ".");
    else out << prefix << key << " = " << toml_value(value) << "\n";
  }
}

}  // namespace

double ApertureConfig::half_angle() const { return std::atan(detector_radius / detector_distance); }

const AxisConfig* Rig::axis(AxisRole role) const {
  for (const auto& candidate : axes)
    if (candidate.role == role) return &candidate;
  return nullptr;
}

const AxisConfig* Rig::axis_named(std::string_view axis_name) const {
  for (const auto& candidate : axes)
    if (candidate.name == axis_name) return &candidate;
  return nullptr;
}

Rig parse_rig(std::string_view text, const std::string& source_name) {
  try {
    return read_rig(parse_toml(text, source_name));
  } catch (const TomlError& error) {
    throw RigError(error);
  }
}

Rig load_rig(const std::string& path) {
  std::string text;
  try {
    text = read_toml_file(path, "rig file");
  } catch (const TomlError& error) {
    throw RigError(error);
  }
  return parse_rig(text, path);
}

std::string to_toml(const Rig& rig) {
  const nlohmann::ordered_json j = rig_json(rig);
  std::ostringstream out;
  out << "# Rig file written by gonio (docs/rig-file.md). Degrees, seconds, mm, nm.\n";
  out << "\n[rig]\n";
  write_table(out, j["rig"]);
  for (const auto& axis : j["axis"]) {
    out << "\n[[axis]]\n";
    write_table(out, axis);
  }
  for (const auto& zone : j["forbidden"]) {
    out << "\n[[forbidden]]\n";
    write_table(out, zone);
  }
  for (const char* table : {"detector", "monitor", "aperture", "sample", "storage", "api", "planner"}) {
    if (!j.contains(table)) continue;
    out << "\n[" << table << "]\n";
    write_table(out, j[table]);
  }
  return out.str();
}

nlohmann::json to_json(const Rig& rig) { return nlohmann::json(rig_json(rig)); }

const char* to_string(Kinematics value) { return name_of(kKinematics, value); }
const char* to_string(AxisRole value) { return name_of(kRoles, value); }
const char* to_string(AxisDriver value) { return name_of(kDrivers, value); }
const char* to_string(BacklashSide value) { return name_of(kBacklashSides, value); }
const char* to_string(ForbiddenKind value) { return name_of(kForbiddenKinds, value); }
const char* to_string(DetectorTransport value) { return name_of(detail::kTransports, value); }
const char* to_string(LitFrom value) { return name_of(kLitFrom, value); }
const char* to_string(DetectorMode value) { return name_of(kDetectorModes, value); }
const char* to_string(BtdfConvention value) { return name_of(kConventions, value); }
std::optional<LitFrom> lit_from_from_string(std::string_view name) {
  for (const auto& [choice_name, value] : kLitFrom)
    if (choice_name == name) return value;
  return std::nullopt;
}

HostPort split_host_port(const std::string& endpoint) {
  const auto colon = endpoint.rfind(':');
  if (colon == std::string::npos || colon == 0 || colon + 1 == endpoint.size())
    throw std::invalid_argument("endpoint \"" + endpoint + "\" is not host:port");
  HostPort result;
  result.host = endpoint.substr(0, colon);
  const std::string port_text = endpoint.substr(colon + 1);
  int port = 0;
  const auto [end, error] = std::from_chars(port_text.data(), port_text.data() + port_text.size(), port);
  if (error != std::errc() || end != port_text.data() + port_text.size() || port < 0 || port > 65535)
    throw std::invalid_argument("endpoint \"" + endpoint + "\" has no valid port (0..65535)");
  result.port = port;
  return result;
}


std::string normalised_endpoint(AxisDriver driver, const std::string& endpoint) {
  if (driver == AxisDriver::modbus_rtu) return std::filesystem::path(endpoint).lexically_normal().string();
  HostPort at;
  try {
    at = split_host_port(endpoint);
  } catch (const std::invalid_argument&) {
    return endpoint;
  }
  std::string host = at.host;
  if (host.size() >= 2 && host.front() == '[' && host.back() == ']') host = host.substr(1, host.size() - 2);
  // "host." is the same host (the root of the DNS); ASCII case does not matter in host names.
  while (host.size() > 1 && host.back() == '.') host.pop_back();
  std::transform(host.begin(), host.end(), host.begin(),
                 [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return host + ":" + std::to_string(at.port);
}

}  // namespace gonio::protocol
