// The model's invariants (physics.md "Invariants"): normalisation of D, the projected-area identity
// of exact Smith G1, reciprocity of f_r and f_t.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>

#include "gonio/analysis/microfacet.hpp"
#include "quadrature.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;
using ga::Vec3d;

namespace {

struct Case {
  Distribution distribution;
  double alpha;  // alpha_b / alpha_g, or the Phong exponent
};

std::string name_of(const Case& c) {
  const char* d = c.distribution == Distribution::ggx        ? "ggx"
                  : c.distribution == Distribution::beckmann ? "beckmann"
                                                             : "phong";
  return std::string(d) + " alpha " + std::to_string(c.alpha);
}

// Width of the lobe in theta_m, to place the first quadrature panel.
double lobe_width(const Case& c) {
  const double a = c.distribution == Distribution::phong ? ga::beckmann_from_phong(c.alpha) : c.alpha;
  return std::min(0.05, 0.25 * a);
}

std::vector<Case> cases() {
  std::vector<Case> out;
  for (double a : {0.02, 0.1, 0.394, 1.0}) {
    out.push_back({Distribution::ggx, a});
    out.push_back({Distribution::beckmann, a});
    out.push_back({Distribution::phong, ga::phong_from_beckmann(a)});
  }
  return out;
}

}  // namespace

TEST(Identities, DistributionIsNormalised) {
  for (const Case& c : cases()) {
    const ga::Microfacet<double> model{c.distribution, c.alpha};
    // Isotropic: integral of D cos sin dtheta dphi = 2 pi integral of D cos sin dtheta.
    const double total =
        2.0 * std::numbers::pi *
        gonio::test::integrate(
            [&](double theta) {
              const Vec3d m{std::sin(theta), 0.0, std::cos(theta)};
              return ga::D(model, m) * std::cos(theta) * std::sin(theta);
            },
            0.0, std::numbers::pi / 2, lobe_width(c));
    // GGX's tail decays as theta^-3 in tan: the integral converges, the quadrature to ~1e-7.
    EXPECT_NEAR(total, 1.0, 2e-6) << name_of(c);
  }
}

TEST(Identities, ProjectedAreaOfExactSmith) {
  for (const Case& c : cases()) {
    const ga::Microfacet<double> model{c.distribution, c.alpha};
    for (double theta_v_deg : {0.0, 30.0, 60.0, 80.0, 89.0}) {
      const double tv = theta_v_deg * std::numbers::pi / 180.0;
      const Vec3d v{std::sin(tv), 0.0, std::cos(tv)};
      auto integrand = [&](double theta) {
            // Integrate phi only where v.m > 0, so the rule never meets the kink of (v.m)+:
            // cos phi > -cot(theta_v) cot(theta).
            double phi_max = std::numbers::pi;
            if (std::sin(tv) > 0 && std::sin(theta) > 0) {
              const double k = -std::cos(tv) * std::cos(theta) / (std::sin(tv) * std::sin(theta));
              if (k >= 1.0) return 0.0;
              if (k > -1.0) phi_max = std::acos(k);
            }
            const double inner = gonio::test::integrate(
                [&](double phi) {
                  const Vec3d m = ga::spherical_direction(theta, phi);
                  const double vm = ga::dot(v, m);
                  if (vm <= 0) return 0.0;
                  return ga::G1(model, v, m) * vm * ga::D(model, m);
                },
                0.0, phi_max, phi_max, 48);
            return 2.0 * inner * std::sin(theta);
      };
      // theta = 90 deg - theta_v is where the phi range starts to shrink: a kink, so a panel edge.
      const double kink = std::numbers::pi / 2 - tv;
      const double area =
          gonio::test::integrate(integrand, 0.0, std::max(kink, 1e-9), lobe_width(c)) +
          (kink < std::numbers::pi / 2
               ? gonio::test::integrate(integrand, kink, std::numbers::pi / 2, tv / 8 + 1e-9)
               : 0.0);
      if (c.distribution == Distribution::phong) {
        // Phong borrows Beckmann's G1 with a = sqrt(0.5 alpha_p + 1)/tan (the paper's choice): not
        // the exact Smith G1 of a Phong lobe, so the identity holds only as the exponents grow.
        if (c.alpha >= 10.0 && theta_v_deg <= 60.0) {
          EXPECT_NEAR(area / v.z, 1.0, 0.01) << name_of(c) << " theta_v " << theta_v_deg;
        }
        continue;
      }
      EXPECT_NEAR(area, v.z, 1e-6 + 1e-6 * v.z) << name_of(c) << " theta_v " << theta_v_deg;
    }
  }
}

TEST(Identities, RationalBeckmannG1IsCloseAndClamped) {
  // physics.md: the rational form misses the exact one by up to 0.3 % and is clamped to 1.
  double worst = 0.0;
  for (double a = 0.01; a < 5.0; a += 0.001) {
    const double exact = ga::smith_g1_beckmann_a(a, ga::G1Form::exact);
    const double rational = ga::smith_g1_beckmann_a(a, ga::G1Form::rational);
    ASSERT_LE(rational, 1.0);
    worst = std::max(worst, std::abs(rational - exact) / exact);
  }
  EXPECT_LT(worst, 0.004);
}

TEST(Identities, Reciprocity) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  auto random_dir = [&](bool upper) {
    const double z = std::max(1e-3, u(rng));
    const double phi = 2.0 * std::numbers::pi * u(rng);
    const double r = std::sqrt(1.0 - z * z);
    return Vec3d{r * std::cos(phi), r * std::sin(phi), upper ? z : -z};
  };
  const double eta_air = 1.0, eta_glass = 1.51;
  for (const Case& c : cases()) {
    const ga::Microfacet<double> model{c.distribution, c.alpha};
    for (int k = 0; k < 400; ++k) {
      // Reflection on either side: f_r(i, o) = f_r(o, i).
      const bool upper = k % 2 == 0;
      const double eta_i = upper ? eta_air : eta_glass, eta_t = upper ? eta_glass : eta_air;
      Vec3d a = random_dir(upper), b = random_dir(upper);
      const double fab = ga::bsdf(model, a, b, eta_i, eta_t);
      const double fba = ga::bsdf(model, b, a, eta_i, eta_t);
      EXPECT_NEAR(fab, fba, 1e-12 * std::max(1.0, fab)) << name_of(c);
      // Transmission: f_t(i, o) / eta_o^2 = f_t(o, i) / eta_i^2.
      Vec3d i = random_dir(true), o = random_dir(false);
      const double ft_io = ga::bsdf(model, i, o, eta_air, eta_glass);
      const double ft_oi = ga::bsdf(model, o, i, eta_glass, eta_air);
      EXPECT_NEAR(ft_io / (eta_glass * eta_glass), ft_oi / (eta_air * eta_air),
                  // Fresnel near the critical angle loses digits to g^2 = (eta_t/eta_i)^2 - 1 + c^2.
                  1e-7 * ft_io / (eta_glass * eta_glass)) << name_of(c);
    }
  }
}
