// The reference report: physics.md's reference values recomputed by the analysis library, side by
// side with the published numbers, plus the aperture effect that makes the fit need averaging.
#include <cmath>
#include <cstdio>
#include <numbers>

#include "gonio/analysis/albedo.hpp"
#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/microfacet.hpp"

namespace gonio::cli {
namespace {

namespace ga = gonio::analysis;
constexpr double kDeg = std::numbers::pi / 180.0;

int worst_row = 0;
double worst = 0.0;

void row(const char* what, double computed, double reference, double tolerance) {
  const double rel = std::abs(computed - reference) / std::abs(reference);
  const bool ok = rel <= tolerance;
  std::printf("  %-46s %14.6g %14.6g %10.2e  %s\n", what, computed, reference, rel, ok ? "ok" : "OFF");
  if (rel > worst) worst = rel;
  if (!ok) ++worst_row;
}

}  // namespace

int run_reference_report() {
  const double n = 1.51;
  std::printf("gonio reference report: Walter et al. 2007 microfacet models, n = %.2f\n\n", n);
  std::printf("  %-46s %14s %14s %10s\n", "quantity", "computed", "physics.md", "rel.diff");

  row("Fresnel F0 at normal incidence", ga::fresnel_dielectric(1.0, 1.0, n), 0.041285, 1e-5);
  row("critical angle from the glass, deg", *ga::critical_angle(n, 1.0) / kDeg, 41.47, 1e-4);

  const ga::Microfacet<double> ggx{ga::Distribution::ggx, 0.394};
  const double air_glass[] = {17.233, 2.5108, 0.30968, 0.063436, 0.010849};
  const double glass_air[] = {7.5580, 2.3052, 0.41850, 0.096246, 0.017090};
  char label[96];
  for (int k = 0; k < 5; ++k) {
    const double t = 10.0 * k * kDeg;
    const double f = ga::bsdf(ggx, ga::Vec3d{0, 0, 1}, ga::Vec3d{std::sin(t), 0, -std::cos(t)}, 1.0, n);
    std::snprintf(label, sizeof label, "GGX 0.394 f_t air->glass, theta_t %2d deg, 1/sr", 10 * k);
    row(label, f, air_glass[k], 1e-4);
  }
  for (int k = 0; k < 5; ++k) {
    const double t = 10.0 * k * kDeg;
    const double f = ga::bsdf(ggx, ga::Vec3d{0, 0, -1}, ga::Vec3d{std::sin(t), 0, std::cos(t)}, n, 1.0);
    std::snprintf(label, sizeof label, "GGX 0.394 f_t glass->air, theta_t %2d deg, 1/sr", 10 * k);
    row(label, f, glass_air[k], 1e-4);
  }
  const double ref_rt[3][2] = {{0.03333, 0.94618}, {0.03508, 0.93525}, {0.05222, 0.8670}};
  const int incidences[3] = {0, 30, 60};
  for (int k = 0; k < 3; ++k) {
    const double t = incidences[k] * kDeg;
    const ga::Albedo a = ga::albedo(ggx, ga::Vec3d{std::sin(t), 0, std::cos(t)}, 1.0, n);
    std::snprintf(label, sizeof label, "GGX 0.394 air->glass R at theta_i %2d deg", incidences[k]);
    row(label, a.R, ref_rt[k][0], 2e-3);
    std::snprintf(label, sizeof label, "GGX 0.394 air->glass T at theta_i %2d deg", incidences[k]);
    row(label, a.T, ref_rt[k][1], 2e-3);
  }

  // The aperture effect: a narrow Beckmann lobe read through a 0.5 deg detector cone.
  const ga::Microfacet<double> beckmann{ga::Distribution::beckmann, 0.023};
  const ga::Vec3d wi{0, 0, 1}, wo{0, 0, -1};
  const double point = ga::bsdf(beckmann, wi, wo, 1.0, n);
  ga::ApertureOptions options;
  options.detector_half_angle = 0.5 * kDeg;
  options.tolerance = 1e-6;
  const auto avg = ga::aperture_average(beckmann, wi, wo, 1.0, n, options);
  std::printf("\n  Beckmann 0.023, normal incidence, straight through, detector half-angle 0.5 deg:\n");
  std::printf("    point value %.6g 1/sr, aperture average %.6g 1/sr (%d evaluations): the detector\n"
              "    reads %.1f %% of the point peak, which is why the fit models the aperture.\n",
              point, avg.value, avg.evaluations, 100.0 * avg.value / point);

  std::printf("\n  %d of the rows off their tolerance; largest relative difference %.2e\n", worst_row,
              worst);
  return worst_row == 0 ? 0 : 1;
}

}  // namespace gonio::cli
