// Point acquisition: everything between "the next point's axis targets" and "its detector
// reading": connecting and homing when the positions are not trusted, moving the axes together,
// polling them to in-position on a schedule timed by their trapezoids, settling, and reading the
// detector (repeats on one range). No store, no reduction: the run (run.hpp) does those.
#pragma once

#include <cmath>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>
#include <vector>

#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/reduction.hpp"
#include "gonio/protocol/rig.hpp"
#include "acquisition_options.hpp"
#include "hardware.hpp"
#include "run_control.hpp"

namespace gonio::goniod {

// What goniod is doing with the rig, for GET /v1/status.
enum class Activity { idle, connecting, homing, running, paused, suspended };
const char* to_string(Activity a);

class PointAcquisition {
 public:
  // `activity` is told when connecting and homing start; `note` records device events (connected,
  // homing) on the run's event log.
  PointAcquisition(const protocol::Rig& rig, Hardware& hardware, RunControl& control, AcquisitionOptions options,
                   std::function<void(Activity)> activity,
                   std::function<void(std::int64_t run_id, const std::string& message)> note);

  // Connects and configures every device, then homes, as far as they are not trusted.
  drivers::Status prepare(std::int64_t run_id);
  // Starts a move of every axis that is not resting on its target already; the move is waited for
  // by wait_in_position, so the previous point's commit runs while the axes travel.
  drivers::Status start_move(const analysis::AxisAngles& target);
  // Polls until every axis is in position (interruptible); the largest position error (radians)
  // and the encoder read-back of every axis (degrees, JSON by axis name).
  drivers::Status wait_in_position(const analysis::AxisAngles& target, double& position_error,
                                   std::string& readback_json);
  // Mean, spread and range of `repeats` readings on one range (an auto-range step restarts them).
  drivers::Result<analysis::Reading> read(drivers::Detector& d, int repeats, bool dark,
                                          const protocol::DetectorConfig& config, int& range);
  // After this error, what is no longer trusted: a dropped link or a controller that lost its
  // homing (power cycle?) is connected, configured and homed again before it moves.
  void distrust(const drivers::DeviceError& error);
  // The axes' last seen state is not trusted for a new run (nothing is skipped as at rest).
  void forget_motion();
  void lose_homing() { homed_ = false; }  // after an emergency stop: re-home before moving
  void stop_all();                         // decelerate every axis (abort)

  double poll_period() const;  // rig seconds between the polls near a leg's end (the estimate's lag)
  std::uint64_t link_trouble() const { return hardware_.link_trouble(); }
  bool trusted() const { return connected_ && homed_; }

 private:
  double next_poll_delay() const;

  const protocol::Rig& rig_;
  Hardware& hardware_;
  RunControl& control_;
  AcquisitionOptions options_;
  std::function<void(Activity)> activity_;
  std::function<void(std::int64_t, const std::string&)> note_;
  bool connected_ = false;
  bool homed_ = false;
  // The move under way, axis by axis, to time the polls by its trapezoids.
  struct AxisMotion {
    std::vector<double> legs;             // seconds of each leg (plan.hpp axis_leg_times)
    std::size_t leg = 0;                  // the leg under way
    double leg_started = 0;               // rig time it was commanded
    std::optional<std::uint32_t> seen;    // the driver's legs_started at the last poll
    double position = std::nan("");       // last polled position, radians (NaN: not known)
    bool at_rest = false;  // in position at the end of the last move, and nothing since doubts it
  };
  std::vector<AxisMotion> motion_;
};

}  // namespace gonio::goniod
