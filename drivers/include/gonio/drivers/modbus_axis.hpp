// The Modbus axis driver: one motor-controller unit on a shared ModbusLink, register profile
// `gonio-default` by default (docs/register-map.md). Backlash take-up: every target is approached
// from the configured side; a move that would arrive from the other side goes first to
// target - side * backlash (clamped inside the soft limits), then to the target.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>

#include "gonio/drivers/axis.hpp"
#include "gonio/drivers/modbus_link.hpp"
#include "gonio/drivers/modbus_profile.hpp"

namespace gonio::drivers::modbus {

struct ControllerIdentity {
  std::string model;          // IDENT, e.g. "GOAX-100"
  std::uint16_t firmware = 0; // FIRMWARE, version x100
  std::string firmware_text() const;  // "1.03"
};

// The legs of one move, in steps (pure; see plan_move).
struct MovePlan {
  std::optional<std::int32_t> take_up;  // first leg, when the move would arrive from the wrong side
  std::int32_t target = 0;              // final leg
};

class ModbusAxis final : public Axis {
 public:
  ModbusAxis(std::shared_ptr<ModbusLink> link, int unit, RegisterProfile profile = {});

  // Writes SPEED, ACCEL and WINDOW, reads IDENT and FIRMWARE and checks the model against the
  // profile's expected_model. Settings are validated first (invalid_argument, nothing sent).
  Status configure(const AxisSettings& settings) override;
  Status home() override;                  // CONTROL = 2
  Status move_to(double target) override;  // reads the position, then TARGET + CONTROL = 1
  Status stop() override;                  // CONTROL = 3 (decelerate); abandons a take-up
  Result<AxisState> poll() override;       // one read of STATUS..POSITION; drives the legs

  // CONTROL = 5 (immediate, no ramp) as the link's urgent request, after holding the unit's
  // writes on the link: it pre-empts this and every other axis's requests on the link and never
  // waits for this axis's mutex, a poll, a retry, a backoff or a reconnect. Ok only when the
  // controller's reply confirmed it; otherwise the error names the unit and link and says to stop
  // the axis by hand. The axis then refuses move_to and home, and the link refuses every other
  // write to the unit (a backlash leg, a move racing on another thread), until
  // release_emergency_stop(); reads (poll) stay allowed.
  Status emergency_stop() override;
  void release_emergency_stop() override;
  Status clear_faults() override;  // CONTROL = 4: also clears the rebooted bit

  // Valid after a successful configure().
  const std::optional<ControllerIdentity>& identity() const { return identity_; }
  Result<ControllerIdentity> read_identity();

  // The last decoded poll (communication fault set after a failed poll).
  const DecodedStatus& last_status() const { return last_; }
  const AxisSettings& settings() const { return settings_; }
  int unit() const { return unit_; }
  bool move_in_progress() const {
    std::lock_guard lock(mutex_);
    return !estopped_.load() && leg_ != Leg::idle;
  }

  // Pure backlash planning in steps. `from` is where the axis is now; soft limits are given in
  // steps already rounded inward. side = +1: arrive moving up (from below); -1: moving down.
  static MovePlan plan_move(std::int32_t from, std::int32_t target, std::int32_t backlash,
                            int side, std::int32_t soft_min, std::int32_t soft_max);

  // Settings check without I/O: empty when valid, otherwise what is wrong.
  static std::optional<std::string> validate(const AxisSettings& settings, const RegisterProfile& profile);

 private:
  enum class Leg { idle, take_up, final };
  Status command(ControlCode code, const char* what);
  Status start_leg(std::int32_t steps);
  DeviceError estop_refusal(const char* what) const;
  std::string where() const;  // "unit 2 (tcp 127.0.0.1:15020)"

  const std::shared_ptr<ModbusLink> link_;
  const int unit_;
  const RegisterProfile profile_;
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
