// The GONIO,PD-300 twin: the reference dialect (docs/detector-protocol.md), a photodiode amplifier
// with switchable ranges, a settle transient after every range change, and a shutter (DARK?).
#include <cmath>
#include <cstdio>

#include "twin.hpp"

namespace gonio::sim::detail {
namespace {

constexpr double min_integration = 1e-6;  // seconds
constexpr double max_integration = 100.0;

std::string format_double(double value) {
  char buffer[40];
  std::snprintf(buffer, sizeof buffer, "%.6e", value);
  return buffer;
}

class Pd300 final : public Twin {
 public:
  explicit Pd300(SimDetector& host) : host_(host), config_(host.config()) {}

  void power_on() override {
    range_ = static_cast<int>(config_.full_scale.size()) - 1;  // least sensitive: safe for any input
    auto_range_ = false;
    integration_ = config_.default_integration;
    settled_at_ = host_.clock().now() + config_.range_settle;
    host_.clear_errors();
  }

  std::string command(const std::string& header, const std::string& argument, bool query, bool& has_reply) override {
    has_reply = query;
    const std::string command = upper(header) + (query ? "?" : "");
    const int ranges = static_cast<int>(config_.full_scale.size());
    auto reading_text = [](const Measured& m) {
      return format_double(m.value) + "," + std::to_string(m.range) + "," + (m.overload ? "1" : "0");
    };
    if (command == "*IDN?") return config_.identity;
    if (command == "*RST") { power_on(); return ""; }
    if (command == "*CLS") { host_.clear_errors(); return ""; }
    if (command == "*OPC?") return "1";
    if (command == "SYST:ERR?" || command == "SYSTEM:ERROR?") return host_.pop_error();
    if (command == "CONF:RANGE") {
      double value = 0;
      if (!parse_number(argument, value) || value != std::floor(value) || value < 0 || value >= ranges) {
        host_.push_error(-222, "Data out of range");
        return "";
      }
      const int wanted = static_cast<int>(value);
      auto_range_ = false;
      if (wanted != range_) {
        range_ = wanted;
        settled_at_ = host_.clock().now() + config_.range_settle;
      }
      return "";
    }
    if (command == "RANGE?") return std::to_string(range_);
    if (command == "RANGE:AUTO") {
      if (const auto on = parse_bool(argument)) auto_range_ = *on;
      else host_.push_error(-224, "Illegal parameter value");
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
        host_.push_error(-222, "Data out of range");
        return "";
      }
      integration_ = value;
      return "";
    }
    if (command == "INT?") return format_double(integration_);
    if (command == "READ?") return reading_text(measure(false));
    if (command == "DARK?") return reading_text(measure(true));
    if (command == "STAT?")
      return std::string(host_.clock().now() < settled_at_ ? "1" : "0") + "," + std::to_string(range_) + "," +
             (auto_range_ ? "1" : "0");
    host_.push_error(-113, "Undefined header");
    has_reply = false;  // SCPI: an unknown command does not reply; SYST:ERR? says why
    return "";
  }

 private:
  struct Measured {
    double value;
    int range;
    bool overload;
  };

  Measured quantise(double current, int range) const {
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

  Measured measure(bool dark) {
    const double start = host_.clock().now();
    host_.clock().sleep_for(integration_);
    const double current = host_.input(dark, integration_);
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
        host_.count_auto_range_change();
      }
    }
    Measured out = quantise(current, range_);
    if (start < settled_at_) {
      host_.count_read_during_settle();
      // An amplifier still recovering from a range switch: a transient of 5 % of full scale.
      out = quantise(out.value + 0.05 * config_.full_scale[static_cast<std::size_t>(range_)], range_);
    }
    if (host_.take_saturation()) {
      out.overload = true;
      out.value = config_.full_scale[static_cast<std::size_t>(range_)];
    }
    return out;
  }

  SimDetector& host_;
  const SimDetectorConfig& config_;
  int range_ = 0;
  bool auto_range_ = false;
  double integration_ = 0.1;
  double settled_at_ = 0.0;  // rig time when the last range change has settled
};

}  // namespace

std::unique_ptr<Twin> make_pd300_twin(SimDetector& host) { return std::make_unique<Pd300>(host); }

}  // namespace gonio::sim::detail
