// make_family and the scale (modbus_family.hpp).
#include <cmath>
#include <numbers>

#include "families.hpp"

namespace gonio::drivers::modbus {

double AxisScale::steps_per_radian() const { return steps_per_degree * 180.0 / std::numbers::pi; }

std::optional<std::string> AxisScale::validate() const {
  if (!(steps_per_degree > 0.0) || !std::isfinite(steps_per_degree))
    return "steps_per_degree must be a positive number, got " + std::to_string(steps_per_degree);
  if (!std::isfinite(home_position)) return "home_position must be finite";
  return std::nullopt;
}

std::unique_ptr<ControllerFamily> make_family(const profile::ControllerProfile& p, const AxisScale& scale) {
  if (const auto problem = profile::check_profile(p))
    throw std::invalid_argument("profile '" + p.name + "': " + problem->section +
                                (problem->key.empty() ? "" : "." + problem->key) + ": " + problem->what);
  if (p.family == "gonio-default") return make_gonio_default(p, scale);
  if (p.family == "applied-motion") return make_applied_motion(p, scale);
  throw std::invalid_argument("profile '" + p.name + "': no strategy for family '" + p.family + "'");
}

}  // namespace gonio::drivers::modbus
