// A Modbus motor-controller family as a small strategy (design.md example 11): how one kind of
// controller is configured, moved to an absolute position, homed, stopped, emergency-stopped,
// read, cleared of an alarm and identified. Everything it knows of addresses, bits, codes, word
// order and units comes from its profile (profiles/*.toml); ModbusAxis does the rest for every
// family alike: settings checks, angle <-> count conversion, backlash legs, the emergency stop's
// write hold, locking. docs/adding-a-device.md says what a new family needs.
//
// Threads: ModbusAxis calls every method under its own mutex, except emergency_stop_write(),
// which must only read what the constructor set.
#pragma once

#include <chrono>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>

#include "gonio/drivers/modbus_link.hpp"
#include "gonio/drivers/modbus_profile.hpp"
#include "gonio/drivers/result.hpp"
#include "gonio/profile/controller_profile.hpp"

namespace gonio::drivers::modbus {

struct ControllerIdentity {
  std::string model;           // what the controller says it is ("GOAX-100", "applied-motion ...")
  std::uint16_t firmware = 0;  // version x100 where the map has it, else 0
  std::string firmware_text() const;  // "1.03"
};

// One unit on a link, and how messages name it: "unit 2 (tcp 127.0.0.1:15020)".
struct Wire {
  ModbusLink& link;
  int unit;
  const std::string& where;
};

// Motion settings in the controller's counts (ModbusAxis converts from the rig's radians).
struct Motion {
  double speed = 0;         // counts/s
  double acceleration = 0;  // counts/s^2, also the deceleration
  double window = 0;        // counts: in position within this
};

// The rig file's scaling of the axis.
struct AxisScale {
  double steps_per_degree = 1000.0;  // controller counts per degree
  double home_position = 0.0;        // radians: where the home switch is
  double steps_per_radian() const;
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// The emergency stop's one write, sent as the link's urgent request (function 06).
struct UrgentWrite {
  std::uint16_t address = 0;
  std::uint16_t value = 0;
};

class ControllerFamily {
 public:
  virtual ~ControllerFamily() = default;
  const profile::ControllerProfile& profile() const { return profile_; }

  // nullopt when the controller can take these settings, else what is wrong (no I/O).
  virtual std::optional<std::string> check(const Motion& motion) const = 0;
  // Checks that the controller is what the profile says (identity, scaling, word order where the
  // map can tell) before it writes anything where the map allows, then writes the settings.
  virtual Result<ControllerIdentity> configure(const Wire& wire, const Motion& motion) = 0;
  // One read: status and position (and the alarm word where there is one).
  virtual Result<DecodedStatus> read_status(const Wire& wire) = 0;
  virtual Status start_move(const Wire& wire, std::int32_t counts) = 0;  // absolute
  virtual Status home(const Wire& wire) = 0;
  virtual Status stop(const Wire& wire) = 0;         // decelerates
  virtual Status clear_alarm(const Wire& wire) = 0;  // clears latched faults or alarms
  virtual UrgentWrite emergency_stop_write() const = 0;
  // Why a move must not start, from the status just read; nullopt: it may.
  virtual std::optional<DeviceError> refuse_move(const DecodedStatus& status, const std::string& where) const = 0;
  // The angle (radians) the count 0 stands for: 0 where the controller applies its own home
  // offset (gonio-default's HOME_OFFSET); a family whose position reads a fixed count at home
  // maps that count onto the rig's home_position.
  virtual double angle_at_zero() const { return 0.0; }
  // The hook for controllers with a communication watchdog (Oriental AZ, alarm 85h trips when the
  // master stays silent): the longest a unit may go without a request, so that a caller waiting a
  // long time (an integration) can poll it; nullopt: no watchdog. No family here has one.
  virtual std::optional<std::chrono::milliseconds> keep_alive() const { return std::nullopt; }

 protected:
  explicit ControllerFamily(profile::ControllerProfile p) : profile_(std::move(p)) {}

 private:
  const profile::ControllerProfile profile_;
};

// The strategy the profile's family names, for an axis of this scale (its decoded positions are
// radians). Throws std::invalid_argument naming the profile's problem (protocol/ refuses such a
// profile when it reads it; a profile built in code that does not check out is a programmer error).
std::unique_ptr<ControllerFamily> make_family(const profile::ControllerProfile& profile, const AxisScale& scale);

}  // namespace gonio::drivers::modbus
