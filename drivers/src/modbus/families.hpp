// The families' constructors (modbus_family.hpp make_family dispatches on the profile's family).
#pragma once

#include <cmath>
#include <cstdint>
#include <cstdio>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <variant>

#include "gonio/drivers/modbus_family.hpp"
#include "gonio/profile/families.hpp"

namespace gonio::drivers::modbus {

// Helpers of the axis driver and every family (this folder only).
inline DeviceError make_error(ErrorKind kind, std::string message) {
  DeviceError e;
  e.kind = kind;
  e.message = std::move(message);
  return e;
}

// Round to the nearest whole number and check it fits in [lo, hi]; nullopt when it does not.
inline std::optional<std::int64_t> whole(double value, double lo, double hi) {
  if (!std::isfinite(value)) return std::nullopt;
  const double r = std::round(value);
  if (r < lo || r > hi) return std::nullopt;
  return static_cast<std::int64_t>(r);
}

inline std::string number(double value) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.6g", value);
  return buffer;
}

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
