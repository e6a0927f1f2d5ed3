// Directional albedo: the reference values of physics.md, energy conservation, the smooth limit,
// agreement with an independent Monte Carlo estimate and with an independent quadrature of the
// Phong model written here, and refusals.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "gonio/analysis/albedo.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/sampling.hpp"
#include "gonio/analysis/vec3.hpp"
#include "quadrature.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;
using ga::Vec3d;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kGlass = 1.51;

Vec3d wi_of(double theta_deg, bool inside) {
  const double t = theta_deg * kDeg;
  return {std::sin(t), 0.0, inside ? -std::cos(t) : std::cos(t)};
}

ga::Albedo albedo_of(const ga::Microfacet<double>& m, double theta_deg, bool inside,
                     double tolerance = 1e-6) {
  return ga::albedo(m, wi_of(theta_deg, inside), inside ? kGlass : 1.0, inside ? 1.0 : kGlass,
                    tolerance);
}

TEST(Albedo, ReferenceValuesGgx0394AirIntoGlass) {
  const ga::Microfacet<double> ggx{Distribution::ggx, 0.394};
  struct Ref {
    double theta, R, T, tol_T;
  };
  // physics.md prints five decimals, except 0.8670 (four): half a unit of the last digit, plus
  // a hair for 0.8670, which we get as 0.866948 (an independent 8000^2 midpoint rule over wo
  // gives 0.86694 too).
  const Ref refs[] = {
      {0.0, 0.03333, 0.94618, 6e-6}, {30.0, 0.03508, 0.93525, 6e-6}, {60.0, 0.05222, 0.8670, 6e-5}};
  for (const Ref& r : refs) {
    const ga::Albedo a = albedo_of(ggx, r.theta, false);
    EXPECT_NEAR(a.R, r.R, 6e-6) << "theta_i = " << r.theta;
    EXPECT_NEAR(a.T, r.T, r.tol_T) << "theta_i = " << r.theta;
    EXPECT_LT(a.error_estimate, 1e-6);
    EXPECT_GT(a.evaluations, 0);
  }
}

TEST(Albedo, SmoothLimitIsFresnel) {
  // alpha = 1e-4: the integrals collapse onto the specular directions.
  for (Distribution d : {Distribution::ggx, Distribution::beckmann}) {
    const ga::Microfacet<double> m{d, 1e-4};
    for (double theta : {0.0, 30.0, 60.0}) {
      const double F = ga::fresnel_dielectric(std::cos(theta * kDeg), 1.0, kGlass);
      const ga::Albedo air = albedo_of(m, theta, false);
      EXPECT_NEAR(air.R, F, 2e-5) << theta;
      EXPECT_NEAR(air.T, 1.0 - F, 2e-5) << theta;
    }
    // Inside the glass, past the critical angle (41.47 deg): everything comes back.
    const ga::Albedo tir = albedo_of(m, 60.0, true);
    EXPECT_NEAR(tir.R, 1.0, 2e-5);
    EXPECT_NEAR(tir.T, 0.0, 1e-6);
    const double F = ga::fresnel_dielectric(std::cos(20.0 * kDeg), kGlass, 1.0);
    const ga::Albedo below = albedo_of(m, 20.0, true);
    EXPECT_NEAR(below.R, F, 2e-5);
    EXPECT_NEAR(below.T, 1.0 - F, 2e-5);
  }
}

// R + T <= 1 for Beckmann and GGX everywhere (exact Smith G1 conserves energy); for Phong only
// where its borrowed Beckmann-form G1 is close to its own Smith function (see the next test).
TEST(Albedo, EnergyConservation) {
  const double thetas[] = {0.0, 30.0, 60.0, 80.0, 89.0};
  const double alphas[] = {0.02, 0.1, 0.394, 1.0};
  for (Distribution d : {Distribution::ggx, Distribution::beckmann, Distribution::phong})
    for (double alpha_b : alphas)
      for (double theta : thetas)
        for (bool inside : {false, true}) {
          const bool phong = d == Distribution::phong;
          if (phong && (alpha_b > 0.2 || theta > 80.0)) continue;
          const ga::Microfacet<double> m{d, phong ? ga::phong_from_beckmann(alpha_b) : alpha_b};
          const ga::Albedo a = albedo_of(m, theta, inside, 1e-5);
          ASSERT_TRUE(std::isfinite(a.R) && std::isfinite(a.T));
          EXPECT_GE(a.R, 0.0);
          EXPECT_GE(a.T, 0.0);
          EXPECT_LE(a.R + a.T, 1.0 + 2e-5) << static_cast<int>(d) << " alpha " << alpha_b
                                           << " theta " << theta << (inside ? " inside" : " air");
        }
}

// Phong as physics.md's tables define it, written here from the formulas and not from
// microfacet.hpp: D = (alpha_p + 2)/(2 pi) cos^alpha_p theta_m, Beckmann's exact G1 with
// a = sqrt(0.5 alpha_p + 1)/tan theta_v (times chi+((v.m)/(v.n))), Fresnel (22), f_r (20), f_t (21).
struct IndependentPhong {
  double alpha_p;
  double D(const Vec3d& m) const {
    return m.z <= 0 ? 0.0 : (alpha_p + 2.0) / (2.0 * std::numbers::pi) * std::pow(m.z, alpha_p);
  }
  double G1(const Vec3d& v, const Vec3d& m) const {
    if (ga::dot(v, m) / v.z <= 0) return 0.0;
    const double sin_v = std::hypot(v.x, v.y);
    if (sin_v == 0) return 1.0;
    const double a = std::sqrt(0.5 * alpha_p + 1.0) * std::abs(v.z) / sin_v;
    return 2.0 / (1.0 + std::erf(a) + std::exp(-a * a) / (a * std::sqrt(std::numbers::pi)));
  }
  static double fresnel(double c, double eta_i, double eta_t) {
    const double g2 = eta_t * eta_t / (eta_i * eta_i) - 1.0 + c * c;
    if (g2 < 0) return 1.0;
    const double g = std::sqrt(g2), u = (c * (g + c) - 1.0) / (c * (g - c) + 1.0);
    return 0.5 * (g - c) * (g - c) / ((g + c) * (g + c)) * (1.0 + u * u);
  }
  // f_s(wi, wo) |wo.n|, light from above (wi.z > 0).
  double weighted(const Vec3d& wi, const Vec3d& wo, double eta_i, double eta_t) const {
    if (wo.z > 0) {
      const Vec3d h = ga::normalize(wi + wo);
      return fresnel(ga::dot(wi, h), eta_i, eta_t) * G1(wi, h) * G1(wo, h) * D(h) / (4.0 * wi.z);
    }
    Vec3d h = -ga::normalize(eta_i * wi + eta_t * wo);
    if (h.z < 0) h = -h;
    const double ih = ga::dot(wi, h), oh = ga::dot(wo, h), den = eta_i * ih + eta_t * oh;
    if (den == 0) return 0.0;
    return std::abs(ih) * std::abs(oh) / wi.z * eta_t * eta_t * (1.0 - fresnel(std::abs(ih), eta_i, eta_t)) *
           G1(wi, h) * G1(wo, h) * D(h) / (den * den);
  }
};

// R and T of IndependentPhong from air into glass: Gauss-Legendre over the sphere of wo (theta from
// +z, phi in [0, pi] doubled by the mirror symmetry), theta split at the horizon and where the
// refraction half-vector lies in the surface plane (wi.z = -eta wo.z: D steps there when
// alpha_p = 0). 64 panels of 8 points on each piece agree with 32 panels to 1e-6.
ga::Albedo independent_phong_albedo(double alpha_p, double theta_deg) {
  const IndependentPhong model{alpha_p};
  const Vec3d wi = wi_of(theta_deg, false);
  std::vector<double> x, w;
  gonio::test::gauss_legendre(8, x, w);
  constexpr int kPanels = 64;
  const double edges[] = {0.0, std::numbers::pi / 2, std::acos(-wi.z / kGlass), std::numbers::pi};
  const double dphi = std::numbers::pi / kPanels;
  double R = 0, T = 0;
  for (int piece = 0; piece < 3; ++piece) {
    const double dtheta = (edges[piece + 1] - edges[piece]) / kPanels;
    for (int a = 0; a < kPanels; ++a)
      for (std::size_t k = 0; k < x.size(); ++k) {
        const double theta = edges[piece] + dtheta * (a + 0.5 + 0.5 * x[k]);
        double ring = 0;
        for (int b = 0; b < kPanels; ++b)
          for (std::size_t l = 0; l < x.size(); ++l) {
            const double phi = dphi * (b + 0.5 + 0.5 * x[l]);
            const Vec3d wo{std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi), std::cos(theta)};
            ring += w[l] * model.weighted(wi, wo, 1.0, kGlass);
          }
        (piece == 0 ? R : T) += 2.0 * 0.25 * dtheta * dphi * w[k] * std::sin(theta) * ring;
      }
  }
  return {R, T, 0.0, 0};
}

// Documents a property of the Phong model as physics.md defines it (not of the integrator): at
// low exponents or grazing incidence its G1 over-counts and R + T exceeds 1 (1.070257 and
// 1.003324 by the independent quadrature above).
TEST(Albedo, PhongBorrowedG1CanExceedOne) {
  struct Case {
    double alpha_p, theta;
  };
  for (const Case& c : {Case{0.0, 45.0}, Case{ga::phong_from_beckmann(0.3), 89.0}}) {
    SCOPED_TRACE(::testing::Message() << "alpha_p " << c.alpha_p << ", theta_i " << c.theta);
    const ga::Albedo reference = independent_phong_albedo(c.alpha_p, c.theta);
    EXPECT_GT(reference.R + reference.T, 1.003) << "the premise: the borrowed G1 over-counts here";
    const ga::Albedo a = albedo_of(ga::Microfacet<double>{Distribution::phong, c.alpha_p}, c.theta, false, 1e-6);
    EXPECT_NEAR(a.R, reference.R, 1e-5);
    EXPECT_NEAR(a.T, reference.T, 1e-5);
  }
}

// An independent estimate: the visible-normal sampler's mean weight is R + T; the mean weight of
// reflected samples alone is R.
TEST(Albedo, AgreesWithMonteCarlo) {
  struct Case {
    Distribution d;
    double alpha, theta;
    bool inside;
  };
  const Case cases[] = {{Distribution::ggx, 0.394, 60.0, false},
                        {Distribution::beckmann, 0.3, 50.0, true},
                        {Distribution::ggx, 0.1, 85.0, true}};
  for (const Case& c : cases) {
    const ga::Microfacet<double> m{c.d, c.alpha};
    const ga::Albedo a = albedo_of(m, c.theta, c.inside);
    std::mt19937_64 rng(11);
    auto u = [&] { return static_cast<double>(rng() >> 11) * 0x1p-53; };
    constexpr int n = 200000;
    double sum_r = 0, sum_t = 0, sum_r2 = 0, sum_t2 = 0;
    for (int k = 0; k < n; ++k) {
      const auto s =
          ga::sample_bsdf(m, wi_of(c.theta, c.inside), c.inside ? kGlass : 1.0,
                          c.inside ? 1.0 : kGlass, u(), u(), u(), ga::SamplingMethod::visible);
      if (!s) continue;
      (s->reflected ? sum_r : sum_t) += s->weight;
      (s->reflected ? sum_r2 : sum_t2) += s->weight * s->weight;
    }
    const double R = sum_r / n, T = sum_t / n;
    const double sR = std::sqrt((sum_r2 / n - R * R) / n), sT = std::sqrt((sum_t2 / n - T * T) / n);
    EXPECT_NEAR(a.R, R, 5.0 * sR + 1e-6) << c.theta;
    EXPECT_NEAR(a.T, T, 5.0 * sT + 1e-6) << c.theta;
  }
}

TEST(Albedo, AzimuthAndNormalisationOfWiDoNotMatter) {
  const ga::Microfacet<double> ggx{Distribution::ggx, 0.3};
  const Vec3d wi = wi_of(50.0, false);
  const ga::Albedo a = ga::albedo(ggx, wi, 1.0, kGlass);
  const double c = std::cos(1.0), s = std::sin(1.0);
  const ga::Albedo b = ga::albedo(ggx, Vec3d{c * wi.x, s * wi.x, wi.z} * 3.0, 1.0, kGlass);
  EXPECT_NEAR(a.R, b.R, 1e-12);
  EXPECT_NEAR(a.T, b.T, 1e-12);
}

TEST(Albedo, ToleranceIsHonoured) {
  const ga::Microfacet<double> beck{Distribution::beckmann, 0.5};
  const ga::Albedo fine = albedo_of(beck, 70.0, true, 1e-9);
  const ga::Albedo coarse = albedo_of(beck, 70.0, true, 1e-3);
  EXPECT_NEAR(coarse.R, fine.R, 1e-3);
  EXPECT_NEAR(coarse.T, fine.T, 1e-3);
  EXPECT_LE(coarse.evaluations, fine.evaluations);
}

TEST(Albedo, ExtremesStayFinite) {
  for (Distribution d : {Distribution::ggx, Distribution::beckmann})
    for (double alpha : {1e-4, 10.0})
      for (double cos_i : {1.0, 1e-9})
        for (bool inside : {false, true}) {
          const ga::Microfacet<double> m{d, alpha};
          const Vec3d wi{std::sqrt(1.0 - cos_i * cos_i), 0.0, inside ? -cos_i : cos_i};
          const ga::Albedo a =
              ga::albedo(m, wi, inside ? kGlass : 1.0, inside ? 1.0 : kGlass, 1e-4);
          EXPECT_TRUE(std::isfinite(a.R) && std::isfinite(a.T) && std::isfinite(a.error_estimate));
          EXPECT_LE(a.R + a.T, 1.0 + 1e-4);
        }
  for (double exponent : {0.0, 1e6}) {
    const ga::Microfacet<double> m{Distribution::phong, exponent};
    const ga::Albedo a = albedo_of(m, 30.0, false, 1e-4);
    EXPECT_TRUE(std::isfinite(a.R) && std::isfinite(a.T));
  }
  // Index matched: no Fresnel reflection at all.
  const ga::Microfacet<double> ggx{Distribution::ggx, 0.3};
  const ga::Albedo matched = ga::albedo(ggx, wi_of(30.0, false), kGlass, kGlass, 1e-5);
  EXPECT_EQ(matched.R, 0.0);
  EXPECT_GT(matched.T, 0.5);
  EXPECT_LE(matched.T, 1.0 + 1e-5);
}

TEST(Albedo, RefusesBadInputWithAReason) {
  const ga::Microfacet<double> ggx{Distribution::ggx, 0.3};
  auto message = [&](auto&& call) -> std::string {
    try {
      call();
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "";
  };
  EXPECT_NE(message([&] {
              ga::albedo(ggx, {1, 0, 0}, 1.0, kGlass);
            }).find("surface plane"),
            std::string::npos);
  EXPECT_NE(message([&] {
              ga::albedo(ggx, {0, 0, 0}, 1.0, kGlass);
            }).find("wi"),
            std::string::npos);
  EXPECT_NE(message([&] {
              ga::albedo(ggx, {0, 0, 1}, 0.5, kGlass);
            }).find("refractive"),
            std::string::npos);
  EXPECT_NE(message([&] {
              ga::albedo(ggx, {0, 0, 1}, 1.0, kGlass, 0.0);
            }).find("tolerance"),
            std::string::npos);
  const ga::Microfacet<double> smooth{Distribution::ggx, 1e-7};
  EXPECT_NE(message([&] {
              ga::albedo(smooth, {0, 0, 1}, 1.0, kGlass);
            }).find("smooth"),
            std::string::npos);
}

}  // namespace
