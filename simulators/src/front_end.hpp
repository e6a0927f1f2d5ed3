// A controller family's register front end on the one axis model (axis_model.hpp): the
// registers, status and alarm words, commands and exception codes of one family, read from the
// axis's profile (profile/families.hpp), acting on the model through the operations below. A
// front end keeps no state of its own: everything it remembers is in SimAxis::Controller (its
// register file included), which the model copies to look ahead. Every call comes with the
// axis lock held.
#pragma once

#include <cstdint>
#include <memory>
#include <string_view>

#include "gonio/sim/axis_model.hpp"

namespace gonio::sim {

class FrontEnd {
 public:
  virtual ~FrontEnd() = default;
  // The front end of config.profile's family; throws std::invalid_argument naming the problem.
  static std::unique_ptr<FrontEnd> make(const SimAxisConfig& config);

  virtual std::size_t register_count() const = 0;  // size of Controller::regs
  // The registers at power-up, `counts` the position the controller reads.
  virtual void power_up(SimAxis::Controller& c) const = 0;
  virtual SimAxis::Limits limits(const SimAxis::Controller& c) const = 0;
  virtual double window(const SimAxis::Controller& c) const = 0;       // deg
  virtual double home_reading(const SimAxis::Controller& c) const = 0;  // controller deg at home, after homing
  virtual void homed(SimAxis::Controller& c) const { (void)c; }          // registers when homing ends
  virtual void faulted(SimAxis::Controller& c) const { (void)c; }        // after a stall, limit or alarm latched
  // The family's words (status, alarm, fault code) and in-position rule on a snapshot.
  virtual void decorate(const SimAxis::Controller& c, SimAxisState& s) const = 0;
  virtual int read(SimAxis& a, double now, int address, int count, std::uint16_t* out) = 0;
  virtual int write(SimAxis& a, double now, int address, int count, const std::uint16_t* values) = 0;
  virtual int control(SimAxis& a, double now, ControlCode code) = 0;
  virtual int move_to(SimAxis& a, double now, double target_deg) = 0;
  virtual int too_many_registers() const = 0;
  // A scripted alarm (axis.alarm) the family's profile names; whether it cuts the motor's power.
  virtual bool knows_alarm(std::string_view key) const = 0;
  virtual bool alarm_disables(std::string_view key) const = 0;

 protected:
  // The model's operations (SimAxis's friend). Positions in controller degrees.
  static SimAxis::Controller& ctl(SimAxis& a) { return a.ctl_; }
  static const SimAxisConfig& config(const SimAxis& a) { return a.config_; }
  static SimAxisState evaluate(SimAxis& a, const SimAxis::Controller& c, double t) { return a.evaluate(c, t); }
  // A move to `target` (counted in move_count, logged "move", scripted faults fire on it).
  static void begin_move(SimAxis& a, double now, double target, const SimAxis::Limits& limits, const char* kind = "move");
  // Homing to the home switch, logged "home" with `logged_target`.
  static void begin_home(SimAxis& a, double now, double logged_target, const SimAxis::Limits& limits);
  static void decelerate(SimAxis& a, double now, double decel);  // logged "stop"
  static void halt(SimAxis& a, double now, const char* kind = "estop");  // stops dead
  static void clear_faults(SimAxis& a);  // latched faults, alarms and the rebooted flag
  static double encoder_reading(SimAxis& a, const SimAxisState& s);  // controller deg, with noise
  static double motor_now(SimAxis& a, double now) { return a.motor_at(now); }
  // Sets the origin so that the load reads `position` (controller deg) now.
  static void set_position(SimAxis& a, double now, double position);
  static void log(SimAxis& a, double t, double target, const char* kind) { a.log_locked(t, target, kind); }
};

}  // namespace gonio::sim
