// Detector trait over a line transport. Values in the detector's unit (amperes for a photodiode
// amplifier), ranges numbered 0 (most sensitive) upward.
#pragma once

#include <string>
#include <vector>

#include "gonio/drivers/result.hpp"

namespace gonio::drivers {

struct DetectorReading {
  double value = 0.0;  // amperes
  int range = 0;
  bool overload = false;
};

struct DetectorInfo {
  std::string identity;        // *IDN? reply
  std::vector<double> full_scale;  // amperes per range
};

class Detector {
 public:
  virtual ~Detector() = default;
  virtual Result<DetectorInfo> configure() = 0;  // identify, reset, read the range table
  virtual Status set_range(int range) = 0;       // waits out the settle time after a change
  virtual Status set_auto_range(bool on) = 0;
  virtual Status set_integration(double seconds) = 0;
  virtual Result<DetectorReading> read() = 0;    // integrates once and reads
  virtual Result<DetectorReading> read_dark() = 0;  // shutter closed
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
