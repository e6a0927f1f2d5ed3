// Fits on ground truths that no model describes exactly (issue 17), evaluated in analysis (no
// gonio-sim yet): the paper's plan geometry (plans/paper.toml: light from air, theta_i 0/30/60/80,
// transmission from -85 to 85 deg in 5 deg steps, refined to 1 deg within 12 deg of the refracted
// direction) through the rig's detector cone (rigs/single-interface.toml: half-angle atan(2/229)),
// 1 % relative noise, readings under 1e-4 /sr left out; the paper's protocol: every family fitted
// to normal incidence (aperture-averaged model, default options), predicted at the others.
//
// Truths:
//   ground            GGX 0.394, single scattering (the separable model itself: the control)
//   ground + ms       GGX 0.394 with multiple scattering: the random walk (multiple_scattering.hpp)
//   ggx 0.6 + ms      GGX 0.6 with multiple scattering
//   ggx 0.9 + ms      GGX 0.9 with multiple scattering
//   two-scale         0.6 GGX 0.3 + 0.4 GGX 0.6 (two roughness scales side by side)
//   in-between        sqrt(f_GGX f_Beckmann), both alpha 0.4: a lobe whose tails lie between the
//                     families' (GGX's power law and Beckmann's Gaussian fall-off); not a physical
//                     surface, but no family's shape
// A walk truth is the exact height-correlated single scattering (bsdf_height_correlated, cone by
// Gauss-Legendre) plus the walk's multiple scattering by next-event estimation over the cone; its
// Monte Carlo error is printed (largest relative standard error over the fitted, normal-incidence
// sweep, where the fit sees it).
//
// Columns: the best model by AIC; its alpha (seed 1); the mean reported sigma(alpha) over the
// seeds against the standard deviation of alpha over them (ratio); whether any model describes
// the data; the median relative error of the best model's prediction at 30, 60 and 80 deg (seed
// 1); the energy the fitted single-scattering model misses at normal incidence, 1 - (R + T) of
// the best fit (albedo()), and the walk's multiple-scattering share 1 - (R1 + T1).
// Usage: bench_truths [seeds]  (default 20; about a minute on one core)
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "gonio/analysis/albedo.hpp"
#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/fit.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/multiple_scattering.hpp"

namespace {

namespace ga = gonio::analysis;
using ga::Vec3d;
using Clock = std::chrono::steady_clock;

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kGlass = 1.51;
const double kHalfAngle = std::atan(2.0 / 229.0);

struct Point {
  double incidence;  // deg
  Vec3d wi, wo;
};

// plans/paper.toml's transmission sweep (theta_o signed, measured from -n; + is forward).
std::vector<Point> paper_plan() {
  std::vector<Point> out;
  for (double ti : {0.0, 30.0, 60.0, 80.0}) {
    const Vec3d wi{std::sin(ti * kDeg), 0.0, std::cos(ti * kDeg)};
    const double refracted = std::asin(std::sin(ti * kDeg) / kGlass) / kDeg;
    std::vector<double> thetas;
    for (double t = -85.0; t <= 85.0 + 1e-9; t += 5.0) thetas.push_back(t);
    for (double t = -12.0; t <= 12.0 + 1e-9; t += 1.0) thetas.push_back(refracted + t);
    std::sort(thetas.begin(), thetas.end());
    thetas.erase(std::unique(thetas.begin(), thetas.end(),
                             [](double a, double b) { return std::abs(a - b) < 1e-6; }),
                 thetas.end());
    for (double t : thetas) {
      if (std::abs(t) > 85.0) continue;
      // Forward (+) is away from the source's azimuth: wi has x > 0, the refracted ray x < 0.
      out.push_back({ti, wi, Vec3d{-std::sin(t * kDeg), 0.0, -std::cos(t * kDeg)}});
    }
  }
  return out;
}

double cone_average(const std::function<double(const Vec3d&)>& f, const Vec3d& axis) {
  // 6 x 12 Gauss-Legendre x midpoint in polar coordinates about the axis: the lobes here are
  // alpha >= 0.3, smooth across half a degree.
  static const double x[6] = {-0.9324695142, -0.6612093865, -0.2386191861,
                              0.2386191861,  0.6612093865,  0.9324695142};
  static const double w[6] = {0.1713244924, 0.3607615730, 0.4679139346,
                              0.4679139346, 0.3607615730, 0.1713244924};
  const ga::Frame frame(axis);
  const double a = kHalfAngle;
  double sum = 0.0, norm = 0.0;
  for (int i = 0; i < 6; ++i) {
    const double r = 0.5 * a * (1.0 + x[i]);
    for (int j = 0; j < 12; ++j) {
      const double psi = 2.0 * std::numbers::pi * (j + 0.5) / 12.0;
      const Vec3d d = frame.to_world({std::sin(r) * std::cos(psi), std::sin(r) * std::sin(psi), std::cos(r)});
      const double weight = w[i] * std::sin(r);
      sum += weight * f(d);
      norm += weight;
    }
  }
  return sum / norm;
}

struct Truth {
  std::string name;
  std::vector<double> values;  // per plan point
  double mc_error = 0.0;       // largest relative Monte Carlo error over the plan (walk truths)
  double ms_share = -1.0;      // walk: 1 - (R1 + T1) at normal incidence
};

Truth separable(const std::vector<Point>& plan, double alpha) {
  Truth t{"ground", {}, 0.0, -1.0};
  const ga::Microfacet<double> m{ga::Distribution::ggx, alpha};
  ga::ApertureOptions cone;
  cone.detector_half_angle = kHalfAngle;
  cone.tolerance = 1e-8;
  for (const Point& p : plan) t.values.push_back(ga::aperture_average(m, p.wi, p.wo, 1.0, kGlass, cone).value);
  return t;
}

// walks at normal incidence (the fitted sweep: its far tails, 3 decades under the peak, are mostly
// multiple scattering, and the truth's own noise there would read as model error), a fifth of it
// at the validation incidences.
Truth walk(const std::vector<Point>& plan, double alpha, const std::string& name, std::int64_t walks) {
  Truth t{name, {}, 0.0, 0.0};
  const ga::Microfacet<double> m{ga::Distribution::ggx, alpha};
  std::mt19937_64 rng(17);
  for (double ti : {0.0, 30.0, 60.0, 80.0}) {
    std::vector<ga::DetectorCone> cones;
    std::vector<std::size_t> index;
    Vec3d wi;
    for (std::size_t k = 0; k < plan.size(); ++k)
      if (plan[k].incidence == ti) {
        cones.push_back({plan[k].wo, kHalfAngle});
        index.push_back(k);
        wi = plan[k].wi;
      }
    ga::WalkOptions o;
    o.walks = ti == 0.0 ? walks : walks / 5;
    const ga::WalkResult r = ga::random_walk(m, wi, 1.0, kGlass, cones, o, rng);
    if (ti == 0.0) t.ms_share = 1.0 - r.R_single.value - r.T_single.value;
    t.values.resize(plan.size());
    for (std::size_t j = 0; j < cones.size(); ++j) {
      const double single = cone_average(
          [&](const Vec3d& d) { return ga::bsdf_height_correlated(m, wi, d, 1.0, kGlass); }, cones[j].axis);
      const ga::McEstimate& ms = r.cones[j].next_event_multiple;
      const double f = single + ms.value;
      t.values[index[j]] = f;
      if (f > 1e-4 && ti == 0.0) t.mc_error = std::max(t.mc_error, ms.sigma / f);
    }
  }
  return t;
}

Truth analytic(const std::vector<Point>& plan, const std::string& name,
               const std::function<double(const Vec3d&, const Vec3d&)>& f) {
  Truth t{name, {}, 0.0, -1.0};
  for (const Point& p : plan)
    t.values.push_back(cone_average([&](const Vec3d& d) { return f(p.wi, d); }, p.wo));
  return t;
}

std::vector<ga::MeasuredSample> noisy(const std::vector<Point>& plan, const Truth& truth, unsigned seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n01;
  std::vector<ga::MeasuredSample> out;
  for (std::size_t k = 0; k < plan.size(); ++k) {
    const double f = truth.values[k];
    const double v = f * (1.0 + 0.01 * n01(rng));
    if (!(f > 1e-4)) continue;  // under a realistic floor: not a measurement
    ga::MeasuredSample s;
    s.wi = plan[k].wi;
    s.wo = plan[k].wo;
    s.eta_i = 1.0;
    s.eta_t = kGlass;
    s.value = v;
    s.sigma = 0.01 * v;
    s.incidence = plan[k].incidence * kDeg;
    s.side = ga::Side::transmission;
    out.push_back(s);
  }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  const int seeds = argc > 1 ? std::max(2, std::atoi(argv[1])) : 20;
  const auto t0 = Clock::now();
  const std::vector<Point> plan = paper_plan();
  auto ggx = [](double a) { return ga::Microfacet<double>{ga::Distribution::ggx, a}; };
  std::vector<Truth> truths;
  truths.push_back(separable(plan, 0.394));
  truths.push_back(walk(plan, 0.394, "ground + ms", 2000000));
  truths.push_back(walk(plan, 0.6, "ggx 0.6 + ms", 2000000));
  truths.push_back(walk(plan, 0.9, "ggx 0.9 + ms", 2000000));
  truths.push_back(analytic(plan, "two-scale", [&](const Vec3d& wi, const Vec3d& wo) {
    return 0.6 * ga::bsdf(ggx(0.3), wi, wo, 1.0, kGlass) + 0.4 * ga::bsdf(ggx(0.6), wi, wo, 1.0, kGlass);
  }));
  truths.push_back(analytic(plan, "in-between", [&](const Vec3d& wi, const Vec3d& wo) {
    const ga::Microfacet<double> b{ga::Distribution::beckmann, 0.4};
    return std::sqrt(ga::bsdf(ggx(0.4), wi, wo, 1.0, kGlass) * ga::bsdf(b, wi, wo, 1.0, kGlass));
  }));
  const double truth_seconds = std::chrono::duration<double>(Clock::now() - t0).count();

  std::printf("Fits on truths no model describes exactly (issue 17): paper plan, %zu points, detector "
              "half-angle %.2f deg, 1 %% noise, %d seeds; fit at 0 deg, aperture-averaged, default options\n",
              plan.size(), kHalfAngle / kDeg, seeds);
  std::printf("%-12s %-8s | %-8s %9s | %9s %9s %5s | %-8s | %6s %6s %6s | %8s %8s | %8s\n", "truth", "MC err",
              "best", "alpha", "sigma", "scatter", "ratio", "any fit", "30 deg", "60 deg", "80 deg",
              "1-(R+T)", "ms share", "fits s");
  for (const Truth& t : truths) {
    const auto t1 = Clock::now();
    ga::FitOptions o;
    o.aperture = ga::ApertureModel::averaged;
    o.aperture_options.detector_half_angle = kHalfAngle;
    std::vector<double> alphas;
    double sigma_sum = 0.0;
    ga::FitReport first;
    for (int seed = 1; seed <= seeds; ++seed) {
      const ga::FitReport r = ga::fit(noisy(plan, t, static_cast<unsigned>(seed)), o);
      if (seed == 1) first = r;
      if (!first.best || !r.best || *r.best != *first.best) continue;  // the seed-1 winner's scatter
      for (const ga::ModelFit& f : r.fits)
        if (f.distribution == *first.best && f.ok) {
          alphas.push_back(f.alpha);
          sigma_sum += f.alpha_sigma;
        }
    }
    if (!first.best) {
      std::printf("%-12s no model accepted: %s\n", t.name.c_str(), first.comparison.c_str());
      continue;
    }
    const auto best = std::find_if(first.fits.begin(), first.fits.end(),
                                   [&](const ga::ModelFit& f) { return f.distribution == *first.best; });
    const std::size_t bi = static_cast<std::size_t>(best - first.fits.begin());
    const double n = static_cast<double>(alphas.size());
    double mean = 0.0, var = 0.0;
    for (double a : alphas) mean += a / n;
    for (double a : alphas) var += (a - mean) * (a - mean) / std::max(1.0, n - 1.0);
    const double scatter = std::sqrt(var), sigma = sigma_sum / n;
    double err[3] = {NAN, NAN, NAN};
    for (const ga::ValidationRow& v : first.validation[bi]) {
      const double deg = v.incidence / kDeg;
      for (int k = 0; k < 3; ++k)
        if (std::abs(deg - (k == 0 ? 30.0 : k == 1 ? 60.0 : 80.0)) < 0.5) err[k] = 100.0 * v.median_relative_error;
    }
    const ga::Albedo a = ga::albedo({best->distribution, best->alpha}, Vec3d{0, 0, 1}, 1.0, kGlass, 1e-6);
    char mc[16], share[16];
    std::snprintf(mc, sizeof mc, t.ms_share < 0 ? "exact" : "%.2f%%", 100.0 * t.mc_error);
    std::snprintf(share, sizeof share, t.ms_share < 0 ? "-" : "%.4f", t.ms_share);
    std::printf("%-12s %-8s | %-8s %9.5g | %9.3g %9.3g %5.2f | %-8s | %5.1f%% %5.1f%% %5.1f%% | %8.4f %8s | %8.1f\n",
                t.name.c_str(), mc, ga::to_string(*first.best).c_str(), best->alpha, sigma, scatter,
                sigma / scatter, first.any_describes_data ? "yes" : "no", err[0], err[1], err[2],
                1.0 - a.R - a.T, share, std::chrono::duration<double>(Clock::now() - t1).count());
    std::fflush(stdout);
  }
  std::printf("(best: lowest AIC at seed 1 (Phong's alpha is its exponent); sigma: mean reported sigma(alpha) over the "
              "seeds where that family won, scatter: their standard deviation;\n any fit: some model describes the "
              "data within their uncertainties (robust chi2/dof bound, fit.hpp); 30/60/80 deg: median |f_model / f - 1| "
              "of the best fit (seed 1);\n 1-(R+T): energy the fitted single-scattering model loses at normal "
              "incidence; ms share: the walk's multiple scattering, 1 - (R1 + T1); truths took %.1f s)\n",
              truth_seconds);
  return 0;
}
