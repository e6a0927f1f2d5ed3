// Error against run time (issue 6): what a sweep's density buys in accuracy of alpha, what the
// Fisher prediction (analysis/design.hpp) says beforehand, and what the fit's settings cost.
//
// Table 1, sweep density: for each simulated sample (ground glass GGX 0.394, acid-etched GGX 0.553,
// anti-glare Beckmann 0.023; the example rig's 0.5 deg detector half-angle), normal-incidence
// sweeps of increasing density run on gonio-sim by goniod (real processes, tests/support's
// SimulatedRig), each fitted by gonio::daemon::fit_stored_run with the paper's protocol
// (aperture-averaged, normal incidence; the true family only). Columns: points, rig time
// (measured: first reference to last sample, gonio-sim's clock) and goniod's estimate, |alpha -
// truth|, the fit's reported sigma, the Fisher prediction before the sweep (1 % relative noise:
// fit_input's relative sigma floor, which sets the fit's weights), and whether the error is
// within 2 reported sigma.
// Table 2, fit cost: synthetic aperture-averaged data (analysis library, 1 % noise) fitted with
// varied solver settings (starts, LM iterations, tolerances) and aperture quadrature tolerance
// (the fixed rule's order follows it); fit time (median of repeats, wall) against |alpha -
// truth| and |alpha - reference| (the tightest settings: the solver's and the rule's own error).
//
// usage: bench_error_vs_time [density|cost|all]   (default all)
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <numbers>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/design.hpp"
#include "gonio/analysis/fit.hpp"
#include "gonio/analysis/geometry.hpp"
#include "gonio/daemon/fit_input.hpp"
#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/rig_model.hpp"
#include "gonio/daemon/store.hpp"
#include "gonio/protocol/rig.hpp"
#include "gonio/protocol/version.hpp"
#include "rig_harness.hpp"

namespace {

namespace ga = gonio::analysis;
namespace gd = gonio::daemon;
using Clock = std::chrono::steady_clock;
constexpr double kDeg = std::numbers::pi / 180.0;

// The simulated detector (rigs/single-interface.toml [simulator]): read noise per reading and the
// direct beam, and the detector's solid angle, give the BSDF noise floor; goniod flags a reading
// below 3 x the darks' spread (engine.cpp), and the fit leaves those out.
constexpr double kReadNoise = 5.0e-13;    // A rms per reading
constexpr double kSourcePower = 1.0e-3;   // A, the direct beam
constexpr int kRepeats = 2;               // readings per point (plan_text)

struct SampleCase {
  const char* name;
  const char* model;  // gonio-sim --sample-model and the fitted family
  ga::Distribution distribution;
  double alpha;
};

struct Density {
  double step;           // deg, outgoing range step over [-from, from]
  double from;           // deg
  double refine_width;   // deg half-width around the refracted direction (0: none)
  double refine_step;    // deg
};

std::string plan_text(const SampleCase& s, const Density& d) {
  std::ostringstream t;
  t << "[plan]\nname = \"density " << s.name << " step " << d.step << "\"\n"
    << "[sweep]\nincidences = [0.0]\nsides = [\"transmission\"]\n"
    << "[[sweep.outgoing]]\nside = \"transmission\"\nfrom = " << -d.from << "\nto = " << d.from
    << "\nstep = " << d.step << "\n";
  if (d.refine_width > 0)
    t << "[sweep.refine]\nnear_refraction = { half_width = " << d.refine_width << ", step = " << d.refine_step
      << " }\n";
  t << "[acquisition]\nintegration = 0.2\nrepeats = " << kRepeats << "\n";
  return t.str();
}

// The Fisher prediction on the plan's expanded points (what gonioctl plan computes), with the
// noise the fit weighs by (1 % relative, fit_input's floor) and the detector's floor.
double predicted_sigma(const SampleCase& s, const gd::Plan& plan, const gonio::protocol::Rig& rig) {
  const auto expanded = gd::expand_plan(plan, rig);
  std::vector<ga::PlannedPoint> points;
  for (const auto& sp : expanded.points) {
    if (sp.masked || std::abs(sp.point.theta_i) > 0.5 * kDeg) continue;
    const auto dirs = ga::directions_from_point(sp.point);
    ga::PlannedPoint p;
    p.wi = dirs.wi;
    p.wo = dirs.wo;
    p.eta_i = gd::rig_optics(rig).ambient_index;
    p.eta_t = rig.sample.index;
    points.push_back(p);
  }
  ga::DesignOptions design;
  design.noise.relative = gd::FitInputOptions{}.relative_sigma_floor;
  design.aperture = gd::aperture_of(rig);
  const double half = design.aperture.detector_half_angle;
  const double omega = 2.0 * std::numbers::pi * (1.0 - std::cos(half));
  design.noise.floor = kReadNoise / std::sqrt(double{kRepeats}) / (kSourcePower * omega);
  design.drop_below_floor = 3.0 * std::sqrt(double{kRepeats});  // 3 x one reading's noise
  const auto r = ga::predict_sigma({s.distribution, s.alpha}, points, design);
  return r.ok ? r.sigma_alpha : std::nan("");
}

int density_table() {
  const SampleCase samples[] = {{"ground", "ggx", ga::Distribution::ggx, 0.394},
                                {"acid-etched", "ggx", ga::Distribution::ggx, 0.553},
                                {"anti-glare", "beckmann", ga::Distribution::beckmann, 0.023}};
  std::printf("Table 1: sweep density (normal incidence, transmission, 0.2 s x 2 readings per point; fit: "
              "aperture-averaged, true family; predicted: Fisher, 1 %% relative noise and the detector's floor)\n");
  std::printf("%-12s %7s %7s %9s %9s %11s %11s %11s %11s %9s %11s %6s %7s %12s %11s %8s\n", "sample", "step", "points", "rig s",
              "est. s", "|error|", "sigma", "predicted", "pred*Birge", "chi2/N", "rel. error", "<=2s", "wall s", "|err| +scale", "sigma", "scale");
  int failures = 0;
  for (const SampleCase& s : samples) {
    const bool narrow = s.distribution == ga::Distribution::beckmann;
    // Anti-glare: the lobe is a few degrees wide; coarse steps outside, the density is inside.
    std::vector<Density> densities;
    if (narrow)
      for (double r : {1.0, 0.5, 0.25, 0.1}) densities.push_back({10.0, 80.0, 3.0, r});
    else
      for (double st : {10.0, 5.0, 2.5, 1.0, 0.5}) densities.push_back({st, 85.0, 0.0, 0.0});
    for (const Density& d : densities) {
      const auto w0 = Clock::now();
      gonio::test::RigOptions options;
      options.sample_model = s.model;
      options.alpha = s.alpha;
      // Low: every wall millisecond goniod spends between points (HTTP, SQLite, Modbus polls)
      // passes time_scale ms of rig time on gonio-sim's clock.
      options.time_scale = 10;
      gonio::test::SimulatedRig rig(options);
      const std::string text = plan_text(s, d);
      auto [status, body] = rig.post("/v1/runs", {{"plan_toml", text}, {"plan_name", "density.toml"}});
      if (status != 201) {
        std::fprintf(stderr, "bench_error_vs_time: plan refused (%d): %s\n", status, body.dump().c_str());
        return 1;
      }
      const auto run = body.at("id").get<std::int64_t>();
      const auto done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 600);
      if (done.at("state") != "completed") {
        std::fprintf(stderr, "bench_error_vs_time: run ended %s\n", done.dump().c_str());
        return 1;
      }
      rig.stop_goniod();
      const auto rig_config = gonio::protocol::load_rig(rig.rig_file());
      const auto plan = gd::parse_plan(text, "density.toml", rig_config);
      const double predicted = predicted_sigma(s, plan, rig_config);
      const double estimate = gd::expand_plan(plan, rig_config).estimate.total();
      gd::Store store(rig.db_file());
      double t_first = 1e300, t_last = 0;
      for (const auto& r : store.references(run)) t_first = std::min(t_first, r.rig_time);
      std::size_t points = 0;
      for (const auto& r : store.samples(run)) {
        t_first = std::min(t_first, r.rig_time);
        t_last = std::max(t_last, r.rig_time);
        ++points;
      }
      const auto fitted = gd::fit_stored_run(store, run, {{"models", {s.model}}}, gonio::protocol::kSoftwareVersion);
      const auto& f = fitted.report.fits.at(0);
      // The same with a free overall scale: a calibration error of the BSDF no longer biases alpha.
      const auto scaled = gd::fit_stored_run(store, run, {{"models", {s.model}}, {"fit_scale", true}},
                                             gonio::protocol::kSoftwareVersion);
      const auto& fs = scaled.report.fits.at(0);
      const double error = std::abs(f.alpha - s.alpha);
      const bool within = f.ok && error <= 2.0 * f.alpha_sigma;
      failures += !f.ok;
      char step[32];
      if (narrow)
        std::snprintf(step, sizeof step, "%g/%g", d.step, d.refine_step);
      else
        std::snprintf(step, sizeof step, "%g", d.step);
      std::printf("%-12s %7s %7zu %9.1f %9.1f %11.3e %11.3e %11.3e %11.3e %9.3g %10.3f%% %6s %7.1f %12.3e %11.3e %8.5f%s\n",
                  s.name, step,
                  points, t_last - t_first, estimate, error, f.alpha_sigma, predicted,
                  predicted * std::sqrt(std::max(1.0, f.reduced_chi2)), f.reduced_chi2, 100.0 * error / s.alpha,
                  within ? "yes" : "no", std::chrono::duration<double>(Clock::now() - w0).count(),
                  std::abs(fs.alpha - s.alpha), fs.alpha_sigma, fs.scale,
                  f.ok ? (fs.ok ? "" : ("  (+scale refused: " + fs.refusal + ")").c_str())
                       : ("  refused: " + f.refusal).c_str());
      std::fflush(stdout);
    }
  }
  std::printf("(step: outgoing step in deg; anti-glare: outside step / step within 3 deg of the refracted "
              "direction. rig s: measured on gonio-sim's clock, first reference to last sample; est. s: goniod's estimate;\n"
              " sigma: the fit's reported sigma (covariance; the sandwich's when the model does not describe the data, fit.hpp); predicted: Fisher before the "
              "sweep; pred*Birge: predicted x sqrt(chi2/N), the prediction at the noise the fit found;\n"
              " +scale: the same fit with a free overall scale, its |error|, sigma and the scale found)\n\n");
  return failures == 0 ? 0 : 1;
}

// Synthetic anti-glare / ground-glass data through the adaptive aperture average (tight tolerance).
std::vector<ga::MeasuredSample> synthetic(const ga::Microfacet<double>& truth, const ga::ApertureOptions& cone,
                                          double from, double to, double step, unsigned seed) {
  ga::ApertureOptions exact = cone;
  exact.tolerance = 1e-9;
  std::mt19937 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<ga::MeasuredSample> out;
  for (double t = from; t <= to + 1e-9; t += step) {
    ga::MeasuredSample s;
    s.wo = {-std::sin(t * kDeg), 0.0, -std::cos(t * kDeg)};
    const double f = ga::aperture_average(truth, s.wi, s.wo, s.eta_i, s.eta_t, exact).value;
    if (!(f > 1e-4)) continue;  // under a realistic floor: not a measurement
    s.value = f * std::exp(0.01 * normal(rng));
    s.sigma = 0.01 * s.value;
    out.push_back(s);
  }
  return out;
}

struct Setting {
  const char* label;
  int starts, max_iterations;
  double function_tolerance, parameter_tolerance, aperture_tolerance;
};

int cost_table() {
  const struct {
    const char* name;
    ga::Microfacet<double> truth;
    double from, to, step;
  } cases[] = {{"anti-glare", {ga::Distribution::beckmann, 0.023}, -6.0, 6.0, 0.1},
               {"ground", {ga::Distribution::ggx, 0.394}, -85.0, 85.0, 1.0}};
  const Setting settings[] = {
      {"reference (tightest)", 15, 100, 1e-15, 1e-14, 1e-7},
      {"default", 7, 10, 1e-12, 1e-10, 1e-4},
      {"starts 3", 3, 10, 1e-12, 1e-10, 1e-4},
      {"starts 1", 1, 10, 1e-12, 1e-10, 1e-4},
      {"iterations 3", 7, 3, 1e-12, 1e-10, 1e-4},
      {"iterations 50", 7, 50, 1e-12, 1e-10, 1e-4},
      {"tolerances 1e-6", 7, 10, 1e-6, 1e-6, 1e-4},
      {"quadrature 1e-2", 7, 10, 1e-12, 1e-10, 1e-2},
      {"quadrature 1e-3", 7, 10, 1e-12, 1e-10, 1e-3},
      {"quadrature 1e-5", 7, 10, 1e-12, 1e-10, 1e-5},
      {"quadrature 1e-6", 7, 10, 1e-12, 1e-10, 1e-6},
      {"fast: 3 starts, 1e-3", 3, 10, 1e-12, 1e-10, 1e-3},
  };
  std::printf("Table 2: fit cost (synthetic, 1 %% noise, normal incidence, 0.5 deg detector half-angle, "
              "aperture-averaged fit of the true family, one model; wall ms median of 3)\n");
  std::printf("%-11s %-22s %6s %6s %8s %8s %8s | %9s %12s %12s %11s %5s\n", "sample", "settings", "starts",
              "iters", "ftol", "ptol", "quad", "fit ms", "|a - truth|", "|a - ref|", "sigma", "rules");
  ga::ApertureOptions cone;
  cone.detector_half_angle = std::atan(2.0 / 229.0);
  for (const auto& c : cases) {
    const auto data = synthetic(c.truth, cone, c.from, c.to, c.step, 7);
    double reference = 0.0;
    for (const Setting& s : settings) {
      ga::FitOptions o;
      o.models = {c.truth.distribution};
      o.aperture = ga::ApertureModel::averaged;
      o.aperture_options = cone;
      o.aperture_options.tolerance = s.aperture_tolerance;
      o.starts = s.starts;
      o.max_iterations = s.max_iterations;
      o.function_tolerance = s.function_tolerance;
      o.parameter_tolerance = s.parameter_tolerance;
      std::vector<double> times;
      ga::FitReport report;
      for (int k = 0; k < 3; ++k) {
        const auto t0 = Clock::now();
        report = ga::fit(data, o);
        times.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
      }
      std::sort(times.begin(), times.end());
      if (report.refusal || report.fits.empty()) {
        std::printf("%-11s %-22s refused: %s\n", c.name, s.label, report.refusal.value_or("no fit").c_str());
        continue;
      }
      const auto& f = report.fits[0];
      if (&s == &settings[0]) reference = f.alpha;
      std::printf("%-11s %-22s %6d %6d %8.0e %8.0e %8.0e | %9.2f %12.3e %12.3e %11.3e %5d%s\n", c.name, s.label,
                  s.starts, f.iterations_total, s.function_tolerance, s.parameter_tolerance, s.aperture_tolerance,
                  1e3 * times[1], std::abs(f.alpha - c.truth.alpha), std::abs(f.alpha - reference), f.alpha_sigma,
                  f.aperture_rebuilds, f.ok ? "" : ("  refused: " + f.refusal).c_str());
      std::fflush(stdout);
    }
  }
  std::printf("(iters: LM iterations over all starts; quad: aperture quadrature tolerance the fixed rules are "
              "built at; rules: rule rebuilds)\n\n");
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  const std::string what = argc > 1 ? argv[1] : "all";
  if (what != "density" && what != "cost" && what != "all") {
    std::fprintf(stderr, "usage: bench_error_vs_time [density|cost|all]\n");
    return 2;
  }
  int rc = 0;
  try {
    if (what == "cost" || what == "all") rc |= cost_table();
    if (what == "density" || what == "all") rc |= density_table();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_error_vs_time: %s\n", e.what());
    return 1;
  }
  return rc;
}
