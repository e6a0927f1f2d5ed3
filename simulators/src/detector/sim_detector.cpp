// The simulated detector's instrument model and command interpreter (docs/detector-protocol.md).
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <stdexcept>

#include "gonio/sim/detector.hpp"

namespace gonio::sim {
namespace {

constexpr double elementary_charge = 1.602176634e-19;  // coulombs
constexpr double min_integration = 1e-6;                // seconds
constexpr double max_integration = 100.0;               // seconds
constexpr std::size_t max_errors = 16;                  // SCPI error queue depth

std::string upper(std::string text) {
  for (char& c : text) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  return text;
}

std::string trim(const std::string& text) {
  const auto first = text.find_first_not_of(" \t\r");
  if (first == std::string::npos) return "";
  const auto last = text.find_last_not_of(" \t\r");
  return text.substr(first, last - first + 1);
}

std::string format_double(double value) {
  char buffer[40];
  std::snprintf(buffer, sizeof buffer, "%.6e", value);
  return buffer;
}

// Strict number parse for command arguments: the whole argument must be the number.
bool parse_number(const std::string& text, double& out) {
  if (text.empty()) return false;
  std::size_t used = 0;
  try {
    out = std::stod(text, &used);
  } catch (const std::exception&) {
    return false;
  }
  return used == text.size() && std::isfinite(out);
}

}  // namespace

std::optional<std::string> SimDetectorConfig::validate() const {
  if (full_scale.empty()) return "full_scale needs at least one range";
  for (std::size_t i = 0; i < full_scale.size(); ++i) {
    if (!(full_scale[i] > 0)) return "full_scale[" + std::to_string(i) + "] must be positive";
    if (i > 0 && !(full_scale[i] > full_scale[i - 1]))
      return "full_scale must be increasing (range 0 is the most sensitive)";
  }
  if (!gains.empty() && gains.size() != full_scale.size())
    return "gains must have one entry per range (" + std::to_string(full_scale.size()) + ")";
  for (double gain : gains)
    if (!(gain > 0)) return "gains must be positive";
  if (!(range_settle >= 0)) return "range_settle must be >= 0";
  if (!(dark_current >= 0) || !(read_noise >= 0) || !(relative_noise >= 0))
    return "dark_current, read_noise and relative_noise must be >= 0";
  if (adc_bits < 4 || adc_bits > 40) return "adc_bits must be in [4, 40]";
  if (!(default_integration >= min_integration && default_integration <= max_integration))
    return "default_integration must be in [1e-6, 100] s";
  return std::nullopt;
}

SimDetector::SimDetector(SimDetectorConfig config, const VirtualClock& clock, FaultScript& faults,
                         std::function<double()> true_current,
                         std::function<bool()> shutter_closed, std::uint64_t seed)
    : config_(std::move(config)),
      clock_(clock),
      faults_(faults),
      true_current_(std::move(true_current)),
      shutter_closed_(std::move(shutter_closed)),
      rng_(seed) {
  if (const auto problem = config_.validate())
    throw std::invalid_argument("simulated detector config: " + *problem);
  if (config_.gains.empty()) config_.gains.assign(config_.full_scale.size(), 1.0);
  if (!true_current_) true_current_ = [] { return 0.0; };
  reset();
}

void SimDetector::reset() {
  range_ = static_cast<int>(config_.full_scale.size()) - 1;  // least sensitive: safe for any input
  auto_range_ = false;
  integration_ = config_.default_integration;
  settled_at_ = clock_.now() + config_.range_settle;
  errors_.clear();
}

void SimDetector::push_error(int code, const std::string& text) {
  if (errors_.size() < max_errors) errors_.emplace_back(code, text);
}

double SimDetector::noisy_current(bool dark) {
  std::normal_distribution<double> normal(0.0, 1.0);
  const bool blocked = dark || (shutter_closed_ && shutter_closed_());
  double signal = blocked ? 0.0 : std::max(0.0, true_current_());
  signal *= 1.0 + config_.relative_noise * normal(rng_);
  const double mean = std::max(0.0, signal) + config_.dark_current;
  double current = mean;
  if (config_.shot_noise) {
    // sigma = sqrt(2 q I B) with B = 1/(2 t): sqrt(q I / t).
    current += std::sqrt(elementary_charge * mean / integration_) * normal(rng_);
  }
  current += config_.read_noise * normal(rng_);
  return current;
}

SimDetector::Measured SimDetector::quantise(double current, int range) const {
  const double full = config_.full_scale[static_cast<std::size_t>(range)];
  const double value = current * config_.gains[static_cast<std::size_t>(range)];
  Measured out{value, range, false};
  if (std::abs(value) > full) {
    out.overload = true;
    out.value = std::copysign(full, value);
    return out;
  }
  const double step = full / std::ldexp(1.0, config_.adc_bits);
  out.value = std::round(value / step) * step;
  return out;
}

SimDetector::Measured SimDetector::measure(bool dark) {
  const double start = clock_.now();
  clock_.sleep_for(integration_);
  const double current = noisy_current(dark);
  if (auto_range_ && !dark) {
    // The most sensitive range that does not overload; a change starts a settle period and the
    // reading taken across it is the (unsettled) one the driver must discard.
    int best = static_cast<int>(config_.full_scale.size()) - 1;
    for (int r = 0; r < static_cast<int>(config_.full_scale.size()); ++r) {
      if (!quantise(current, r).overload) {
        best = r;
        break;
      }
    }
    if (best != range_) {
      range_ = best;
      settled_at_ = start + config_.range_settle;
      ++auto_range_changes_;
    }
  }
  Measured out = quantise(current, range_);
  if (start < settled_at_) {
    ++reads_during_settle_;
    // An amplifier still recovering from a range switch: a transient of 5 % of full scale.
    out = quantise(out.value + 0.05 * config_.full_scale[static_cast<std::size_t>(range_)], range_);
  }
  if (saturate_pending_ > 0) {
    --saturate_pending_;
    out.overload = true;
    out.value = config_.full_scale[static_cast<std::size_t>(range_)];
  }
  return out;
}

std::string SimDetector::dispatch(const std::string& command, const std::string& argument,
                                  bool query, bool& has_reply) {
  has_reply = query;
  const int ranges = static_cast<int>(config_.full_scale.size());
  auto reading_text = [](const Measured& m) {
    return format_double(m.value) + "," + std::to_string(m.range) + "," + (m.overload ? "1" : "0");
  };
  if (command == "*IDN?") return config_.identity;
  if (command == "*RST") { reset(); return ""; }
  if (command == "*CLS") { errors_.clear(); return ""; }
  if (command == "*OPC?") return "1";
  if (command == "SYST:ERR?" || command == "SYSTEM:ERROR?") {
    if (errors_.empty()) return "0,\"No error\"";
    auto [code, text] = errors_.front();
    errors_.erase(errors_.begin());
    return std::to_string(code) + ",\"" + text + "\"";
  }
  if (command == "CONF:RANGE") {
    double value = 0;
    if (!parse_number(argument, value) || value != std::floor(value) || value < 0 ||
        value >= ranges) {
      push_error(-222, "Data out of range");
      return "";
    }
    const int wanted = static_cast<int>(value);
    auto_range_ = false;
    if (wanted != range_) {
      range_ = wanted;
      settled_at_ = clock_.now() + config_.range_settle;
    }
    return "";
  }
  if (command == "RANGE?") return std::to_string(range_);
  if (command == "RANGE:AUTO") {
    const std::string value = upper(argument);
    if (value == "ON" || value == "1") auto_range_ = true;
    else if (value == "OFF" || value == "0") auto_range_ = false;
    else push_error(-224, "Illegal parameter value");
    return "";
  }
  if (command == "RANGE:AUTO?") return auto_range_ ? "1" : "0";
  if (command == "RANGE:LIST?") {
    std::string out;
    for (double full : config_.full_scale) out += (out.empty() ? "" : ",") + format_double(full);
    return out;
  }
  if (command == "CONF:INT") {
    double value = 0;
    if (!parse_number(argument, value) || value < min_integration || value > max_integration) {
      push_error(-222, "Data out of range");
      return "";
    }
    integration_ = value;
    return "";
  }
  if (command == "INT?") return format_double(integration_);
  if (command == "READ?") return reading_text(measure(false));
  if (command == "DARK?") return reading_text(measure(true));
  if (command == "STAT?") {
    return std::string(clock_.now() < settled_at_ ? "1" : "0") + "," + std::to_string(range_) +
           "," + (auto_range_ ? "1" : "0");
  }
  push_error(-113, "Undefined header");
  has_reply = false;  // SCPI: an unknown command does not reply; SYST:ERR? says why
  return "";
}

SimReply SimDetector::respond(const std::string& command_line) {
  const std::string line = trim(command_line);
  if (line.empty()) return {};
  const auto space = line.find_first_of(" \t");
  const std::string command = upper(line.substr(0, space));
  const std::string argument = space == std::string::npos ? "" : trim(line.substr(space + 1));
  const bool query = command.back() == '?';

  std::lock_guard<std::mutex> lock(mutex_);
  std::optional<Fault> fault;
  if (query) {
    ++queries_;
    fault = faults_.on_event(FaultSite::detector, -1);
    if (fault && fault->kind == FaultKind::detector_disconnect) {
      return {SimReply::Action::disconnect, "", std::max(0.0, fault->duration)};
    }
    if (fault && fault->kind == FaultKind::detector_saturate) ++saturate_pending_;
  }
  bool has_reply = false;
  std::string text = dispatch(command, argument, query, has_reply);
  if (query) last_reply_ = clock_.now();
  if (!has_reply) return {};
  SimReply reply{SimReply::Action::send, std::move(text), 0.0};
  if (fault && fault->kind == FaultKind::detector_garble) {
    // Corrupt every third byte and add a control byte, so no strict parser can accept it.
    std::uniform_int_distribution<int> junk(0x21, 0x7e);
    for (std::size_t i = 0; i < reply.text.size(); i += 3)
      reply.text[i] = static_cast<char>(junk(rng_));
    reply.text.insert(reply.text.size() / 2, 1, '\x01');
  } else if (fault && fault->kind == FaultKind::detector_truncate) {
    reply.action = SimReply::Action::send_truncated;
    reply.text.resize(reply.text.size() / 2);
  }
  return reply;
}

std::string SimDetector::handle(const std::string& command_line) {
  SimReply reply = respond(command_line);
  return reply.action == SimReply::Action::none ? "" : reply.text;
}

}  // namespace gonio::sim
