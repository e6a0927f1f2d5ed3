// The extreme-case grid of physics.md: finite, non-negative results or a documented refusal.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <vector>

#include "gonio/analysis/microfacet.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;
using ga::Vec3d;

namespace {

// Directions from cos theta = 1 down to 1e-9 on both sides, in and out of the plane.
std::vector<Vec3d> directions() {
  std::vector<Vec3d> out;
  for (double c : {1.0, 0.9, 0.5, 0.1, 1e-3, 1e-6, 1e-9}) {
    const double s = std::sqrt((1.0 - c) * (1.0 + c));
    for (double phi : {0.0, 1.0, std::numbers::pi}) {
      out.push_back({s * std::cos(phi), s * std::sin(phi), c});
      out.push_back({s * std::cos(phi), s * std::sin(phi), -c});
    }
  }
  return out;
}

void expect_finite_grid(const ga::Microfacet<double>& model, double eta_i, double eta_t) {
  const auto dirs = directions();
  for (const Vec3d& wi : dirs) {
    // eta_i belongs to wi's medium: swap the indices for light arriving from below.
    const double ei = wi.z > 0 ? eta_i : eta_t, et = wi.z > 0 ? eta_t : eta_i;
    for (const Vec3d& wo : dirs) {
      const double f = ga::bsdf(model, wi, wo, ei, et);
      ASSERT_TRUE(std::isfinite(f)) << "alpha " << model.alpha << " wi.z " << wi.z << " wo.z "
                                    << wo.z << " eta " << ei << "/" << et;
      ASSERT_GE(f, 0.0);
    }
    for (const Vec3d& wm : dirs) {
      ASSERT_TRUE(std::isfinite(ga::D(model, wm)));
      const double g1 = ga::G1(model, wi, wm);
      ASSERT_TRUE(std::isfinite(g1));
      ASSERT_GE(g1, 0.0);
      ASSERT_LE(g1, 1.0 + 1e-12);
    }
  }
}

}  // namespace

TEST(Extremes, RoughnessGridStaysFinite) {
  for (double alpha : {1e-4, 1e-3, 1e-2, 0.1, 1.0, 3.0, 10.0}) {
    for (Distribution d : {Distribution::ggx, Distribution::beckmann}) {
      const ga::Microfacet<double> model{d, alpha};
      ASSERT_FALSE(ga::validate(model).has_value());
      expect_finite_grid(model, 1.0, 1.51);
    }
  }
}

TEST(Extremes, PhongExponentsUpToAMillion) {
  for (double alpha_p : {0.0, 1.0, 100.0, 1e4, 1e6}) {
    const ga::Microfacet<double> model{Distribution::phong, alpha_p};
    ASSERT_FALSE(ga::validate(model).has_value());
    expect_finite_grid(model, 1.0, 1.51);
    // exp(alpha_p log cos) keeps the peak exact: D(n) = (alpha_p + 2) / (2 pi).
    EXPECT_NEAR(ga::D(model, Vec3d{0, 0, 1}), (alpha_p + 2) / (2 * std::numbers::pi), 1e-9 * alpha_p);
  }
}

TEST(Extremes, IndexMatchedAndNearlyMatched) {
  const ga::Microfacet<double> model{Distribution::ggx, 0.3};
  expect_finite_grid(model, 1.5, 1.5);
  expect_finite_grid(model, 1.5, 1.5 + 1e-12);
  // Exactly matched: the interface is invisible, everything goes straight through as a delta that
  // no density represents; off the delta the BSDF is 0 and nothing is reflected.
  const Vec3d wi{0.3, 0.0, std::sqrt(1 - 0.09)};
  EXPECT_EQ(ga::bsdf(model, wi, Vec3d{0.3, 0.0, -std::sqrt(1 - 0.09)}, 1.5, 1.5), 0.0);
  EXPECT_EQ(ga::bsdf(model, wi, Vec3d{-0.3, 0.0, std::sqrt(1 - 0.09)}, 1.5, 1.5), 0.0);
  EXPECT_EQ(ga::bsdf(model, wi, -wi, 1.5, 1.5), 0.0);  // h_t of zero length
}

TEST(Extremes, TotalInternalReflection) {
  // From the glass past the critical angle: no microfacet near the normal transmits, F = 1.
  const ga::Microfacet<double> smoothish{Distribution::beckmann, 1e-3};
  const double theta = 60.0 * std::numbers::pi / 180.0;
  const Vec3d wi{std::sin(theta), 0.0, -std::cos(theta)};  // light inside the glass
  const Vec3d refr_guess{-0.9, 0.0, std::sqrt(1 - 0.81)};
  EXPECT_EQ(ga::bsdf(smoothish, wi, refr_guess, 1.51, 1.0), 0.0);
  const Vec3d mirror{-std::sin(theta), 0.0, -std::cos(theta)};
  const double fr = ga::bsdf(smoothish, wi, mirror, 1.51, 1.0);
  EXPECT_TRUE(std::isfinite(fr));
  EXPECT_GT(fr, 1e4);  // the specular peak of a nearly smooth surface
  EXPECT_FALSE(ga::refract(wi, Vec3d{0, 0, 1}, 1.51).has_value());
}

TEST(Extremes, RefusedParameters) {
  EXPECT_TRUE(ga::validate(ga::Microfacet<double>{Distribution::ggx, 1e-6}).has_value());
  EXPECT_TRUE(ga::validate(ga::Microfacet<double>{Distribution::beckmann, 1e3}).has_value());
  EXPECT_TRUE(ga::validate(ga::Microfacet<double>{Distribution::phong, -1.0}).has_value());
  EXPECT_TRUE(ga::validate(ga::Microfacet<double>{Distribution::ggx, std::nan("")}).has_value());
  EXPECT_TRUE(ga::validate(
      ga::Microfacet<double>{Distribution::ggx, 0.3, ga::G1Form::rational}).has_value());
  EXPECT_TRUE(ga::validate_indices(0.5, 1.5).has_value());
  EXPECT_FALSE(ga::validate_indices(1.0, 1.51).has_value());
}
