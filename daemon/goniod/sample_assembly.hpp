// Sample assembly: one point's reading, the references in force and the rig become the stored
// sample (raw signal kept, reduced BSDF and its uncertainty, read-back, flags). Pure: no device,
// no store, no clock; the run commits what this returns.
#pragma once

#include <cstdint>
#include <string>
#include <variant>

#include "gonio/analysis/reduction.hpp"
#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/store.hpp"
#include "gonio/protocol/rig.hpp"
#include "references.hpp"

namespace gonio::goniod {

// What the point loop knows about how the point was measured.
struct PointMeasurement {
  analysis::Reading reading;
  int range = 0;
  double position_error = 0;  // radians, the largest axis deviation at the reading
  std::string readback_json;  // degrees by axis name
  int retries = 0;            // the engine's retries plus the faults the links absorbed
  bool retaken = false;       // the first point after a resume: measured again
  double rig_time = 0;
};

// The sample to store, or why the reduction refused the point.
std::variant<daemon::SampleRecord, std::string> assemble_sample(const daemon::PlannedPoint& point,
                                                                const PointMeasurement& measured,
                                                                const References::Current& references,
                                                                const analysis::NoiseModel& noise,
                                                                const protocol::Rig& rig, std::int64_t run_id);

// The largest in-position window of the rig's axes: a read-back further off is flagged.
double position_window(const protocol::Rig& rig);
// The longest settle of the rig's axes: waited after every move.
double settle_time(const protocol::Rig& rig);

}  // namespace gonio::goniod
