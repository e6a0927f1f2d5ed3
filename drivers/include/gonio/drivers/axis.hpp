// Axis trait: a handful of operations plus lifecycle (design.md, example 1). Angles in radians.
#pragma once

#include <cstdint>
#include <optional>

#include "gonio/drivers/result.hpp"

namespace gonio::drivers {

struct AxisFaults {
  bool stall = false;
  bool following_error = false;
  bool limit = false;          // a hard limit switch is active
  bool communication = false;  // the controller cannot be reached or answers garbage
  bool any() const { return stall || following_error || limit || communication; }
};

struct AxisState {
  double position = 0.0;  // encoder read-back, radians
  bool moving = false;
  bool in_position = false;
  bool homed = false;
  AxisFaults faults;
  // Legs commanded since the driver was made (a backlash take-up and its final approach count
  // apart): a caller timing its polls sees from a change that a new leg started in this poll.
  std::uint32_t legs_started = 0;
  // The controller's own hardware stop input (its E-stop / safe-torque-off terminal) is active.
  // Empty where the controller family does not report that input (gonio-default has no such
  // STATUS bit); a family that does fills it on every poll.
  std::optional<bool> stop_input;
};

struct AxisSettings {
  double speed = 0.0;         // rad/s
  double acceleration = 0.0;  // rad/s^2
  double soft_min = 0.0, soft_max = 0.0;  // radians; move_to refuses targets outside
  double backlash = 0.0;      // radians of take-up travel past the target
  int backlash_side = +1;     // approach every target from below (+1: moving up) or above (-1)
  double in_position_window = 0.0;  // radians
  // move_to refuses (ErrorKind::not_homed, retryable) while the controller reports itself not
  // homed: goniod sets it, so a power-cycled controller never moves before it is homed again.
  bool require_homed = false;
};

class Axis {
 public:
  virtual ~Axis() = default;
  virtual Status configure(const AxisSettings& settings) = 0;
  virtual Status home() = 0;                   // starts homing; poll until homed
  virtual Status move_to(double target) = 0;   // starts a move (with backlash take-up)
  virtual Status stop() = 0;                   // decelerates at once
  virtual Result<AxisState> poll() = 0;

  // Emergency stop: immediate, no ramp; safe from any thread while moves and polls run, and never
  // waits for them. Ok only when the controller confirmed the stop; otherwise the error names the
  // axis and why, so the operator can stop it by hand. The axis then refuses move_to and home
  // (and commands nothing else) until release_emergency_stop(), the operator's resume.
  virtual Status emergency_stop() = 0;
  // emergency_stop()'s first step alone, for a caller that stops several axes: from now on the
  // axis refuses move_to and home and its link holds the axis's pending writes, before any stop
  // frame goes out, so that no axis starts a move while another axis's stop is on the wire.
  virtual void hold_for_emergency_stop() = 0;
  virtual void release_emergency_stop() = 0;
  virtual Status clear_faults() = 0;          // clears latched faults (stall, limit, reboot)
};

}  // namespace gonio::drivers
