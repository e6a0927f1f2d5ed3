// Sweep plans (docs/plan-file.md): what to measure, read from a TOML plan file, checked against
// the rig before anything moves, expanded into points and ordered to minimise motion time.
#pragma once

#include <algorithm>
#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

#include "gonio/analysis/geometry.hpp"
#include "gonio/protocol/rig.hpp"
#include "gonio/protocol/toml_reader.hpp"

namespace gonio::daemon {

// "FILE:LINE:COL: what is wrong (what to do)", from the one TOML reader like RigError; or
// "FILE: ..." for a plan the rig cannot run as a whole (a list of points, a point count).
class PlanError : public protocol::TomlError {
 public:
  explicit PlanError(const protocol::TomlError& error) : TomlError(error) {}
  PlanError(const std::string& file, const std::string& problem, const std::string& advice)
      : TomlError(file, {}, problem, advice) {}
  // A message the planner put together (the points it cannot measure, one a line).
  PlanError(std::string file, std::string message) : TomlError(std::move(file), std::move(message)) {}
};

struct OutgoingRange {
  analysis::Lobe side = analysis::Lobe::transmission;
  double from = 0, to = 0, step = 0;  // radians, signed theta_o
};

struct Refinement {
  double half_width = 0;  // radians around the direction; 0 = off
  double step = 0;
};

// The optional [fit] table: goniod fits the run when it completes (empty lists: the paper's
// defaults, every model at normal incidence).
struct FitOnCompletion {
  bool requested = false;
  std::vector<std::string> models;   // "ggx" | "beckmann" | "phong"
  std::vector<double> incidences_deg;
  bool point_model = false;
};

struct Plan {
  std::string name, description;
  std::vector<double> incidences;  // radians, signed theta_i
  analysis::Medium lit_from = analysis::Medium::air;
  std::vector<analysis::Lobe> sides;
  std::vector<OutgoingRange> outgoing;
  std::vector<double> azimuths{0.0};  // phi_o, radians (out-of-plane rigs only)
  Refinement near_specular, near_refraction, near_critical;
  bool isotropic = true;
  double integration = 0.1;  // seconds
  int repeats = 1;
  int reference_every = 0;   // points between incident-beam references (0: only at the start)
  int dark_every = 0;
  double drift_limit = 0.02;
  int retries = 3;
  bool refuse_blocked = false;  // blocked = "refuse" instead of "mask"
  FitOnCompletion fit;
  std::string source_name;

  // Measured points between references: goniod takes the dark and the reference together,
  // whenever either count comes due (0: only at the start). The engine and the estimate share it.
  int reference_interval() const {
    int every = 0;
    for (int n : {reference_every, dark_every})
      if (n > 0) every = every == 0 ? n : std::min(every, n);
    return every;
  }
  // Readings of each dark and of the incident reference: every sample shares them, so their
  // noise does not average down over the sweep; at least 5, so their spread estimates the noise.
  int reference_repeats() const { return std::max(repeats, 5); }
};

// Parses a plan; lit_from and isotropic default to the rig's [sample]. Throws PlanError.
Plan parse_plan(std::string_view text, const std::string& source_name, const protocol::Rig& rig);
Plan load_plan(const std::string& path, const protocol::Rig& rig);

// One point of an expanded plan, in measurement order.
struct SweepPoint {
  analysis::MeasurementPoint point;
  analysis::AxisAngles axes;  // targets, radians
  bool masked = false;
  std::string mask_reason;
};

// Rig seconds a sweep takes as goniod runs it. Not counted: auto-range steps of the arm detector
// between points (they depend on the sample: each costs one discarded reading and the range
// settle), homing from wherever the axes stood, and goniod's own per-point work (well under a
// millisecond of wall time per point besides the commit, which overlaps the next move).
struct SweepEstimate {
  double motion = 0;       // seconds of axis motion (slowest axis per move, backlash legs counted)
  double polling = 0;      // the in-position polls' lag behind each leg's end
  double settle = 0;       // settle after every move
  double integration = 0;  // detector integration times repeats
  double references = 0;   // incident-beam references and darks, their range changes and settles
  double total() const { return motion + polling + settle + integration + references; }
};

struct EstimateOptions {
  double poll_period = 0.01;  // rig seconds between in-position polls (goniod's EngineOptions)
};

struct ExpandedPlan {
  std::vector<SweepPoint> points;  // measurement order; masked points kept in place
  int dropped_by_symmetry = 0;     // points an isotropic sample makes redundant, and theta_o = 0
                                   // repeated at further azimuths (one direction)
  int masked = 0;
  SweepEstimate estimate;
};

// The points a plan asks for, counted arithmetically, before anything is expanded: for every
// incidence and azimuth, each listed side's ranges (floor((to - from) / step) + 1 each) and the
// refinements that apply to the side (2 floor(half_width / step) + 1 each; near_critical twice,
// at +-theta_c). An upper bound of what expand_plan creates (duplicates and symmetry drop some),
// saturating at UINT64_MAX. Throws PlanError for a range or refinement whose step count cannot be
// bounded (a step of 0 or one so small that the count is not finite, or beyond 100000 steps a
// range, 10000 each side of a refinement), which parse_plan refuses too where it can.
struct PointCount {
  std::uint64_t total = 0;     // incidences x azimuths x outgoing
  std::uint64_t outgoing = 0;  // theta_o values per incidence and azimuth, every side together
};
PointCount count_points(const Plan& plan);

// What the rig must offer before a plan is expanded (goniod runs it at submission, before any
// motion and any big allocation): a [monitor], through which goniod measures every incident-beam
// reference, and at most the rig file's [planner] max_points points (count_points). Throws
// PlanError saying what to change; later checks of the plan against the rig belong here.
void check_plan_against_rig(const Plan& plan, const protocol::Rig& rig);

// Checks (check_plan_against_rig), expands and orders. Throws PlanError naming every offending
// point (unreachable, outside a soft limit, or blocked with blocked = "refuse"); nothing has moved
// when it throws.
ExpandedPlan expand_plan(const Plan& plan, const protocol::Rig& rig,
                         const EstimateOptions& estimate_options = {});

// Seconds a move of `distance` takes on a trapezoidal (or triangular) velocity profile.
double trapezoid_time(double distance, double speed, double acceleration);

// The legs goniod's axis driver makes for one axis from `from` to `to` (radians), each leg's
// trapezoid seconds: the take-up leg first when it arrives against its backlash side (the
// overshoot clamped to the soft limits), then the approach. Empty when the axis stays.
std::vector<double> axis_leg_times(const protocol::AxisConfig& axis, double from, double to);

// Motion model the planner and the estimate share: all axes start together; a move takes its
// slowest axis's time; an axis arriving against its backlash side first overshoots by its
// backlash (clamped to the soft limits) and then approaches, which costs a second short move.
double move_time(const protocol::Rig& rig, const analysis::AxisAngles& from,
                 const analysis::AxisAngles& to);

// The planner's order (src/order.cpp), starting from the homed pose (all axes at 0).
std::vector<SweepPoint> order_for_motion(std::vector<SweepPoint> points, const protocol::Rig& rig);

// The same points in the naive nested-loop order (incidence, azimuth, theta_o ascending) for
// comparison in the benchmarks.
std::vector<SweepPoint> nested_loop_order(std::vector<SweepPoint> points);
SweepEstimate estimate(const Plan& plan, const protocol::Rig& rig,
                       const std::vector<SweepPoint>& ordered, const EstimateOptions& options = {});

}  // namespace gonio::daemon
