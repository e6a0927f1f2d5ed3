// The rig's devices, built from the rig file and nothing else: goniod opens only the links,
// axes and detectors the rig file names. Identity is checked on connect; no axis position is
// trusted until the axis is homed (or, with an absolute encoder, reports itself homed).
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "gonio/drivers/axis.hpp"
#include "gonio/drivers/detector.hpp"
#include "gonio/drivers/modbus_axis.hpp"
#include "gonio/drivers/modbus_log.hpp"
#include "gonio/drivers/meters.hpp"
#include "gonio/drivers/scpi_detector.hpp"
#include "gonio/protocol/meter_profile.hpp"
#include "gonio/protocol/rig.hpp"

namespace gonio::goniod {

using drivers::Status;

// The detector driver's options from the rig file. The driver waits in wall seconds; the rig
// file's settle time is rig seconds, time_scale of them to a wall second.
drivers::ScpiDetectorOptions detector_options(const protocol::DetectorConfig& c, double time_scale);

// A meter profile (profiles/meters/<model>.toml) as the drivers take it, and one instrument's
// settings from its rig table ("[detector]" or "[monitor]") and the rest of the rig (the [sample]
// wavelength). The range settle is rig seconds, time_scale of them to a wall second.
drivers::MeterModel meter_model(const protocol::MeterProfile& profile);
drivers::MeterOptions meter_options(const protocol::DetectorConfig& c, const protocol::Rig& rig, double time_scale,
                                    const std::string& table);
// The instrument's driver: its model's dialect over its transport (nullptr for an unknown model,
// which parse_rig refuses).
std::unique_ptr<drivers::Detector> make_detector(const protocol::DetectorConfig& c, const protocol::Rig& rig,
                                                 double time_scale, const std::string& table);

// What one emergency stop did, axis by axis.
struct AxisStopResult {
  std::string axis;        // the rig file's name
  std::string controller;  // "unit 1, tcp 127.0.0.1:15020"
  bool confirmed = false;  // the controller acknowledged the stop command
  std::string error;       // when not confirmed: what failed
  double seconds = 0;      // from the request to the controller's acknowledgement (or the failure)
};
struct EstopReport {
  std::vector<AxisStopResult> axes;
  bool all_confirmed() const;
  std::string summary() const;  // "every axis stopped" or which to stop by hand
};

class Hardware {
 public:
  // Creates the drivers; connects nothing yet. time_scale: rig seconds per wall second (goniod's
  // --time-scale, above 1 only on a simulated rig); the rig file's settle times are rig seconds.
  Hardware(const protocol::Rig& rig, drivers::LogSink log, double time_scale = 1.0);

  // Connects every device, configures the axes (speed, acceleration, window, limits, backlash)
  // and checks each identity against the rig file. The error names the device and what to do.
  Status connect();
  // What the last connect found of the instruments: "detector <*IDN?>, sensor <SYST:SENS:IDN?>
  // (<notes>); monitor ..." ("" before a connect). goniod records it with the run.
  std::string instruments() const;

  // Homes every axis without an absolute encoder (all at once) and waits until homed.
  Status home_all(double timeout_seconds, const std::function<bool()>& cancelled);

  std::size_t axis_count() const { return axes_.size(); }
  drivers::Axis& axis(std::size_t k) { return *axes_[k]; }
  const protocol::AxisConfig& axis_config(std::size_t k) const { return rig_.axes[k]; }
  drivers::Detector& detector() { return *detector_; }
  drivers::Detector* monitor() { return monitor_.get(); }

  // Stops every axis at once: the axes of each link in parallel with the other links' (one thread
  // a link; on one link the stops follow each other on the wire), each attempted whatever the
  // others do, none waiting for a poll, a retry or a reconnect of the engine's (the drivers'
  // urgent path). Each result says whether its controller confirmed the stop. Every axis then
  // refuses motion (homing included) until release_emergency_stop(), which the operator's resume
  // calls. Safe from any thread while the engine moves and polls.
  EstopReport emergency_stop();
  void release_emergency_stop();

  // "sample (unit 1, tcp 127.0.0.1:15020)": for messages.
  std::string describe_axis(std::size_t k) const;
  std::string link_stats() const;
  // Retries, reconnects and failures of every Modbus link so far: a point during which this
  // grows was measured through a fault the link absorbed, and is flagged.
  std::uint64_t link_trouble() const;

 private:
  const protocol::Rig& rig_;
  std::vector<std::shared_ptr<drivers::modbus::ModbusLink>> links_;
  std::vector<std::unique_ptr<drivers::Axis>> axes_;
  std::vector<std::size_t> axis_link_;
  std::unique_ptr<drivers::Detector> detector_;
  std::unique_ptr<drivers::Detector> monitor_;
  std::optional<drivers::DetectorInfo> detector_info_, monitor_info_;
};

}  // namespace gonio::goniod
