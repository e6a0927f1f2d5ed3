#include "gonio/daemon/plan.hpp"

#include "gonio/daemon/rig_model.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <map>
#include <set>
#include <sstream>
#include <toml++/toml.h>

namespace gonio::daemon {
namespace {

namespace ga = gonio::analysis;
namespace gp = gonio::protocol;
using ga::deg_to_rad;
using ga::rad_to_deg;

constexpr double kSameAngle = 1e-9;  // radians: two theta_o closer than this are one point

std::string where(const std::string& file, const toml::source_region& region) {
  std::ostringstream out;
  out << file << ":" << region.begin.line << ":" << region.begin.column;
  return out.str();
}

[[noreturn]] void fail(const std::string& file, const toml::node& node, const std::string& what) {
  throw PlanError(where(file, node.source()) + ": " + what);
}

[[noreturn]] void fail_at(const std::string& file, const std::string& what) {
  throw PlanError(file + ": " + what);
}

void check_keys(const std::string& file, const toml::table& table, const std::string& name,
                std::initializer_list<std::string_view> allowed) {
  for (const auto& [key, value] : table) {
    if (std::find(allowed.begin(), allowed.end(), key.str()) == allowed.end()) {
      std::string known;
      for (auto k : allowed) known += (known.empty() ? "" : ", ") + std::string(k);
      fail(file, value, "unknown key '" + std::string(key.str()) + "' in [" + name +
                            "] (known keys: " + known + ")");
    }
  }
}

const toml::table& require_table(const std::string& file, const toml::table& parent,
                                 std::string_view key) {
  const toml::node* node = parent.get(key);
  if (!node) fail_at(file, "missing table [" + std::string(key) + "]");
  if (!node->is_table()) fail(file, *node, "'" + std::string(key) + "' must be a table");
  return *node->as_table();
}

double number(const std::string& file, const toml::table& t, std::string_view key,
              std::optional<double> fallback, const std::string& table_name) {
  const toml::node* node = t.get(key);
  if (!node) {
    if (fallback) return *fallback;
    fail(file, t, "missing value '" + std::string(key) + "' in [" + table_name + "]");
  }
  if (auto v = node->value<double>()) {
    if (!std::isfinite(*v)) fail(file, *node, "'" + std::string(key) + "' must be finite");
    return *v;
  }
  fail(file, *node, "'" + std::string(key) + "' must be a number");
}

int integer(const std::string& file, const toml::table& t, std::string_view key, int fallback,
            int min_value, const std::string& table_name) {
  const toml::node* node = t.get(key);
  if (!node) return fallback;
  const auto v = node->value_exact<int64_t>();
  if (!v) fail(file, *node, "'" + std::string(key) + "' in [" + table_name + "] must be an integer");
  if (*v < min_value || *v > 1000000)
    fail(file, *node, "'" + std::string(key) + "' must be between " + std::to_string(min_value) +
                          " and 1000000");
  return static_cast<int>(*v);
}

std::string text(const std::string& file, const toml::table& t, std::string_view key,
                 const std::string& fallback) {
  const toml::node* node = t.get(key);
  if (!node) return fallback;
  if (auto v = node->value_exact<std::string>()) return *v;
  fail(file, *node, "'" + std::string(key) + "' must be a string");
}

ga::Lobe lobe(const std::string& file, const toml::node& node) {
  const auto s = node.value_exact<std::string>();
  const auto l = s ? ga::parse_lobe(*s) : std::nullopt;
  if (!l) fail(file, node, "side must be \"reflection\" or \"transmission\"");
  return *l;
}

Refinement refinement(const std::string& file, const toml::table& refine, std::string_view key) {
  const toml::node* node = refine.get(key);
  if (!node) return {};
  const toml::table* t = node->as_table();
  if (!t) fail(file, *node, "'" + std::string(key) + "' must be a table {half_width, step}");
  const std::string name = "sweep.refine." + std::string(key);
  check_keys(file, *t, name, {"half_width", "step"});
  Refinement r;
  r.half_width = deg_to_rad(number(file, *t, "half_width", std::nullopt, name));
  r.step = deg_to_rad(number(file, *t, "step", std::nullopt, name));
  if (r.half_width < 0 || r.half_width > deg_to_rad(90))
    fail(file, *node, "half_width must be between 0 and 90 deg");
  if (r.step <= 0 && r.half_width > 0) fail(file, *node, "step must be > 0");
  if (r.half_width > 0 && r.half_width / r.step > 10000) fail(file, *node, "more than 10000 refinement points");
  return r;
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

std::string describe(const ga::MeasurementPoint& p) {
  std::ostringstream out;
  out.precision(6);
  out << "theta_i " << rad_to_deg(p.theta_i) << " (" << ga::to_string(p.lit_from) << "), "
      << ga::to_string(p.lobe) << " theta_o " << rad_to_deg(p.theta_o);
  if (p.phi_o != 0) out << " phi_o " << rad_to_deg(p.phi_o);
  return out.str();
}

}  // namespace

Plan parse_plan(std::string_view text_in, const std::string& file, const gp::Rig& rig) {
  toml::table root;
  try {
    root = toml::parse(text_in, file);
  } catch (const toml::parse_error& e) {
    throw PlanError(where(file, e.source()) + ": " + std::string(e.description()) +
                    " (the plan is not valid TOML)");
  }
  check_keys(file, root, "top level", {"plan", "sweep", "acquisition", "fit"});
  Plan plan;
  plan.source_name = file;
  plan.lit_from = rig.sample.lit_from == gp::LitFrom::air ? ga::Medium::air : ga::Medium::glass;
  plan.isotropic = rig.sample.isotropic;

  const toml::table& meta = require_table(file, root, "plan");
  check_keys(file, meta, "plan", {"name", "description"});
  plan.name = text(file, meta, "name", "");
  if (plan.name.empty()) fail(file, meta, "missing value 'name' in [plan]");
  plan.description = text(file, meta, "description", "");

  const toml::table& sweep = require_table(file, root, "sweep");
  check_keys(file, sweep, "sweep",
             {"incidences", "sides", "lit_from", "isotropic", "outgoing", "azimuths", "refine"});
  const toml::node* inc = sweep.get("incidences");
  if (!inc || !inc->is_array() || inc->as_array()->empty())
    fail(file, inc ? *inc : static_cast<const toml::node&>(sweep),
         "'incidences' must be a non-empty array of angles in degrees");
  for (const toml::node& v : *inc->as_array()) {
    const auto d = v.value<double>();
    if (!d || !std::isfinite(*d) || std::abs(*d) >= 90.0)
      fail(file, v, "every incidence must be a number of degrees in (-90, 90)");
    plan.incidences.push_back(deg_to_rad(*d));
  }
  if (const toml::node* lit = sweep.get("lit_from")) {
    const auto s = lit->value_exact<std::string>();
    const auto m = s ? ga::parse_medium(*s) : std::nullopt;
    if (!m) fail(file, *lit, "lit_from must be \"air\" or \"glass\"");
    plan.lit_from = *m;
  }
  if (const toml::node* iso = sweep.get("isotropic")) {
    const auto b = iso->value_exact<bool>();
    if (!b) fail(file, *iso, "isotropic must be true or false");
    plan.isotropic = *b;
  }
  const toml::node* sides = sweep.get("sides");
  if (!sides || !sides->is_array() || sides->as_array()->empty())
    fail(file, sides ? *sides : static_cast<const toml::node&>(sweep),
         "'sides' must list \"reflection\" and/or \"transmission\"");
  for (const toml::node& v : *sides->as_array()) {
    const ga::Lobe l = lobe(file, v);
    if (std::find(plan.sides.begin(), plan.sides.end(), l) != plan.sides.end())
      fail(file, v, "side listed twice");
    plan.sides.push_back(l);
  }
  const toml::node* outgoing = sweep.get("outgoing");
  if (!outgoing || !outgoing->is_array_of_tables())
    fail(file, outgoing ? *outgoing : static_cast<const toml::node&>(sweep),
         "missing [[sweep.outgoing]] ranges {side, from, to, step}");
  for (const toml::node& n : *outgoing->as_array()) {
    const toml::table& t = *n.as_table();
    check_keys(file, t, "sweep.outgoing", {"side", "from", "to", "step"});
    OutgoingRange r;
    const toml::node* side = t.get("side");
    if (!side) fail(file, t, "missing value 'side' in [[sweep.outgoing]]");
    r.side = lobe(file, *side);
    const double from = number(file, t, "from", std::nullopt, "sweep.outgoing");
    const double to = number(file, t, "to", std::nullopt, "sweep.outgoing");
    const double step = number(file, t, "step", std::nullopt, "sweep.outgoing");
    if (from < -90 || to > 90 || from > to)
      fail(file, t, "outgoing range must satisfy -90 <= from <= to <= 90 (degrees)");
    if (step <= 0) fail(file, *t.get("step"), "step must be > 0 degrees");
    if ((to - from) / step > 100000) fail(file, t, "more than 100000 points in one range");
    r.from = deg_to_rad(from);
    r.to = deg_to_rad(to);
    r.step = deg_to_rad(step);
    if (std::find(plan.sides.begin(), plan.sides.end(), r.side) == plan.sides.end())
      fail(file, *side, "range for a side not listed in 'sides'");
    plan.outgoing.push_back(r);
  }
  for (ga::Lobe l : plan.sides) {
    const bool covered = std::any_of(plan.outgoing.begin(), plan.outgoing.end(),
                                     [&](const OutgoingRange& r) { return r.side == l; });
    if (!covered)
      fail(file, *sides, "side \"" + std::string(ga::to_string(l)) + "\" has no [[sweep.outgoing]] range");
  }
  if (const toml::node* az = sweep.get("azimuths")) {
    if (!az->is_array() || az->as_array()->empty()) fail(file, *az, "'azimuths' must be an array of degrees");
    plan.azimuths.clear();
    for (const toml::node& v : *az->as_array()) {
      const auto d = v.value<double>();
      if (!d || !std::isfinite(*d) || std::abs(*d) > 180.0)
        fail(file, v, "every azimuth must be a number of degrees in [-180, 180]");
      plan.azimuths.push_back(deg_to_rad(*d));
    }
    if (rig.kinematics == gp::Kinematics::in_plane &&
        std::any_of(plan.azimuths.begin(), plan.azimuths.end(), [](double a) { return a != 0; }))
      fail(file, *az, "this rig is in-plane (no out-of-plane detector axis): azimuths must be [0]");
  }
  if (const toml::node* refine = sweep.get("refine")) {
    const toml::table* t = refine->as_table();
    if (!t) fail(file, *refine, "[sweep.refine] must be a table");
    check_keys(file, *t, "sweep.refine", {"near_specular", "near_refraction", "near_critical"});
    plan.near_specular = refinement(file, *t, "near_specular");
    plan.near_refraction = refinement(file, *t, "near_refraction");
    plan.near_critical = refinement(file, *t, "near_critical");
  }

  const toml::table& acq = require_table(file, root, "acquisition");
  check_keys(file, acq, "acquisition",
             {"integration", "repeats", "reference_every", "dark_every", "drift_limit", "retries",
              "blocked"});
  plan.integration = number(file, acq, "integration", 0.1, "acquisition");
  if (!(plan.integration > 0 && plan.integration <= 3600))
    fail(file, *acq.get("integration"), "integration must be in (0, 3600] seconds");
  plan.repeats = integer(file, acq, "repeats", 1, 1, "acquisition");
  plan.reference_every = integer(file, acq, "reference_every", 0, 0, "acquisition");
  plan.dark_every = integer(file, acq, "dark_every", 0, 0, "acquisition");
  plan.drift_limit = number(file, acq, "drift_limit", 0.02, "acquisition");
  if (!(plan.drift_limit > 0 && plan.drift_limit < 1))
    fail(file, *acq.get("drift_limit"), "drift_limit must be a fraction in (0, 1)");
  plan.retries = integer(file, acq, "retries", 3, 0, "acquisition");
  const std::string blocked = text(file, acq, "blocked", "mask");
  if (blocked != "mask" && blocked != "refuse")
    fail(file, *acq.get("blocked"), "blocked must be \"mask\" or \"refuse\"");
  plan.refuse_blocked = blocked == "refuse";

  if (const toml::node* fit_node = root.get("fit")) {
    const toml::table* fit = fit_node->as_table();
    if (!fit) fail(file, *fit_node, "[fit] must be a table");
    check_keys(file, *fit, "fit", {"models", "incidence", "point_model"});
    plan.fit.requested = true;
    if (const toml::node* models = fit->get("models")) {
      if (!models->is_array() || models->as_array()->empty())
        fail(file, *models, "'models' must list \"ggx\", \"beckmann\" and/or \"phong\"");
      for (const toml::node& v : *models->as_array()) {
        const auto m = v.value_exact<std::string>();
        if (!m || (*m != "ggx" && *m != "beckmann" && *m != "phong"))
          fail(file, v, "unknown model (write \"ggx\", \"beckmann\" or \"phong\")");
        plan.fit.models.push_back(*m);
      }
    }
    if (const toml::node* inc_node = fit->get("incidence")) {
      if (!inc_node->is_array()) fail(file, *inc_node, "'incidence' must be an array of degrees, e.g. [0]");
      for (const toml::node& v : *inc_node->as_array()) {
        const auto d = v.value<double>();
        if (!d || !std::isfinite(*d) || std::abs(*d) >= 90.0)
          fail(file, v, "every fit incidence must be a number of degrees in (-90, 90)");
        plan.fit.incidences_deg.push_back(*d);
      }
    }
    if (const toml::node* pm = fit->get("point_model")) {
      const auto b = pm->value_exact<bool>();
      if (!b) fail(file, *pm, "point_model must be true or false");
      plan.fit.point_model = *b;
    }
  }
  return plan;
}

Plan load_plan(const std::string& path, const gp::Rig& rig) {
  std::ifstream in(path);
  if (!in) throw PlanError(path + ": cannot read the plan file (check the path and permissions)");
  std::stringstream buffer;
  buffer << in.rdbuf();
  return parse_plan(buffer.str(), path, rig);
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
    std::string message = plan.source_name + ": " + std::to_string(offending.size()) +
                          " point(s) cannot be measured on this rig (nothing has moved):";
    const size_t shown = std::min<size_t>(offending.size(), 20);
    for (size_t k = 0; k < shown; ++k) message += "\n  " + offending[k];
    if (offending.size() > shown)
      message += "\n  ... and " + std::to_string(offending.size() - shown) + " more";
    message += "\nNarrow the plan's ranges or check the rig file's soft limits.";
    throw PlanError(message);
  }

  out.points = order_for_motion(std::move(out.points), rig);
  out.masked = static_cast<int>(std::count_if(out.points.begin(), out.points.end(),
                                              [](const SweepPoint& p) { return p.masked; }));
  out.estimate = estimate(plan, rig, out.points, estimate_options);
  return out;
}

}  // namespace gonio::daemon
