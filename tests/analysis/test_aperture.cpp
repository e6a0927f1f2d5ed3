// Aperture averaging against brute-force references computed here: composite Gauss-Legendre in
// polar coordinates about the cone axis, on uniform panels much finer than the lobe (no
// adaptivity and no knowledge of where the peak is, so independent of the method under test).
#include <ceres/jet.h>
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <stdexcept>
#include <vector>

#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "quadrature.hpp"

namespace {

using namespace gonio::analysis;

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kGlass = 1.51;

struct Grid {
  int theta_panels = 32;
  int phi_panels = 64;
  int order = 6;
};

// 1/Omega int_cone g(w) dw over the cone of half-angle a about axis.
template <class G>
double reference_cone(const Vec3d& axis, double a, const Grid& grid, G&& g) {
  std::vector<double> x, w;
  gonio::test::gauss_legendre(grid.order, x, w);
  const Frame frame(axis);
  const double dtheta = a / grid.theta_panels, dphi = 2.0 * std::numbers::pi / grid.phi_panels;
  double total = 0.0;
  for (int i = 0; i < grid.theta_panels; ++i)
    for (std::size_t k = 0; k < x.size(); ++k) {
      const double theta = dtheta * (i + 0.5 + 0.5 * x[k]);
      double ring = 0.0;
      for (int j = 0; j < grid.phi_panels; ++j)
        for (std::size_t l = 0; l < x.size(); ++l) {
          const double phi = dphi * (j + 0.5 + 0.5 * x[l]);
          ring += w[l] * g(frame.to_world(spherical_direction(theta, phi)));
        }
      total += w[k] * std::sin(theta) * ring;
    }
  total *= 0.25 * dtheta * dphi;
  return total / (2.0 * std::numbers::pi * (1.0 - std::cos(a)));
}

double reference_average(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo,
                         double eta_i, double eta_t, double a, const Grid& grid = {}) {
  return reference_cone(wo, a, grid,
                        [&](const Vec3d& w) { return bsdf(model, wi, w, eta_i, eta_t); });
}

Microfacet<double> beckmann(double alpha) { return {Distribution::beckmann, alpha, G1Form::exact}; }
Microfacet<double> ggx(double alpha) { return {Distribution::ggx, alpha, G1Form::exact}; }

// Incident direction at theta (deg) in the xz plane; from below (inside the glass) if below.
Vec3d incident(double theta_deg, bool below = false) {
  const Vec3d v = spherical_direction(theta_deg * kDeg, 0.0);
  return below ? Vec3d{v.x, v.y, -v.z} : v;
}

// The refraction peak of wi (transmission), moved by offset_deg in the direction at azimuth
// toward (radians) about the peak (0: in the plane of incidence, away from the normal).
Vec3d refraction_peak(const Vec3d& wi, double eta_i, double eta_t, double offset_deg = 0.0,
                      double toward = 0.0) {
  const Vec3d t = *refract(wi, Vec3d{0, 0, 1}, eta_i / eta_t);
  const double theta = std::atan2(std::hypot(t.x, t.y), std::abs(t.z)) + offset_deg * kDeg;
  const Vec3d v = spherical_direction(theta, std::atan2(t.y, t.x));
  const Vec3d in_plane = t.z < 0 ? Vec3d{v.x, v.y, -v.z} : v;
  if (toward == 0.0) return in_plane;
  const Frame frame(t);
  return frame.to_world(spherical_direction(offset_deg * kDeg, toward));
}

struct Case {
  const char* name;
  Microfacet<double> model;
  Vec3d wi, wo;
  double eta_i, eta_t;
};

std::vector<Case> transmission_cases(const Microfacet<double>& m) {
  const Vec3d n0 = incident(0), i30 = incident(30), i60 = incident(60);
  const Vec3d glass40 = incident(40, true);  // critical angle 41.47 deg
  return {
      {"normal incidence, peak", m, n0, refraction_peak(n0, 1, kGlass), 1, kGlass},
      {"normal incidence, 0.4 deg off", m, n0, refraction_peak(n0, 1, kGlass, 0.4), 1, kGlass},
      {"30 deg, peak", m, i30, refraction_peak(i30, 1, kGlass), 1, kGlass},
      {"60 deg, peak", m, i60, refraction_peak(i60, 1, kGlass), 1, kGlass},
      {"60 deg, reflection peak", m, i60, Vec3d{-i60.x, 0, i60.z}, 1, kGlass},
      {"glass 40 deg, peak", m, glass40, refraction_peak(glass40, kGlass, 1), kGlass, 1},
      {"glass 40 deg, 3 deg off", m, glass40, refraction_peak(glass40, kGlass, 1, -3.0), kGlass,
       1},
  };
}

void expect_matches_reference(const Case& c, double half_angle,
                              const std::vector<double>& tolerances, const Grid& grid = {}) {
  const double ref = reference_average(c.model, c.wi, c.wo, c.eta_i, c.eta_t, half_angle, grid);
  for (const double tolerance : tolerances) {
    ApertureOptions options;
    options.detector_half_angle = half_angle;
    options.tolerance = tolerance;
    const ApertureAverage avg = aperture_average(c.model, c.wi, c.wo, c.eta_i, c.eta_t, options);
    SCOPED_TRACE(::testing::Message() << c.name << ", half-angle " << half_angle / kDeg
                                      << " deg, alpha " << c.model.alpha << ", tolerance "
                                      << tolerance);
    EXPECT_TRUE(avg.converged);
    EXPECT_GT(ref, 0.0);
    EXPECT_NEAR(avg.value, ref, tolerance * ref) << "evaluations " << avg.evaluations;
    // The error estimate must not be optimistic (above the reference's own rounding, ~1e-12).
    if (std::abs(avg.value - ref) > 1e-11 * ref) {
      EXPECT_GE(avg.error_estimate, 0.1 * std::abs(avg.value - ref));
    }
  }
}

TEST(Aperture, ZeroHalfAngleIsThePointValueInOneEvaluation) {
  const Microfacet<double> m = beckmann(0.023);
  const Vec3d wi = incident(30), wo = refraction_peak(wi, 1, kGlass, 0.2);
  const ApertureAverage avg = aperture_average(m, wi, wo, 1, kGlass, ApertureOptions{});
  EXPECT_EQ(avg.evaluations, 1);
  EXPECT_TRUE(avg.converged);
  EXPECT_EQ(avg.value, bsdf(m, wi, wo, 1.0, kGlass));
}

TEST(Aperture, Beckmann0023MatchesReference) {
  for (const Case& c : transmission_cases(beckmann(0.023)))
    expect_matches_reference(c, 0.5 * kDeg, {1e-3, 1e-4});
}

TEST(Aperture, Ggx0394MatchesReferenceAtEveryHalfAngle) {
  for (const double half_angle : {0.25, 0.5, 1.0, 2.0})
    for (const Case& c : transmission_cases(ggx(0.394)))
      expect_matches_reference(c, half_angle * kDeg, {1e-3, 1e-4});
}

TEST(Aperture, Beckmann0023PeakIsFarAboveTheAverage) {
  const Microfacet<double> m = beckmann(0.023);
  const Vec3d wi = incident(0), wo = refraction_peak(wi, 1, kGlass);
  ApertureOptions options;
  options.detector_half_angle = 0.5 * kDeg;
  const ApertureAverage avg = aperture_average(m, wi, wo, 1, kGlass, options);
  const double peak = bsdf(m, wi, wo, 1.0, kGlass);
  // The transmitted lobe is about as wide as the cone: the detector reads well under the peak.
  EXPECT_LT(avg.value, 0.75 * peak) << "peak " << peak << " average " << avg.value;
  EXPECT_GT(avg.value, 0.2 * peak);
}

// A lobe much narrower than the cone, anywhere in or near it: the method must find it.
TEST(Aperture, NarrowLobeInsideAndNearTheCone) {
  const Microfacet<double> m = beckmann(1e-3);
  const double a = 0.5 * kDeg;
  const Vec3d n0 = incident(0), i45 = incident(45), glass20 = incident(20, true);
  const std::vector<Case> cases = {
      {"air, normal, peak", m, n0, refraction_peak(n0, 1, kGlass), 1, kGlass},
      {"air, normal, 0.3 deg off", m, n0, refraction_peak(n0, 1, kGlass, 0.3, 1.0), 1, kGlass},
      {"air, normal, 0.49 deg off", m, n0, refraction_peak(n0, 1, kGlass, 0.49, 2.0), 1, kGlass},
      {"air, normal, 0.51 deg off", m, n0, refraction_peak(n0, 1, kGlass, 0.51, 0.5), 1, kGlass},
      {"glass 20 deg, peak", m, glass20, refraction_peak(glass20, kGlass, 1), kGlass, 1},
      {"glass 20 deg, 0.35 deg off", m, glass20, refraction_peak(glass20, kGlass, 1, 0.35, 1.3),
       kGlass, 1},
      {"air 45 deg, reflection 0.2 deg off", m, i45,
       Vec3d{-std::sin(45.2 * kDeg), 0, std::cos(45.2 * kDeg)}, 1, kGlass},
      // GGX's heavy tails reach far past the cone; Phong at the equivalent exponent (2e6).
      {"GGX, air, normal, 0.3 deg off", ggx(1e-3), n0, refraction_peak(n0, 1, kGlass, 0.3, 1.0),
       1, kGlass},
      {"Phong, air, normal, 0.3 deg off",
       {Distribution::phong, phong_from_beckmann(1e-3), G1Form::exact}, n0,
       refraction_peak(n0, 1, kGlass, 0.3, 1.0), 1, kGlass},
  };
  // The lobe (width ~ 0.02 deg from air) needs a much finer reference grid.
  const Grid fine{120, 240, 6};
  for (const Case& c : cases) expect_matches_reference(c, a, {1e-3, 1e-4}, fine);

  // Centred on the peak, the cone holds the whole lobe: the average is its transmitted power
  // over the cone's solid angle, about T / Omega with T ~ 0.96.
  ApertureOptions options;
  options.detector_half_angle = a;
  const ApertureAverage avg =
      aperture_average(m, n0, refraction_peak(n0, 1, kGlass), 1, kGlass, options);
  const double omega = 2.0 * std::numbers::pi * (1.0 - std::cos(a));
  EXPECT_NEAR(avg.value * omega, 1.0 - fresnel_dielectric(1.0, 1.0, kGlass), 0.01);
}

// A lobe a thousand times narrower than the cone, off the cone's axis but wholly inside it: the
// average is the lobe's integral int f dwo over Omega. Reference: that integral in the
// microfacet-normal domain, dwo = |dwo/dwm| dwm (17), on panels graded from alpha.
TEST(Aperture, VeryNarrowLobeOffAxisIsFound) {
  const double alpha = 1e-4, a = 0.5 * kDeg;
  const Microfacet<double> m = beckmann(alpha);
  for (const bool from_glass : {false, true}) {
    const Vec3d wi = from_glass ? incident(20, true) : incident(10);
    const double eta_i = from_glass ? kGlass : 1.0, eta_t = from_glass ? 1.0 : kGlass;
    // The peak 0.3 deg off the cone's axis, out of the plane of incidence.
    const Vec3d wo = refraction_peak(wi, eta_i, eta_t, 0.3, 1.0);
    const auto over_phi = [&](double theta_m) {
      double sum = 0.0;
      const int n = 64;
      for (int k = 0; k < n; ++k) {
        const Vec3d wm = spherical_direction(theta_m, 2.0 * std::numbers::pi * (k + 0.5) / n);
        const std::optional<Vec3d> o = refract(wi, wm, eta_i / eta_t);
        if (!o) continue;
        const double cos_im = std::abs(dot(wi, wm));
        sum += cos_im * (1.0 - fresnel_dielectric(cos_im, eta_i, eta_t)) * G(m, wi, *o, wm) *
               D(m, wm) / (std::abs(wi.z) * std::abs(o->z));
      }
      return sum * 2.0 * std::numbers::pi / n * std::sin(theta_m);
    };
    const double lobe = gonio::test::integrate(over_phi, 0.0, 40.0 * alpha, alpha / 8.0);
    const double omega = 2.0 * std::numbers::pi * (1.0 - std::cos(a));
    ApertureOptions options;
    options.detector_half_angle = a;
    const ApertureAverage avg = aperture_average(m, wi, wo, eta_i, eta_t, options);
    EXPECT_TRUE(avg.converged) << from_glass;
    EXPECT_NEAR(avg.value, lobe / omega, 1e-4 * lobe / omega) << from_glass;
  }
}

TEST(Aperture, EvaluationsGrowAsTheToleranceTightens) {
  const Case c = transmission_cases(beckmann(0.023))[2];
  const double a = 0.5 * kDeg;
  const double ref = reference_average(c.model, c.wi, c.wo, c.eta_i, c.eta_t, a, {64, 128, 8});
  int previous = 0;
  for (const double tolerance : {1e-2, 1e-4, 1e-6, 1e-8, 1e-10}) {
    ApertureOptions options;
    options.detector_half_angle = a;
    options.tolerance = tolerance;
    const ApertureAverage avg = aperture_average(c.model, c.wi, c.wo, c.eta_i, c.eta_t, options);
    EXPECT_TRUE(avg.converged) << tolerance;
    EXPECT_GE(avg.evaluations, previous) << tolerance;
    EXPECT_NEAR(avg.value, ref, std::max(tolerance, 1e-11) * ref) << tolerance;
    previous = avg.evaluations;
  }
  ApertureOptions loose, tight;
  loose.detector_half_angle = tight.detector_half_angle = a;
  loose.tolerance = 1e-2;
  tight.tolerance = 1e-10;
  EXPECT_GT(aperture_average(c.model, c.wi, c.wo, c.eta_i, c.eta_t, tight).evaluations,
            2 * aperture_average(c.model, c.wi, c.wo, c.eta_i, c.eta_t, loose).evaluations);
}

TEST(Aperture, BudgetExhaustionIsReportedAsUnconverged) {
  const Case c = transmission_cases(beckmann(1e-3))[1];
  ApertureOptions options;
  options.detector_half_angle = 0.5 * kDeg;
  options.tolerance = 1e-12;
  options.max_evaluations = 2000;
  const ApertureAverage avg = aperture_average(c.model, c.wi, c.wo, c.eta_i, c.eta_t, options);
  EXPECT_FALSE(avg.converged);
  EXPECT_GT(avg.error_estimate, options.tolerance * avg.value);
}

// Where the BSDF is smooth across the cone the average is the point value plus a curvature term
// that shrinks as the cone's half-angle squared.
TEST(Aperture, FlatRegionGivesThePointValue) {
  const Microfacet<double> m = ggx(1.0);
  const Vec3d wi = incident(30), wo = refraction_peak(wi, 1, kGlass, 10.0);
  const double point = bsdf(m, wi, wo, 1.0, kGlass);
  ApertureOptions options;
  options.tolerance = 1e-10;
  options.detector_half_angle = 0.2 * kDeg;
  const double wide = aperture_average(m, wi, wo, 1, kGlass, options).value;
  options.detector_half_angle = 0.1 * kDeg;
  const double narrow = aperture_average(m, wi, wo, 1, kGlass, options).value;
  EXPECT_NEAR(narrow, point, 1e-4 * point);
  const double ratio = (wide - point) / (narrow - point);
  EXPECT_NEAR(ratio, 4.0, 0.1);
}

TEST(Aperture, SourceConeMatchesNestedReference) {
  // GGX: both cones, reference nested over the source and the detector cones.
  {
    const Microfacet<double> m = ggx(0.394);
    const Vec3d wi = incident(30), wo = refraction_peak(wi, 1, kGlass, 0.3);
    ApertureOptions options;
    options.detector_half_angle = 1.0 * kDeg;
    options.source_half_angle = 0.5 * kDeg;
    const ApertureAverage avg = aperture_average(m, wi, wo, 1, kGlass, options);
    const Grid grid{3, 6, 4};
    const double ref = reference_cone(wi, options.source_half_angle, grid, [&](const Vec3d& v) {
      return reference_average(m, v, wo, 1, kGlass, options.detector_half_angle, grid);
    });
    EXPECT_TRUE(avg.converged);
    EXPECT_NEAR(avg.value, ref, 1e-4 * ref);
  }
  // Beckmann 0.023, both cones, the peak off the detector's axis.
  {
    const Microfacet<double> m = beckmann(0.023);
    const Vec3d wi = incident(0), wo = refraction_peak(wi, 1, kGlass, 0.3, 1.0);
    ApertureOptions options;
    options.detector_half_angle = 0.5 * kDeg;
    options.source_half_angle = 0.25 * kDeg;
    const ApertureAverage avg = aperture_average(m, wi, wo, 1, kGlass, options);
    const Grid grid{4, 8, 4};
    const double ref = reference_cone(wi, options.source_half_angle, grid, [&](const Vec3d& v) {
      return reference_average(m, v, wo, 1, kGlass, options.detector_half_angle, grid);
    });
    EXPECT_TRUE(avg.converged);
    EXPECT_NEAR(avg.value, ref, 1e-4 * ref);
  }
  // Beckmann 0.023, point detector: the source cone alone averages the lobe seen from wo.
  {
    const Microfacet<double> m = beckmann(0.023);
    const Vec3d wi = incident(0), wo = refraction_peak(wi, 1, kGlass, 0.2);
    ApertureOptions options;
    options.source_half_angle = 0.5 * kDeg;
    const ApertureAverage avg = aperture_average(m, wi, wo, 1, kGlass, options);
    const double ref = reference_cone(wi, options.source_half_angle, Grid{},
                                      [&](const Vec3d& v) { return bsdf(m, v, wo, 1.0, kGlass); });
    EXPECT_TRUE(avg.converged);
    EXPECT_NEAR(avg.value, ref, 1e-4 * ref);
    EXPECT_LT(avg.value, 0.9 * bsdf(m, wi, wo, 1.0, kGlass));
  }
}

TEST(Aperture, ConeStraddlingTheSurfacePlane) {
  const Microfacet<double> m = ggx(0.394);
  const Vec3d wi = incident(60);
  const Vec3d wo = spherical_direction(89.8 * kDeg, std::numbers::pi);  // near grazing reflection
  ApertureOptions options;
  options.detector_half_angle = 0.5 * kDeg;
  options.tolerance = 1e-4;
  const ApertureAverage avg = aperture_average(m, wi, wo, 1, kGlass, options);
  // The reference's panels cross the discontinuity at the plane: first order there only.
  const double ref = reference_average(m, wi, wo, 1, kGlass, options.detector_half_angle,
                                       Grid{64, 128, 6});
  EXPECT_TRUE(std::isfinite(avg.value));
  EXPECT_TRUE(avg.converged);
  EXPECT_NEAR(avg.value, ref, 2e-3 * ref);
}

TEST(ApertureRule, DoubleRuleEqualsTheAdaptiveResult) {
  const Microfacet<double> m = beckmann(0.023);
  const Vec3d wi = incident(30), wo = refraction_peak(wi, 1, kGlass, 0.25);
  ApertureOptions options;
  options.detector_half_angle = 0.5 * kDeg;
  options.tolerance = 1e-6;
  const ApertureRule rule = make_aperture_rule(m, wi, wo, 1, kGlass, options);
  const ApertureAverage adaptive = aperture_average(m, wi, wo, 1, kGlass, options);
  ASSERT_FALSE(rule.weights.empty());
  ASSERT_EQ(rule.weights.size(), rule.wo_nodes.size());
  ASSERT_EQ(rule.weights.size(), rule.wi_nodes.size());
  EXPECT_TRUE(rule.built.converged);
  EXPECT_EQ(rule.built.value, adaptive.value);
  EXPECT_NEAR(aperture_average(m, 1.0, kGlass, rule), adaptive.value, 1e-12 * adaptive.value);
  double sum = 0;
  for (const double w : rule.weights) {
    EXPECT_GT(w, 0.0);
    sum += w;
  }
  EXPECT_NEAR(sum, 1.0, 1e-8);  // the rule averages a constant exactly
  // Fixed nodes stay accurate for a nearby alpha (as during a fit).
  const Microfacet<double> moved = beckmann(0.023 * 1.1);
  EXPECT_NEAR(aperture_average(moved, 1.0, kGlass, rule),
              aperture_average(moved, wi, wo, 1, kGlass, options).value, 1e-4 * adaptive.value);
}

TEST(ApertureRule, JetDerivativeMatchesFiniteDifference) {
  using Jet = ceres::Jet<double, 1>;
  for (const Microfacet<double>& m0 : {beckmann(0.023), ggx(0.394)}) {
    const Vec3d wi = incident(0), wo = refraction_peak(wi, 1, kGlass, 0.3);
    ApertureOptions options;
    options.detector_half_angle = 0.5 * kDeg;
    const ApertureRule rule = make_aperture_rule(m0, wi, wo, 1, kGlass, options);
    const Microfacet<Jet> mj{m0.distribution, Jet(m0.alpha, 0), m0.g1_form};
    const Jet value = aperture_average(mj, 1.0, kGlass, rule);
    const double h = 1e-6 * m0.alpha;
    Microfacet<double> up = m0, down = m0;
    up.alpha += h;
    down.alpha -= h;
    const double fd =
        (aperture_average(up, 1.0, kGlass, rule) - aperture_average(down, 1.0, kGlass, rule)) /
        (2.0 * h);
    EXPECT_NEAR(value.a, aperture_average(m0, 1.0, kGlass, rule), 1e-13 * value.a);
    EXPECT_NE(value.v[0], 0.0);
    EXPECT_NEAR(value.v[0], fd, 1e-6 * std::abs(fd));
  }
}

TEST(Aperture, RefusesBadInputWithReasons) {
  const Microfacet<double> m = ggx(0.394);
  const Vec3d wi = incident(0), wo{0, 0, -1};
  ApertureOptions bad;
  bad.detector_half_angle = -0.1;
  EXPECT_TRUE(validate(bad).has_value());
  EXPECT_THROW(aperture_average(m, wi, wo, 1, kGlass, bad), std::invalid_argument);
  bad = {};
  bad.tolerance = 0;
  EXPECT_NE(validate(bad)->find("tolerance"), std::string::npos);
  bad = {};
  bad.source_half_angle = 2.0;
  EXPECT_NE(validate(bad)->find("source_half_angle"), std::string::npos);
  EXPECT_FALSE(validate(ApertureOptions{}).has_value());
  try {
    aperture_average(m, Vec3d{0, 0, 2}, wo, 1, kGlass, ApertureOptions{});
    ADD_FAILURE() << "a non-unit wi was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_NE(std::string(e.what()).find("wi"), std::string::npos);
  }
  EXPECT_THROW(aperture_average(ggx(0.0), wi, wo, 1, kGlass, ApertureOptions{}),
               std::invalid_argument);
  EXPECT_THROW(aperture_average(m, wi, wo, 0.5, kGlass, ApertureOptions{}), std::invalid_argument);
}

}  // namespace
