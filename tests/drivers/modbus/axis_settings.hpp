// The axis settings the Modbus driver tests run with: an arm of the example rig (30 deg/s,
// 60 deg/s^2, soft limits +-185 deg, 0.02 deg backlash taken from below, 0.005 deg window).
#pragma once

#include <numbers>

#include "gonio/drivers/axis.hpp"

namespace gonio::test {

inline drivers::AxisSettings example_axis_settings() {
  constexpr double kDegree = std::numbers::pi / 180.0;
  drivers::AxisSettings s;
  s.speed = 30.0 * kDegree;
  s.acceleration = 60.0 * kDegree;
  s.soft_min = -185.0 * kDegree;
  s.soft_max = 185.0 * kDegree;
  s.backlash = 0.02 * kDegree;
  s.backlash_side = +1;
  s.in_position_window = 0.005 * kDegree;
  return s;
}

}  // namespace gonio::test
