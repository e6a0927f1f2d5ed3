// The Modbus axis driver: one motor-controller unit on a shared ModbusLink, speaking the family
// its profile names (modbus_family.hpp; profiles/*.toml). Backlash take-up: every target is
// approached from the configured side; a move that would arrive from the other side goes first to
// target - side * backlash (clamped inside the soft limits), then to the target.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "gonio/drivers/axis.hpp"
#include "gonio/drivers/modbus_family.hpp"
#include "gonio/drivers/modbus_link.hpp"
#include "gonio/drivers/modbus_profile.hpp"
#include "gonio/profile/controller_profile.hpp"

namespace gonio::drivers::modbus {

// The legs of one move, in steps (pure; see plan_move).
struct MovePlan {
  std::optional<std::int32_t> take_up;  // first leg, when the move would arrive from the wrong side
  std::int32_t target = 0;              // final leg
};

class ModbusAxis final : public Axis {
 public:
  // Throws std::invalid_argument when the profile does not serve its family or the scale is bad
  // (protocol/ refuses both when it reads the rig file).
  ModbusAxis(std::shared_ptr<ModbusLink> link, int unit, const profile::ControllerProfile& profile,
             AxisScale scale = {});

  // Checks the settings (invalid_argument, nothing sent), then the family's configure: it checks
  // the controller's identity against the profile and writes speed, acceleration and window.
  Status configure(const AxisSettings& settings) override;
  Status home() override;
  Status move_to(double target) override;  // reads the status, then starts the first leg
  Status stop() override;                  // decelerates; abandons a take-up
  // One read of status and position; drives the legs. An alarm the controller reports (Applied
  // Motion's alarm word) is a device_fault naming it (retryable unless the profile calls it fatal).
  Result<AxisState> poll() override;

  // The family's emergency-stop write (gonio-default CONTROL = 5, Applied Motion SK) as the link's
  // urgent request, after holding the unit's writes on the link: it pre-empts this and every other
  // axis's requests on the link and never waits for this axis's mutex, a poll, a retry, a backoff
  // or a reconnect. Ok only when the controller's reply confirmed it; otherwise the error names the
  // unit and link and says to stop the axis by hand. The axis then refuses move_to and home, and
  // the link refuses every other write to the unit (a backlash leg, a move racing on another
  // thread), until release_emergency_stop(); reads (poll) stay allowed.
  void hold_for_emergency_stop() override;
  Status emergency_stop() override;
  void release_emergency_stop() override;
  Status clear_faults() override;  // the family's fault or alarm reset (also a reboot's flag)

  // Valid after a successful configure().
  const std::optional<ControllerIdentity>& identity() const { return identity_; }

  // The last decoded poll (communication fault set after a failed poll).
  const DecodedStatus& last_status() const { return last_; }
  const AxisSettings& settings() const { return settings_; }
  const profile::ControllerProfile& profile() const { return family_->profile(); }
  const AxisScale& scale() const { return scale_; }
  int unit() const { return unit_; }
  bool move_in_progress() const {
    std::lock_guard lock(mutex_);
    return !estopped_.load() && leg_ != Leg::idle;
  }
  // The family's keep-alive hook (modbus_family.hpp): nullopt, no watchdog to feed.
  std::optional<std::chrono::milliseconds> keep_alive() const { return family_->keep_alive(); }

  // Pure backlash planning in steps. `from` is where the axis is now; soft limits are given in
  // steps already rounded inward. side = +1: arrive moving up (from below); -1: moving down.
  static MovePlan plan_move(std::int32_t from, std::int32_t target, std::int32_t backlash,
                            int side, std::int32_t soft_min, std::int32_t soft_max);

  // Settings check without I/O: empty when valid, otherwise what is wrong.
  std::optional<std::string> validate(const AxisSettings& settings) const;

 private:
  enum class Leg { idle, take_up, final };
  Status start_leg(std::int32_t steps);
  Result<DecodedStatus> read_status();
  DeviceError estop_refusal(const char* what) const;
  std::string where() const;  // "unit 2 (tcp 127.0.0.1:15020)"
  Wire wire() const { return {*link_, unit_, where_}; }
  std::int32_t counts_of(double angle) const;  // rounded, clamped to the 32-bit range

  const std::shared_ptr<ModbusLink> link_;
  const int unit_;
  const AxisScale scale_;
  const std::string where_;
  // Guarded by mutex_ (its emergency_stop_write() is read without it: it is immutable).
  const std::unique_ptr<ControllerFamily> family_;
  const double steps_per_radian_;
  const double angle_at_zero_;  // radians at count 0 (family_->angle_at_zero)
  // Set by emergency_stop (any thread, no lock), cleared by release_emergency_stop.
  std::atomic<bool> estopped_{false};
  // Guards what follows: the run engine configures, moves and polls on its own thread, holding
  // this across its link I/O; emergency_stop never takes it (every leg is void once estopped_ is
  // set: poll and move_to read it, and the link's write hold refuses a leg already under way).
  mutable std::mutex mutex_;
  AxisSettings settings_;
  bool configured_ = false;
  std::optional<ControllerIdentity> identity_;
  DecodedStatus last_;
  Leg leg_ = Leg::idle;
  std::uint32_t legs_started_ = 0;
  std::int32_t final_target_ = 0;
  std::int32_t soft_min_steps_ = 0, soft_max_steps_ = 0, backlash_steps_ = 0;
};

}  // namespace gonio::drivers::modbus
