// The Fisher prediction of design.hpp against the spread of fitted alphas: many noisy data sets
// (seeds) of the same plan, each fitted (fit.hpp); the standard deviation of the fitted alphas
// must match the predicted sigma(alpha) within a factor 1.35 (with S seeds the sample standard
// deviation has a relative spread of about 1/sqrt(2 (S - 1)): 0.09 for S = 60, so 1.35 is over
// three of those). Point model (GGX 0.394) and aperture-averaged (Beckmann 0.023 seen through a
// 0.5 deg detector, the anti-glare case), both at normal incidence as the paper fitted.
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/design.hpp"
#include "gonio/analysis/fit.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;

namespace {
constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kFactor = 1.35;

std::vector<ga::PlannedPoint> normal_plan(double from, double to, double step) {
  std::vector<ga::PlannedPoint> plan;
  for (double t = from; t <= to + 1e-9; t += step) {
    ga::PlannedPoint p;
    p.wo = {-std::sin(t * kDeg), 0.0, -std::cos(t * kDeg)};
    plan.push_back(p);
  }
  return plan;
}

struct Spread {
  double mean = 0.0, sd = 0.0;
  int fits = 0;
};

// Fits `seeds` data sets with log-normal relative noise around the model the fit sees (`exact`,
// the point value or the adaptive aperture average); points at or below `floor` are left out.
Spread fitted_spread(const ga::Microfacet<double>& truth, const std::vector<ga::PlannedPoint>& plan,
                     const ga::ApertureOptions& aperture, double noise, double floor, int seeds) {
  std::vector<double> exact;
  for (const auto& p : plan) exact.push_back(ga::planned_value(truth, p, aperture));
  ga::FitOptions options;
  options.models = {truth.distribution};
  options.selection = ga::FitOptions::Selection::all;
  options.loss = ga::LossKind::none;
  options.inflate_sigma_by_chi2 = false;
  options.starts = 3;
  if (aperture.detector_half_angle > 0.0) {
    options.aperture = ga::ApertureModel::averaged;
    options.aperture_options = aperture;
  }
  std::vector<double> alphas;
  for (int seed = 1; seed <= seeds; ++seed) {
    std::mt19937 rng(static_cast<unsigned>(seed));
    std::normal_distribution<double> normal(0.0, 1.0);
    std::vector<ga::MeasuredSample> data;
    for (std::size_t k = 0; k < plan.size(); ++k) {
      if (!(exact[k] > floor)) continue;
      ga::MeasuredSample s;
      s.wi = plan[k].wi;
      s.wo = plan[k].wo;
      s.value = exact[k] * std::exp(noise * normal(rng));
      s.sigma = noise * s.value;
      data.push_back(s);
    }
    const auto report = ga::fit(data, options);
    EXPECT_TRUE(report.fits.at(0).ok) << "seed " << seed << ": " << report.fits.at(0).refusal;
    if (report.fits.at(0).ok) alphas.push_back(report.fits.at(0).alpha);
  }
  Spread s;
  s.fits = static_cast<int>(alphas.size());
  for (double a : alphas) s.mean += a;
  s.mean /= static_cast<double>(alphas.size());
  for (double a : alphas) s.sd += (a - s.mean) * (a - s.mean);
  s.sd = std::sqrt(s.sd / static_cast<double>(alphas.size() - 1));
  return s;
}

void expect_spread_matches(const ga::Microfacet<double>& truth,
                           const std::vector<ga::PlannedPoint>& plan,
                           const ga::ApertureOptions& aperture, double noise, double floor,
                           int seeds) {
  // The data have relative noise only; the points at or below `floor` are left out of both.
  std::vector<ga::PlannedPoint> kept;
  for (const auto& p : plan)
    if (ga::planned_value(truth, p, aperture) > floor) kept.push_back(p);
  ga::DesignOptions design;
  design.noise.relative = noise;
  design.noise.floor = 0.0;
  design.aperture = aperture;
  const auto predicted = ga::predict_sigma(truth, kept, design);
  ASSERT_TRUE(predicted.ok) << predicted.refusal;
  EXPECT_EQ(predicted.points_informative, kept.size());
  const Spread s = fitted_spread(truth, kept, aperture, noise, floor, seeds);
  ASSERT_GE(s.fits, seeds - 1);
  const double ratio = s.sd / predicted.sigma_alpha;
  ::testing::Test::RecordProperty("spread_over_fisher", std::to_string(ratio));
  std::printf("%s alpha %.4g: spread of %d fitted alphas %.3g (mean %.6g), Fisher %.3g, ratio %.3f\n",
              ga::to_string(truth.distribution).c_str(), truth.alpha, s.fits, s.sd, s.mean,
              predicted.sigma_alpha, ratio);
  EXPECT_GT(ratio, 1.0 / kFactor);
  EXPECT_LT(ratio, kFactor);
  // The estimator is unbiased to well within its spread.
  EXPECT_NEAR(s.mean, truth.alpha, 3.0 * predicted.sigma_alpha / std::sqrt(s.fits) + 1e-12);
}

}  // namespace

TEST(DesignSpread, PointModelGgxGroundGlass) {
  expect_spread_matches({Distribution::ggx, 0.394}, normal_plan(-80.0, 80.0, 4.0), {}, 0.05, 1e-6,
                        60);
}

TEST(DesignSpread, ApertureAveragedBeckmannAntiGlare) {
  ga::ApertureOptions aperture;
  aperture.detector_half_angle = 0.5 * kDeg;
  expect_spread_matches({Distribution::beckmann, 0.023}, normal_plan(-4.0, 4.0, 0.25), aperture,
                        0.05, 1e-3, 40);
}

// The aperture changes the information: through a 0.5 deg cone the narrow lobe's flanks are
// averaged, and the prediction with the cone differs from the point-value one.
TEST(DesignSpread, ApertureEntersThePrediction) {
  const ga::Microfacet<double> truth{Distribution::beckmann, 0.023};
  const auto plan = normal_plan(-4.0, 4.0, 0.25);
  ga::DesignOptions point, averaged;
  averaged.aperture.detector_half_angle = 0.5 * kDeg;
  const auto a = ga::predict_sigma(truth, plan, point);
  const auto b = ga::predict_sigma(truth, plan, averaged);
  ASSERT_TRUE(a.ok && b.ok);
  EXPECT_GT(std::abs(b.sigma_alpha / a.sigma_alpha - 1.0), 0.02);
  // A refused cone is named.
  averaged.aperture.detector_half_angle = 2.0;
  const auto bad = ga::predict_sigma(truth, plan, averaged);
  EXPECT_FALSE(bad.ok);
  EXPECT_NE(bad.refusal.find("aperture"), std::string::npos) << bad.refusal;
}
