// The Keithley 6485 / 6487 twin, written from real-devices.md section 4 (not from the driver): SCPI
// headers in short or long form, zero check (input shunted) and zero correction, 8 ranges of 2 nA
// to 20 mA with 5 % over-range, auto-range, NPLC integration on the virtual clock, the output
// elements READ, UNIT, TIME, STAT, overflow as +9.9E37, the 6487's voltage source.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>

#include "scpi_match.hpp"
#include "twin.hpp"

namespace gonio::sim::detail {
namespace {

constexpr double kOverRange = 1.05;  // each range reads to 105 % of its nominal full scale

std::string keithley_number(double value) {
  char buffer[40];
  std::snprintf(buffer, sizeof buffer, "%+.6E", value);
  return buffer;
}

class Keithley final : public Twin {
 public:
  explicit Keithley(SimDetector& host) : host_(host), config_(host.config()) {
    line_frequency_ = config_.line_frequency;
    input_offset_ = config_.input_offset;
  }

  void power_on() override {
    // (!) Power-on and *RST state as documented for the twin: zero check on, zero correction
    // off, auto-range on, 1 PLC, every output element.
    range_ = top();
    auto_range_ = true;
    nplc_ = 1.0;
    zero_check_ = true;
    zero_correct_ = false;
    zero_value_ = 0.0;
    elements_ = {true, true, true, true};
    source_on_ = false;
    booted_at_ = host_.clock().now();
    last_ = Reading{};
    host_.clear_errors();
  }

  void lose_zero() override { input_offset_ += config_.zero_shift; }

  std::string command(const std::string& header, const std::string& argument, bool query, bool& has_reply) override {
    refused_ = false;
    std::string reply = dispatch(header, argument, query);
    has_reply = query && !refused_;  // a refused query does not reply: SYST:ERR? says why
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
    if (is("FORMat:ELEMents")) {
      if (query) return elements_text();
      set_elements(argument);
      return "";
    }
    if (is("SYSTem:LFRequency")) {
      if (query) return std::to_string(line_frequency_);
      double hz = 0;
      if (!parse_number(argument, hz) || (hz != 50 && hz != 60)) return refuse(-224, "Illegal parameter value");
      line_frequency_ = static_cast<int>(hz);
      nplc_ = std::min(nplc_, nplc_max());
      return "";
    }
    if (is("SYSTem:ZCHeck[:STATe]")) return boolean(query, argument, zero_check_);
    if (is("SYSTem:ZCORrect[:STATe]")) return boolean(query, argument, zero_correct_);
    if (is("SYSTem:ZCORrect:ACQuire") && !query) {
      // The correction is the shunted input's reading now; it needs zero check on.
      if (!zero_check_) return refuse(-221, "Settings conflict");
      host_.clock().sleep_for(integration());
      zero_value_ = input_offset_ + config_.read_noise * normal();
      host_.count_zero_acquisition();
      return "";
    }
    if (is("SYSTem:AZERo[:STATe]")) {
      bool ignored = true;
      return boolean(query, argument, ignored);
    }
    if (is("[SENSe:]CURRent[:DC]:RANGe:AUTO")) return boolean(query, argument, auto_range_);
    if (is("[SENSe:]CURRent[:DC]:RANGe[:UPPer]")) {
      if (query) return keithley_number(kOverRange * config_.full_scale[static_cast<std::size_t>(range_)]);
      double amperes = 0;
      if (!parse_number(argument, amperes) || std::abs(amperes) > kOverRange * config_.full_scale.back())
        return refuse(-222, "Data out of range");
      range_ = top();
      for (int r = 0; r <= top(); ++r)
        if (std::abs(amperes) <= kOverRange * config_.full_scale[static_cast<std::size_t>(r)]) {
          range_ = r;
          break;
        }
      auto_range_ = false;  // a range turns auto-range off
      return "";
    }
    if (is("[SENSe:]CURRent[:DC]:NPLCycles")) {
      if (query) return keithley_number(nplc_);
      double value = 0;
      if (!parse_number(argument, value) || value < config_.nplc_min - 1e-12 || value > nplc_max() + 1e-12)
        return refuse(-222, "Data out of range");
      nplc_ = std::round(value * 100.0) / 100.0;  // two decimals
      return "";
    }
    if ((is("READ") || is("MEASure[:CURRent[:DC]]")) && query) return reading_text(measure());
    if (is("INITiate[:IMMediate]") && !query) {
      last_ = measure();
      return "";
    }
    if (is("FETCh") && query) return reading_text(last_);
    if (config_.voltage_source && is("SOURce:VOLTage:STATe")) return boolean(query, argument, source_on_);
    if (config_.voltage_source && is("SOURce:VOLTage[:LEVel][:IMMediate][:AMPLitude]")) {
      if (query) return keithley_number(0.0);
      return "";
    }
    return refuse(-113, "Undefined header");
  }

  int top() const { return static_cast<int>(config_.full_scale.size()) - 1; }
  double nplc_max() const { return line_frequency_ == 50 ? config_.nplc_max_50hz : config_.nplc_max_60hz; }
  double integration() const { return nplc_ / line_frequency_; }
  double normal() {
    std::normal_distribution<double> n(0.0, 1.0);
    return n(host_.rng());
  }

  std::string refuse(int code, const char* text) {
    host_.push_error(code, text);
    refused_ = true;
    return "";
  }

  std::string boolean(bool query, const std::string& argument, bool& state) {
    if (query) return state ? "1" : "0";
    const auto value = parse_bool(argument);
    if (!value) return refuse(-224, "Illegal parameter value");
    state = *value;
    return "";
  }

  void set_elements(const std::string& argument) {
    std::array<bool, 4> wanted = {false, false, false, false};
    std::size_t start = 0;
    while (start <= argument.size()) {
      const std::size_t end = std::min(argument.find(',', start), argument.size());
      const std::string name = upper(trim(argument.substr(start, end - start)));
      start = end + 1;
      if (name == "READ" || name == "READING") wanted[0] = true;
      else if (name == "UNIT" || name == "UNITS") wanted[1] = true;
      else if (name == "TIME") wanted[2] = true;
      else if (name == "STAT" || name == "STATUS") wanted[3] = true;
      else {
        refuse(-224, "Illegal parameter value");
        return;
      }
    }
    elements_ = wanted;
  }

  std::string elements_text() const {
    static const char* names[] = {"READ", "UNIT", "TIME", "STAT"};
    std::string out;
    for (std::size_t i = 0; i < 4; ++i)
      if (elements_[i]) out += (out.empty() ? "" : ",") + std::string(names[i]);
    return out;
  }

  struct Reading {
    double value = 0.0;
    double time = 0.0;
    bool overflow = false;
  };

  Reading measure() {
    const double started = host_.clock().now();
    host_.clock().sleep_for(integration());
    double current = 0;
    const double offset = zero_correct_ ? input_offset_ - zero_value_ : input_offset_;
    if (zero_check_) {
      current = offset + config_.read_noise * normal();  // the input is shunted: the meter's own offset
    } else {
      current = host_.input(false, integration()) + offset;
    }
    if (auto_range_) {
      int best = top();
      for (int r = 0; r <= top(); ++r)
        if (std::abs(current) <= kOverRange * config_.full_scale[static_cast<std::size_t>(r)]) {
          best = r;
          break;
        }
      if (best != range_) {
        // The meter ranges before it answers: the reading is good, it only takes longer.
        range_ = best;
        host_.count_auto_range_change();
        host_.clock().sleep_for(config_.range_settle);
      }
    }
    Reading out;
    out.time = started - booted_at_;
    out.value = current;
    if (std::abs(current) > kOverRange * config_.full_scale[static_cast<std::size_t>(range_)] || host_.take_saturation()) {
      out.overflow = true;
      out.value = config_.overflow;
    }
    return out;
  }

  std::string reading_text(const Reading& reading) const {
    std::string out;
    const auto add = [&](const std::string& element) { out += (out.empty() ? "" : ",") + element; };
    if (elements_[0]) add(keithley_number(reading.value) + (elements_[1] ? "A" : ""));
    if (elements_[2]) add(keithley_number(reading.time));
    if (elements_[3]) add(keithley_number(reading.overflow ? 8.0 : 0.0));  // (!) status bit 3: overflow
    if (out.empty()) add(keithley_number(reading.value));
    return out;
  }

  SimDetector& host_;
  const SimDetectorConfig& config_;
  int line_frequency_ = 60;
  double input_offset_ = 0.0;
  int range_ = 0;
  bool auto_range_ = true;
  double nplc_ = 1.0;
  bool zero_check_ = true;
  bool zero_correct_ = false;
  double zero_value_ = 0.0;
  std::array<bool, 4> elements_ = {true, true, true, true};
  bool source_on_ = false;
  double booted_at_ = 0.0;
  Reading last_;
  bool refused_ = false;
};

}  // namespace

std::unique_ptr<Twin> make_keithley_twin(SimDetector& host) { return std::make_unique<Keithley>(host); }

}  // namespace gonio::sim::detail
