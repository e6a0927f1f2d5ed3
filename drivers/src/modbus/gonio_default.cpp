// Family gonio-default (docs/devices/gonio-default.md): the reference controller. Moves by TARGET
// then CONTROL = move, status and position in one read, identity in IDENT and FIRMWARE. The
// smallest complete family: docs/adding-a-device.md walks through it.
#include <cmath>
#include <cstdio>
#include <stdexcept>

#include "families.hpp"

namespace gonio::drivers::modbus {
namespace {

class GonioDefault final : public ControllerFamily {
 public:
  GonioDefault(const profile::ControllerProfile& p, profile::GonioDefaultMap map, double steps_per_radian)
      : ControllerFamily(p), map_(std::move(map)), steps_per_radian_(steps_per_radian) {}

  std::optional<std::string> check(const Motion& m) const override {
    if (!whole(m.speed, 1, 4294967295.0))
      return "speed must be positive and at most 2^32-1 steps/s, got " + number(m.speed) + " steps/s";
    if (!whole(m.acceleration, 1, 4294967295.0))
      return "acceleration must be positive and at most 2^32-1 steps/s^2, got " + number(m.acceleration) + " steps/s^2";
    if (!whole(m.window, 0, 65535))
      return "in_position_window must be 0..65535 steps (the WINDOW register), got " + number(m.window) + " steps";
    return std::nullopt;
  }

  Result<ControllerIdentity> configure(const Wire& w, const Motion& m) override {
    const auto speed = static_cast<std::uint32_t>(*whole(m.speed, 1, 4294967295.0));
    const auto accel = static_cast<std::uint32_t>(*whole(m.acceleration, 1, 4294967295.0));
    const auto window = static_cast<std::uint16_t>(*whole(m.window, 0, 65535));
    // The writes come first, as they always did: the map cannot tell its controller before a read
    // of IDENT, and a controller of another family refuses them (docs/devices/gonio-default.md).
    const auto speed_words = encode_u32(speed, map_.word_order);
    if (auto st = w.link.write_registers(w.unit, map_.speed, speed_words); !st) return refused(st.error(), w);
    const auto accel_words = encode_u32(accel, map_.word_order);
    if (auto st = w.link.write_registers(w.unit, map_.acceleration, accel_words); !st) return refused(st.error(), w);
    if (auto st = w.link.write_register(w.unit, map_.window, window); !st) return refused(st.error(), w);

    auto ident = w.link.read_registers(w.unit, map_.ident, map_.ident_registers);
    if (!ident) return ident.error();
    auto firmware = w.link.read_registers(w.unit, map_.firmware, 1);
    if (!firmware) return firmware.error();
    ControllerIdentity id;
    id.model = decode_ascii(*ident);
    id.firmware = (*firmware)[0];
    if (!map_.model.empty() && id.model != map_.model) {
      return make_error(ErrorKind::protocol,
                        w.where + " identifies as '" + id.model + "', profile '" + profile().name + "' expects '" +
                            map_.model + "': check the unit id, the endpoint and the axis's profile");
    }
    return id;
  }

  Result<DecodedStatus> read_status(const Wire& w) override {
    auto block = w.link.read_registers(w.unit, map_.poll_block_start(), map_.poll_block_count());
    if (!block) return block.error();
    return decode_poll_block(*block, map_, steps_per_radian_);
  }

  Status start_move(const Wire& w, std::int32_t counts) override {
    const auto words = encode_i32(counts, map_.word_order);
    if (auto st = w.link.write_registers(w.unit, map_.target, words); !st) return st;
    return command(w, map_.code.move, "move");
  }
  Status home(const Wire& w) override { return command(w, map_.code.home, "home"); }
  Status stop(const Wire& w) override { return command(w, map_.code.stop, "stop"); }
  Status clear_alarm(const Wire& w) override { return command(w, map_.code.clear_faults, "clear faults"); }
  UrgentWrite emergency_stop_write() const override { return {map_.control, map_.code.emergency_stop}; }

  std::optional<DeviceError> refuse_move(const DecodedStatus& d, const std::string& where) const override {
    if (!d.fault_latched) return std::nullopt;
    return make_error(ErrorKind::device_fault,
                      "move_to on " + where + ": the controller has a latched fault; clear it (clear_faults) first");
  }

 private:
  Status command(const Wire& w, std::uint16_t code, const char* what) {
    auto st = w.link.write_register(w.unit, map_.control, code);
    if (!st) {
      DeviceError e = st.error();
      e.message = std::string(what) + " on " + w.where + ": " + e.message;
      return e;
    }
    return ok_status();
  }
  // A write the controller refused as an illegal address is a controller of another map.
  DeviceError refused(DeviceError e, const Wire& w) const {
    if (e.kind == ErrorKind::exception && (e.native_code == 2 || e.native_code == 0x12))
      e.message += " (" + w.where + " does not take profile '" + profile().name +
                   "''s registers: check the axis's profile and unit id)";
    return e;
  }

  const profile::GonioDefaultMap map_;
  const double steps_per_radian_;
};

}  // namespace

std::unique_ptr<ControllerFamily> make_gonio_default(const profile::ControllerProfile& p, const AxisScale& scale) {
  return std::make_unique<GonioDefault>(p, checked_map(p, profile::gonio_default_map(p)), scale.steps_per_radian());
}

}  // namespace gonio::drivers::modbus
