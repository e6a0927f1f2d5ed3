// The rig file's description seen through the analysis library's types: one place that maps
// protocol::Rig onto analysis (optics for the reduction and the fit, axis angles by role).
#pragma once

#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/reduction.hpp"
#include "gonio/protocol/rig.hpp"

namespace gonio::daemon {

// Indices, detector mode, BTDF convention and the detector's exact solid angle.
analysis::RigOptics rig_optics(const protocol::Rig& rig);

// The angle an axis of this role takes in a pose.
double axis_angle(const analysis::AxisAngles& angles, protocol::AxisRole role);

}  // namespace gonio::daemon
