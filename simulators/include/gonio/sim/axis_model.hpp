// One simulated motor controller axis (docs/register-map.md, profile gonio-default) on the
// VirtualClock. Motion is a trapezoidal (or triangular) velocity profile from the current state,
// computed analytically when a command arrives, so the state at any rig time is exact and no
// stepping thread is needed:
//   accelerate at a to v_peak = min(v_max, sqrt((2 a D + v0^2) / 2)), cruise, decelerate at a;
//   rest to rest over a distance D: T = D / v_max + v_max / a   when D >= v_max^2 / a,
//                                   T = 2 sqrt(D / a)            otherwise (triangular).
// Coordinates: the *physical* angle (limit and home switches sit there) and the *controller*
// angle (what TARGET/POSITION mean); they differ by an origin that a reboot loses and homing sets.
// Backlash: the load follows the motor through a play of width b, engaged when approaching from
// below (load = motor moving up, load = motor + b moving down); the encoder reads the load.
// Noise: encoder_noise (rms) on every POSITION read, plus following_error (rms) while moving; the
// following-error fault bit is never set by the model. Scripted axis faults stop the motor dead
// halfway through the move (stall, limit) or power-cycle the controller there (reboot).
// Thread-safe: every public method takes the axis lock.
#pragma once

#include <optional>

#include <cstdint>
#include <mutex>
#include <string>
#include <vector>

#include "gonio/sim/clock.hpp"
#include "gonio/sim/command_log.hpp"
#include "gonio/sim/faults.hpp"

namespace gonio::sim {

// Register addresses of profile gonio-default (0-based, as on the wire).
namespace reg {
inline constexpr int control = 0;
inline constexpr int status = 1;
inline constexpr int target = 2;       // i32, 2 registers
inline constexpr int position = 4;     // i32
inline constexpr int speed = 6;        // u32 steps/s
inline constexpr int accel = 8;        // u32 steps/s^2
inline constexpr int home_offset = 10; // i32
inline constexpr int window = 12;      // u16 steps
inline constexpr int fault_code = 13;
inline constexpr int move_count = 14;
inline constexpr int ident = 100;      // 4 registers, "GOAX-100"
inline constexpr int firmware = 104;
inline constexpr int main_count = 15;  // registers 0..14
inline constexpr int ident_count = 5;  // registers 100..104
}  // namespace reg

namespace status_bit {
inline constexpr std::uint16_t moving = 1u << 0;
inline constexpr std::uint16_t in_position = 1u << 1;
inline constexpr std::uint16_t homed = 1u << 2;
inline constexpr std::uint16_t stall = 1u << 3;
inline constexpr std::uint16_t following_error = 1u << 4;
inline constexpr std::uint16_t limit_low = 1u << 5;
inline constexpr std::uint16_t limit_high = 1u << 6;
inline constexpr std::uint16_t home_switch = 1u << 7;
inline constexpr std::uint16_t fault_latched = 1u << 8;
inline constexpr std::uint16_t rebooted = 1u << 9;
}  // namespace status_bit

enum class ControlCode : std::uint16_t { move = 1, home = 2, stop = 3, clear_faults = 4, estop = 5 };
enum class AxisFaultCode : std::uint16_t {
  none = 0, stall = 1, following_error = 2, limit_low = 3, limit_high = 4, rebooted = 5 };

// Modbus exception codes the register logic returns (0: success).
namespace modbus_exception {
inline constexpr int illegal_function = 1;
inline constexpr int illegal_address = 2;
inline constexpr int illegal_value = 3;
inline constexpr int busy = 6;
}  // namespace modbus_exception

// Filled by gonio-sim from the rig file ([[axis]] plus [simulator]). Degrees and seconds.
struct SimAxisConfig {
  std::string name = "axis";
  int unit = 1;                     // Modbus unit id, 1..247
  double steps_per_degree = 1000.0;
  double speed = 10.0;              // deg/s: SPEED at power-up
  double acceleration = 20.0;       // deg/s^2: ACCEL at power-up
  double hard_min = -190.0;         // deg, physical: the limit switches
  double hard_max = 190.0;
  double home_position = 0.0;       // deg, physical: the home switch
  double home_switch_width = 0.05;  // deg: the switch reads active within +-width/2
  double backlash = 0.0;            // deg of play between motor and load
  double encoder_noise = 0.0;       // deg rms on every POSITION read
  double following_error = 0.0;     // deg rms added to POSITION while moving
  double in_position_window = 0.005;  // deg: WINDOW at power-up
  double initial_position = 0.0;    // deg, physical position at power-up
  bool high_word_first = true;      // profile word_order "high_first" (false: "low_first")
  std::uint64_t seed = 1;           // encoder and following-error noise

  // Empty when usable, else what is wrong (naming the axis and the field).
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// A snapshot of the axis; positions noise-free.
struct SimAxisState {
  double rig_time = 0.0;
  double motor = 0.0;      // deg, physical
  double load = 0.0;       // deg, physical (what the encoder sees)
  double position = 0.0;   // deg, controller coordinates (POSITION without noise)
  double target = 0.0;     // deg, controller coordinates (the active target)
  double velocity = 0.0;   // deg/s of the motor
  bool moving = false;
  bool in_position = false;
  bool homed = false;
  bool homing = false;
  std::uint16_t status = 0;      // STATUS register
  std::uint16_t fault_code = 0;  // FAULT_CODE register
  std::uint16_t move_count = 0;
  double motion_start = 0.0;  // rig time the current (or last) motion was commanded
  double motion_end = 0.0;    // rig time it ends (or ended)
};

class SimAxis {
 public:
  // `log` and `faults` may be null; they must outlive the axis. Throws std::invalid_argument when
  // config.validate() fails.
  SimAxis(SimAxisConfig config, const VirtualClock& clock, CommandLog* log = nullptr,
          FaultScript* faults = nullptr);
  SimAxis(const SimAxis&) = delete;
  SimAxis& operator=(const SimAxis&) = delete;

  const SimAxisConfig& config() const { return config_; }
  const std::string& name() const { return config_.name; }
  int unit() const { return config_.unit; }

  // Holding-register access as a Modbus request would do it: 0 on success, else the Modbus
  // exception code (02 outside the table or a write to a read-only register, 03 an unknown
  // CONTROL code or SPEED/ACCEL = 0, 06 a move or homing while a fault is latched or homing).
  // A read of CONTROL returns 0.
  int read_registers(int address, int count, std::uint16_t* out);
  int write_registers(int address, int count, const std::uint16_t* values);

  // The commands behind CONTROL (same return codes). move_to sets TARGET first.
  int move_to(double target_deg);  // controller coordinates
  int control(ControlCode code);

  // The state now, or at a rig time not before the last command (pure: exact for tests).
  SimAxisState state();
  SimAxisState state_at(double rig_time);

  // Power-cycles the controller now (what the axis.reboot fault does mid-move).
  void reboot();

 private:
  struct Segment {  // constant acceleration from t0 for `duration`; the motor is monotone within
    double t0, p0, v0, a, duration;
  };
  enum class Pending { none, limit_low, limit_high, stall, reboot, homed };
  // Everything a pending end-of-motion event changes (so state_at can apply it to a copy).
  struct Controller {
    double origin = 0.0;  // physical = controller + origin
    double physical_target = 0.0;
    bool homed = false, homing = false, rebooted = false;
    std::uint16_t latched = 0;  // stall / following-error / limit bits, until CONTROL = 4
    std::uint16_t fault_code = 0;
    std::uint16_t move_count = 0;
    std::uint16_t regs[reg::main_count] = {};  // TARGET, SPEED, ACCEL, HOME_OFFSET, WINDOW words
  };

  int command_locked(ControlCode code, double now);
  void start_motion_locked(double now, double physical_target, bool homing);
  void settle_locked(double now);
  void apply_event(Controller& c, Pending event, double t) const;
  void plan_locked(double now, double physical_target);
  void cut_at_locked(double t);
  void check_limits_locked();
  const Segment* segment_at(double t) const;
  double motor_at(double t) const;
  double velocity_at(double t) const;
  double load_at(double t) const;
  double motion_end() const;
  SimAxisState evaluate(const Controller& c, double t) const;
  std::uint32_t get32(const Controller& c, int address) const;
  void set32(Controller& c, int address, std::uint32_t value) const;
  void power_up_registers(Controller& c, double load) const;
  double gaussian();
  void log_locked(double t, double target_deg, const char* kind);

  SimAxisConfig config_;
  const VirtualClock& clock_;
  CommandLog* log_;
  FaultScript* faults_;
  std::mutex mutex_;

  std::vector<Segment> segments_;   // the motion planned at t_command_
  std::vector<double> load_start_;  // the load at the start of each segment (backlash play)
  double rest_motor_ = 0.0, rest_load_ = 0.0;  // after the last segment
  double t_command_ = 0.0;
  Pending pending_ = Pending::none;
  double pending_time_ = 0.0;
  Controller ctl_;
  std::uint64_t noise_state_ = 0;
};

}  // namespace gonio::sim
