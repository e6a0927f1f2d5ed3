// Meter models (meters.hpp): the model and option checks, the tolerant value parser, range
// lookup, the Thorlabs sensor reply, and the factory that picks a dialect.
#include "gonio/drivers/meters.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>

#include "gonio/drivers/scpi_detector.hpp"
#include "scpi_text.hpp"

namespace gonio::drivers {
namespace {

using detail::bad_reply;
using detail::make_error;

// The commands each dialect's code sends (protocol's profile parser checks the same names).
std::vector<std::string> needed_commands(MeterDialect dialect) {
  switch (dialect) {
    case MeterDialect::gonio_scpi: return {};
    case MeterDialect::keithley_picoammeter:
      return {"reset", "clear", "format", "line_frequency", "zero_check_on", "zero_check_off", "zero_acquire",
              "zero_correct_on", "range", "range_query", "auto_range_on", "auto_range_off", "auto_range_query",
              "nplc", "nplc_query", "read", "error_query"};
    case MeterDialect::thorlabs_power_meter:
      return {"reset", "clear", "power_unit", "sensor_query", "wavelength", "wavelength_query", "wavelength_min",
              "wavelength_max", "range", "range_query", "auto_range_on", "auto_range_off", "auto_range_query",
              "average", "average_query", "read", "error_query"};
    case MeterDialect::srs_lockin: return {};
  }
  return {};
}

}  // namespace

std::string MeterModel::command(const std::string& command_name, const std::string& value) const {
  const auto found = commands.find(command_name);
  if (found == commands.end()) return {};
  std::string text = found->second;
  if (const auto at = text.find("{}"); at != std::string::npos) text.replace(at, 2, value);
  return text;
}

std::optional<std::string> MeterModel::validate() const {
  if (identity.empty()) return "identity is empty";
  for (const std::string& needed : needed_commands(dialect))
    if (!commands.count(needed)) return "the command '" + needed + "' is missing from its profile";
  if (dialect == MeterDialect::keithley_picoammeter) {
    if (!(nplc_min > 0 && nplc_max_50hz > nplc_min && nplc_max_60hz > nplc_min)) return "NPLC limits are not set";
    if (!overflow) return "the overflow reading is not set";
    if (!(zero_tolerance > 0)) return "zero_tolerance is not set";
  }
  if (dialect == MeterDialect::thorlabs_power_meter && average_max_count < 1) return "average_max_count is not set";
  if (dialect == MeterDialect::srs_lockin) return "the srs-lockin dialect is not implemented";
  return std::nullopt;
}

std::optional<std::string> MeterOptions::validate() const {
  if (identity_prefix.empty()) return "identity is empty: set identity (or the model's default)";
  if (!(range_settle >= 0 && range_settle < 60)) return "range_settle must be in [0, 60) s";
  if (!(timeout > 0 && timeout < 600)) return "timeout must be in (0, 600) s";
  if (max_auto_range_steps < 1) return "max_auto_range_steps must be >= 1";
  for (std::size_t i = 0; i < ranges.size(); ++i)
    if (!(ranges[i] > 0) || (i > 0 && !(ranges[i] > ranges[i - 1]))) return "ranges must be positive and increasing";
  if (line_frequency != 0 && line_frequency != 50 && line_frequency != 60) return "line_frequency must be 50 or 60 Hz";
  if (!(wavelength >= 0)) return "wavelength must be >= 0";
  if (!(average_sample_time >= 0)) return "average_sample_time must be >= 0";
  return std::nullopt;
}

Result<double> parse_meter_value(std::string_view reply, std::string_view unit) {
  const auto fields = detail::split(reply, ',');
  std::string_view value = detail::trim(fields.front());
  if (!unit.empty() && value.size() > unit.size() && value.substr(value.size() - unit.size()) == unit)
    value.remove_suffix(unit.size());
  double out = 0;
  if (!detail::parse_decimal(value, out))
    return bad_reply(reply, fields.size() > 1 ? "its first element is not a number" : "not a number");
  return out;
}

Result<int> range_index(double value, const std::vector<double>& ranges, const std::string& table) {
  // The nominal full scale or up to its over-range (5 % on the Keithleys); never two ranges.
  for (std::size_t i = 0; i < ranges.size(); ++i)
    if (value >= 0.95 * ranges[i] && value <= 1.15 * ranges[i]) return static_cast<int>(i);
  std::string list;
  for (double r : ranges) list += (list.empty() ? "" : ", ") + detail::argument(r);
  return make_error(ErrorKind::protocol, true,
                    "the meter reports the range " + detail::argument(value) + ", which is none of " + table +
                        " ranges [" + list + "]: list the meter's ranges in the rig file");
}

std::string ThorlabsSensor::describe() const {
  std::string out = name.empty() ? "no sensor" : name;
  if (!serial.empty()) out += " serial " + serial;
  if (!calibration.empty()) out += " (calibrated " + calibration + ")";
  return out;
}

Result<ThorlabsSensor> parse_thorlabs_sensor(std::string_view reply) {
  const auto fields = detail::split(reply, ',');
  if (fields.size() < 6)
    return bad_reply(reply, "a sensor identity has 6 fields (name, serial, calibration, type, subtype, flags), got " +
                                std::to_string(fields.size()));
  ThorlabsSensor sensor;
  sensor.name = std::string(detail::trim(fields[0]));
  sensor.serial = std::string(detail::trim(fields[1]));
  sensor.calibration = std::string(detail::trim(fields[2]));
  const auto integer = [](std::string_view text, long long& out) {
    text = detail::trim(text);
    const auto [end, error] = std::from_chars(text.data(), text.data() + text.size(), out);
    return !text.empty() && error == std::errc() && end == text.data() + text.size() && out >= 0;
  };
  long long type = 0, subtype = 0, flags = 0;
  if (!integer(fields[3], type) || !integer(fields[4], subtype) || !integer(fields[5], flags) || flags > 0xffff)
    return bad_reply(reply, "type, subtype and flags of a sensor identity are integers");
  if (sensor.name.empty()) return bad_reply(reply, "the sensor has no name (is a sensor head connected?)");
  sensor.type = static_cast<int>(type);
  sensor.subtype = static_cast<int>(subtype);
  sensor.flags = static_cast<unsigned>(flags);
  return sensor;
}

std::unique_ptr<Detector> make_meter(const MeterModel& model, std::unique_ptr<LineTransport> transport,
                                     MeterOptions options) {
  switch (model.dialect) {
    case MeterDialect::gonio_scpi: {
      ScpiDetectorOptions o;
      o.identity_prefix = options.identity_prefix;
      o.range_settle = options.range_settle;
      o.timeout = options.timeout;
      o.max_auto_range_steps = options.max_auto_range_steps;
      o.unit = model.unit;
      return std::make_unique<ScpiDetector>(std::move(transport), o);
    }
    case MeterDialect::keithley_picoammeter:
      return std::make_unique<KeithleyPicoammeter>(model, std::move(transport), std::move(options));
    case MeterDialect::thorlabs_power_meter:
      return std::make_unique<ThorlabsPowerMeter>(model, std::move(transport), std::move(options));
    case MeterDialect::srs_lockin: break;
  }
  return nullptr;
}

}  // namespace gonio::drivers
