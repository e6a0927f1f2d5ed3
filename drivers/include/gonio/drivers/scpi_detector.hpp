// SCPI-style detector driver (docs/detector-protocol.md) over any LineTransport: serial, raw TCP or
// USBTMC. One command set on every transport; replies to READ?/DARK? are "value,range,overload".
#pragma once

#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "gonio/drivers/detector.hpp"

namespace gonio::drivers {

struct ScpiDetectorOptions {
  std::string identity_prefix;  // *IDN? must start with this (rig: [detector].identity)
  double range_settle = 0.05;   // seconds waited after every range change, auto-range included
  double timeout = 2.0;         // seconds per query, on top of the integration time of a reading
  int max_auto_range_steps = 8; // re-reads after auto-range changes before giving up
  bool reset_on_configure = true;  // send *RST before identifying
  std::string unit = "A";          // the unit its readings are in (rig: [detector] unit)

  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// Strict parse of a READ?/DARK? reply "value,range,overload": value a finite decimal number,
// range an integer in [0, range_count), overload 0 or 1; nothing else (no blanks, no control
// bytes, exactly three fields). A bad reply is ErrorKind::protocol (retryable) quoting it.
Result<DetectorReading> parse_reading(std::string_view reply, std::size_t range_count);

// Strict parse of a RANGE:LIST? reply: comma-separated positive, increasing full scales.
Result<std::vector<double>> parse_range_list(std::string_view reply);

class ScpiDetector final : public Detector {
 public:
  ScpiDetector(std::unique_ptr<LineTransport> transport, ScpiDetectorOptions options);

  Result<DetectorInfo> configure() override;
  Status set_range(int range) override;
  Status set_auto_range(bool on) override;
  Result<double> set_integration(double seconds) override;
  Result<DetectorReading> read() override;
  Result<DetectorReading> read_dark() override;

  // One query and its reply (without terminator); timeout/protocol errors drop stale input.
  Result<std::string> query(const std::string& command, double timeout_seconds);
  // One command without a reply.
  Status send(const std::string& command);

  const DetectorInfo& info() const { return info_; }
  int range() const { return range_; }
  double integration() const { return integration_; }
  LineTransport& transport() { return *transport_; }

 private:
  Result<DetectorReading> reading(const char* command);
  Status ensure_configured();
  Status apply_range(int range);
  Status check_errors(const std::string& after);
  void note(const DeviceError& error);

  std::unique_ptr<LineTransport> transport_;
  ScpiDetectorOptions options_;
  DetectorInfo info_;
  bool configured_ = false;
  int range_ = -1;
  bool auto_range_ = false;
  double integration_ = 0.1;
  // What the caller asked for, re-applied after a reconnect (the device may have power-cycled).
  std::optional<int> wanted_range_;
  std::optional<bool> wanted_auto_;
  std::optional<double> wanted_integration_;
};

}  // namespace gonio::drivers
