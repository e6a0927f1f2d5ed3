// Experiment design: the Fisher-information sigma(alpha) against the covariance of a real fit on
// the same plan, and the shortest plan that reaches a target.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "gonio/analysis/design.hpp"
#include "gonio/analysis/fit.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;

namespace {
constexpr double kDeg = std::numbers::pi / 180.0;

// Normal incidence from air, detector in the glass at theta_t (deg) in-plane.
std::vector<ga::PlannedPoint> normal_plan(double from, double to, double step) {
  std::vector<ga::PlannedPoint> plan;
  for (double t = from; t <= to + 1e-9; t += step) {
    ga::PlannedPoint p;
    p.wi = {0.0, 0.0, 1.0};
    p.wo = {-std::sin(t * kDeg), 0.0, -std::cos(t * kDeg)};
    plan.push_back(p);
  }
  return plan;
}

// Measurements on a plan with log-normal relative noise; points under `floor` left out.
std::vector<ga::MeasuredSample> measure(const ga::Microfacet<double>& truth,
                                        const std::vector<ga::PlannedPoint>& plan, double noise,
                                        double floor, unsigned seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<ga::MeasuredSample> out;
  for (const auto& p : plan) {
    const double f = ga::bsdf(truth, p.wi, p.wo, p.eta_i, p.eta_t);
    if (!(f > floor)) continue;
    ga::MeasuredSample s;
    s.wi = p.wi;
    s.wo = p.wo;
    s.eta_i = p.eta_i;
    s.eta_t = p.eta_t;
    s.value = f * std::exp(noise * normal(rng));
    s.sigma = noise * s.value;
    out.push_back(s);
  }
  return out;
}
}  // namespace

TEST(Design, DerivativeMatchesFiniteDifference) {
  const auto plan = normal_plan(0.0, 45.0, 5.0);
  for (Distribution d : {Distribution::ggx, Distribution::beckmann, Distribution::phong}) {
    const double alpha = d == Distribution::phong ? 30.0 : 0.3;
    const ga::Microfacet<double> model{d, alpha};
    for (const auto& p : plan) {
      const double f = ga::bsdf(model, p.wi, p.wo, p.eta_i, p.eta_t);
      if (!(f > 1e-200)) continue;
      const double h = 1e-6;
      const ga::Microfacet<double> up{d, alpha * std::exp(h)}, down{d, alpha * std::exp(-h)};
      const double fd = (std::log(ga::bsdf(up, p.wi, p.wo, p.eta_i, p.eta_t)) -
                         std::log(ga::bsdf(down, p.wi, p.wo, p.eta_i, p.eta_t))) /
                        (2.0 * h);
      EXPECT_NEAR(ga::dlogf_dlogalpha(model, p), fd, 1e-6 * std::max(1.0, std::abs(fd)))
          << ga::to_string(d) << " wo.x " << p.wo.x;
    }
  }
}

// The covariance sigma of a fit and the Fisher prediction on the same plan agree: both are the
// Cramer-Rao bound (the fit's at its optimum and measured values, the prediction at the truth).
TEST(Design, FisherSigmaAgreesWithFitCovariance) {
  const double noise = 0.03;
  struct Case {
    Distribution d;
    double alpha;
    double to_deg, step_deg;
  };
  for (const Case& c : {Case{Distribution::ggx, 0.394, 85.0, 1.0},
                        Case{Distribution::ggx, 0.553, 85.0, 2.5},
                        Case{Distribution::beckmann, 0.023, 3.0, 0.05}}) {
    const ga::Microfacet<double> truth{c.d, c.alpha};
    const auto plan = normal_plan(0.0, c.to_deg, c.step_deg);
    // No floor: the same points (every one where f > 0) enter the fit and the prediction.
    const double floor = 0.0;
    ga::DesignOptions design;
    design.noise.relative = noise;
    design.noise.floor = floor;
    const auto predicted = ga::predict_sigma(truth, plan, design);
    ASSERT_TRUE(predicted.ok) << predicted.refusal;
    ga::FitOptions options;
    options.models = {c.d};
    options.loss = ga::LossKind::none;
    options.inflate_sigma_by_chi2 = false;
    const auto report = ga::fit(measure(truth, plan, noise, floor, 21), options);
    ASSERT_TRUE(report.fits[0].ok) << report.fits[0].refusal;
    RecordProperty(ga::to_string(c.d) + "_" + std::to_string(c.alpha) + "_fit_over_fisher",
                   std::to_string(report.fits[0].alpha_sigma / predicted.sigma_alpha));
    EXPECT_NEAR(report.fits[0].alpha_sigma / predicted.sigma_alpha, 1.0, 0.1)
        << ga::to_string(c.d) << " " << c.alpha << ": fit " << report.fits[0].alpha_sigma
        << " predicted " << predicted.sigma_alpha;
    EXPECT_EQ(predicted.points_informative, report.fits[0].samples_used);
  }
}

TEST(Design, FreeScaleCostsInformation) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  const auto plan = normal_plan(0.0, 45.0, 1.0);
  ga::DesignOptions design;
  const auto alone = ga::predict_sigma(truth, plan, design);
  design.fit_scale = true;
  const auto with_scale = ga::predict_sigma(truth, plan, design);
  ASSERT_TRUE(alone.ok && with_scale.ok);
  EXPECT_GT(with_scale.sigma_alpha, alone.sigma_alpha);
  // One point cannot separate alpha from a scale.
  const auto single = ga::predict_sigma(truth, {plan[10]}, design);
  EXPECT_FALSE(single.ok);
  EXPECT_NE(single.refusal.find("cannot be told apart"), std::string::npos) << single.refusal;
}

TEST(Design, ShortestPlanReachesTheTargetAndNoShorterDoes) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  const auto candidates = normal_plan(0.0, 85.0, 1.0);
  ga::DesignOptions design;
  design.noise.relative = 0.03;
  design.noise.floor = 1e-4;
  const auto everything = ga::predict_sigma(truth, candidates, design);
  ASSERT_TRUE(everything.ok);
  const double target = 2.0 * everything.sigma_alpha;
  const auto choice = ga::shortest_plan(truth, candidates, target, design);
  ASSERT_TRUE(choice.reached);
  EXPECT_LE(choice.prediction.sigma_alpha, target);
  EXPECT_LT(choice.points.size(), candidates.size() / 2);
  // Removing any chosen point misses the target (information is additive: the greedy choice of
  // the most informative points is the shortest plan).
  for (std::size_t drop = 0; drop < choice.points.size(); ++drop) {
    std::vector<ga::PlannedPoint> fewer;
    for (std::size_t k = 0; k < choice.points.size(); ++k)
      if (k != drop) fewer.push_back(candidates[choice.points[k]]);
    const auto p = ga::predict_sigma(truth, fewer, design);
    EXPECT_TRUE(!p.ok || p.sigma_alpha > target) << "dropping " << drop;
  }
  // An unreachable target says so and returns every informative candidate.
  const auto too_far = ga::shortest_plan(truth, candidates, 0.5 * everything.sigma_alpha, design);
  EXPECT_FALSE(too_far.reached);
  EXPECT_EQ(too_far.points.size(), everything.points_informative);
}

TEST(Design, RefusesBadInput) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  const auto plan = normal_plan(0.0, 45.0, 5.0);
  ga::DesignOptions design;
  design.noise.relative = 0.0;
  design.noise.floor = 0.0;
  EXPECT_FALSE(ga::predict_sigma(truth, plan, design).ok);
  design = {};
  const ga::Microfacet<double> smooth{Distribution::ggx, 1e-7};
  EXPECT_FALSE(ga::predict_sigma(smooth, plan, design).ok);
  // Points where the model vanishes carry nothing.
  const auto dark = normal_plan(60.0, 85.0, 5.0);
  const auto none = ga::predict_sigma(truth, dark, design);
  EXPECT_FALSE(none.ok);
  EXPECT_EQ(none.points_informative, 0u);
  EXPECT_FALSE(ga::shortest_plan(truth, plan, -1.0, design).reached);
}
