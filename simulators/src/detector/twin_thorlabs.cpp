// The Thorlabs PM100 twin, written from real-devices.md section 5 (not from the driver): MEAS:POW?
// in W or dBm, the wavelength correction (stored in the meter; a wrong one scales the reading by
// the photodiode's responsivity, taken proportional to the wavelength), manual or auto range with
// the measurement interrupted for range_settle after every change, averaging counts of
// average_sample_time each, the sensor head's identity, overflow as the SCPI over-range code.
#include <algorithm>
#include <cmath>
#include <cstdio>

#include "scpi_match.hpp"
#include "twin.hpp"

namespace gonio::sim::detail {
namespace {

std::string number(double value) {
  char buffer[40];
  std::snprintf(buffer, sizeof buffer, "%.6E", value);
  return buffer;
}

class Thorlabs final : public Twin {
 public:
  explicit Thorlabs(SimDetector& host) : host_(host), config_(host.config()) {
    wavelength_ = config_.initial_wavelength;  // kept through *RST and power cycles
  }

  void power_on() override {
    range_ = top();
    auto_range_ = true;
    count_ = 1;
    dbm_ = false;
    settled_at_ = host_.clock().now();
    last_ = 0.0;
    host_.clear_errors();
  }

  std::string command(const std::string& header, const std::string& argument, bool query, bool& has_reply) override {
    refused_ = false;
    std::string reply = dispatch(header, argument, query);
    has_reply = query && !refused_;
    return reply;
  }

 private:
  std::string dispatch(const std::string& header, const std::string& argument, bool query) {
    const auto is = [&](const char* manual) { return scpi_is(header, manual); };
    if (is("*IDN") && query) return config_.identity;
    if (is("*RST") && !query) { power_on(); return ""; }
    if (is("*CLS") && !query) { host_.clear_errors(); return ""; }
    if (is("*OPC") && query) return "1";
    if (is("SYSTem:ERRor[:NEXT]") && query) return host_.pop_error();
    if (is("SYSTem:SENSor:IDN") && query) return config_.sensor_identity;
    if (is("[SENSe:]POWer[:DC]:UNIT")) {
      if (query) return dbm_ ? "DBM" : "W";
      const std::string unit = upper(argument);
      if (unit == "W") dbm_ = false;
      else if (unit == "DBM") dbm_ = true;
      else return refuse(-224, "Illegal parameter value");
      return "";
    }
    if (is("[SENSe:]CORRection:WAVelength")) {
      if (query) {
        const std::string which = upper(argument);
        if (which == "MIN" || which == "MINIMUM") return number(config_.wavelength_min);
        if (which == "MAX" || which == "MAXIMUM") return number(config_.wavelength_max);
        if (!which.empty()) return refuse(-224, "Illegal parameter value");
        return number(wavelength_);
      }
      double nm = 0;
      if (!parse_number(argument, nm) || nm < config_.wavelength_min || nm > config_.wavelength_max)
        return refuse(-222, "Data out of range");
      wavelength_ = nm;
      return "";
    }
    if (is("[SENSe:]CORRection:COLLect:ZERO[:INITiate]") && !query) return "";  // with the sensor capped
    if (is("[SENSe:]POWer[:DC]:RANGe:AUTO")) {
      if (query) return auto_range_ ? "1" : "0";
      const auto on = parse_bool(argument);
      if (!on) return refuse(-224, "Illegal parameter value");
      auto_range_ = *on;
      return "";
    }
    if (is("[SENSe:]POWer[:DC]:RANGe[:UPPer]")) {
      if (query) return number(config_.full_scale[static_cast<std::size_t>(range_)]);
      double watts = 0;
      if (!parse_number(argument, watts) || watts <= 0) return refuse(-222, "Data out of range");
      // The smallest range that holds the value (the top one beyond it); auto-range goes off.
      int wanted = top();
      for (int r = 0; r <= top(); ++r)
        if (watts <= config_.full_scale[static_cast<std::size_t>(r)] * (1 + 1e-9)) {
          wanted = r;
          break;
        }
      auto_range_ = false;
      change_range(wanted, host_.clock().now());
      return "";
    }
    if (is("[SENSe:]AVERage[:COUNt]")) {
      if (query) return std::to_string(count_);
      double n = 0;
      if (!parse_number(argument, n) || n != std::floor(n) || n < 1 || n > static_cast<double>(config_.average_max_count))
        return refuse(-222, "Data out of range");
      count_ = static_cast<std::int64_t>(n);
      return "";
    }
    if (is("CONFigure[:SCALar][:POWer]") && !query) return "";
    if ((is("MEASure[:SCALar][:POWer]") || is("READ")) && query) return number(shown(measure()));
    if (is("INITiate[:IMMediate]") && !query) {
      last_ = measure();
      return "";
    }
    if (is("FETCh") && query) return number(shown(last_));
    return refuse(-113, "Undefined header");
  }

  int top() const { return static_cast<int>(config_.full_scale.size()) - 1; }

  std::string refuse(int code, const char* text) {
    host_.push_error(code, text);
    refused_ = true;
    return "";
  }

  void change_range(int range, double at) {
    if (range == range_) return;
    range_ = range;
    settled_at_ = at + config_.range_settle;  // the measurement stops for this long
  }

  double shown(double watts) const {
    if (watts >= config_.overflow * 0.999 || !dbm_) return watts;
    return 10.0 * std::log10(std::max(watts, 1e-30) / 1e-3);
  }

  double measure() {
    const double integration = static_cast<double>(count_) * config_.average_sample_time;
    const double started = host_.clock().now();
    host_.clock().sleep_for(integration);
    // The meter divides the photocurrent by the responsivity at the wavelength it was told.
    double watts = host_.input(false, integration) * config_.source_wavelength / wavelength_;
    if (auto_range_) {
      int best = top();
      for (int r = 0; r <= top(); ++r)
        if (watts <= config_.full_scale[static_cast<std::size_t>(r)]) {
          best = r;
          break;
        }
      if (best != range_) {
        change_range(best, started);
        host_.count_auto_range_change();
      }
    }
    if (started < settled_at_) {
      // Integrated across the range change's interruption: part of it is missing.
      host_.count_read_during_settle();
      watts *= 0.95;
    }
    if (watts > config_.full_scale[static_cast<std::size_t>(range_)] || host_.take_saturation()) return config_.overflow;
    return watts;
  }

  SimDetector& host_;
  const SimDetectorConfig& config_;
  double wavelength_ = 0.0;
  int range_ = 0;
  bool auto_range_ = true;
  std::int64_t count_ = 1;
  bool dbm_ = false;
  double settled_at_ = 0.0;
  double last_ = 0.0;
  bool refused_ = false;
};

}  // namespace

std::unique_ptr<Twin> make_thorlabs_twin(SimDetector& host) { return std::make_unique<Thorlabs>(host); }

}  // namespace gonio::sim::detail
