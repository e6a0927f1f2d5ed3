// Shared checks of the reliability suite (goniod + gonio-sim as real processes): the stored samples
// read straight from goniod's SQLite file (read-only), the soft-limit audit over every command log
// gonio-sim wrote (one per start), the points goniod's log shows a device fault at, and driving a
// run to its end through suspensions and resumes.
#pragma once

#include <cstdint>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "rig_harness.hpp"

namespace gonio::test::reliability {

struct StoredSample {
  std::int64_t point = 0;
  std::uint32_t flags = 0;
  int retries = 0;
};

struct StoredRun {
  std::string state, reason;
  std::int64_t planned = 0;          // rows of planned_points
  std::set<std::int64_t> masked;     // planned points the geometry blocks
  std::vector<StoredSample> samples;  // in point order
};

// Opens `db` read-only (SQLITE_OPEN_READONLY) and reads run `run`; throws std::runtime_error.
StoredRun read_run(const std::string& db, std::int64_t run);

// Problems with the stored samples against the plan: a point missing, stored twice, or outside
// the plan. Empty when the samples are exactly the planned points.
std::vector<std::string> sample_set_problems(const StoredRun& stored);

// Move targets beyond their axis's soft limits (rig file, axes matched by unit) in every command log
// of `rig`; `moves` counts the move lines checked.
std::vector<std::string> soft_limit_violations(const SimulatedRig& rig, int* moves = nullptr);

// The points goniod was measuring when a device fault showed in its log, read in order:
// `engine`: the engine's "fault: point N" retries and "suspended: point N" lines; `link`: the
// Modbus link's own retries and reconnects, which belong to the point after the last one stored.
struct FaultSightings {
  std::map<std::int64_t, std::vector<std::string>> engine, link;
};
FaultSightings faulted_points_from_log(const std::string& goniod_log, std::int64_t run);

// Waits for `run` to stop running; while it is suspended (with a non-empty reason, recorded in
// `reasons`) resumes it, at most `max_resumes` times. Returns the last state reached.
std::string drive_to_end(SimulatedRig& rig, std::int64_t run, int max_resumes, double timeout_s,
                         std::vector<std::string>& reasons);

std::string flag_names(std::uint32_t flags);

}  // namespace gonio::test::reliability
