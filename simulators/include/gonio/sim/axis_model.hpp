// One simulated motor-controller axis on the VirtualClock: one physics model, and the register
// front end of the controller family its profile names (profiles/*.toml: gonio-default,
// applied-motion), so every family's twin moves, stalls, trips limits and reboots alike.
// Motion is a trapezoidal (or triangular) velocity profile from the current state, computed
// analytically when a command arrives, so the state at any rig time is exact and no stepping
// thread is needed:
//   accelerate at a to v_peak = min(v_max, sqrt((D + u^2 / 2a) / (1/2a + 1/2d))), cruise,
//   decelerate at d (gonio-default: d = a); rest to rest with a = d over a distance D:
//   T = D / v_max + v_max / a   when D >= v_max^2 / a,   T = 2 sqrt(D / a)   otherwise.
// Coordinates: the *physical* angle (limit and home switches sit there) and the *controller*
// angle (what its position registers mean); they differ by an origin that a reboot loses and
// homing sets. Backlash: the load follows the motor through a play of width b, engaged when
// approaching from below (load = motor moving up, load = motor + b moving down); the encoder
// reads the load. Noise: encoder_noise (rms) on every encoder read, plus following_error (rms)
// while moving; the following-error fault bit is never set by the model. Scripted axis faults
// stop the motor dead halfway through the move (stall, limit, a family alarm) or power-cycle the
// controller there (reboot).
// Thread-safe: every public method takes the axis lock.
#pragma once

#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "gonio/profile/controller_profile.hpp"
#include "gonio/sim/clock.hpp"
#include "gonio/sim/command_log.hpp"
#include "gonio/sim/faults.hpp"

namespace gonio::sim {

// The commands every family has, by meaning (each front end maps them onto its registers).
enum class ControlCode { move, home, stop, clear_faults, estop };

// Modbus exception codes of the standard (Modbus Application Protocol v1.1b3, 7); a family's
// own codes are in its profile's [exceptions].
namespace modbus_exception {
inline constexpr int illegal_function = 1;
inline constexpr int illegal_address = 2;
inline constexpr int illegal_value = 3;
inline constexpr int busy = 6;
}  // namespace modbus_exception

// The gonio-default profile compiled into the programs (profiles/gonio-default.toml).
const profile::ControllerProfile& default_controller_profile();

// Filled by gonio-sim from the rig file ([[axis]] plus [simulator]). Degrees and seconds.
struct SimAxisConfig {
  std::string name = "axis";
  int unit = 1;                     // Modbus unit id, 1..247
  double steps_per_degree = 1000.0;
  double speed = 10.0;              // deg/s: the speed at power-up
  double acceleration = 20.0;       // deg/s^2: the acceleration (and deceleration) at power-up
  double hard_min = -190.0;         // deg, physical: the limit switches
  double hard_max = 190.0;
  double home_position = 0.0;       // deg, physical: the home switch
  double home_switch_width = 0.05;  // deg: the switch reads active within +-width/2
  double backlash = 0.0;            // deg of play between motor and load
  double encoder_noise = 0.0;       // deg rms on every encoder read
  double following_error = 0.0;     // deg rms added to the encoder while moving
  double in_position_window = 0.005;  // deg: the window at power-up
  double initial_position = 0.0;    // deg, physical position at power-up
  std::uint64_t seed = 1;           // encoder and following-error noise
  // The controller the twin plays: its family's registers, word order, bits, codes and limits.
  profile::ControllerProfile profile = default_controller_profile();

  // Empty when usable, else what is wrong (naming the axis and the field).
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// A snapshot of the axis; positions noise-free.
struct SimAxisState {
  double rig_time = 0.0;
  double motor = 0.0;      // deg, physical
  double load = 0.0;       // deg, physical (what the encoder sees)
  double position = 0.0;   // deg, controller coordinates (the encoder without noise)
  double target = 0.0;     // deg, controller coordinates (the active target)
  double velocity = 0.0;   // deg/s of the motor
  bool moving = false;
  bool in_position = false;
  bool homed = false;
  bool homing = false;
  bool enabled = true;           // the motor is energised (Applied Motion ME/MD)
  std::uint32_t status = 0;      // the family's status word (gonio-default STATUS)
  std::uint32_t alarm = 0;       // the family's alarm word (Applied Motion 40001; 0 where none)
  std::uint16_t fault_code = 0;  // the family's fault-code register (gonio-default FAULT_CODE)
  std::uint16_t move_count = 0;
  double motion_start = 0.0;  // rig time the current (or last) motion was commanded
  double motion_end = 0.0;    // rig time it ends (or ended)
};

class FrontEnd;  // a family's registers on the model (simulators/src/front_end.hpp)

class SimAxis {
 public:
  // `log` and `faults` may be null; they must outlive the axis. Throws std::invalid_argument when
  // config.validate() fails or the profile does not serve its family.
  SimAxis(SimAxisConfig config, const VirtualClock& clock, CommandLog* log = nullptr,
          FaultScript* faults = nullptr);
  ~SimAxis();
  SimAxis(const SimAxis&) = delete;
  SimAxis& operator=(const SimAxis&) = delete;

  const SimAxisConfig& config() const { return config_; }
  const std::string& name() const { return config_.name; }
  int unit() const { return config_.unit; }
  const profile::ControllerProfile& profile() const { return config_.profile; }

  // Holding-register access as a Modbus request would do it: 0 on success, else the Modbus
  // exception code the family answers with (docs/devices/: gonio-default 02 outside the table or a
  // write to a read-only register, 03 an unknown CONTROL code or SPEED/ACCEL = 0, 06 a move or
  // homing while a fault is latched or homing; Applied Motion 02, 03, 11h, 12h, 13h).
  int read_registers(int address, int count, std::uint16_t* out);
  int write_registers(int address, int count, const std::uint16_t* values);
  // What the family's server accepts: function codes, and registers a request.
  bool accepts_function(int function) const { return config_.profile.accepts_function(function); }
  int max_registers() const { return config_.profile.max_registers; }
  int too_many_registers_exception() const;

  // The commands by meaning (same return codes). move_to sets the family's target first.
  int move_to(double target_deg);  // controller coordinates
  int control(ControlCode code);

  // The state now, or at a rig time not before the last command (pure: exact for tests).
  SimAxisState state();
  SimAxisState state_at(double rig_time);

  // Power-cycles the controller now (what the axis.reboot fault does mid-move).
  void reboot();

 private:
  friend class FrontEnd;
  struct Segment {  // constant acceleration from t0 for `duration`; the motor is monotone within
    double t0, p0, v0, a, duration;
  };
  enum class Pending { none, limit_low, limit_high, stall, reboot, homed, alarm };
 public:
  // The model's generic controller state, which the front ends read and change; copyable, so that
  // state_at can apply a pending event to a copy. Not for callers outside the simulator.
  struct Controller {
    double origin = 0.0;  // physical = controller + origin
    double physical_target = 0.0;
    bool homed = false, homing = false, rebooted = false;
    bool stall = false, limit_low = false, limit_high = false;  // latched until cleared
    std::vector<std::string> alarms;  // the family's alarms latched (profile alarm_bits keys)
    enum class Cause { none, stall, following_error, limit_low, limit_high, rebooted };
    Cause first_fault = Cause::none;  // the first latched since the last clear
    std::uint16_t move_count = 0;
    bool enabled = true;   // the motor is energised
    bool jogging = false;
    bool stopping = false;  // decelerating after a stop command
    std::vector<std::uint16_t> regs;  // the family's register file
    bool latched() const {
      return stall || limit_low || limit_high || !alarms.empty() || first_fault != Cause::none;
    }
  };
  // How the planner moves: deg/s, deg/s^2.
  struct Limits {
    double speed = 0.0, accel = 0.0, decel = 0.0;
  };

 private:
  void start_motion_locked(double now, double physical_target, bool homing, const Limits& limits);
  void settle_locked(double now);
  void apply_event(Controller& c, Pending event, double t) const;
  void plan_locked(double now, double physical_target, const Limits& limits);
  void cut_at_locked(double t);
  void check_limits_locked();
  void decelerate_locked(double now, double decel);
  const Segment* segment_at(double t) const;
  double motor_at(double t) const;
  double velocity_at(double t) const;
  double load_at(double t) const;
  double motion_end() const;
  SimAxisState evaluate(const Controller& c, double t) const;
  double gaussian();
  void log_locked(double t, double target_deg, const char* kind);

  SimAxisConfig config_;
  const VirtualClock& clock_;
  CommandLog* log_;
  FaultScript* faults_;
  std::unique_ptr<FrontEnd> front_;
  std::mutex mutex_;

  std::vector<Segment> segments_;   // the motion planned at t_command_
  std::vector<double> load_start_;  // the load at the start of each segment (backlash play)
  double rest_motor_ = 0.0, rest_load_ = 0.0;  // after the last segment
  double t_command_ = 0.0;
  Pending pending_ = Pending::none;
  double pending_time_ = 0.0;
  std::string pending_alarm_;  // Pending::alarm: the profile key
  Controller ctl_;
  std::uint64_t noise_state_ = 0;
};

}  // namespace gonio::sim
