// Templated model code through ceres::Jet: same values as double, derivatives match finite
// differences (design.md example 7).
#include <ceres/jet.h>
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>

#include "gonio/analysis/microfacet.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;
using ga::Vec3d;
using Jet = ceres::Jet<double, 2>;

namespace {
Vec3d dir(double theta_deg, double phi_deg, bool upper) {
  const double t = theta_deg * std::numbers::pi / 180, p = phi_deg * std::numbers::pi / 180;
  return {std::sin(t) * std::cos(p), std::sin(t) * std::sin(p), (upper ? 1 : -1) * std::cos(t)};
}
}  // namespace

TEST(Jets, ValuesAndDerivativesInAlphaAndEta) {
  const std::pair<Vec3d, Vec3d> pairs[] = {
      {dir(0, 0, true), dir(10, 0, false)},  {dir(30, 0, true), dir(20, 180, false)},
      {dir(60, 0, true), dir(50, 180, true)}, {dir(80, 0, true), dir(60, 150, false)},
      {dir(20, 0, false), dir(25, 180, true)}, {dir(50, 0, false), dir(40, 180, false)}};
  for (Distribution d : {Distribution::ggx, Distribution::beckmann, Distribution::phong}) {
    for (double alpha : {0.05, 0.394, 1.2}) {
      const double a = d == Distribution::phong ? ga::phong_from_beckmann(alpha) : alpha;
      for (const auto& [wi, wo] : pairs) {
        const double eta_t = 1.51;
        const double eta_in = wi.z > 0 ? 1.0 : eta_t, eta_out = wi.z > 0 ? eta_t : 1.0;
        const ga::Microfacet<double> md{d, a};
        const double f = ga::bsdf(md, wi, wo, eta_in, eta_out);

        // Derivative in alpha (directions stay double).
        const ga::Microfacet<Jet> mj{d, Jet(a, 0)};
        const Jet fj = ga::bsdf(mj, wi, wo, eta_in, eta_out);
        EXPECT_NEAR(fj.a, f, 1e-12 * std::max(1.0, f));
        const double h = 1e-6 * a;
        const double fd = (ga::bsdf(ga::Microfacet<double>{d, a + h}, wi, wo, eta_in, eta_out) -
                           ga::bsdf(ga::Microfacet<double>{d, a - h}, wi, wo, eta_in, eta_out)) /
                          (2 * h);
        EXPECT_NEAR(fj.v[0], fd, 1e-5 * std::max(std::abs(fd), 1e-8 * f) + 1e-12)
            << "alpha " << a << " wi.z " << wi.z << " wo.z " << wo.z;

        // Derivative in the glass index: directions and indices as Jets.
        const Jet eta_glass(eta_t, 1);
        const Jet ji = wi.z > 0 ? Jet(1.0) : eta_glass, jt = wi.z > 0 ? eta_glass : Jet(1.0);
        const ga::Microfacet<Jet> mk{d, Jet(a)};
        const Jet fe = ga::bsdf(mk, ga::Vec3<Jet>(wi), ga::Vec3<Jet>(wo), ji, jt);
        EXPECT_NEAR(fe.a, f, 1e-12 * std::max(1.0, f));
        const double he = 1e-7;
        auto f_eta = [&](double e) {
          return ga::bsdf(md, wi, wo, wi.z > 0 ? 1.0 : e, wi.z > 0 ? e : 1.0);
        };
        const double fde = (f_eta(eta_t + he) - f_eta(eta_t - he)) / (2 * he);
        EXPECT_NEAR(fe.v[1], fde, 1e-5 * std::max(std::abs(fde), 1e-6 * f) + 1e-10);
      }
    }
  }
}
