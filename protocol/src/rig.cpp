// Rig file parser, validator and writer (docs/rig-file.md).
#include "gonio/protocol/rig.hpp"

#include <algorithm>
#include <charconv>
#include <cctype>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <limits>
#include <map>
#include <numbers>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>
#include <toml++/toml.h>

namespace gonio::protocol {
namespace {

constexpr double kDegree = std::numbers::pi / 180.0;
constexpr double kMillimetre = 1e-3;
constexpr double kNanometre = 1e-9;
// Hemisphere and sample must be index-matched: beyond this the hemisphere refracts.
constexpr double kIndexMatchTolerance = 0.02;

struct Place {
  int line = 0;
  int column = 0;
};

Place place_of(const toml::source_region& region) {
  return {static_cast<int>(region.begin.line), static_cast<int>(region.begin.column)};
}

[[noreturn]] void fail(const std::string& file, Place at, const std::string& what,
                       const std::string& todo) {
  std::string message = file;
  if (at.line > 0) message += ":" + std::to_string(at.line) + ":" + std::to_string(at.column);
  message += ": " + what;
  if (!todo.empty()) message += " (" + todo + ")";
  throw RigError(message, file, at.line, at.column);
}

std::size_t edit_distance(std::string_view a, std::string_view b) {
  std::vector<std::size_t> row(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t diagonal = row[0];
    row[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t above = row[j];
      const std::size_t substitution = diagonal + (a[i - 1] == b[j - 1] ? 0 : 1);
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, substitution});
      diagonal = above;
    }
  }
  return row[b.size()];
}

std::string closest(std::string_view word, const std::vector<std::string>& candidates) {
  std::string best;
  std::size_t best_distance = std::numeric_limits<std::size_t>::max();
  for (const auto& candidate : candidates) {
    const std::size_t distance = edit_distance(word, candidate);
    if (distance < best_distance) {
      best_distance = distance;
      best = candidate;
    }
  }
  return best;
}

std::string join(const std::vector<std::string>& words, const char* separator = ", ") {
  std::string out;
  for (const auto& word : words) {
    if (!out.empty()) out += separator;
    out += word;
  }
  return out;
}

std::string format_number(double value) {
  char buffer[64];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, value);
  std::string text(buffer, result.ptr);
  if (text.find_first_of(".eEn") == std::string::npos) text += ".0";
  return text;
}

// Reads one table: refuses unknown keys first (so a typo is named as a typo rather than as a
// missing key), then hands out typed values with their places.
class TableReader {
 public:
  TableReader(const toml::table& table, std::string table_name, const std::string& file,
              std::vector<std::string> known)
      : table_(table), name_(std::move(table_name)), file_(file), known_(std::move(known)) {
    for (auto&& [key, node] : table_) {
      (void)node;
      const std::string key_text(key.str());
      if (std::find(known_.begin(), known_.end(), key_text) == known_.end()) {
        const std::string suggestion = closest(key_text, known_);
        fail(file_, place_of(key.source()),
             "unknown key '" + key_text + "' in [" + name_ + "]",
             "did you mean '" + suggestion + "'? known keys: " + join(known_));
      }
    }
  }

  const std::string& name() const { return name_; }
  Place place() const { return place_of(table_.source()); }
  bool has(std::string_view key) const { return table_.contains(key); }

  Place place(std::string_view key) const {
    const toml::node* node = table_.get(key);
    return node ? place_of(node->source()) : place();
  }

  [[noreturn]] void fail_at(std::string_view key, const std::string& what,
                            const std::string& todo) const {
    fail(file_, place(key), what, todo);
  }

  [[noreturn]] void missing(std::string_view key, const std::string& todo) const {
    fail(file_, place(), "missing key '" + std::string(key) + "' in [" + name_ + "]", todo);
  }

  std::optional<double> number(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    if (!node->is_number()) wrong_type(key, *node, "a number");
    const double value = node->value<double>().value_or(0.0);
    if (!std::isfinite(value))
      fail_at(key, std::string(key) + " in [" + name_ + "] is not finite", "give a finite number");
    return value;
  }
  double number(std::string_view key, const std::string& todo) const {
    const auto value = number(key);
    if (!value) missing(key, todo);
    return *value;
  }
  double number_or(std::string_view key, double fallback) const {
    return number(key).value_or(fallback);
  }

  std::optional<std::int64_t> integer(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    if (!node->is_integer()) wrong_type(key, *node, "an integer");
    return node->as_integer()->get();
  }

  std::optional<std::string> string(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    if (!node->is_string()) wrong_type(key, *node, "a string");
    return node->as_string()->get();
  }
  std::string string(std::string_view key, const std::string& todo) const {
    const auto value = string(key);
    if (!value) missing(key, todo);
    return *value;
  }

  std::optional<bool> boolean(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    if (!node->is_boolean()) wrong_type(key, *node, "true or false");
    return node->as_boolean()->get();
  }

  // An array of numbers (integers accepted); `size` 0 means any non-empty length.
  std::optional<std::vector<double>> numbers(std::string_view key, std::size_t size) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    const toml::array* array = node->as_array();
    const std::string what = size ? "an array of " + std::to_string(size) + " numbers"
                                  : "an array of numbers";
    if (!array) wrong_type(key, *node, what);
    if ((size && array->size() != size) || array->empty())
      fail_at(key,
              std::string(key) + " in [" + name_ + "] has " + std::to_string(array->size()) +
                  " elements, expected " + (size ? std::to_string(size) : "at least 1"),
              "write it as " + what);
    std::vector<double> values;
    for (const auto& element : *array) {
      if (!element.is_number() || !std::isfinite(element.value<double>().value_or(0.0)))
        fail(file_, place_of(element.source()),
             std::string(key) + " in [" + name_ + "] holds a non-number", "write it as " + what);
      values.push_back(element.value<double>().value_or(0.0));
    }
    return values;
  }

  std::optional<std::vector<std::string>> strings(std::string_view key) const {
    const toml::node* node = table_.get(key);
    if (!node) return std::nullopt;
    const toml::array* array = node->as_array();
    if (!array) wrong_type(key, *node, "an array of strings");
    std::vector<std::string> values;
    for (const auto& element : *array) {
      if (!element.is_string())
        fail(file_, place_of(element.source()),
             std::string(key) + " in [" + name_ + "] holds a non-string",
             "write it as an array of strings");
      values.push_back(element.as_string()->get());
    }
    return values;
  }

  // A string that must be one of `choices`; returns its index.
  template <typename Enum>
  std::optional<Enum> choice(std::string_view key,
                             const std::vector<std::pair<std::string, Enum>>& choices) const {
    const auto text = string(key);
    if (!text) return std::nullopt;
    std::vector<std::string> names;
    for (const auto& [choice_name, value] : choices) {
      if (choice_name == *text) return value;
      names.push_back(choice_name);
    }
    fail_at(key,
            std::string(key) + " = \"" + *text + "\" in [" + name_ + "] is not one of " +
                join(names, " | "),
            "did you mean \"" + closest(*text, names) + "\"?");
  }
  template <typename Enum>
  Enum choice(std::string_view key, const std::vector<std::pair<std::string, Enum>>& choices,
              const std::string& todo) const {
    const auto value = choice(key, choices);
    if (!value) missing(key, todo);
    return *value;
  }

  void require_positive(std::string_view key, double value, const char* unit) const {
    if (!(value > 0))
      fail_at(key,
              std::string(key) + " = " + format_number(value) + " in [" + name_ +
                  "] must be positive",
              std::string("give a value > 0 ") + unit);
  }
  void require_non_negative(std::string_view key, double value, const char* unit) const {
    if (value < 0)
      fail_at(key,
              std::string(key) + " = " + format_number(value) + " in [" + name_ +
                  "] must not be negative",
              std::string("give a value >= 0 ") + unit);
  }

 private:
  [[noreturn]] void wrong_type(std::string_view key, const toml::node& node,
                               const std::string& expected) const {
    std::string got = "something else";
    switch (node.type()) {
      case toml::node_type::string: got = "a string"; break;
      case toml::node_type::integer: got = "an integer"; break;
      case toml::node_type::floating_point: got = "a float"; break;
      case toml::node_type::boolean: got = "a boolean"; break;
      case toml::node_type::array: got = "an array"; break;
      case toml::node_type::table: got = "a table"; break;
      default: got = "a date or time"; break;
    }
    fail(file_, place_of(node.source()),
         std::string(key) + " in [" + name_ + "] is " + got + ", expected " + expected,
         "write " + std::string(key) + " as " + expected);
  }

  const toml::table& table_;
  std::string name_;
  const std::string& file_;
  std::vector<std::string> known_;
};

const std::vector<std::pair<std::string, Kinematics>> kKinematics = {
    {"in-plane", Kinematics::in_plane}, {"out-of-plane", Kinematics::out_of_plane}};
const std::vector<std::pair<std::string, AxisRole>> kRoles = {
    {"sample_rotation", AxisRole::sample_rotation},
    {"detector_arm", AxisRole::detector_arm},
    {"detector_elevation", AxisRole::detector_elevation},
    {"sample_azimuth", AxisRole::sample_azimuth}};
const std::vector<std::pair<std::string, AxisDriver>> kDrivers = {
    {"modbus-tcp", AxisDriver::modbus_tcp}, {"modbus-rtu", AxisDriver::modbus_rtu}};
const std::vector<std::pair<std::string, BacklashSide>> kBacklashSides = {
    {"below", BacklashSide::below}, {"above", BacklashSide::above}};
const std::vector<std::pair<std::string, WordOrder>> kWordOrders = {
    {"high_first", WordOrder::high_first}, {"low_first", WordOrder::low_first}};
const std::vector<std::pair<std::string, ForbiddenKind>> kForbiddenKinds = {
    {"detector_near_source", ForbiddenKind::detector_near_source},
    {"sample_grazing", ForbiddenKind::sample_grazing},
    {"arm_collision", ForbiddenKind::arm_collision}};
const std::vector<std::pair<std::string, DetectorTransport>> kTransports = {
    {"serial", DetectorTransport::serial},
    {"tcp", DetectorTransport::tcp},
    {"usbtmc", DetectorTransport::usbtmc}};
const std::vector<std::pair<std::string, LitFrom>> kLitFrom = {{"air", LitFrom::air},
                                                               {"glass", LitFrom::glass}};
const std::vector<std::pair<std::string, DetectorMode>> kDetectorModes = {
    {"power", DetectorMode::power}, {"radiance", DetectorMode::radiance}};
const std::vector<std::pair<std::string, BtdfConvention>> kConventions = {
    {"incident", BtdfConvention::incident}, {"transmitted", BtdfConvention::transmitted}};
const std::vector<std::pair<std::string, SampleModel>> kModels = {
    {"ggx", SampleModel::ggx}, {"beckmann", SampleModel::beckmann}, {"phong", SampleModel::phong}};
const std::vector<std::string> kProfiles = {"gonio-default"};

template <typename Enum>
const char* name_of(const std::vector<std::pair<std::string, Enum>>& choices, Enum value) {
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

// Places of an axis's keys, kept for the checks across axes.
struct AxisPlaces {
  Place name, role, endpoint;
};

AxisConfig read_axis(const toml::table& table, const std::string& table_name,
                     const std::string& file, AxisPlaces& places) {
  const TableReader in(table, table_name, file,
                       {"name", "role", "driver", "endpoint", "baud", "unit", "profile",
                        "word_order", "steps_per_degree", "speed", "acceleration", "soft_limits",
                        "hard_limits", "home_position", "absolute_encoder", "backlash",
                        "backlash_side", "in_position_window", "settle"});
  AxisConfig axis;
  axis.name = in.string("name", "give every axis a unique name, e.g. name = \"sample\"");
  if (axis.name.empty()) in.fail_at("name", "empty axis name in [" + table_name + "]", "name the axis");
  const std::string where = "axis '" + axis.name + "'";
  axis.role = in.choice("role", kRoles, "say what the axis moves: role = \"sample_rotation\"");
  axis.driver = in.choice("driver", kDrivers, "driver = \"modbus-tcp\" or \"modbus-rtu\"");
  axis.endpoint = in.string("endpoint", "modbus-tcp: endpoint = \"host:port\"; modbus-rtu: a device path");
  places = {in.place("name"), in.place("role"), in.place("endpoint")};
  if (axis.driver == AxisDriver::modbus_tcp) {
    if (!valid_host_port(axis.endpoint))
      in.fail_at("endpoint", where + ": endpoint \"" + axis.endpoint + "\" is not host:port",
                 "write it as \"127.0.0.1:502\" (port 0 lets gonio-sim pick a free port)");
    if (in.has("baud"))
      in.fail_at("baud", where + ": baud applies to modbus-rtu axes only", "remove baud");
  } else {
    if (axis.endpoint.empty())
      in.fail_at("endpoint", where + ": empty device path", "give the serial device, e.g. \"/dev/ttyUSB0\"");
    const auto baud = in.integer("baud");
    if (!baud) in.missing("baud", "a modbus-rtu axis needs the line's baud rate, e.g. baud = 115200");
    if (*baud <= 0 || *baud > 4'000'000)
      in.fail_at("baud", where + ": baud " + std::to_string(*baud) + " is out of range",
                 "give a baud rate between 1 and 4000000");
    axis.baud = static_cast<int>(*baud);
  }
  const auto unit = in.integer("unit");
  if (!unit) in.missing("unit", "give the Modbus unit id of the axis, 1..247");
  if (*unit < 1 || *unit > 247)
    in.fail_at("unit", where + ": unit " + std::to_string(*unit) + " is not a Modbus unit id",
               "give a unit id between 1 and 247");
  axis.unit = static_cast<int>(*unit);
  if (const auto profile = in.string("profile")) {
    if (std::find(kProfiles.begin(), kProfiles.end(), *profile) == kProfiles.end())
      in.fail_at("profile", where + ": unknown register profile \"" + *profile + "\"",
                 "known profiles: " + join(kProfiles) + " (docs/register-map.md)");
    axis.profile = *profile;
  }
  axis.word_order = in.choice("word_order", kWordOrders).value_or(WordOrder::high_first);

  const double steps_per_degree =
      in.number("steps_per_degree", "give the controller's steps per degree, e.g. 1000.0");
  in.require_positive("steps_per_degree", steps_per_degree, "steps per degree");
  axis.steps_per_radian = steps_per_degree / kDegree;
  const double speed = in.number("speed", "give the maximum speed in deg/s");
  in.require_positive("speed", speed, "deg/s");
  axis.speed = speed * kDegree;
  const double acceleration = in.number("acceleration", "give the acceleration in deg/s^2");
  in.require_positive("acceleration", acceleration, "deg/s^2");
  axis.acceleration = acceleration * kDegree;

  auto read_limits = [&](const char* key, const char* todo) {
    const auto values = in.numbers(key, 2);
    if (!values) in.missing(key, todo);
    if (!((*values)[0] < (*values)[1]))
      in.fail_at(key,
                 where + ": " + key + " = [" + format_number((*values)[0]) + ", " +
                     format_number((*values)[1]) + "] has min >= max",
                 "write [min, max] with min < max, in degrees");
    return Limits{(*values)[0] * kDegree, (*values)[1] * kDegree};
  };
  axis.hard_limits = read_limits("hard_limits", "give where the limit switches sit: hard_limits = [min, max] in degrees");
  axis.soft_limits = read_limits("soft_limits", "give the travel goniod may use: soft_limits = [min, max] in degrees");
  if (axis.soft_limits.min < axis.hard_limits.min || axis.soft_limits.max > axis.hard_limits.max)
    in.fail_at("soft_limits", where + ": soft_limits lie outside the hard_limits",
               "keep the soft limits inside the limit switches");
  // The controller holds positions as signed 32-bit steps.
  const double reach = std::max(std::abs(axis.hard_limits.min), std::abs(axis.hard_limits.max));
  if (reach * axis.steps_per_radian > 2147483647.0)
    in.fail_at("hard_limits", where + ": hard_limits exceed the controller's 32-bit step range",
               "lower steps_per_degree or the limits");
  axis.home_position = in.number_or("home_position", 0.0) * kDegree;
  if (!axis.hard_limits.contains(axis.home_position))
    in.fail_at("home_position", where + ": home_position lies outside the hard_limits",
               "put the home switch between the limit switches");
  axis.absolute_encoder = in.boolean("absolute_encoder").value_or(false);
  const double backlash = in.number_or("backlash", 0.0);
  in.require_non_negative("backlash", backlash, "degrees");
  axis.backlash = backlash * kDegree;
  axis.backlash_side = in.choice("backlash_side", kBacklashSides).value_or(BacklashSide::below);
  // Default: 0.005 deg, but never less than the one step the window register can hold.
  const double window = in.number_or("in_position_window", std::max(0.005, 1.0 / steps_per_degree));
  in.require_positive("in_position_window", window, "degrees");
  // The window register counts whole steps (docs/register-map.md).
  if (window * steps_per_degree < 1.0 || window * steps_per_degree > 65535.0)
    in.fail_at("in_position_window",
               where + ": in_position_window = " + format_number(window) + " deg is " +
                   format_number(window * steps_per_degree) + " steps",
               "give a window between 1 and 65535 steps; one step is " +
                   format_number(1.0 / steps_per_degree) + " deg");
  axis.in_position_window = window * kDegree;
  const double settle = in.number_or("settle", 0.0);
  in.require_non_negative("settle", settle, "seconds");
  axis.settle = settle;
  return axis;
}

ForbiddenZone read_forbidden(const toml::table& table, const std::string& table_name,
                             const std::string& file, const std::vector<AxisConfig>& axes) {
  const TableReader kind_reader(table, table_name, file,
                                {"name", "kind", "min_separation", "margin", "axes", "offset"});
  ForbiddenZone zone;
  zone.kind = kind_reader.choice("kind", kForbiddenKinds,
                                 "kind = \"detector_near_source\", \"sample_grazing\" or \"arm_collision\"");
  std::vector<std::string> known = {"name", "kind"};
  switch (zone.kind) {
    case ForbiddenKind::detector_near_source: known.push_back("min_separation"); break;
    case ForbiddenKind::sample_grazing: known.push_back("margin"); break;
    case ForbiddenKind::arm_collision:
      known.insert(known.end(), {"axes", "min_separation", "offset"});
      break;
  }
  const TableReader in(table, table_name + " of kind " + to_string(zone.kind), file, known);
  zone.name = in.string("name").value_or(to_string(zone.kind));
  switch (zone.kind) {
    case ForbiddenKind::detector_near_source: {
      const double separation = in.number("min_separation", "give the detector's closest approach to the source in degrees");
      in.require_positive("min_separation", separation, "degrees");
      if (separation >= 180.0)
        in.fail_at("min_separation", "min_separation = " + format_number(separation) + " forbids every detector angle",
                   "give less than 180 degrees");
      zone.min_separation = separation * kDegree;
      break;
    }
    case ForbiddenKind::sample_grazing: {
      const double margin = in.number("margin", "give the margin from grazing in degrees");
      if (margin < 0 || margin >= 90.0)
        in.fail_at("margin", "margin = " + format_number(margin) + " is outside [0, 90)",
                   "give a margin from grazing between 0 and 90 degrees");
      zone.margin = margin * kDegree;
      break;
    }
    case ForbiddenKind::arm_collision: {
      const auto names = in.strings("axes");
      if (!names) in.missing("axes", "name the two arms: axes = [\"sample\", \"detector\"]");
      if (names->size() != 2 || (*names)[0] == (*names)[1])
        in.fail_at("axes", "axes of an arm_collision zone must name two different axes",
                   "write axes = [\"first\", \"second\"]");
      for (const auto& axis_name : *names) {
        const bool found = std::any_of(axes.begin(), axes.end(),
                                       [&](const AxisConfig& axis) { return axis.name == axis_name; });
        if (!found) {
          std::vector<std::string> axis_names;
          for (const auto& axis : axes) axis_names.push_back(axis.name);
          in.fail_at("axes", "arm_collision names an unknown axis '" + axis_name + "'",
                     "known axes: " + join(axis_names));
        }
      }
      zone.axes = *names;
      const double separation = in.number("min_separation", "give the closest the two arms may come, in degrees");
      in.require_positive("min_separation", separation, "degrees");
      zone.min_separation = separation * kDegree;
      zone.offset = in.number_or("offset", 0.0) * kDegree;
      break;
    }
  }
  return zone;
}

void check_tcp_or_path(const TableReader& in, DetectorConfig& detector) {
  switch (detector.transport) {
    case DetectorTransport::tcp:
      if (!valid_host_port(detector.endpoint))
        in.fail_at("endpoint", in.name() + " endpoint \"" + detector.endpoint + "\" is not host:port",
                   "write it as \"127.0.0.1:5025\" (port 0 lets gonio-sim pick a free port)");
      if (in.has("baud")) in.fail_at("baud", "baud applies to a serial " + in.name() + " only", "remove baud");
      break;
    case DetectorTransport::serial: {
      if (detector.endpoint.empty())
        in.fail_at("endpoint", "empty " + in.name() + " device path", "give the serial device, e.g. \"/dev/ttyUSB0\"");
      const auto baud = in.integer("baud");
      if (!baud) in.missing("baud", "a serial instrument needs baud, e.g. baud = 115200");
      if (*baud <= 0 || *baud > 4'000'000)
        in.fail_at("baud", "baud " + std::to_string(*baud) + " is out of range",
                   "give a baud rate between 1 and 4000000");
      detector.baud = static_cast<int>(*baud);
      break;
    }
    case DetectorTransport::usbtmc: {
      // VID:PID[:serial], VID and PID four hex digits.
      const std::string& endpoint = detector.endpoint;
      auto is_hex4 = [](std::string_view text) {
        return text.size() == 4 && std::all_of(text.begin(), text.end(), [](char c) {
                 return std::isxdigit(static_cast<unsigned char>(c)) != 0;
               });
      };
      const bool ok = endpoint.size() >= 9 && is_hex4(std::string_view(endpoint).substr(0, 4)) &&
                      endpoint[4] == ':' && is_hex4(std::string_view(endpoint).substr(5, 4)) &&
                      (endpoint.size() == 9 || (endpoint[9] == ':' && endpoint.size() > 10));
      if (!ok)
        in.fail_at("endpoint", "usbtmc endpoint \"" + endpoint + "\" is not VID:PID[:serial]",
                   "write it as \"1313:8078\" or \"1313:8078:SERIAL\" (hex VID and PID)");
      if (in.has("baud")) in.fail_at("baud", "baud applies to a serial " + in.name() + " only", "remove baud");
      break;
    }
  }
}

DetectorConfig read_detector(const TableReader& in) {
  DetectorConfig detector;
  detector.transport = in.choice("transport", kTransports, "transport = \"serial\", \"tcp\" or \"usbtmc\"");
  detector.endpoint = in.string("endpoint", "give where the detector is: host:port, a device path or VID:PID");
  check_tcp_or_path(in, detector);
  detector.identity = in.string("identity").value_or("");
  const auto ranges = in.numbers("ranges", 0);
  if (!ranges) in.missing("ranges", "list the full scale of every range in amperes, most sensitive first");
  for (std::size_t i = 0; i < ranges->size(); ++i) {
    if (!((*ranges)[i] > 0))
      in.fail_at("ranges", "range " + std::to_string(i) + " has a full scale <= 0", "give positive full scales in amperes");
    if (i > 0 && !((*ranges)[i] > (*ranges)[i - 1]))
      in.fail_at("ranges", "ranges are not increasing at range " + std::to_string(i),
                 "list the full scales from the most sensitive range up");
  }
  detector.ranges = *ranges;
  if (const auto gains = in.numbers("gains", 0)) {
    if (gains->size() != ranges->size())
      in.fail_at("gains",
                 "gains has " + std::to_string(gains->size()) + " elements but ranges has " +
                     std::to_string(ranges->size()),
                 "give one calibrated gain per range");
    for (double gain : *gains)
      if (!(gain > 0)) in.fail_at("gains", "a gain is <= 0", "give positive calibrated gains");
    detector.gains = *gains;
  } else {
    detector.gains.assign(ranges->size(), 1.0);
  }
  detector.range_settle = in.number_or("range_settle", 0.05);
  in.require_non_negative("range_settle", detector.range_settle, "seconds");
  detector.timeout = in.number_or("timeout", 2.0);
  in.require_positive("timeout", detector.timeout, "seconds");
  return detector;
}

const toml::table* sub_table(const toml::table& root, std::string_view key, const std::string& file) {
  const toml::node* node = root.get(key);
  if (!node) return nullptr;
  if (!node->is_table())
    fail(file, place_of(node->source()), "'" + std::string(key) + "' must be a table",
         "write it as [" + std::string(key) + "]");
  return node->as_table();
}

const toml::table& required_table(const toml::table& root, std::string_view key,
                                  const std::string& file, const std::string& todo) {
  const toml::table* table = sub_table(root, key, file);
  if (!table) fail(file, Place{1, 1}, "missing table [" + std::string(key) + "]", todo);
  return *table;
}

std::vector<const toml::table*> table_array(const toml::table& root, std::string_view key,
                                            const std::string& file) {
  std::vector<const toml::table*> tables;
  const toml::node* node = root.get(key);
  if (!node) return tables;
  const toml::array* array = node->as_array();
  if (!array || !array->is_array_of_tables())
    fail(file, place_of(node->source()), "'" + std::string(key) + "' must be an array of tables",
         "write each entry as [[" + std::string(key) + "]]");
  for (const auto& element : *array) tables.push_back(element.as_table());
  return tables;
}

Rig parse_document(const toml::table& root, const std::string& file) {
  Rig rig;
  rig.source_name = file;
  {
    const std::vector<std::string> known = {"rig",     "axis",   "forbidden", "detector", "aperture",
                                            "sample",  "storage", "api",      "simulator", "monitor"};
    for (auto&& [key, node] : root) {
      (void)node;
      const std::string key_text(key.str());
      if (std::find(known.begin(), known.end(), key_text) == known.end())
        fail(file, place_of(key.source()), "unknown table or key '" + key_text + "' at the top level",
             "did you mean '" + closest(key_text, known) + "'? known tables: " + join(known));
    }
  }

  {
    const TableReader in(required_table(root, "rig", file, "add [rig] with name and kinematics"),
                         "rig", file, {"name", "kinematics"});
    rig.name = in.string("name", "give the rig a name");
    rig.kinematics = in.choice("kinematics", kKinematics, "kinematics = \"in-plane\" or \"out-of-plane\"");
  }

  // Axes, then the checks across them.
  const auto axis_tables = table_array(root, "axis", file);
  if (axis_tables.empty())
    fail(file, Place{1, 1}, "no [[axis]] tables", "describe every motorised axis in an [[axis]] table");
  std::vector<AxisPlaces> places;
  for (std::size_t i = 0; i < axis_tables.size(); ++i) {
    AxisPlaces axis_places;
    const std::string table_name = "axis " + std::to_string(i + 1);
    rig.axes.push_back(read_axis(*axis_tables[i], table_name, file, axis_places));
    places.push_back(axis_places);
    const AxisConfig& axis = rig.axes.back();
    for (std::size_t j = 0; j < i; ++j) {
      const AxisConfig& other = rig.axes[j];
      if (other.name == axis.name)
        fail(file, axis_places.name, "duplicate axis name '" + axis.name + "'",
             "axis names must be unique (the first is at line " + std::to_string(places[j].name.line) + ")");
      if (other.role == axis.role)
        fail(file, axis_places.role,
             std::string("axes '") + other.name + "' and '" + axis.name + "' both have role " + to_string(axis.role),
             "give each role to one axis");
      if (other.driver == axis.driver && other.endpoint == axis.endpoint && other.unit == axis.unit)
        fail(file, axis_places.endpoint,
             "axes '" + other.name + "' and '" + axis.name + "' share endpoint " + axis.endpoint +
                 " and unit " + std::to_string(axis.unit),
             "give each axis on one controller link its own unit id");
    }
  }
  std::vector<AxisRole> required = {AxisRole::sample_rotation, AxisRole::detector_arm};
  if (rig.kinematics == Kinematics::out_of_plane)
    required.insert(required.end(), {AxisRole::detector_elevation, AxisRole::sample_azimuth});
  for (AxisRole role : required)
    if (!rig.axis(role))
      fail(file, place_of(axis_tables.front()->source()),
           std::string(to_string(rig.kinematics)) + " kinematics needs an axis with role " + to_string(role),
           std::string("add an [[axis]] with role = \"") + to_string(role) + "\"");
  if (rig.kinematics == Kinematics::in_plane)
    for (std::size_t i = 0; i < rig.axes.size(); ++i)
      if (std::find(required.begin(), required.end(), rig.axes[i].role) == required.end())
        fail(file, places[i].role,
             std::string("role ") + to_string(rig.axes[i].role) + " of axis '" + rig.axes[i].name +
                 "' needs out-of-plane kinematics",
             "set kinematics = \"out-of-plane\" in [rig] or remove the axis");

  const auto forbidden_tables = table_array(root, "forbidden", file);
  for (std::size_t i = 0; i < forbidden_tables.size(); ++i)
    rig.forbidden.push_back(read_forbidden(*forbidden_tables[i], "forbidden " + std::to_string(i + 1), file, rig.axes));

  {
    const TableReader in(required_table(root, "detector", file, "add [detector] with transport, endpoint and ranges"),
                         "detector", file,
                         {"transport", "endpoint", "baud", "identity", "ranges", "gains", "range_settle", "timeout"});
    rig.detector = read_detector(in);
    if (rig.detector.transport == DetectorTransport::tcp) {
      const HostPort detector_at = split_host_port(rig.detector.endpoint);
      for (const auto& axis : rig.axes)
        if (axis.driver == AxisDriver::modbus_tcp && detector_at.port != 0 && axis.endpoint == rig.detector.endpoint)
          in.fail_at("endpoint", "detector endpoint " + rig.detector.endpoint + " is also axis '" + axis.name + "'s Modbus endpoint",
                     "give the detector its own port");
    }
  }

  if (const toml::table* table = sub_table(root, "monitor", file)) {
    const TableReader in(*table, "monitor", file,
                         {"transport", "endpoint", "baud", "identity", "ranges", "gains", "range_settle", "timeout",
                          "ratio"});
    MonitorConfig monitor;
    monitor.instrument = read_detector(in);
    monitor.ratio = in.number("ratio", "give the monitor's reading per ampere of direct beam at the detector (calibrated without sample)");
    in.require_positive("ratio", monitor.ratio, "(monitor amperes per detector ampere)");
    const DetectorConfig& a = rig.detector;
    const DetectorConfig& b = monitor.instrument;
    const bool any_port = b.transport == DetectorTransport::tcp && split_host_port(b.endpoint).port == 0;
    if (a.transport == b.transport && a.endpoint == b.endpoint && !any_port)
      in.fail_at("endpoint", "the monitor's endpoint " + b.endpoint + " is the detector's",
                 "the monitor is a second instrument: give it its own endpoint");
    rig.monitor = monitor;
  }

  {
    const TableReader in(required_table(root, "aperture", file, "add [aperture] with detector_radius and detector_distance in mm"),
                         "aperture", file, {"detector_radius", "detector_distance", "source_divergence"});
    const double radius = in.number("detector_radius", "give the radius of the detector's limiting aperture in mm");
    in.require_positive("detector_radius", radius, "mm");
    const double distance = in.number("detector_distance", "give the aperture's distance from the sample in mm");
    if (!(distance > radius))
      in.fail_at("detector_distance",
                 "detector_distance = " + format_number(distance) + " mm is not larger than detector_radius = " +
                     format_number(radius) + " mm",
                 "the aperture must sit farther from the sample than its radius; check the units (mm)");
    const double divergence = in.number_or("source_divergence", 0.0);
    if (divergence < 0 || divergence >= 10.0)
      in.fail_at("source_divergence", "source_divergence = " + format_number(divergence) + " deg is outside [0, 10)",
                 "give the beam's half-angle divergence in degrees");
    rig.aperture = {radius * kMillimetre, distance * kMillimetre, divergence * kDegree};
  }

  {
    const TableReader in(required_table(root, "sample", file, "add [sample] with name and index"), "sample", file,
                         {"name", "index", "lit_from", "hemisphere_index", "detector_mode", "btdf_convention",
                          "wavelength", "isotropic"});
    SampleConfig& sample = rig.sample;
    sample.name = in.string("name", "name the sample");
    sample.index = in.number("index", "give the sample's refractive index, e.g. index = 1.51");
    if (!(sample.index >= 1.0))
      in.fail_at("index", "index = " + format_number(sample.index) + " is below 1", "give the refractive index (>= 1) of the sample");
    sample.lit_from = in.choice("lit_from", kLitFrom).value_or(LitFrom::air);
    sample.hemisphere_index = in.number_or("hemisphere_index", sample.index);
    if (std::abs(sample.hemisphere_index - sample.index) > kIndexMatchTolerance)
      in.fail_at("hemisphere_index",
                 "hemisphere_index = " + format_number(sample.hemisphere_index) + " differs from index = " +
                     format_number(sample.index) + " by more than " + format_number(kIndexMatchTolerance),
                 "the hemisphere must be index-matched to the sample: use a hemisphere of the sample's glass");
    sample.detector_mode = in.choice("detector_mode", kDetectorModes).value_or(DetectorMode::power);
    sample.btdf_convention = in.choice("btdf_convention", kConventions).value_or(BtdfConvention::incident);
    const double wavelength = in.number_or("wavelength", 633.0);
    if (!(wavelength >= 100.0 && wavelength <= 20000.0))
      in.fail_at("wavelength", "wavelength = " + format_number(wavelength) + " nm is out of range",
                 "give the wavelength in nm (100 to 20000)");
    sample.wavelength = wavelength * kNanometre;
    sample.isotropic = in.boolean("isotropic").value_or(true);
  }

  if (const toml::table* table = sub_table(root, "storage", file)) {
    const TableReader in(*table, "storage", file, {"path"});
    rig.storage.path = in.string("path").value_or(rig.storage.path);
    if (rig.storage.path.empty()) in.fail_at("path", "empty storage path", "give the SQLite database file");
  }

  if (const toml::table* table = sub_table(root, "api", file)) {
    const TableReader in(*table, "api", file, {"listen", "token_file"});
    rig.api.listen = in.string("listen").value_or(rig.api.listen);
    if (!valid_host_port(rig.api.listen))
      in.fail_at("listen", "listen = \"" + rig.api.listen + "\" is not host:port", "write it as \"127.0.0.1:8750\"");
    rig.api.token_file = in.string("token_file").value_or(rig.api.token_file);
    if (rig.api.token_file.empty()) in.fail_at("token_file", "empty token_file", "give the bearer token's file");
  }

  if (const toml::table* table = sub_table(root, "simulator", file)) {
    const TableReader in(*table, "simulator", file,
                         {"source_power", "source_drift", "dark_current", "read_noise", "shot_noise",
                          "relative_noise", "encoder_noise", "following_error", "rtu_baud", "model", "alpha",
                          "eta", "lit_from"});
    SimulatorConfig& sim = rig.simulator;
    sim.source_power = in.number_or("source_power", sim.source_power);
    in.require_positive("source_power", sim.source_power, "amperes");
    sim.source_drift = in.number_or("source_drift", sim.source_drift);
    sim.dark_current = in.number_or("dark_current", sim.dark_current);
    in.require_non_negative("dark_current", sim.dark_current, "amperes");
    sim.read_noise = in.number_or("read_noise", sim.read_noise);
    in.require_non_negative("read_noise", sim.read_noise, "amperes");
    sim.shot_noise = in.boolean("shot_noise").value_or(sim.shot_noise);
    sim.relative_noise = in.number_or("relative_noise", sim.relative_noise);
    in.require_non_negative("relative_noise", sim.relative_noise, "(a fraction)");
    sim.encoder_noise = in.number_or("encoder_noise", 0.0) * kDegree;
    in.require_non_negative("encoder_noise", sim.encoder_noise, "degrees");
    sim.following_error = in.number_or("following_error", 0.0) * kDegree;
    in.require_non_negative("following_error", sim.following_error, "degrees");
    if (const auto baud = in.integer("rtu_baud")) {
      if (*baud <= 0 || *baud > 4'000'000)
        in.fail_at("rtu_baud", "rtu_baud " + std::to_string(*baud) + " is out of range", "give a baud rate between 1 and 4000000");
      sim.rtu_baud = static_cast<int>(*baud);
    }
    sim.model = in.choice("model", kModels).value_or(SampleModel::ggx);
    sim.alpha = in.number_or("alpha", sim.alpha);
    in.require_positive("alpha", sim.alpha, "(the model's roughness)");
    sim.eta = in.number("eta");
    if (sim.eta && !(*sim.eta >= 1.0))
      in.fail_at("eta", "eta = " + format_number(*sim.eta) + " is below 1", "give the simulated sample's index (>= 1)");
    sim.lit_from = in.choice("lit_from", kLitFrom);
  }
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
  if (axis.driver == AxisDriver::modbus_rtu) j["baud"] = axis.baud;
  j["unit"] = axis.unit;
  j["profile"] = axis.profile;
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
  return j;
}

nlohmann::ordered_json instrument_json(const DetectorConfig& instrument) {
  nlohmann::ordered_json j;
  j["transport"] = to_string(instrument.transport);
  j["endpoint"] = instrument.endpoint;
  if (instrument.transport == DetectorTransport::serial) j["baud"] = instrument.baud;
  j["identity"] = instrument.identity;
  j["ranges"] = instrument.ranges;
  j["gains"] = instrument.gains;
  j["range_settle"] = instrument.range_settle;
  j["timeout"] = instrument.timeout;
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
  const nlohmann::ordered_json detector = instrument_json(rig.detector);
  j["detector"] = detector;
  if (rig.monitor) {
    nlohmann::ordered_json monitor = instrument_json(rig.monitor->instrument);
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
  j["api"] = {{"listen", rig.api.listen}, {"token_file", rig.api.token_file}};
  nlohmann::ordered_json sim;
  const SimulatorConfig& s = rig.simulator;
  sim["source_power"] = s.source_power;
  sim["source_drift"] = s.source_drift;
  sim["dark_current"] = s.dark_current;
  sim["read_noise"] = s.read_noise;
  sim["shot_noise"] = s.shot_noise;
  sim["relative_noise"] = s.relative_noise;
  sim["encoder_noise"] = degrees(s.encoder_noise);
  sim["following_error"] = degrees(s.following_error);
  sim["rtu_baud"] = s.rtu_baud;
  sim["model"] = to_string(s.model);
  sim["alpha"] = s.alpha;
  if (s.eta) sim["eta"] = *s.eta;
  if (s.lit_from) sim["lit_from"] = to_string(*s.lit_from);
  j["simulator"] = sim;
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

void write_table(std::ostringstream& out, const nlohmann::ordered_json& table) {
  for (const auto& [key, value] : table.items()) out << key << " = " << toml_value(value) << "\n";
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
  toml::table root;
  try {
    root = toml::parse(text, source_name);
  } catch (const toml::parse_error& error) {
    fail(source_name, place_of(error.source()), "TOML syntax: " + std::string(error.description()),
         "fix the syntax at this place");
  }
  return parse_document(root, source_name);
}

Rig load_rig(const std::string& path) {
  std::error_code error;
  if (std::filesystem::is_directory(path, error))
    fail(path, Place{}, "is a folder, not a rig file", "give the path of the .toml file");
  std::ifstream in(path, std::ios::binary);
  if (!in) fail(path, Place{}, "cannot read the rig file", "check the path and its permissions");
  std::ostringstream text;
  text << in.rdbuf();
  return parse_rig(text.str(), path);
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
  for (const char* table : {"detector", "monitor", "aperture", "sample", "storage", "api", "simulator"}) {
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
const char* to_string(WordOrder value) { return name_of(kWordOrders, value); }
const char* to_string(ForbiddenKind value) { return name_of(kForbiddenKinds, value); }
const char* to_string(DetectorTransport value) { return name_of(kTransports, value); }
const char* to_string(LitFrom value) { return name_of(kLitFrom, value); }
const char* to_string(DetectorMode value) { return name_of(kDetectorModes, value); }
const char* to_string(BtdfConvention value) { return name_of(kConventions, value); }
const char* to_string(SampleModel value) { return name_of(kModels, value); }

std::optional<SampleModel> sample_model_from_string(std::string_view name) {
  for (const auto& [choice_name, value] : kModels)
    if (choice_name == name) return value;
  return std::nullopt;
}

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

}  // namespace gonio::protocol
