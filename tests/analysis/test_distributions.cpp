// The distribution value types (distributions.hpp): what each says it can do (checked at compile
// time), G1 = 1 / (1 + Lambda) in every form, the family chosen once by visit(), and the names.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <type_traits>
#include <vector>

#include "gonio/analysis/distributions.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/sampling.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;
using ga::Vec3d;

// Phong has no closed-form visible-normal sampler: code that needs one does not compile for it.
static_assert(ga::VisibleNormalSampler<ga::Ggx<double>>);
static_assert(ga::VisibleNormalSampler<ga::Beckmann<double>>);
static_assert(!ga::VisibleNormalSampler<ga::Phong<double>>);
static_assert(ga::MicrofacetDistribution<ga::Phong<double>>);
static_assert(!ga::MicrofacetDistribution<ga::Microfacet<double>>);

namespace {

std::vector<Vec3d> directions() {
  std::vector<Vec3d> out;
  for (double c : {1.0, 0.99, 0.7, 0.3, 0.05, 1e-3, 1e-6})
    for (double sign : {1.0, -1.0}) {
      const double s = std::sqrt((1.0 - c) * (1.0 + c));
      out.push_back({s * std::cos(0.4), s * std::sin(0.4), sign * c});
    }
  return out;
}

// G1(w) and Lambda(w) are computed by separate formulas (the G1 forms are those the BSDF has
// always used); they must agree, on both sides, for every roughness and form.
template <class Dist>
void expect_g1_is_one_over_one_plus_lambda(const Dist& dist) {
  for (const Vec3d& w : directions()) {
    const double lambda = dist.Lambda(w), g1 = dist.G1(w);
    ASSERT_GE(lambda, 0.0);
    EXPECT_NEAR(g1, 1.0 / (1.0 + lambda), 1e-12 * (1.0 + 1.0 / g1))
        << Dist::name << " alpha " << dist.alpha << " w.z " << w.z;
  }
}

TEST(Distributions, G1IsOneOverOnePlusLambda) {
  for (double alpha : {1e-4, 0.023, 0.394, 1.0, 10.0}) {
    expect_g1_is_one_over_one_plus_lambda(ga::Ggx<double>(alpha));
    expect_g1_is_one_over_one_plus_lambda(ga::Beckmann<double>(alpha));
    expect_g1_is_one_over_one_plus_lambda(ga::Beckmann<double>(alpha, ga::G1Form::rational));
  }
  for (double alpha_p : {0.0, 10.9, 1e4, 1e6}) {
    expect_g1_is_one_over_one_plus_lambda(ga::Phong<double>(alpha_p));
    expect_g1_is_one_over_one_plus_lambda(ga::Phong<double>(alpha_p, ga::G1Form::rational));
  }
}

// Lambda from the closed forms of Heitz 2014 (eqs. 72, 86), written here independently:
// GGX (-1 + sqrt(1 + alpha^2 tan^2)) / 2; Beckmann (erf(a) - 1)/2 + exp(-a^2)/(2 a sqrt(pi)).
TEST(Distributions, LambdaMatchesTheClosedForms) {
  for (double theta_deg : {10.0, 45.0, 70.0, 85.0}) {
    const double t = theta_deg * std::numbers::pi / 180.0;
    const Vec3d w{std::sin(t), 0.0, std::cos(t)};
    for (double alpha : {0.1, 0.5, 1.0}) {
      const double ggx = 0.5 * (-1.0 + std::sqrt(1.0 + alpha * alpha * std::tan(t) * std::tan(t)));
      EXPECT_NEAR(ga::Ggx<double>(alpha).Lambda(w), ggx, 1e-12 * (1.0 + ggx));
      const double a = 1.0 / (alpha * std::tan(t));
      const double beckmann =
          0.5 * (std::erf(a) - 1.0) + std::exp(-a * a) / (2.0 * a * std::sqrt(std::numbers::pi));
      EXPECT_NEAR(ga::Beckmann<double>(alpha).Lambda(w), beckmann, 1e-12 * (1.0 + beckmann));
    }
  }
  // In the plane Lambda is infinite (GGX, Beckmann) and nothing is seen.
  EXPECT_TRUE(std::isinf(ga::Ggx<double>(0.3).Lambda(Vec3d{1, 0, 0})));
  EXPECT_TRUE(std::isinf(ga::Beckmann<double>(0.3).Lambda(Vec3d{1, 0, 0})));
  EXPECT_EQ(ga::Ggx<double>(0.3).Lambda(Vec3d{0, 0, 1}), 0.0);
}

TEST(Distributions, VisitChoosesTheTypeOfTheFamily) {
  for (Distribution d : ga::kDistributions) {
    const ga::Microfacet<double> model{d, 0.3};
    const Distribution seen = ga::visit(model, [](const auto& dist) {
      return std::decay_t<decltype(dist)>::kind;
    });
    EXPECT_EQ(seen, d);
    EXPECT_EQ(ga::parse_distribution(ga::to_string(d)), d);
  }
  EXPECT_EQ(ga::to_string(Distribution::ggx), "ggx");
  EXPECT_EQ(ga::to_string(Distribution::beckmann), "beckmann");
  EXPECT_EQ(ga::to_string(Distribution::phong), "phong");
  EXPECT_FALSE(ga::parse_distribution("GGX").has_value());
  // The Phong refusal is the type's own sentence.
  EXPECT_EQ(ga::sampling_supported(Distribution::phong, ga::SamplingMethod::visible),
            std::string(ga::Phong<double>::no_visible_normals));
}

// The height-correlated G2 lies between the separable G1 G1 and min(G1, G1) in reflection (the
// correlation can only help), and is the Beta integral int c^Li (1 - c)^Lo dc in transmission,
// checked here by a midpoint rule.
TEST(Distributions, HeightCorrelatedG2) {
  const ga::Ggx<double> ggx(0.6);
  const Vec3d wi = ga::normalize(Vec3d{0.6, 0.0, 0.5});
  const Vec3d wo_r = ga::normalize(Vec3d{-0.8, 0.1, 0.3});
  const Vec3d wm_r = ga::normalize(wi + wo_r);
  const double g2 = ggx.G2(wi, wo_r, wm_r);
  EXPECT_GT(g2, ggx.G(wi, wo_r, wm_r));
  EXPECT_LT(g2, std::min(ggx.G1(wi), ggx.G1(wo_r)));
  const Vec3d wo_t = ga::normalize(Vec3d{-0.4, 0.2, -0.5});
  const Vec3d wm_t = ga::Vec3d{0.0, 0.0, 1.0};
  const double li = ggx.Lambda(wi), lo = ggx.Lambda(wo_t);
  double beta = 0.0;
  constexpr int n = 200000;
  for (int k = 0; k < n; ++k) {
    const double c = (k + 0.5) / n;
    beta += std::pow(c, li) * std::pow(1.0 - c, lo) / n;
  }
  // The midpoint rule's error is ~1e-7 here (c^Lambda has an infinite slope at the ends).
  EXPECT_NEAR(ggx.G2(wi, wo_t, wm_t), beta, 1e-6);
  // Not the separable form (1 / ((1 + Li)(1 + Lo)) = the Beta function only when Li Lo = 0).
  EXPECT_GT(std::abs(beta - 1.0 / ((1.0 + li) * (1.0 + lo))), 1e-3);
  // Backfacing microfacets contribute nothing.
  EXPECT_EQ(ggx.G2(wi, wo_r, Vec3d{-1.0, 0.0, 0.0}), 0.0);
}

}  // namespace
