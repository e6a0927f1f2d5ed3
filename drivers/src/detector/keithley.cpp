// Keithley 6485 / 6487 picoammeters (meters.hpp; docs/devices/keithley-6485.md). The commands are
// the model's data (profiles/meters/keithley-648x.toml); the sequence and the reply handling are here.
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

bool is_overflow(double value, const MeterModel& model) {
  // The meter sends exactly +9.9E37; a tenth of a percent below still means it, a reading never.
  return model.overflow && std::abs(value) >= 0.999 * *model.overflow;
}

}  // namespace

KeithleyPicoammeter::KeithleyPicoammeter(MeterModel model, std::unique_ptr<LineTransport> transport,
                                         MeterOptions options)
    : model_(std::move(model)),
      options_(std::move(options)),
      session_(std::make_unique<detail::ScpiSession>(std::move(transport), true)) {}

KeithleyPicoammeter::~KeithleyPicoammeter() = default;

Result<double> KeithleyPicoammeter::read_value(double timeout) {
  Result<std::string> reply = session_->query(model_.command("read"), timeout);
  if (!reply) return reply.error();
  return parse_meter_value(*reply, model_.unit);
}

Status KeithleyPicoammeter::acquire_zero() {
  // Zero check shunts the input; the correction is acquired on the most sensitive range, where
  // the meter's offset matters most, and then applies to every reading.
  for (const std::string& command : {model_.command("zero_check_on"), model_.command("range", argument(options_.ranges.front())),
                                     model_.command("zero_acquire"), model_.command("zero_check_off"),
                                     model_.command("zero_correct_on")})
    if (Status s = session_->send(command); !s) return s;
  ++zero_acquisitions_;
  range_ = 0;
  auto_range_ = false;
  return ok_status();
}

Result<DetectorInfo> KeithleyPicoammeter::configure() {
  if (const auto problem = model_.validate())
    return make_error(ErrorKind::invalid_argument, false, "meter model " + model_.name + ": " + *problem);
  if (const auto problem = options_.validate())
    return make_error(ErrorKind::invalid_argument, false, options_.table + ": " + *problem);
  configured_ = false;
  (void)session_->take_lost();
  (void)session_->transport().clear();
  // Identify before sending anything that changes the meter: a wrong instrument is left alone.
  Result<std::string> identity = session_->query("*IDN?", options_.timeout);
  if (!identity) return identity.error();
  if (identity->rfind(options_.identity_prefix, 0) != 0) {
    std::string advice = "check " + options_.table + " model and endpoint in the rig file";
    for (const auto& [name, prefix] : options_.other_models)
      if (identity->rfind(prefix, 0) == 0) advice = "that is a " + name + ": set " + options_.table + " model = \"" + name + "\"";
    return make_error(ErrorKind::protocol, false,
                      "meter on " + session_->describe() + " identifies as " + quoted(*identity) + ", expected a " +
                          model_.description + " (" + quoted(options_.identity_prefix) + "): " + advice);
  }
  std::vector<std::string> sequence = {model_.command("reset"), model_.command("clear"), model_.command("format"),
                                       model_.command("line_frequency", std::to_string(options_.line_frequency))};
  if (const std::string off = model_.command("source_off"); !off.empty()) sequence.push_back(off);
  for (const std::string& command : sequence)
    if (Status s = session_->send(command); !s) return s.error();
  if (Status s = acquire_zero(); !s) return s.error();
  // The zero acquisition integrates once: allow for it on top of the query timeout.
  if (Status s = session_->check_errors(model_.command("error_query"), "the connect sequence",
                                        options_.timeout + 6.0 / options_.line_frequency);
      !s) {
    DeviceError error = s.error();
    error.message += " (check " + options_.table + " line_frequency, and that the meter is a " + model_.description + ")";
    return error;
  }
  Result<std::string> nplc = session_->query(model_.command("nplc_query"), options_.timeout);
  if (!nplc) return nplc.error();
  double value = 0;
  if (!parse_decimal(detail::trim(*nplc), value) || !(value > 0)) return bad_reply(*nplc, "NPLC is not a positive number");
  nplc_ = value;

  info_ = DetectorInfo{};
  info_.identity = *identity;
  info_.full_scale = options_.ranges;
  info_.model = model_.name;
  info_.unit = model_.unit;
  info_.notes = "zero correction acquired on the " + argument(options_.ranges.front()) + " A range";
  configured_ = true;
  // Re-apply what the caller had set (after a reconnect or a power cycle).
  if (wanted_integration_) {
    if (Result<double> s = set_integration(*wanted_integration_); !s) return s.error();
  }
  if (wanted_auto_ && *wanted_auto_) {
    if (Status s = set_auto_range(true); !s) return s.error();
  } else if (wanted_range_) {
    if (Status s = apply_range(*wanted_range_); !s) return s.error();
  }
  return info_;
}

Status KeithleyPicoammeter::ensure_configured() {
  if (session_->take_lost()) configured_ = false;
  if (configured_) return ok_status();
  Result<DetectorInfo> info = configure();
  if (!info) return info.error();
  return ok_status();
}

Result<int> KeithleyPicoammeter::query_range() {
  Result<std::string> reply = session_->query(model_.command("range_query"), options_.timeout);
  if (!reply) return reply.error();
  double value = 0;
  if (!parse_decimal(detail::trim(*reply), value)) return bad_reply(*reply, "the range is not a number");
  return range_index(value, options_.ranges, options_.table);
}

Status KeithleyPicoammeter::apply_range(int range) {
  if (range < 0 || static_cast<std::size_t>(range) >= options_.ranges.size())
    return make_error(ErrorKind::invalid_argument, false,
                      "detector range " + std::to_string(range) + " does not exist: use 0.." +
                          std::to_string(static_cast<int>(options_.ranges.size()) - 1));
  // A range turns auto-range off on the meter.
  if (Status s = session_->send(model_.command("range", argument(options_.ranges[static_cast<std::size_t>(range)]))); !s)
    return s;
  Result<int> now = query_range();
  if (!now) return now.error();
  if (*now != range) {
    if (Status errors = session_->check_errors(model_.command("error_query"), "range " + std::to_string(range), options_.timeout);
        !errors)
      return errors;
    return make_error(ErrorKind::protocol, true,
                      "meter is on range " + std::to_string(*now) + " after setting range " + std::to_string(range));
  }
  const bool changed = range != range_;
  range_ = range;
  auto_range_ = false;
  if (changed) detail::wait_seconds(options_.range_settle);
  return ok_status();
}

Status KeithleyPicoammeter::set_range(int range) {
  if (Status s = ensure_configured(); !s) return s;
  wanted_range_ = range;
  wanted_auto_ = false;
  return apply_range(range);
}

Status KeithleyPicoammeter::set_auto_range(bool on) {
  if (Status s = ensure_configured(); !s) return s;
  wanted_auto_ = on;
  if (on) wanted_range_.reset();
  else wanted_range_ = range_;
  if (Status s = session_->send(model_.command(on ? "auto_range_on" : "auto_range_off")); !s) return s;
  Result<std::string> now = session_->query(model_.command("auto_range_query"), options_.timeout);
  if (!now) return now.error();
  const std::string_view state = detail::trim(*now);
  const bool is_on = state == "1" || state == "ON";
  if (!is_on && state != "0" && state != "OFF") return bad_reply(*now, "auto-range state is not 1 or 0");
  if (is_on != on) return bad_reply(*now, "auto-range state after " + model_.command(on ? "auto_range_on" : "auto_range_off"));
  auto_range_ = on;
  if (on) {
    Result<int> range = query_range();
    if (!range) return range.error();
    range_ = *range;
  }
  return ok_status();
}

Result<double> KeithleyPicoammeter::set_integration(double seconds) {
  if (!(seconds >= 1e-6 && seconds <= 100.0))
    return make_error(ErrorKind::invalid_argument, false,
                      "integration time " + std::to_string(seconds) + " s is outside [1e-6, 100] s");
  if (Status s = ensure_configured(); !s) return s.error();
  wanted_integration_ = seconds;
  const double line = options_.line_frequency;
  const double most = options_.line_frequency == 50 ? model_.nplc_max_50hz : model_.nplc_max_60hz;
  // NPLC counts power-line cycles; the meter takes two decimals.
  const double wanted = std::clamp(std::round(seconds * line * 100.0) / 100.0, model_.nplc_min, most);
  const std::string command = model_.command("nplc", argument(wanted));
  if (Status s = session_->send(command); !s) return s.error();
  Result<std::string> now = session_->query(model_.command("nplc_query"), options_.timeout);
  if (!now) return now.error();
  double echoed = 0;
  if (!parse_decimal(detail::trim(*now), echoed)) return bad_reply(*now, "NPLC is not a number");
  if (std::abs(echoed - wanted) > 1e-3 * wanted + 1e-9) {
    if (Status errors = session_->check_errors(model_.command("error_query"), command, options_.timeout); !errors)
      return errors.error();
    return bad_reply(*now, "NPLC after " + command);
  }
  nplc_ = echoed;
  return nplc_ / line;
}

Result<DetectorReading> KeithleyPicoammeter::read() {
  if (Status s = ensure_configured(); !s) return s.error();
  const int top = static_cast<int>(options_.ranges.size()) - 1;
  for (int step = 0;; ++step) {
    // A reading integrates NPLC line cycles; with auto-range the meter may range first.
    Result<double> value = read_value(nplc_ / options_.line_frequency + options_.range_settle + options_.timeout);
    if (!value) return value.error();
    if (is_overflow(*value, model_)) {
      if (auto_range_) {
        // The meter ranges up by itself; an overflow on auto is the top range or a step under way.
        Result<int> range = query_range();
        if (!range) return range.error();
        range_ = *range;
        if (range_ < top && step + 1 < options_.max_auto_range_steps) continue;
      } else if (range_ < top && step + 1 < options_.max_auto_range_steps) {
        // Over range on a fixed range: one range up, and read again there.
        if (Status s = apply_range(range_ + 1); !s) return s.error();
        wanted_range_ = range_;
        continue;
      }
      return DetectorReading{options_.ranges[static_cast<std::size_t>(range_)], range_, true};
    }
    if (auto_range_) {
      Result<int> range = query_range();
      if (!range) return range.error();
      range_ = *range;
    }
    return DetectorReading{*value, range_, false};
  }
}

Result<DetectorReading> KeithleyPicoammeter::zero_check_reading() {
  const double timeout = nplc_ / options_.line_frequency + options_.range_settle + options_.timeout;
  Result<double> value = read_value(timeout);
  if (!value) return value.error();
  if (auto_range_) {
    Result<int> range = query_range();
    if (!range) return range.error();
    range_ = *range;
  }
  const double full_scale = options_.ranges[static_cast<std::size_t>(range_)];
  if (is_overflow(*value, model_) || std::abs(*value) > model_.zero_tolerance * full_scale) {
    // The input is shunted, so this is the meter's own offset: its zero correction no longer
    // holds (a reset, a lost setting). Acquire it again (it leaves zero check off and the most
    // sensitive range), restore the range, and read once more.
    const int range = range_;
    const bool was_auto = auto_range_;
    const double lost = *value;
    if (Status s = acquire_zero(); !s) return s.error();
    if (Status s = session_->send(model_.command("zero_check_on")); !s) return s.error();
    if (was_auto) {
      if (Status s = session_->send(model_.command("auto_range_on")); !s) return s.error();
      auto_range_ = true;
    } else if (range != range_) {
      if (Status s = session_->send(model_.command("range", argument(options_.ranges[static_cast<std::size_t>(range)]))); !s)
        return s.error();
      range_ = range;
    }
    info_.notes = "zero correction was lost (zero-check reading " + argument(lost) + " " + model_.unit +
                  "): acquired again";
    value = read_value(timeout);
    if (!value) return value.error();
    if (is_overflow(*value, model_) || std::abs(*value) > model_.zero_tolerance * full_scale)
      return make_error(ErrorKind::device_fault, true,
                        "the zero-check reading stays at " + argument(*value) + " " + model_.unit +
                            " after acquiring the zero correction again: check the meter on " + session_->describe());
  }
  return DetectorReading{*value, range_, false};
}

Result<DetectorReading> KeithleyPicoammeter::read_dark() {
  if (Status s = ensure_configured(); !s) return s.error();
  if (Status s = session_->send(model_.command("zero_check_on")); !s) return s.error();
  Result<DetectorReading> dark = zero_check_reading();
  // Zero check off on every path: a reading with the input shunted is no measurement.
  Status off = session_->send(model_.command("zero_check_off"));
  if (!dark) return dark;
  if (!off) return off.error();
  return dark;
}

}  // namespace gonio::drivers
