// SCPI detector driver: command sequencing, settle waits and strict reply parsing.
#include "gonio/drivers/scpi_detector.hpp"

#include "scpi_text.hpp"

#include <charconv>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <thread>

namespace gonio::drivers {
namespace {

using detail::bad_reply;
using detail::make_error;
using detail::parse_decimal;
using detail::quoted;
using detail::split;
using detail::wait_seconds;

}  // namespace

std::optional<std::string> ScpiDetectorOptions::validate() const {
  if (identity_prefix.empty()) return "identity_prefix is empty: set [detector].identity";
  if (!(range_settle >= 0 && range_settle < 60)) return "range_settle must be in [0, 60) s";
  if (!(timeout > 0 && timeout < 600)) return "timeout must be in (0, 600) s";
  if (max_auto_range_steps < 1) return "max_auto_range_steps must be >= 1";
  return std::nullopt;
}

Result<DetectorReading> parse_reading(std::string_view reply, std::size_t range_count) {
  const auto fields = split(reply, ',');
  if (fields.size() != 3)
    return bad_reply(reply, "expected 3 fields \"value,range,overload\", got " +
                                std::to_string(fields.size()));
  DetectorReading reading;
  if (!parse_decimal(fields[0], reading.value)) return bad_reply(reply, "value is not a number");
  const std::string_view range = fields[1];
  int parsed = -1;
  const auto [end, error] = std::from_chars(range.data(), range.data() + range.size(), parsed);
  if (range.empty() || error != std::errc() || end != range.data() + range.size() || parsed < 0 ||
      static_cast<std::size_t>(parsed) >= range_count)
    return bad_reply(reply, "range is not an integer in [0, " + std::to_string(range_count) + ")");
  reading.range = parsed;
  if (fields[2] == "0") reading.overload = false;
  else if (fields[2] == "1") reading.overload = true;
  else return bad_reply(reply, "overload flag is not 0 or 1");
  return reading;
}

Result<std::vector<double>> parse_range_list(std::string_view reply) {
  std::vector<double> scales;
  for (const std::string_view field : split(reply, ',')) {
    double value = 0;
    if (!parse_decimal(field, value) || !(value > 0))
      return bad_reply(reply, "full scale " + quoted(field) + " is not a positive number");
    if (!scales.empty() && !(value > scales.back()))
      return bad_reply(reply, "full scales must increase (range 0 most sensitive)");
    scales.push_back(value);
  }
  if (scales.size() > 64) return bad_reply(reply, "more than 64 ranges");
  return scales;
}

ScpiDetector::ScpiDetector(std::unique_ptr<LineTransport> transport, ScpiDetectorOptions options)
    : transport_(std::move(transport)), options_(std::move(options)) {}

void ScpiDetector::note(const DeviceError& error) {
  // After a lost link the device may have been power-cycled: identify and re-apply settings.
  if (error.kind == ErrorKind::disconnected) configured_ = false;
}

Status ScpiDetector::send(const std::string& command) {
  Status sent = transport_->write_line(command);
  if (!sent) note(sent.error());
  return sent;
}

Result<std::string> ScpiDetector::query(const std::string& command, double timeout_seconds) {
  if (Status sent = send(command); !sent) return sent.error();
  Result<std::string> reply = transport_->read_line(timeout_seconds);
  if (!reply) {
    DeviceError error = reply.error();
    note(error);
    // A late or partial reply would be taken for the answer to the next query: drop it.
    if (error.kind == ErrorKind::timeout || error.kind == ErrorKind::protocol)
      (void)transport_->clear();
    error.message = command + " on " + transport_->describe() + ": " + error.message;
    return error;
  }
  for (const char c : *reply) {
    const auto byte = static_cast<unsigned char>(c);
    if (byte < 0x20 && c != '\t') {
      (void)transport_->clear();
      return bad_reply(*reply, "control byte in reply to " + command);
    }
  }
  return reply;
}

Status ScpiDetector::check_errors(const std::string& after) {
  Result<std::string> reply = query("SYST:ERR?", options_.timeout);
  if (!reply) return reply.error();
  if (reply->rfind("0,", 0) == 0 || *reply == "0") return ok_status();
  return make_error(ErrorKind::exception, false,
                    "detector refused " + after + ": " + *reply + " (see docs/detector-protocol.md)");
}

Result<DetectorInfo> ScpiDetector::configure() {
  if (const auto problem = options_.validate())
    return make_error(ErrorKind::invalid_argument, false, "detector options: " + *problem);
  configured_ = false;
  (void)transport_->clear();
  if (options_.reset_on_configure) {
    if (Status s = send("*RST"); !s) return s.error();
  }
  if (Status s = send("*CLS"); !s) return s.error();
  Result<std::string> identity = query("*IDN?", options_.timeout);
  if (!identity) return identity.error();
  if (identity->rfind(options_.identity_prefix, 0) != 0)
    return make_error(ErrorKind::protocol, false,
                      "detector on " + transport_->describe() + " identifies as " +
                          quoted(*identity) + ", expected it to start with " +
                          quoted(options_.identity_prefix) +
                          ": check [detector].endpoint and identity in the rig file");
  Result<std::string> list = query("RANGE:LIST?", options_.timeout);
  if (!list) return list.error();
  Result<std::vector<double>> scales = parse_range_list(*list);
  if (!scales) return scales.error();
  Result<std::string> range = query("RANGE?", options_.timeout);
  if (!range) return range.error();
  int parsed = -1;
  const auto [end, error] = std::from_chars(range->data(), range->data() + range->size(), parsed);
  if (error != std::errc() || end != range->data() + range->size() || parsed < 0 ||
      static_cast<std::size_t>(parsed) >= scales->size())
    return bad_reply(*range, "RANGE? is not a valid range number");
  Result<std::string> integration = query("INT?", options_.timeout);
  if (!integration) return integration.error();
  double seconds = 0;
  if (!parse_decimal(*integration, seconds) || !(seconds > 0))
    return bad_reply(*integration, "INT? is not a positive number of seconds");

  info_ = DetectorInfo{};
  info_.identity = *identity;
  info_.full_scale = std::move(*scales);
  info_.unit = options_.unit;
  range_ = parsed;
  integration_ = seconds;
  auto_range_ = false;
  configured_ = true;
  // Re-apply what the caller had set (after a reconnect).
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

Status ScpiDetector::ensure_configured() {
  if (configured_) return ok_status();
  Result<DetectorInfo> info = configure();
  if (!info) return info.error();
  return ok_status();
}

Status ScpiDetector::apply_range(int range) {
  if (range < 0 || static_cast<std::size_t>(range) >= info_.full_scale.size())
    return make_error(ErrorKind::invalid_argument, false,
                      "detector range " + std::to_string(range) + " does not exist: use 0.." +
                          std::to_string(static_cast<int>(info_.full_scale.size()) - 1));
  if (Status s = send("CONF:RANGE " + std::to_string(range)); !s) return s;
  Result<std::string> now = query("RANGE?", options_.timeout);
  if (!now) return now.error();
  if (*now != std::to_string(range)) {
    if (Status errors = check_errors("CONF:RANGE " + std::to_string(range)); !errors) return errors;
    return bad_reply(*now, "RANGE? after CONF:RANGE " + std::to_string(range));
  }
  const bool changed = range != range_;
  range_ = range;
  auto_range_ = false;
  if (changed) wait_seconds(options_.range_settle);
  return ok_status();
}

Status ScpiDetector::set_range(int range) {
  if (Status s = ensure_configured(); !s) return s;
  wanted_range_ = range;
  wanted_auto_ = false;
  return apply_range(range);
}

Status ScpiDetector::set_auto_range(bool on) {
  if (Status s = ensure_configured(); !s) return s;
  wanted_auto_ = on;
  if (on) wanted_range_.reset();
  else wanted_range_ = range_;
  if (Status s = send(on ? "RANGE:AUTO ON" : "RANGE:AUTO OFF"); !s) return s;
  Result<std::string> now = query("RANGE:AUTO?", options_.timeout);
  if (!now) return now.error();
  if (*now != (on ? "1" : "0")) return bad_reply(*now, "RANGE:AUTO? after RANGE:AUTO");
  auto_range_ = on;
  return ok_status();
}

Result<double> ScpiDetector::set_integration(double seconds) {
  if (!(seconds >= 1e-6 && seconds <= 100.0))
    return make_error(ErrorKind::invalid_argument, false,
                      "integration time " + std::to_string(seconds) +
                          " s is outside [1e-6, 100] s");
  if (Status s = ensure_configured(); !s) return s.error();
  wanted_integration_ = seconds;
  char text[40];
  std::snprintf(text, sizeof text, "CONF:INT %.9g", seconds);
  if (Status s = send(text); !s) return s.error();
  Result<std::string> now = query("INT?", options_.timeout);
  if (!now) return now.error();
  double echoed = 0;
  if (!parse_decimal(*now, echoed)) return bad_reply(*now, "INT? is not a number");
  // The device keeps at least 6 significant digits.
  if (std::abs(echoed - seconds) > 1e-5 * seconds) {
    if (Status errors = check_errors(text); !errors) return errors.error();
    return bad_reply(*now, std::string("INT? after ") + text);
  }
  integration_ = echoed;
  return echoed;
}

Result<DetectorReading> ScpiDetector::reading(const char* command) {
  if (Status s = ensure_configured(); !s) return s.error();
  // A reading takes the integration time, and on auto-range possibly a settle before it.
  const double timeout = integration_ + options_.range_settle + options_.timeout;
  for (int step = 0;; ++step) {
    Result<std::string> reply = query(command, timeout);
    if (!reply) return reply.error();
    Result<DetectorReading> parsed = parse_reading(*reply, info_.full_scale.size());
    if (!parsed) return parsed;
    if (parsed->range == range_ || !auto_range_) {
      range_ = parsed->range;
      return parsed;
    }
    // Auto-range switched: this reading was integrated across the switch. Let the new range
    // settle and read again.
    range_ = parsed->range;
    if (step + 1 >= options_.max_auto_range_steps)
      return make_error(ErrorKind::device_fault, true,
                        "detector auto-range did not settle after " +
                            std::to_string(options_.max_auto_range_steps) +
                            " readings: the signal changes faster than the ranging");
    wait_seconds(options_.range_settle);
  }
}

Result<DetectorReading> ScpiDetector::read() { return reading("READ?"); }
Result<DetectorReading> ScpiDetector::read_dark() { return reading("DARK?"); }

}  // namespace gonio::drivers
