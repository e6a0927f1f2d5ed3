// gonioctl plan PLAN.toml --rig RIG --target-sigma S: offline experiment design (no goniod). From
// the Fisher information of the fit the plan's [fit] table asks for (analysis/design.hpp: the
// points at the fitted incidences, aperture-averaged with the rig's cones unless point_model), it
// predicts sigma(alpha) of the plan as written and searches the plan's coarser and finer variants
// (the outgoing step and the refinement step) for the one with the shortest estimated rig time
// (daemon::expand_plan's estimate) whose predicted sigma(alpha) <= S. Stdout is that plan as TOML,
// the report in TOML comments above it, so `gonioctl plan ... > short.toml` saves a plan to run.
// Exit 0: proposed; 1: the plan, rig or model is refused; 2: bad arguments, or no plan of the
// search space reaches S (the closest is reported).
#include "plan_commands.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <limits>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include "gonio/analysis/design.hpp"
#include "gonio/analysis/geometry.hpp"
#include "gonio/daemon/fit_input.hpp"
#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/rig_model.hpp"
#include "gonio/protocol/rig.hpp"

namespace gonio::cli {
namespace {

namespace ga = gonio::analysis;
namespace gd = gonio::daemon;

struct PlanCommandOptions {
  std::string plan_file, rig_file, output;
  std::string model = "ggx";
  double alpha = 0.394;
  double eta = 0.0;  // 0: the rig's [sample] index
  double target_sigma = 0.0;
  double relative_noise = 0.01;
  double noise_floor = 0.0;
  bool fit_only = false;
};

// Steps (deg) the search tries for the outgoing ranges and the refinements.
const std::vector<double> kStepLadder{0.1, 0.2, 0.25, 0.5, 1.0, 2.0, 2.5, 5.0, 10.0};

class PlanCommandError : public std::runtime_error {
 public:
  PlanCommandError(int code, const std::string& message) : std::runtime_error(message), code_(code) {}
  int code() const { return code_; }

 private:
  int code_;
};

std::string fmt(const char* format, double value) {
  char text[64];
  std::snprintf(text, sizeof text, format, value);
  return text;
}

std::string deg(double rad) { return fmt("%.10g", ga::rad_to_deg(rad)); }

std::string toml_string(const std::string& s) {
  std::string out = "\"";
  for (char c : s) {
    if (c == '"' || c == '\\') {
      out += '\\';
      out += c;
    } else if (static_cast<unsigned char>(c) < 0x20) {
      char esc[8];
      std::snprintf(esc, sizeof esc, "\\u%04x", static_cast<unsigned>(static_cast<unsigned char>(c)));
      out += esc;
    } else {
      out += c;
    }
  }
  return out + "\"";
}

std::string number_list(const std::vector<double>& values, bool radians) {
  std::string out = "[";
  for (std::size_t k = 0; k < values.size(); ++k)
    out += (k ? ", " : "") + (radians ? deg(values[k]) : fmt("%.10g", values[k]));
  return out + "]";
}

// The plan as a plan file (docs/plan-file.md) that parse_plan reads back to the same Plan.
std::string plan_toml(const gd::Plan& p) {
  std::ostringstream t;
  t << "[plan]\nname = " << toml_string(p.name) << "\ndescription = " << toml_string(p.description) << "\n\n";
  t << "[sweep]\nincidences = " << number_list(p.incidences, true) << "\nsides = [";
  for (std::size_t k = 0; k < p.sides.size(); ++k)
    t << (k ? ", " : "") << '"' << ga::to_string(p.sides[k]) << '"';
  t << "]\nlit_from = \"" << ga::to_string(p.lit_from) << "\"\nisotropic = " << (p.isotropic ? "true" : "false")
    << "\nazimuths = " << number_list(p.azimuths, true) << "\n";
  for (const auto& r : p.outgoing)
    t << "\n[[sweep.outgoing]]\nside = \"" << ga::to_string(r.side) << "\"\nfrom = " << deg(r.from)
      << "\nto = " << deg(r.to) << "\nstep = " << deg(r.step) << "\n";
  const std::pair<const char*, const gd::Refinement*> refinements[] = {
      {"near_specular", &p.near_specular}, {"near_refraction", &p.near_refraction}, {"near_critical", &p.near_critical}};
  bool refine_header = false;
  for (const auto& [key, r] : refinements) {
    if (!(r->half_width > 0.0)) continue;
    if (!refine_header) t << "\n[sweep.refine]\n";
    refine_header = true;
    t << key << " = { half_width = " << deg(r->half_width) << ", step = " << deg(r->step) << " }\n";
  }
  t << "\n[acquisition]\nintegration = " << fmt("%.10g", p.integration) << "\nrepeats = " << p.repeats
    << "\nreference_every = " << p.reference_every << "\ndark_every = " << p.dark_every
    << "\ndrift_limit = " << fmt("%.10g", p.drift_limit) << "\nretries = " << p.retries
    << "\nblocked = \"" << (p.refuse_blocked ? "refuse" : "mask") << "\"\n";
  if (p.fit.requested) {
    t << "\n[fit]\n";
    if (!p.fit.models.empty()) {
      t << "models = [";
      for (std::size_t k = 0; k < p.fit.models.size(); ++k) t << (k ? ", " : "") << toml_string(p.fit.models[k]);
      t << "]\n";
    }
    if (!p.fit.incidences_deg.empty()) t << "incidence = " << number_list(p.fit.incidences_deg, false) << "\n";
    t << "point_model = " << (p.fit.point_model ? "true" : "false") << "\n";
  }
  return t.str();
}

std::vector<double> fit_incidences(const gd::Plan& plan) {
  std::vector<double> out;
  for (double d : plan.fit.incidences_deg) out.push_back(ga::deg_to_rad(d));
  if (out.empty()) out.push_back(0.0);  // the paper's protocol: normal incidence
  return out;
}

// Key of one measurement geometry (the same point in two candidate plans is computed once).
using PointKey = std::tuple<long long, long long, long long, int, int>;
PointKey key_of(const ga::MeasurementPoint& p) {
  auto q = [](double rad) { return std::llround(rad * 1e9); };  // 1e-9 rad: well below any step
  return {q(p.theta_i), q(p.theta_o), q(p.phi_o), static_cast<int>(p.lit_from), static_cast<int>(p.lobe)};
}

// The expanded plan's points that the fit will use: not masked, at a fitted incidence
// (within the fit's incidence tolerance), as analysis::PlannedPoint with the rig's indices.
std::vector<ga::MeasurementPoint> fitted_points(const gd::ExpandedPlan& expanded, const gd::Plan& plan) {
  const ga::FitOptions defaults;
  const auto incidences = fit_incidences(plan);
  std::vector<ga::MeasurementPoint> out;
  for (const auto& sp : expanded.points) {
    if (sp.masked) continue;
    const bool fitted = std::any_of(incidences.begin(), incidences.end(), [&](double inc) {
      return std::abs(sp.point.theta_i - inc) <= defaults.incidence_tolerance;
    });
    if (fitted) out.push_back(sp.point);
  }
  return out;
}

ga::PlannedPoint planned(const ga::MeasurementPoint& p, double n_ambient, double n_glass) {
  const ga::Directions d = ga::directions_from_point(p);
  ga::PlannedPoint out;
  out.wi = d.wi;
  out.wo = d.wo;
  out.eta_i = p.lit_from == ga::Medium::air ? n_ambient : n_glass;
  out.eta_t = p.lit_from == ga::Medium::air ? n_glass : n_ambient;
  return out;
}

struct Candidate {
  gd::Plan plan;
  double outgoing_step = 0.0, refine_step = 0.0;  // rad; refine_step 0: refinement off
  std::vector<ga::MeasurementPoint> fitted_points;
  std::size_t fitted = 0;
  // A lower bound of the rig time: integration and settle of the fitted incidences alone (the
  // whole plan measures these points and more; motion and references only add).
  double lower_bound = 0.0;
  bool expanded = false;  // the whole plan expanded: points and rig_time are set
  std::size_t points = 0;
  double rig_time = 0.0;
  double information = 0.0;  // of log alpha, summed over the fitted points
  double sigma = 0.0;
};

void expand_whole(Candidate& c, const protocol::Rig& rig) {
  const gd::ExpandedPlan e = gd::expand_plan(c.plan, rig);
  c.points = e.points.size() - static_cast<std::size_t>(e.masked);
  c.rig_time = e.estimate.total();
  c.expanded = true;
}

// Every variant of `plan` in the search space with its fitted points (from the plan restricted to
// the fitted incidences: ordering a whole dense plan is the expensive part, so it waits until the
// variant could win). Variants the planner refuses are left out.
std::vector<Candidate> variants(const gd::Plan& plan, const protocol::Rig& rig) {
  std::vector<Candidate> out;
  auto add = [&](gd::Plan p, double outgoing, double refine) {
    try {
      Candidate c;
      gd::Plan fitted_only = p;
      fitted_only.incidences = fit_incidences(p);
      const gd::ExpandedPlan e = gd::expand_plan(fitted_only, rig);
      c.fitted_points = fitted_points(e, p);
      c.fitted = c.fitted_points.size();
      c.lower_bound = e.estimate.integration + e.estimate.settle;
      c.plan = std::move(p);
      c.outgoing_step = outgoing;
      c.refine_step = refine;
      out.push_back(std::move(c));
    } catch (const gd::PlanError&) {
      // e.g. a refinement step that would give more points than the planner allows
    }
  };
  const bool refined = plan.near_specular.half_width > 0 || plan.near_refraction.half_width > 0 ||
                       plan.near_critical.half_width > 0;
  add(plan, 0.0, 0.0);  // the plan as written is a candidate too (steps 0: "as written")
  for (double step_deg : kStepLadder) {
    const double step = ga::deg_to_rad(step_deg);
    std::vector<double> refines{0.0};
    if (refined)
      for (double r : kStepLadder)
        if (r < step_deg) refines.push_back(ga::deg_to_rad(r));
    for (double refine : refines) {
      gd::Plan p = plan;
      for (auto& range : p.outgoing) range.step = step;
      for (gd::Refinement* r : {&p.near_specular, &p.near_refraction, &p.near_critical}) {
        if (!(r->half_width > 0)) continue;
        if (refine > 0)
          r->step = refine;
        else
          *r = gd::Refinement{};
      }
      add(std::move(p), step, refine);
    }
  }
  return out;
}

int run_plan(const PlanCommandOptions& o) {
  if (!(o.target_sigma > 0.0) || !std::isfinite(o.target_sigma))
    throw PlanCommandError(2, "--target-sigma must be a positive number (sigma of alpha, e.g. 0.002)");
  if (!(o.alpha > 0.0) || !std::isfinite(o.alpha))
    throw PlanCommandError(2, "--alpha must be a positive number (the expected roughness, e.g. 0.394)");
  protocol::Rig rig;
  gd::Plan plan;
  try {
    rig = protocol::load_rig(o.rig_file);
  } catch (const std::exception& e) {
    throw PlanCommandError(1, std::string("rig file refused: ") + e.what());
  }
  try {
    plan = gd::load_plan(o.plan_file, rig);
    if (o.fit_only) plan.incidences = fit_incidences(plan);
    gd::expand_plan(plan, rig);  // refused as a whole here, with the planner's message
  } catch (const std::exception& e) {
    throw PlanCommandError(1, std::string("plan refused: ") + e.what());
  }

  const ga::Microfacet<double> model{o.model == "beckmann" ? ga::Distribution::beckmann
                                     : o.model == "phong"  ? ga::Distribution::phong
                                                           : ga::Distribution::ggx,
                                     o.alpha};
  ga::DesignOptions design;
  design.noise.relative = o.relative_noise;
  design.noise.floor = o.noise_floor;
  if (!plan.fit.point_model) design.aperture = gd::aperture_of(rig);
  if (auto why = design.validate()) throw PlanCommandError(2, "noise model refused: " + *why);
  const double n_glass = o.eta > 0.0 ? o.eta : rig.sample.index;
  const double n_ambient = gd::rig_optics(rig).ambient_index;

  std::vector<Candidate> candidates = variants(plan, rig);
  if (candidates.empty() || candidates.front().outgoing_step != 0.0)
    throw PlanCommandError(1, "the planner refuses the plan as written on this rig");

  // Without a free scale the information of log alpha is additive over points (design.hpp):
  // each distinct geometry is evaluated once, and a candidate's information is the sum.
  std::map<PointKey, std::size_t> index;
  std::vector<ga::PlannedPoint> unique;
  std::vector<std::vector<std::size_t>> members(candidates.size());
  for (std::size_t c = 0; c < candidates.size(); ++c) {
    for (const auto& mp : candidates[c].fitted_points) {
      const auto [it, inserted] = index.emplace(key_of(mp), unique.size());
      if (inserted) unique.push_back(planned(mp, n_ambient, n_glass));
      members[c].push_back(it->second);
    }
  }
  ga::SigmaPrediction all;
  try {
    all = ga::predict_sigma(model, unique, design);
  } catch (const std::invalid_argument& e) {
    throw PlanCommandError(1, std::string("prediction refused: ") + e.what());
  }
  if (!all.ok && all.information_per_point.empty()) throw PlanCommandError(1, "prediction refused: " + all.refusal);
  for (std::size_t c = 0; c < candidates.size(); ++c) {
    for (std::size_t k : members[c]) candidates[c].information += all.information_per_point[k];
    candidates[c].sigma = candidates[c].information > 0.0 ? model.alpha / std::sqrt(candidates[c].information)
                                                          : std::numeric_limits<double>::infinity();
  }

  Candidate& given = candidates.front();
  expand_whole(given, rig);
  const Candidate* closest = &given;
  std::vector<Candidate*> reaching;
  for (Candidate& c : candidates) {
    if (c.sigma < closest->sigma) closest = &c;
    if (c.sigma <= o.target_sigma) reaching.push_back(&c);
  }
  // Shortest estimated rig time among those reaching the target (fewer points on a tie); a
  // variant whose lower bound is past the best so far cannot win and is not expanded.
  std::stable_sort(reaching.begin(), reaching.end(),
                   [](const Candidate* a, const Candidate* b) { return a->lower_bound < b->lower_bound; });
  const Candidate* best = nullptr;
  for (Candidate* c : reaching) {
    if (best && c->lower_bound > best->rig_time) break;
    if (!c->expanded) {
      try {
        expand_whole(*c, rig);
      } catch (const gd::PlanError&) {
        continue;  // the whole plan is refused where the fitted incidences alone were not
      }
    }
    if (!best || c->rig_time < best->rig_time || (c->rig_time == best->rig_time && c->points < best->points))
      best = c;
  }

  auto describe = [](const Candidate& c) {
    std::string steps = c.outgoing_step == 0.0
                            ? std::string("steps as written")
                            : "outgoing step " + deg(c.outgoing_step) + " deg, refinement " +
                                  (c.refine_step > 0.0 ? "step " + deg(c.refine_step) + " deg" : std::string("off"));
    char text[256];
    if (c.expanded)
      std::snprintf(text, sizeof text, "%zu points (%zu fitted), estimated rig time %.1f s, predicted sigma(alpha) %.3g",
                    c.points, c.fitted, c.rig_time, c.sigma);
    else
      std::snprintf(text, sizeof text, "%zu points fitted, predicted sigma(alpha) %.3g", c.fitted, c.sigma);
    return steps + ": " + text;
  };
  std::ostringstream report;
  report << "# gonioctl plan: " << ga::to_string(model.distribution) << " alpha " << fmt("%.6g", model.alpha)
         << ", eta " << fmt("%.6g", n_glass) << ", "
         << (plan.fit.point_model ? std::string("point-value model")
                                  : "aperture-averaged (detector half-angle " + deg(design.aperture.detector_half_angle) +
                                        " deg, source " + deg(design.aperture.source_half_angle) + " deg)")
         << "\n# noise: " << fmt("%.4g", 100.0 * design.noise.relative) << " % relative, floor "
         << fmt("%.4g", design.noise.floor) << " /sr; fitted incidences (deg): "
         << number_list(fit_incidences(plan), true) << "\n";
  if (!(design.noise.floor > 0.0))
    report << "# note: no --noise-floor: every point counts as measured, also far in the tails where the detector "
              "reads noise; for narrow lobes give the floor (NEP / (P_i Omega_d), 1/sr), or the prediction is "
              "optimistic\n";
  report << "# given plan " << o.plan_file << ": " << describe(given) << "\n";
  report << "# search: outgoing step " << number_list(kStepLadder, false)
         << " deg, refinement off or any smaller step; " << candidates.size() << " plans, shortest rig time wins\n";
  if (!best) {
    std::cerr << report.str() << "# closest: " << describe(*closest) << "\n";
    throw PlanCommandError(2, "no plan in the search space reaches sigma(alpha) <= " + fmt("%.3g", o.target_sigma) +
                                  " (the best is " + fmt("%.3g", closest->sigma) +
                                  "): raise --target-sigma, add incidences to the [fit] table, or lower the noise");
  }
  report << "# target sigma(alpha) <= " << fmt("%.3g", o.target_sigma) << ": proposed " << describe(*best) << "\n";
  gd::Plan proposed = best->plan;
  if (best != &given) {
    proposed.description = (proposed.description.empty() ? "" : proposed.description + "; ") +
                           "proposed by gonioctl plan for sigma(alpha) <= " + fmt("%.3g", o.target_sigma);
  }
  const std::string toml = plan_toml(proposed);
  if (!o.output.empty()) {
    std::ofstream out(o.output);
    out << report.str() << toml;
    if (!out) throw PlanCommandError(1, "cannot write " + o.output);
    std::cout << report.str() << "# written to " << o.output << "\n";
  } else {
    std::cout << report.str() << "\n" << toml;
  }
  return 0;
}

}  // namespace

void add_plan_commands(CLI::App& app, int& exit_code) {
  auto o = std::make_shared<PlanCommandOptions>();
  CLI::App* cmd = app.add_subcommand(
      "plan", "offline: predict sigma(alpha) of a plan's fit (Fisher information) and propose the shortest "
              "plan reaching --target-sigma, printed as a plan file");
  cmd->add_option("PLAN", o->plan_file, "plan file (TOML, docs/plan-file.md)")->required();
  cmd->add_option("--rig", o->rig_file, "rig file (TOML, docs/rig-file.md)")->required();
  cmd->add_option("--target-sigma", o->target_sigma, "wanted standard uncertainty of alpha")->required();
  cmd->add_option("--model", o->model, "expected distribution (default ggx)")
      ->check(CLI::IsMember({"ggx", "beckmann", "phong"}));
  cmd->add_option("--alpha", o->alpha, "expected alpha (Phong: exponent; default 0.394, ground glass)");
  cmd->add_option("--eta", o->eta, "sample index (default the rig's [sample] index)");
  cmd->add_option("--relative-noise", o->relative_noise,
                  "relative uncertainty per point (default 0.01: the fit's relative sigma floor)");
  cmd->add_option("--noise-floor", o->noise_floor, "absolute noise floor, 1/sr (default 0)");
  cmd->add_flag("--fit-only", o->fit_only, "propose only the fitted incidences (no validation incidences)");
  cmd->add_option("-o,--output", o->output, "write the proposed plan (with the report as comments) to this file");
  cmd->callback([o, &exit_code] {
    try {
      exit_code = run_plan(*o);
    } catch (const PlanCommandError& e) {
      std::cerr << "gonioctl plan: " << e.what() << "\n";
      exit_code = e.code();
    }
  });
}

}  // namespace gonio::cli
