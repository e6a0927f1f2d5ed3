// The families' constructors (modbus_family.hpp make_family dispatches on the profile's family).
#pragma once

#include <memory>
#include <stdexcept>
#include <string>
#include <variant>

#include "gonio/drivers/modbus_family.hpp"
#include "gonio/profile/families.hpp"

namespace gonio::drivers::modbus {

std::unique_ptr<ControllerFamily> make_gonio_default(const profile::ControllerProfile& p, const AxisScale& scale);
std::unique_ptr<ControllerFamily> make_applied_motion(const profile::ControllerProfile& p, const AxisScale& scale);

// A family's view of its profile, or std::invalid_argument naming the problem.
template <typename Map>
Map checked_map(const profile::ControllerProfile& p, profile::MapOrProblem<Map> map) {
  if (const auto* problem = std::get_if<profile::ProfileProblem>(&map))
    throw std::invalid_argument("profile '" + p.name + "': " + problem->section +
                                (problem->key.empty() ? "" : "." + problem->key) + ": " + problem->what);
  return std::get<Map>(std::move(map));
}

}  // namespace gonio::drivers::modbus
