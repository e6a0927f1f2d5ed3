#include "gonio/daemon/plan.hpp"

#include "gonio/daemon/rig_model.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <set>
#include <sstream>

#include "gonio/protocol/toml_reader.hpp"

namespace gonio::daemon {
namespace {

namespace ga = gonio::analysis;
namespace gp = gonio::protocol;
using ga::deg_to_rad;
using ga::rad_to_deg;

constexpr double kSameAngle = 1e-9;  // radians: two theta_o closer than this are one point
constexpr double kMaxRangeSteps = 100000;      // steps in one [[sweep.outgoing]] range
constexpr double kMaxRefinementSteps = 10000;  // steps each side of a refinement's centre

const gp::Names<ga::Lobe> kSides = {{"reflection", ga::Lobe::reflection}, {"transmission", ga::Lobe::transmission}};
const gp::Names<ga::Medium> kMedia = {{"air", ga::Medium::air}, {"glass", ga::Medium::glass}};
const gp::Names<std::string> kModels = {{"ggx", "ggx"}, {"beckmann", "beckmann"}, {"phong", "phong"}};
const gp::Names<bool> kBlocked = {{"mask", false}, {"refuse", true}};  // true: refuse the plan

const gp::IntRange kCount{0, 1000000};

Refinement read_refinement(const gp::TomlTable& refine, std::string_view key) {
  const auto in = refine.table(key, {"half_width", "step"});
  if (!in) return {};
  Refinement r;
  const double half_width = in->number("half_width", gp::Required("give the half-width around the direction in degrees"),
                                       gp::Range{.min = 0, .max = 90, .unit = "degrees"});
  const double step = in->number("step", gp::Required("give the refinement's step in degrees"));
  if (half_width > 0 && !(step > 0))
    in->fail("step", "step = " + gp::format_number(step) + " in [" + in->name() + "] must be positive",
             "give a step > 0 degrees, or half_width = 0 to turn the refinement off");
  if (half_width > 0 && half_width / step > kMaxRefinementSteps)
    in->fail("step",
             "half_width / step = " + gp::format_number(half_width / step) + " in [" + in->name() +
                 "] gives more than 10000 points each side",
             "use a coarser step or a narrower half_width");
  r.half_width = deg_to_rad(half_width);
  r.step = deg_to_rad(step);
  return r;
}

Plan read_plan(const gp::TomlTable& root, const gp::Rig& rig) {
  root.refuse_unknown_keys({"plan", "sweep", "acquisition", "fit"});
  Plan plan;
  plan.source_name = root.file();
  plan.lit_from = rig.sample.lit_from == gp::LitFrom::air ? ga::Medium::air : ga::Medium::glass;
  plan.isotropic = rig.sample.isotropic;

  const gp::TomlTable meta = root.table("plan", {"name", "description"}, gp::Required("add [plan] with a name"));
  plan.name = meta.string("name", gp::Required("give the plan a name: name = \"...\""));
  if (plan.name.empty()) meta.fail("name", "empty name in [plan]", "give the plan a name");
  plan.description = meta.string("description", std::string());

  const gp::TomlTable sweep =
      root.table("sweep", {"incidences", "sides", "lit_from", "isotropic", "outgoing", "azimuths", "refine"},
                 gp::Required("add [sweep] with incidences, sides and [[sweep.outgoing]] ranges"));
  const gp::Range incidence{.min = -90, .min_open = true, .max = 90, .max_open = true, .unit = "degrees"};
  const auto incidences = sweep.numbers("incidences", gp::Count{}, incidence);
  if (!incidences) sweep.missing("incidences", "list the incidences in degrees, e.g. incidences = [0.0, 30.0]");
  for (double d : *incidences) plan.incidences.push_back(deg_to_rad(d));
  plan.lit_from = sweep.choice("lit_from", kMedia, plan.lit_from);
  plan.isotropic = sweep.boolean("isotropic", plan.isotropic);
  const auto sides = sweep.choices("sides", kSides);
  if (!sides) sweep.missing("sides", "write sides = [\"reflection\"], [\"transmission\"] or both");
  for (std::size_t i = 0; i < sides->size(); ++i) {
    const ga::Lobe side = (*sides)[i];
    if (std::find(plan.sides.begin(), plan.sides.end(), side) != plan.sides.end())
      sweep.fail_at(sweep.place("sides", i), "side \"" + std::string(ga::to_string(side)) + "\" listed twice in [sweep]",
                    "list each side once");
    plan.sides.push_back(side);
  }
  const auto ranges = sweep.tables("outgoing", {"side", "from", "to", "step"});
  if (ranges.empty())
    sweep.fail("missing [[sweep.outgoing]] ranges", "add a [[sweep.outgoing]] table {side, from, to, step} per range");
  for (const gp::TomlTable& in : ranges) {
    OutgoingRange r;
    r.side = in.choice("side", kSides, gp::Required("say which side the range measures: side = \"transmission\""));
    const gp::Range outgoing{.min = -90, .max = 90, .unit = "degrees"};
    const double from = in.number("from", gp::Required("give the first theta_o in degrees"), outgoing);
    const double to = in.number("to", gp::Required("give the last theta_o in degrees"), outgoing);
    if (from > to)
      in.fail("from",
              "from = " + gp::format_number(from) + " > to = " + gp::format_number(to) + " in [" + in.name() + "]",
              "write the range with from <= to, in degrees");
    const double step = in.number("step", gp::Required("give the spacing in degrees"), gp::Range::positive("degrees"));
    if ((to - from) / step > kMaxRangeSteps)
      in.fail("step",
              "(to - from) / step = " + gp::format_number((to - from) / step) + " in [" + in.name() +
                  "] is more than 100000 points in one range",
              "use a coarser step");
    if (std::find(plan.sides.begin(), plan.sides.end(), r.side) == plan.sides.end())
      in.fail("side", "range for a side not listed in 'sides' of [sweep]",
              "add \"" + std::string(ga::to_string(r.side)) + "\" to sides or remove the range");
    r.from = deg_to_rad(from);
    r.to = deg_to_rad(to);
    r.step = deg_to_rad(step);
    plan.outgoing.push_back(r);
  }
  for (ga::Lobe l : plan.sides) {
    const bool covered = std::any_of(plan.outgoing.begin(), plan.outgoing.end(),
                                     [&](const OutgoingRange& r) { return r.side == l; });
    if (!covered)
      sweep.fail("sides", "side \"" + std::string(ga::to_string(l)) + "\" has no [[sweep.outgoing]] range",
                 "add a [[sweep.outgoing]] range with side = \"" + std::string(ga::to_string(l)) + "\"");
  }
  if (const auto azimuths =
          sweep.numbers("azimuths", gp::Count{}, gp::Range{.min = -180, .max = 180, .unit = "degrees"})) {
    plan.azimuths.clear();
    for (double d : *azimuths) plan.azimuths.push_back(deg_to_rad(d));
    if (rig.kinematics == gp::Kinematics::in_plane &&
        std::any_of(plan.azimuths.begin(), plan.azimuths.end(), [](double a) { return a != 0; }))
      sweep.fail("azimuths", "this rig is in-plane (no out-of-plane detector axis): azimuths must be [0]",
                 "remove azimuths, or use an out-of-plane rig");
  }
  if (const auto refine = sweep.table("refine", {"near_specular", "near_refraction", "near_critical"})) {
    plan.near_specular = read_refinement(*refine, "near_specular");
    plan.near_refraction = read_refinement(*refine, "near_refraction");
    plan.near_critical = read_refinement(*refine, "near_critical");
  }

  const gp::TomlTable acq = root.table(
      "acquisition", {"integration", "repeats", "reference_every", "dark_every", "drift_limit", "retries", "blocked"},
      gp::Required("add [acquisition] (every key has a default, e.g. integration = 0.1)"));
  plan.integration =
      acq.number("integration", 0.1, gp::Range{.min = 0, .min_open = true, .max = 3600, .unit = "seconds"});
  plan.repeats = static_cast<int>(acq.integer("repeats", 1, gp::IntRange{1, 1000000}));
  plan.reference_every = static_cast<int>(acq.integer("reference_every", 0, kCount));
  plan.dark_every = static_cast<int>(acq.integer("dark_every", 0, kCount));
  plan.drift_limit =
      acq.number("drift_limit", 0.02, gp::Range{.min = 0, .min_open = true, .max = 1, .max_open = true, .unit = "(a fraction)"});
  plan.retries = static_cast<int>(acq.integer("retries", 3, kCount));
  plan.refuse_blocked = acq.choice("blocked", kBlocked, false);

  if (const auto fit = root.table("fit", {"models", "incidence", "point_model"})) {
    plan.fit.requested = true;
    plan.fit.models = fit->choices("models", kModels).value_or(std::vector<std::string>{});
    plan.fit.incidences_deg = fit->numbers("incidence", gp::Count::any(), incidence).value_or(std::vector<double>{});
    plan.fit.point_model = fit->boolean("point_model", false);
  }
  return plan;
}

ga::Kinematics kinematics_of(const gp::Rig& rig) {
  return rig.kinematics == gp::Kinematics::in_plane ? ga::Kinematics::in_plane
                                                    : ga::Kinematics::out_of_plane;
}

ga::RigLimits limits_of(const gp::Rig& rig) {
  ga::RigLimits limits;
  auto set = [&](gp::AxisRole role, ga::AxisLimits& out) {
    if (const auto* axis = rig.axis(role)) out = {axis->soft_limits.min, axis->soft_limits.max};
  };
  set(gp::AxisRole::sample_rotation, limits.sample);
  set(gp::AxisRole::detector_arm, limits.detector);
  set(gp::AxisRole::detector_elevation, limits.detector_elevation);
  set(gp::AxisRole::sample_azimuth, limits.sample_azimuth);
  return limits;
}

// The name messages give the plan (a plan built in code may have none).
std::string plan_file(const Plan& plan) { return plan.source_name.empty() ? "plan" : plan.source_name; }

std::string describe(const ga::MeasurementPoint& p) {
  std::ostringstream out;
  out.precision(6);
  out << "theta_i " << rad_to_deg(p.theta_i) << " (" << ga::to_string(p.lit_from) << "), "
      << ga::to_string(p.lobe) << " theta_o " << rad_to_deg(p.theta_o);
  if (p.phi_o != 0) out << " phi_o " << rad_to_deg(p.phi_o);
  return out.str();
}

}  // namespace

Plan parse_plan(std::string_view text, const std::string& file, const gp::Rig& rig) {
  try {
    return read_plan(gp::parse_toml(text, file), rig);
  } catch (const gp::TomlError& error) {
    throw PlanError(error);
  }
}

Plan load_plan(const std::string& path, const gp::Rig& rig) {
  std::string text;
  try {
    text = gp::read_toml_file(path, "plan file");
  } catch (const gp::TomlError& error) {
    throw PlanError(error);
  }
  return parse_plan(text, path, rig);
}

namespace {

constexpr std::uint64_t kSaturated = std::numeric_limits<std::uint64_t>::max();

std::uint64_t add_saturating(std::uint64_t a, std::uint64_t b) { return a > kSaturated - b ? kSaturated : a + b; }
std::uint64_t multiply_saturating(std::uint64_t a, std::uint64_t b) {
  if (a == 0 || b == 0) return 0;
  return a > kSaturated / b ? kSaturated : a * b;
}

// Steps of a grid of `extent / step` (floor, with expand_plan's 1e-9 slack), refused where the
// quotient is not a finite number within `limit`: a step of 0, a denormal, a NaN anywhere.
std::uint64_t bounded_steps(const Plan& plan, double extent, double step, double limit, const std::string& what) {
  const double steps = extent / step;
  if (!(step > 0) || !std::isfinite(steps) || steps > limit) {
    const std::string most = std::to_string(static_cast<long long>(limit));
    throw PlanError(plan_file(plan),
                    what + ": a step of " + gp::format_number(rad_to_deg(step)) + " deg over " +
                        gp::format_number(rad_to_deg(extent)) + " deg does not give at most " + most + " steps",
                    "give a step > 0 that divides the extent into at most " + most + " steps");
  }
  return steps < 0 ? 0 : static_cast<std::uint64_t>(std::floor(steps + 1e-9));
}

}  // namespace

PointCount count_points(const Plan& plan) {
  const bool from_air = plan.lit_from == ga::Medium::air;
  std::uint64_t outgoing = 0;
  for (ga::Lobe side : plan.sides) {
    for (std::size_t i = 0; i < plan.outgoing.size(); ++i) {
      const OutgoingRange& r = plan.outgoing[i];
      if (r.side != side) continue;
      const std::uint64_t steps = bounded_steps(plan, r.to - r.from, r.step, kMaxRangeSteps,
                                                "[[sweep.outgoing]] range " + std::to_string(i + 1));
      // from > to expands to nothing; else the grid's points, ends included.
      outgoing = add_saturating(outgoing, r.to - r.from < 0 ? 0 : steps + 1);
    }
    auto refinement = [&](const Refinement& ref, const char* name, std::uint64_t centres) {
      if (std::isnan(ref.half_width))
        throw PlanError(plan_file(plan), std::string("[sweep.refine] ") + name + ": half_width is not a number",
                        "give a half_width in degrees, 0 to turn it off");
      if (ref.half_width <= 0) return;
      const std::uint64_t steps = bounded_steps(plan, ref.half_width, ref.step, kMaxRefinementSteps,
                                                std::string("[sweep.refine] ") + name);
      outgoing = add_saturating(outgoing, multiply_saturating(centres, 2 * steps + 1));
    };
    // As expand_plan refines: the mirror direction in reflection, the refracted one in
    // transmission, +-theta_c wherever wo lies in the glass.
    if (side == ga::Lobe::reflection) refinement(plan.near_specular, "near_specular", 1);
    if (side == ga::Lobe::transmission) refinement(plan.near_refraction, "near_refraction", 1);
    if ((side == ga::Lobe::transmission) == from_air) refinement(plan.near_critical, "near_critical", 2);
  }
  PointCount count;
  count.outgoing = outgoing;
  count.total = multiply_saturating(multiply_saturating(plan.incidences.size(), plan.azimuths.size()), outgoing);
  return count;
}

void check_plan_against_rig(const Plan& plan, const gp::Rig& rig) {
  // The engine takes every incident-beam reference through the monitor: without one the run
  // would be accepted and then suspend at its first reference.
  if (!rig.monitor)
    throw PlanError(plan_file(plan),
                    "the rig file " + rig.source_name +
                        " has no [monitor]: goniod measures every incident-beam reference through the beam "
                        "monitor, so no plan can run on this rig (nothing has moved)",
                    "add [monitor] to the rig file (docs/rig-file.md) and restart goniod");
  const PointCount count = count_points(plan);
  if (count.total > rig.planner.max_points) {
    const std::string total = std::to_string(count.total) + (count.total == kSaturated ? " or more" : "");
    throw PlanError(plan_file(plan),
                    "the plan asks for up to " + total + " points (" + std::to_string(plan.incidences.size()) +
                        " incidences x " + std::to_string(plan.azimuths.size()) + " azimuths x " +
                        std::to_string(count.outgoing) + " outgoing angles), more than this rig's limit of " +
                        std::to_string(rig.planner.max_points) + " (nothing has moved)",
                    "use coarser steps, fewer incidences, azimuths or refinements, or split the plan into several "
                    "runs; the limit is [planner] max_points in the rig file");
  }
}

double trapezoid_time(double distance, double speed, double acceleration) {
  distance = std::abs(distance);
  if (distance == 0) return 0;
  // Cruise is reached when the ramps up and down cover less than the distance.
  const double ramp_distance = speed * speed / acceleration;
  if (distance >= ramp_distance) return distance / speed + speed / acceleration;
  return 2.0 * std::sqrt(distance / acceleration);
}

std::vector<double> axis_leg_times(const gp::AxisConfig& axis, double from, double to) {
  if (from == to) return {};
  const double side = axis.backlash_side == gp::BacklashSide::below ? 1.0 : -1.0;
  if ((to - from) * side > 0 || axis.backlash == 0)
    return {trapezoid_time(to - from, axis.speed, axis.acceleration)};
  // Arriving against the take-up side: overshoot past the target, then approach it.
  const double pre = std::clamp(to - side * axis.backlash, axis.soft_limits.min, axis.soft_limits.max);
  return {trapezoid_time(pre - from, axis.speed, axis.acceleration),
          trapezoid_time(to - pre, axis.speed, axis.acceleration)};
}

double move_time(const gp::Rig& rig, const ga::AxisAngles& from, const ga::AxisAngles& to) {
  double slowest = 0;
  for (const gp::AxisConfig& axis : rig.axes) {
    double t = 0;
    for (double leg : axis_leg_times(axis, axis_angle(from, axis.role), axis_angle(to, axis.role))) t += leg;
    slowest = std::max(slowest, t);
  }
  return slowest;
}

namespace {

// One axis's share of a move as goniod drives it: its legs and the poll that notices each leg's
// end, half a period late on average (the take-up's end starts the final leg; the final leg's end
// ends the move).
double polled_axis_time(const gp::AxisConfig& axis, double a, double b, double poll) {
  double t = 0;
  for (double leg : axis_leg_times(axis, a, b)) t += leg + 0.5 * poll;
  return t;
}

}  // namespace

SweepEstimate estimate(const Plan& plan, const gp::Rig& rig, const std::vector<SweepPoint>& ordered,
                       const EstimateOptions& options) {
  SweepEstimate e;
  ga::AxisAngles at{};  // goniod homes every axis before a sweep
  double settle = 0;
  for (const gp::AxisConfig& axis : rig.axes) settle = std::max(settle, axis.settle);
  const double integration = plan.integration;
  const double range_settle = rig.detector.range_settle;
  int measured = 0;
  for (const SweepPoint& p : ordered) {
    if (p.masked) continue;
    const double pure = move_time(rig, at, p.axes);
    double polled = 0;
    for (const gp::AxisConfig& axis : rig.axes)
      polled = std::max(polled, polled_axis_time(axis, axis_angle(at, axis.role), axis_angle(p.axes, axis.role),
                                                 options.poll_period));
    e.motion += pure;
    e.polling += polled - pure;
    at = p.axes;
    e.settle += settle;
    e.integration += integration * plan.repeats;
    ++measured;
  }
  // References and darks, as goniod takes them together (at the start, then whenever either's
  // count comes due): the arm detector's dark on range 0 (reference_repeats() readings), the
  // monitor's dark likewise, then the monitor's reading as many times (one auto-range step up
  // from range 0: a discarded reading and a settle); each range switch settles; the arm
  // detector's next reading ranges up again from range 0.
  const int every = plan.reference_interval();
  if (measured > 0) {
    const int count = 1 + (every > 0 ? (measured - 1) / every : 0);
    const double darks = plan.reference_repeats() * integration;
    const double monitor_settle = rig.monitor ? rig.monitor->instrument.range_settle : 0.0;
    const double one = range_settle + darks + (rig.monitor ? monitor_settle + darks : 0.0) +
                       (rig.monitor ? darks + integration + monitor_settle : 0.0) +
                       integration + range_settle;
    e.references = count * one;
  }
  return e;
}

std::vector<SweepPoint> nested_loop_order(std::vector<SweepPoint> points) {
  std::stable_sort(points.begin(), points.end(), [](const SweepPoint& a, const SweepPoint& b) {
    if (a.point.theta_i != b.point.theta_i) return a.point.theta_i < b.point.theta_i;
    if (a.point.phi_o != b.point.phi_o) return a.point.phi_o < b.point.phi_o;
    if (a.point.lobe != b.point.lobe) return a.point.lobe < b.point.lobe;
    return a.point.theta_o < b.point.theta_o;
  });
  return points;
}

namespace {

// The points of one incidence and side that measure the same thing share a class: one direction
// named twice (theta_o < 0 at phi is |theta_o| at phi + 180 deg; theta_o = 0 at every azimuth),
// and for an isotropic sample (f depends on |phi_o - phi_i| only) the mirror image in the plane
// of incidence (phi -> -phi) and, at normal incidence, every azimuth. Keyed to 1e-7 rad.
std::pair<long long, long long> direction_class(double theta_i, double theta_o, double phi, bool isotropic) {
  constexpr double kTurn = 2 * ga::kPi;
  const double theta = std::abs(theta_o);
  double psi = std::fmod(phi + (theta_o < 0 ? ga::kPi : 0.0), kTurn);  // the direction's azimuth
  if (psi < 0) psi += kTurn;
  if (kTurn - psi < 1e-9) psi = 0;
  if (isotropic) psi = theta_i == 0 ? 0.0 : std::min(psi, kTurn - psi);
  if (theta < kSameAngle) psi = 0;
  return {std::llround(theta * 1e7), std::llround(psi * 1e7)};
}

}  // namespace

ExpandedPlan expand_plan(const Plan& plan, const gp::Rig& rig, const EstimateOptions& estimate_options) {
  check_plan_against_rig(plan, rig);  // before any allocation that grows with the plan
  const ga::Kinematics kin = kinematics_of(rig);
  ga::InverseOptions inverse;
  inverse.limits = limits_of(rig);
  const double n = rig.sample.index;
  const bool from_air = plan.lit_from == ga::Medium::air;
  const double eta_i = from_air ? 1.0 : n, eta_t = from_air ? n : 1.0;
  const double critical = std::asin(1.0 / n);  // in the glass

  ExpandedPlan out;
  std::vector<std::string> offending;
  for (double theta_i : plan.incidences) {
    for (ga::Lobe side : plan.sides) {
      // theta_o values: the ranges, then the refinements inside the ranges' extent.
      std::set<double> values;
      double lo = 1e9, hi = -1e9;
      for (const OutgoingRange& r : plan.outgoing) {
        if (r.side != side) continue;
        lo = std::min(lo, r.from);
        hi = std::max(hi, r.to);
        const auto steps = static_cast<long>(std::floor((r.to - r.from) / r.step + 1e-9));
        for (long k = 0; k <= steps; ++k) values.insert(r.from + static_cast<double>(k) * r.step);
      }
      auto refine_around = [&](double centre, const Refinement& ref) {
        if (ref.half_width <= 0) return;
        const auto steps = static_cast<long>(std::floor(ref.half_width / ref.step + 1e-9));
        for (long k = -steps; k <= steps; ++k) {
          const double v = centre + static_cast<double>(k) * ref.step;
          if (v >= lo - kSameAngle && v <= hi + kSameAngle) values.insert(std::clamp(v, lo, hi));
        }
      };
      if (side == ga::Lobe::reflection) refine_around(theta_i, plan.near_specular);
      if (side == ga::Lobe::transmission) {
        const double s = eta_i / eta_t * std::sin(theta_i);
        if (std::abs(s) < 1.0) refine_around(std::asin(s), plan.near_refraction);
      }
      // The critical angle shows wherever wo lies in the glass: transmission lit from air,
      // reflection lit from the glass.
      const bool wo_in_glass = (side == ga::Lobe::transmission) == from_air;
      if (wo_in_glass) {
        refine_around(critical, plan.near_critical);
        refine_around(-critical, plan.near_critical);
      }
      // Merge values closer than kSameAngle.
      std::vector<double> thetas;
      for (double v : values)
        if (thetas.empty() || v - thetas.back() > kSameAngle) thetas.push_back(v);

      // One point per direction class (direction_class): the first in the order theta_o >= 0
      // first, then the azimuths as listed, then theta_o ascending.
      std::map<std::pair<long long, long long>, std::pair<size_t, double>> representative;
      for (bool negative : {false, true})
        for (size_t k = 0; k < plan.azimuths.size(); ++k)
          for (double theta_o : thetas)
            if ((theta_o < -kSameAngle) == negative)
              representative.try_emplace(direction_class(theta_i, theta_o, plan.azimuths[k], plan.isotropic),
                                         k, theta_o);
      for (size_t k = 0; k < plan.azimuths.size(); ++k) {
        const double phi = plan.azimuths[k];
        // Resolve each point near the previous one, so a sweep stays on one branch of the arm
        // (detector 180 and -180 are one pose; the next point decides which is nearer).
        ga::InverseOptions along = inverse;
        for (double theta_o : thetas) {
          if (representative.at(direction_class(theta_i, theta_o, phi, plan.isotropic)) !=
              std::pair<size_t, double>{k, theta_o}) {
            ++out.dropped_by_symmetry;
            continue;
          }
          SweepPoint sp;
          sp.point = {theta_i, plan.lit_from, theta_o, side, phi, 0.0};
          if (auto why = ga::validate(sp.point)) {
            offending.push_back(describe(sp.point) + ": " + *why);
            continue;
          }
          // Blocked by the geometry before any axis question: grazing at the holder.
          bool blocked = false;
          for (const gp::ForbiddenZone& z : rig.forbidden) {
            if (z.kind == gp::ForbiddenKind::sample_grazing &&
                (std::abs(theta_i) > ga::kPi / 2 - z.margin || std::abs(theta_o) > ga::kPi / 2 - z.margin)) {
              sp.masked = true;
              sp.mask_reason = z.name;
              blocked = true;
            }
          }
          const auto resolved = ga::resolve_point(kin, sp.point, along);
          if (const auto* err = std::get_if<std::string>(&resolved)) {
            if (blocked) {  // masked anyway: no motion will be asked for it
              out.points.push_back(sp);
              continue;
            }
            offending.push_back(describe(sp.point) + ": " + *err);
            continue;
          }
          sp.axes = std::get<ga::PointGeometry>(resolved).axes;
          along.near = sp.axes;
          for (const gp::ForbiddenZone& z : rig.forbidden) {
            if (sp.masked) break;
            if (z.kind == gp::ForbiddenKind::detector_near_source &&
                ga::source_detector_separation(kin, sp.axes) < z.min_separation) {
              sp.masked = true;
              sp.mask_reason = z.name;
            }
            if (z.kind == gp::ForbiddenKind::arm_collision && z.axes.size() == 2) {
              const auto* a = rig.axis_named(z.axes[0]);
              const auto* b = rig.axis_named(z.axes[1]);
              if (a && b &&
                  std::abs(axis_angle(sp.axes, a->role) - axis_angle(sp.axes, b->role) - z.offset) < z.min_separation) {
                sp.masked = true;
                sp.mask_reason = z.name;
              }
            }
          }
          out.points.push_back(sp);
        }
      }
    }
  }
  if (plan.refuse_blocked) {
    for (const SweepPoint& p : out.points)
      if (p.masked) offending.push_back(describe(p.point) + ": blocked by '" + p.mask_reason + "'");
  }
  if (!offending.empty()) {
    std::string message = plan_file(plan) + ": " + std::to_string(offending.size()) +
                          " point(s) cannot be measured on this rig (nothing has moved):";
    const size_t shown = std::min<size_t>(offending.size(), 20);
    for (size_t k = 0; k < shown; ++k) message += "\n  " + offending[k];
    if (offending.size() > shown)
      message += "\n  ... and " + std::to_string(offending.size() - shown) + " more";
    message += "\nNarrow the plan's ranges or check the rig file's soft limits.";
    throw PlanError(plan_file(plan), message);
  }

  out.points = order_for_motion(std::move(out.points), rig);
  out.masked = static_cast<int>(std::count_if(out.points.begin(), out.points.end(),
                                              [](const SweepPoint& p) { return p.masked; }));
  out.estimate = estimate(plan, rig, out.points, estimate_options);
  return out;
}

}  // namespace gonio::daemon
