// Thorlabs PM100D / PM100A / PM100USB / PM400 power meters (meters.hpp; docs/devices/thorlabs-pm100.md).
// The commands are the model's data (profiles/meters/thorlabs-pm100.toml); the sequence is here.
#include <algorithm>
#include <cmath>

#include "gonio/drivers/meters.hpp"
#include "scpi_session.hpp"
#include "scpi_text.hpp"

namespace gonio::drivers {
namespace {

using detail::argument;
using detail::bad_reply;
using detail::make_error;
using detail::parse_decimal;
using detail::quoted;

constexpr double kNanometre = 1e-9;

Result<double> number_reply(detail::ScpiSession& session, const std::string& command, double timeout,
                            const char* what) {
  Result<std::string> reply = session.query(command, timeout);
  if (!reply) return reply.error();
  double value = 0;
  if (!parse_decimal(detail::trim(*reply), value)) return bad_reply(*reply, std::string(what) + " is not a number");
  return value;
}

}  // namespace

ThorlabsPowerMeter::ThorlabsPowerMeter(MeterModel model, std::unique_ptr<LineTransport> transport, MeterOptions options)
    : model_(std::move(model)),
      options_(std::move(options)),
      session_(std::make_unique<detail::ScpiSession>(std::move(transport), true)) {}

ThorlabsPowerMeter::~ThorlabsPowerMeter() = default;

Result<DetectorInfo> ThorlabsPowerMeter::configure() {
  if (const auto problem = model_.validate())
    return make_error(ErrorKind::invalid_argument, false, "meter model " + model_.name + ": " + *problem);
  if (const auto problem = options_.validate())
    return make_error(ErrorKind::invalid_argument, false, options_.table + ": " + *problem);
  configured_ = false;
  range_known_ = false;  // a reconnected (or power-cycled) meter is on a range of its own
  (void)session_->take_lost();
  (void)session_->transport().clear();
  Result<std::string> identity = session_->query("*IDN?", options_.timeout);
  if (!identity) return identity.error();
  // "Thorlabs,<model>,<serial>,<firmware>": the maker, then one of the models this dialect knows.
  const auto fields = detail::split(*identity, ',');
  const std::string product = fields.size() > 1 ? std::string(detail::trim(fields[1])) : "";
  const bool maker = identity->rfind(options_.identity_prefix, 0) == 0;
  const bool known = model_.models.empty() ||
                     std::find(model_.models.begin(), model_.models.end(), product) != model_.models.end();
  if (!maker || !known) {
    std::string advice = "check " + options_.table + " model and endpoint (VID:PID) in the rig file";
    for (const auto& [name, prefix] : options_.other_models)
      if (identity->rfind(prefix, 0) == 0) advice = "that is a " + name + ": set " + options_.table + " model = \"" + name + "\"";
    std::string expected;
    for (const std::string& m : model_.models) expected += (expected.empty() ? "" : ", ") + m;
    return make_error(ErrorKind::protocol, false,
                      "meter on " + session_->describe() + " identifies as " + quoted(*identity) + ", expected a " +
                          model_.description + " (" + quoted(options_.identity_prefix) +
                          (expected.empty() ? "" : " and one of " + expected) + "): " + advice);
  }
  for (const std::string& command : {model_.command("reset"), model_.command("clear")})
    if (Status s = session_->send(command); !s) return s.error();
  Result<std::string> sensor_reply = session_->query(model_.command("sensor_query"), options_.timeout);
  if (!sensor_reply) return sensor_reply.error();
  Result<ThorlabsSensor> sensor = parse_thorlabs_sensor(*sensor_reply);
  if (!sensor) return sensor.error();
  if (!sensor->power())
    return make_error(ErrorKind::device_fault, false,
                      "the sensor on the meter at " + session_->describe() + " (" + sensor->describe() +
                          ") is not a power sensor: connect a photodiode or thermal power head");
  if (Status s = session_->send(model_.command("power_unit")); !s) return s.error();

  std::string notes;
  if (const std::uint16_t pid = options_.usb_product_id; pid != 0) {
    std::string named;
    for (const auto& [id, name] : model_.usb_products)
      if (id == pid) named = name;
    if (named.empty())
      notes += "USB product id not in the " + model_.name + " table; ";
    else if (named != product)
      notes += "the USB product id names a " + named + " but the meter says " + product + " (tables disagree on some ids); ";
  }
  if (options_.wavelength > 0) {
    const double nm = options_.wavelength / kNanometre;
    if (sensor->wavelength_settable()) {
      Result<double> low = number_reply(*session_, model_.command("wavelength_min"), options_.timeout, "the shortest wavelength");
      if (!low) return low.error();
      Result<double> high = number_reply(*session_, model_.command("wavelength_max"), options_.timeout, "the longest wavelength");
      if (!high) return high.error();
      if (nm < *low || nm > *high)
        return make_error(ErrorKind::invalid_argument, false,
                          "the sensor " + sensor->name + " is calibrated from " + argument(*low) + " to " + argument(*high) +
                              " nm, not at the rig's [sample] wavelength " + argument(nm) +
                              " nm: correct the wavelength or use a sensor for it");
      const std::string command = model_.command("wavelength", argument(nm));
      if (Status s = session_->send(command); !s) return s.error();
      Result<double> now = number_reply(*session_, model_.command("wavelength_query"), options_.timeout, "the wavelength");
      if (!now) return now.error();
      if (std::abs(*now - nm) > 0.5)  // the meter keeps the wavelength in whole nm or finer
        return make_error(ErrorKind::protocol, true, "the meter's wavelength is " + argument(*now) + " nm after " + command);
      notes += "wavelength correction " + argument(nm) + " nm; ";
    } else {
      notes += "the sensor's wavelength is fixed (not settable): no correction sent; ";
    }
  }
  if (Status s = session_->check_errors(model_.command("error_query"), "the connect sequence", options_.timeout); !s)
    return s.error();

  info_ = DetectorInfo{};
  info_.identity = *identity;
  info_.full_scale = options_.ranges;
  info_.model = model_.name;
  info_.unit = model_.unit;
  info_.sensor = *sensor_reply;
  if (!notes.empty()) notes.resize(notes.size() - 2);
  info_.notes = notes;
  configured_ = true;
  if (wanted_integration_) {
    if (Result<double> s = set_integration(*wanted_integration_); !s) return s.error();
  } else {
    Result<double> count = number_reply(*session_, model_.command("average_query"), options_.timeout, "the averaging count");
    if (!count) return count.error();
    average_count_ = std::max<std::int64_t>(1, std::llround(*count));
  }
  // A fixed range when the caller set one; otherwise the meter's auto-range.
  if (wanted_range_ && !(wanted_auto_ && *wanted_auto_)) {
    if (Status s = apply_range(*wanted_range_); !s) return s.error();
  } else {
    if (Status s = apply_auto(true); !s) return s.error();
  }
  return info_;
}

Status ThorlabsPowerMeter::ensure_configured() {
  if (session_->take_lost()) configured_ = false;
  if (configured_) return ok_status();
  Result<DetectorInfo> info = configure();
  if (!info) return info.error();
  return ok_status();
}

Result<int> ThorlabsPowerMeter::query_range() {
  Result<double> value = number_reply(*session_, model_.command("range_query"), options_.timeout, "the range");
  if (!value) return value.error();
  return range_index(*value, options_.ranges, options_.table);
}

Status ThorlabsPowerMeter::apply_range(int range) {
  if (range < 0 || static_cast<std::size_t>(range) >= options_.ranges.size())
    return make_error(ErrorKind::invalid_argument, false,
                      "detector range " + std::to_string(range) + " does not exist: use 0.." +
                          std::to_string(static_cast<int>(options_.ranges.size()) - 1));
  if (Status s = session_->send(model_.command("range", argument(options_.ranges[static_cast<std::size_t>(range)]))); !s)
    return s;
  Result<int> now = query_range();
  if (!now) return now.error();
  if (*now != range)
    return make_error(ErrorKind::protocol, true,
                      "meter is on range " + std::to_string(*now) + " after setting range " + std::to_string(range) +
                          ": check " + options_.table + " ranges against the meter's");
  const bool changed = !range_known_ || range != range_ || auto_range_;
  range_ = range;
  range_known_ = true;
  auto_range_ = false;
  // A range change interrupts the measurement (up to 10 ms on these meters).
  if (changed) detail::wait_seconds(options_.range_settle);
  return ok_status();
}

Status ThorlabsPowerMeter::apply_auto(bool on) {
  if (Status s = session_->send(model_.command(on ? "auto_range_on" : "auto_range_off")); !s) return s;
  Result<std::string> now = session_->query(model_.command("auto_range_query"), options_.timeout);
  if (!now) return now.error();
  const std::string_view state = detail::trim(*now);
  const bool is_on = state == "1" || state == "ON";
  if (!is_on && state != "0" && state != "OFF") return bad_reply(*now, "auto-range state is not 1 or 0");
  if (is_on != on) return bad_reply(*now, "auto-range state after " + model_.command(on ? "auto_range_on" : "auto_range_off"));
  auto_range_ = on;
  Result<int> range = query_range();
  if (!range) return range.error();
  range_ = *range;
  range_known_ = true;
  return ok_status();
}

Status ThorlabsPowerMeter::set_range(int range) {
  if (Status s = ensure_configured(); !s) return s;
  wanted_range_ = range;
  wanted_auto_ = false;
  return apply_range(range);
}

Status ThorlabsPowerMeter::set_auto_range(bool on) {
  if (Status s = ensure_configured(); !s) return s;
  wanted_auto_ = on;
  if (on) wanted_range_.reset();
  else wanted_range_ = range_;
  return apply_auto(on);
}

Result<double> ThorlabsPowerMeter::set_integration(double seconds) {
  if (!(seconds >= 1e-6 && seconds <= 100.0))
    return make_error(ErrorKind::invalid_argument, false,
                      "integration time " + std::to_string(seconds) + " s is outside [1e-6, 100] s");
  if (Status s = ensure_configured(); !s) return s.error();
  wanted_integration_ = seconds;
  const std::int64_t count =
      std::clamp<std::int64_t>(std::llround(seconds / options_.average_sample_time), 1, model_.average_max_count);
  const std::string command = model_.command("average", std::to_string(count));
  if (Status s = session_->send(command); !s) return s.error();
  Result<double> now = number_reply(*session_, model_.command("average_query"), options_.timeout, "the averaging count");
  if (!now) return now.error();
  if (std::llround(*now) != count) {
    if (Status errors = session_->check_errors(model_.command("error_query"), command, options_.timeout); !errors)
      return errors.error();
    return make_error(ErrorKind::protocol, true, "the meter averages " + argument(*now) + " samples after " + command);
  }
  average_count_ = count;
  return static_cast<double>(count) * options_.average_sample_time;
}

Result<DetectorReading> ThorlabsPowerMeter::read() {
  if (Status s = ensure_configured(); !s) return s.error();
  const double integration = static_cast<double>(average_count_) * options_.average_sample_time;
  for (int step = 0;; ++step) {
    Result<std::string> reply =
        session_->query(model_.command("read"), integration + options_.range_settle + options_.timeout);
    if (!reply) return reply.error();
    Result<double> value = parse_meter_value(*reply, model_.unit);
    if (!value) return value.error();
    if (!auto_range_) {
      const double full_scale = options_.ranges[static_cast<std::size_t>(range_)];
      const bool over = (model_.overflow && std::abs(*value) >= 0.999 * *model_.overflow) || *value > full_scale;
      if (over) return DetectorReading{full_scale, range_, true};
      return DetectorReading{*value, range_, false};
    }
    Result<int> range = query_range();
    if (!range) return range.error();
    if (*range == range_) {
      const double full_scale = options_.ranges[static_cast<std::size_t>(range_)];
      const bool over = (model_.overflow && std::abs(*value) >= 0.999 * *model_.overflow) || *value > full_scale;
      // On auto an over-range reading is the top range's, or the meter is about to range up.
      if (over && range_ + 1 < static_cast<int>(options_.ranges.size()) && step + 1 < options_.max_auto_range_steps)
        continue;
      if (over) return DetectorReading{full_scale, range_, true};
      return DetectorReading{*value, range_, false};
    }
    // The meter changed range: this reading spans the interruption. Wait it out and read again.
    range_ = *range;
    if (step + 1 >= options_.max_auto_range_steps)
      return make_error(ErrorKind::device_fault, true,
                        "the power meter's auto-range did not settle after " +
                            std::to_string(options_.max_auto_range_steps) +
                            " readings: the signal changes faster than the ranging");
    detail::wait_seconds(options_.range_settle);
  }
}

Result<DetectorReading> ThorlabsPowerMeter::read_dark() {
  // No shutter, no zero check: the meter subtracts its own zero (SENS:CORR:COLL:ZERO, taken with
  // the sensor capped; docs/devices/thorlabs-pm100.md), so the dark on its scale is 0.
  if (Status s = ensure_configured(); !s) return s.error();
  return DetectorReading{0.0, range_, false};
}

}  // namespace gonio::drivers
