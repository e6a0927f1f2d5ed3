// Detector trait over a line transport. Values in the instrument's unit (amperes for a picoammeter
// or photodiode amplifier, watts for an optical power meter: DetectorInfo::unit), ranges numbered
// 0 (most sensitive) upward. Each meter model is a small dialect behind this trait (meters.hpp).
#pragma once

#include <string>
#include <vector>

#include "gonio/drivers/result.hpp"

namespace gonio::drivers {

struct DetectorReading {
  double value = 0.0;  // in the instrument's unit
  int range = 0;
  bool overload = false;
};

struct DetectorInfo {
  std::string identity;        // *IDN? reply
  std::vector<double> full_scale;  // per range, in `unit`
  std::string model;           // the model's name ("keithley-6485"); empty: the reference dialect
  std::string unit = "A";      // "A" | "W" | "V"
  std::string sensor;          // the sensor head's identity where the meter has one (SYST:SENS:IDN?)
  std::string notes;           // what the connect sequence did that the operator may want to know
};

class Detector {
 public:
  virtual ~Detector() = default;
  virtual Result<DetectorInfo> configure() = 0;  // identify, reset, read the range table
  virtual Status set_range(int range) = 0;       // waits out the settle time after a change
  virtual Status set_auto_range(bool on) = 0;
  // The instrument's own integration time nearest `seconds` (NPLC, an averaging count): returns
  // the time it applies, which a model with coarse steps or limits may not make equal.
  virtual Result<double> set_integration(double seconds) = 0;
  virtual Result<DetectorReading> read() = 0;    // integrates once and reads
  // The dark reading: the reference dialect's shutter (DARK?), a Keithley's zero check; a meter
  // with neither (power meters, lock-ins) subtracts its own zero and reads 0 here.
  virtual Result<DetectorReading> read_dark() = 0;
};

// A byte stream with line framing: serial port, raw TCP or USBTMC messages.
class LineTransport {
 public:
  virtual ~LineTransport() = default;
  virtual Status write_line(const std::string& line) = 0;  // appends the terminator
  virtual Result<std::string> read_line(double timeout_seconds) = 0;  // without terminator
  virtual Status clear() { return ok_status(); }  // drop stale input (USBTMC: INITIATE_CLEAR)
  virtual std::string describe() const = 0;       // "serial /dev/pts/3", "tcp 127.0.0.1:5025"
};

}  // namespace gonio::drivers
