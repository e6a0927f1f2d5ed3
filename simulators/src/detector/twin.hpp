// One meter model's twin: its command interpreter and its state, behind SimDetector (detector.hpp),
// which owns the clock, the noise, the faults and the error queue. Internal to the simulators.
#pragma once

#include <memory>
#include <string>

#include "gonio/sim/detector.hpp"

namespace gonio::sim::detail {

class Twin {
 public:
  virtual ~Twin() = default;
  // The state after power-on (and, for most meters, after *RST).
  virtual void power_on() = 0;
  // One command: `header` as sent (e.g. ":SENS:CURR:RANG"), without a trailing '?' (`query`
  // says whether it had one), `argument` trimmed. Returns the reply of a query; has_reply false
  // for commands and for refused queries (an error is queued instead, as SCPI does).
  virtual std::string command(const std::string& header, const std::string& argument, bool query,
                              bool& has_reply) = 0;
  // detector.zero_lost: the meter's zero correction no longer matches its input (Keithley).
  virtual void lose_zero() {}
};

std::unique_ptr<Twin> make_pd300_twin(SimDetector& host);
std::unique_ptr<Twin> make_keithley_twin(SimDetector& host);
std::unique_ptr<Twin> make_thorlabs_twin(SimDetector& host);

// Helpers the twins share.
std::string upper(std::string text);
std::string trim(const std::string& text);
bool parse_number(const std::string& text, double& out);  // the whole text is the number
// SCPI boolean argument: ON|OFF|1|0, or nullopt.
std::optional<bool> parse_bool(const std::string& text);

}  // namespace gonio::sim::detail
