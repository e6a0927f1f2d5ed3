// The fitting stage on synthetic data drawn from the analysis model itself, at the paper's
// geometries (normal incidence in transmission, theta_t 0..85 deg; 30/60/80 deg for validation),
// with seeded log-normal noise of a few per cent.
#include <ceres/ceres.h>
#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <random>
#include <vector>

#include "gonio/analysis/fit.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;
using ga::MeasuredSample;

namespace {
constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kGlass = 1.51;

struct Sweep {
  std::vector<double> incidences_deg{0.0, 30.0, 60.0, 80.0};
  std::vector<double> theta_t_deg;  // detector angles from -n; signed for oblique incidence
  double noise = 0.03;  // relative, log-normal
  double floor = 1e-6;  // absolute, 1/sr: below it the sample is flagged below_floor
  unsigned seed = 1;
};

std::vector<double> grid(double from, double to, double step) {
  std::vector<double> g;
  for (double t = from; t <= to + 1e-9; t += step) g.push_back(t);
  return g;
}

// Light from the air side at theta_i in the x-z plane; the detector in the glass, in-plane.
std::vector<MeasuredSample> synthesize(const ga::Microfacet<double>& truth, const Sweep& sw) {
  std::mt19937 rng(sw.seed);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<MeasuredSample> out;
  for (double inc : sw.incidences_deg) {
    for (double t : sw.theta_t_deg) {
      // At normal incidence the sweep is one-sided (isotropic); otherwise both sides of -n.
      for (double sign : {1.0, -1.0}) {
        if (sign < 0 && (inc == 0.0 || t == 0.0)) continue;
        MeasuredSample s;
        s.wi = {std::sin(inc * kDeg), 0.0, std::cos(inc * kDeg)};
        s.wo = {-sign * std::sin(t * kDeg), 0.0, -std::cos(t * kDeg)};
        s.eta_i = 1.0;
        s.eta_t = kGlass;
        s.incidence = inc * kDeg;
        s.side = ga::Side::transmission;
        const double f = ga::bsdf(truth, s.wi, s.wo, s.eta_i, s.eta_t);
        s.value = f * std::exp(sw.noise * normal(rng));
        s.sigma = sw.noise * s.value;
        if (!(f > sw.floor)) {
          s.below_floor = true;
          s.value = sw.floor * normal(rng);  // noise around zero, as a detector reads it
          s.sigma = sw.floor;
        }
        out.push_back(s);
      }
    }
  }
  return out;
}

std::size_t usable(const std::vector<MeasuredSample>& data, double incidence_deg) {
  std::size_t n = 0;
  for (const auto& s : data)
    n += (!s.below_floor && !s.masked && !s.overload && s.incidence == incidence_deg * kDeg) ? 1 : 0;
  return n;
}

const ga::ModelFit& fit_of(const ga::FitReport& r, Distribution d) {
  for (const auto& f : r.fits)
    if (f.distribution == d) return f;
  throw std::logic_error("model not fitted");
}

Sweep paper_sweep(unsigned seed = 1) {
  Sweep sw;
  sw.theta_t_deg = grid(0.0, 85.0, 1.0);
  sw.seed = seed;
  return sw;
}

void expect_recovered(const ga::FitReport& report, Distribution d, double alpha, double tol) {
  ASSERT_FALSE(report.refusal) << *report.refusal;
  const auto& f = fit_of(report, d);
  ASSERT_TRUE(f.ok) << f.refusal;
  EXPECT_NEAR(f.alpha / alpha, 1.0, tol) << "sigma " << f.alpha_sigma << " " << f.termination;
  ::testing::Test::RecordProperty(
      ga::to_string(d) + "_" + std::to_string(alpha),
      "alpha " + std::to_string(f.alpha) + " sigma " + std::to_string(f.alpha_sigma) +
          " error% " + std::to_string(100.0 * (f.alpha / alpha - 1.0)) + " margin " +
          std::to_string(report.best_margin));
  EXPECT_GT(f.alpha_sigma, 0.0);
  EXPECT_TRUE(std::isfinite(f.alpha_sigma));
  ASSERT_TRUE(report.best);
  EXPECT_EQ(*report.best, d) << report.comparison;
}
}  // namespace

TEST(Fit, GroundGlassGgx0394Within1PercentAndValidates) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  const auto data = synthesize(truth, paper_sweep());
  const ga::FitOptions options;  // paper protocol: normal incidence only, three models
  const auto report = ga::fit(data, options);
  expect_recovered(report, Distribution::ggx, 0.394, 0.01);
  const auto& f = fit_of(report, Distribution::ggx);
  // Past theta_t ~ 48 deg no microfacet refracts normal light toward the detector: f = 0 there,
  // read as noise under the floor and dropped.
  EXPECT_EQ(f.samples_used, usable(data, 0.0));
  EXPECT_LT(f.samples_used, 86u);
  EXPECT_NEAR(f.reduced_chi2, 1.0, 0.5);
  EXPECT_GT(f.iterations, 0);
  EXPECT_FALSE(f.termination.empty());
  // Predicting the other incidences: the right model stays at the noise level (3 %).
  const auto& rows = report.validation[0];
  ASSERT_EQ(rows.size(), 4u);
  int held_out = 0;
  for (const auto& row : rows) {
    EXPECT_EQ(row.in_fit, row.incidence == 0.0);
    held_out += row.in_fit ? 0 : 1;
    EXPECT_LT(row.log_rms, 0.05) << row.incidence / kDeg;
    EXPECT_LT(row.median_relative_error, 0.05) << row.incidence / kDeg;
  }
  EXPECT_EQ(held_out, 3);
  // The wrong families miss the held-out data by far more than the noise, or (Beckmann running
  // to ever rougher surfaces for GGX's tails) are refused at the bound of alpha.
  const auto& beck = fit_of(report, Distribution::beckmann);
  if (beck.ok) {
    const auto& beck_rows = report.validation[1];
    ASSERT_EQ(beck_rows.size(), 4u);
    EXPECT_GT(beck_rows.back().log_rms, 0.2);
  } else {
    EXPECT_NE(beck.refusal.find("upper bound"), std::string::npos) << beck.refusal;
  }
}

TEST(Fit, AcidEtchedGgx0553Within2Percent) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.553};
  const auto report = ga::fit(synthesize(truth, paper_sweep(7)), ga::FitOptions{});
  expect_recovered(report, Distribution::ggx, 0.553, 0.02);
}

TEST(Fit, AntiGlareBeckmann0023Within3PercentWithFineSampling) {
  const ga::Microfacet<double> truth{Distribution::beckmann, 0.023};
  Sweep sw = paper_sweep(3);
  sw.theta_t_deg = grid(0.0, 3.0, 0.02);  // the lobe is ~0.5 deg wide in theta_t
  for (double t : grid(4.0, 85.0, 1.0)) sw.theta_t_deg.push_back(t);
  // Beckmann and Phong differ only in the far tail (log D differs by ~alpha_p theta^4 / 4), so
  // telling them apart takes the dynamic range of a good rig: peak ~5e3, floor 1e-5 per sr.
  sw.floor = 1e-5;
  sw.incidences_deg = {0.0};
  const auto data = synthesize(truth, sw);
  const auto report = ga::fit(data, ga::FitOptions{});
  expect_recovered(report, Distribution::beckmann, 0.023, 0.03);
  EXPECT_GT(report.samples_left_out, 0u);  // the tail under the floor is dropped
  EXPECT_LT(fit_of(report, Distribution::beckmann).samples_used, data.size());
}

// Anti-glare glass seen through a detector of 0.5 deg half-angle: the lobe is not flat across
// the aperture, so the averaged model recovers alpha and the point model is biased.
TEST(Fit, AntiGlareThroughAFiniteApertureNeedsTheAveragedModel) {
  const ga::Microfacet<double> truth{Distribution::beckmann, 0.023};
  ga::ApertureOptions aperture;
  aperture.detector_half_angle = 0.5 * kDeg;
  aperture.tolerance = 1e-6;
  std::mt19937 rng(17);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<MeasuredSample> data;
  const double noise = 0.03, floor = 1e-5;
  for (double t : grid(0.0, 4.0, 0.05)) {
    MeasuredSample s;
    s.wi = {0.0, 0.0, 1.0};
    s.wo = {-std::sin(t * kDeg), 0.0, -std::cos(t * kDeg)};
    const double f = ga::aperture_average(truth, s.wi, s.wo, 1.0, kGlass, aperture).value;
    s.value = f * std::exp(noise * normal(rng));
    s.sigma = noise * s.value;
    if (!(f > floor)) {
      s.below_floor = true;
      s.value = floor * normal(rng);
      s.sigma = floor;
    }
    data.push_back(s);
  }
  ga::FitOptions options;
  options.models = {Distribution::beckmann, Distribution::ggx};
  options.aperture = ga::ApertureModel::averaged;
  options.aperture_options = aperture;
  options.aperture_options.tolerance = 1e-5;
  const auto averaged = ga::fit(data, options);
  expect_recovered(averaged, Distribution::beckmann, 0.023, 0.03);
  const auto& fa = fit_of(averaged, Distribution::beckmann);
  EXPECT_TRUE(fa.aperture);
  EXPECT_LT(fa.reduced_chi2, 2.0);
  options.aperture = ga::ApertureModel::point;
  const auto point = ga::fit(data, options);
  ASSERT_FALSE(point.refusal);
  const auto& fp = fit_of(point, Distribution::beckmann);
  // The point model widens its lobe to mimic the averaging (or is refused): it is biased far
  // beyond the averaged fit's error, and fits the data worse.
  const double point_bias = fp.alpha / 0.023 - 1.0;
  RecordProperty("point_model_bias_percent", std::to_string(100.0 * point_bias));
  RecordProperty("averaged_error_percent", std::to_string(100.0 * (fa.alpha / 0.023 - 1.0)));
  EXPECT_GT(point_bias, 0.05) << "point alpha " << fp.alpha << " averaged " << fa.alpha;
  EXPECT_GT(fp.chi2, 2.0 * fa.chi2);
}

TEST(Fit, NearlySmoothAndVeryRough) {
  {
    const ga::Microfacet<double> truth{Distribution::ggx, 1e-3};
    Sweep sw = paper_sweep(11);
    sw.theta_t_deg = grid(0.0, 0.2, 0.004);
    for (double t : grid(0.5, 85.0, 2.0)) sw.theta_t_deg.push_back(t);
    sw.incidences_deg = {0.0};
    const auto report = ga::fit(synthesize(truth, sw), ga::FitOptions{});
    expect_recovered(report, Distribution::ggx, 1e-3, 0.02);
  }
  {
    const ga::Microfacet<double> truth{Distribution::ggx, 1.0};
    const auto report = ga::fit(synthesize(truth, paper_sweep(12)), ga::FitOptions{});
    expect_recovered(report, Distribution::ggx, 1.0, 0.02);
  }
}

TEST(Fit, WildOutliersWithRobustLoss) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  auto data = synthesize(truth, paper_sweep(5));
  int spoiled = 0;
  for (std::size_t k = 3; k < data.size() && spoiled < 5; k += 17) {
    if (data[k].incidence != 0.0) continue;
    data[k].value *= 10.0;
    data[k].sigma *= 10.0;  // the reduction reports the same relative uncertainty
    ++spoiled;
  }
  ASSERT_EQ(spoiled, 5);
  ga::FitOptions options;
  options.loss = ga::LossKind::cauchy;
  const auto robust = ga::fit(data, options);
  expect_recovered(robust, Distribution::ggx, 0.394, 0.01);
  options.loss = ga::LossKind::huber;
  const auto huber = ga::fit(data, options);
  expect_recovered(huber, Distribution::ggx, 0.394, 0.02);
}

TEST(Fit, SaturatedAndMaskedSamplesAreLeftOut) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  auto data = synthesize(truth, paper_sweep(9));
  // The peak saturates the detector (the value read is a clipped lower bound) and two points are
  // blocked by the arm; none may pull the fit.
  for (int k = 0; k < 3; ++k) {
    data[static_cast<std::size_t>(k)].overload = true;
    data[static_cast<std::size_t>(k)].value *= 0.3;
  }
  data[40].masked = true;
  data[40].value = std::nan("");
  data[41].masked = true;
  data[41].value = 0.0;
  const auto report = ga::fit(data, ga::FitOptions{});
  expect_recovered(report, Distribution::ggx, 0.394, 0.01);
  EXPECT_EQ(fit_of(report, Distribution::ggx).samples_used, usable(data, 0.0));
  EXPECT_EQ(usable(data, 0.0), usable(synthesize(truth, paper_sweep(9)), 0.0) - 5u);
}

TEST(Fit, FewOrNoUsableSamples) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  Sweep sw = paper_sweep(2);
  sw.incidences_deg = {0.0};
  sw.theta_t_deg = {10.0, 30.0};
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  // Two points, one parameter: refused, with the reason.
  const auto two = ga::fit(synthesize(truth, sw), options);
  ASSERT_EQ(two.fits.size(), 1u);
  EXPECT_FALSE(two.fits[0].ok);
  EXPECT_NE(two.fits[0].refusal.find("too few samples"), std::string::npos) << two.fits[0].refusal;
  EXPECT_FALSE(two.best);
  // Three points (the fewest accepted for one parameter): a sigma far larger than the dense
  // sweep's, and the truth within it.
  sw.theta_t_deg = {5.0, 25.0, 40.0};
  const auto three = ga::fit(synthesize(truth, sw), options);
  ASSERT_TRUE(three.fits[0].ok) << three.fits[0].refusal;
  const auto dense = ga::fit(synthesize(truth, paper_sweep(2)), options);
  ASSERT_TRUE(dense.fits[0].ok);
  EXPECT_GT(three.fits[0].alpha_sigma, 3.0 * dense.fits[0].alpha_sigma);
  EXPECT_EQ(three.fits[0].samples_used, 3u);
  EXPECT_LT(std::abs(three.fits[0].alpha - 0.394), 4.0 * three.fits[0].alpha_sigma);
  // Every sample masked.
  auto masked = synthesize(truth, paper_sweep(2));
  for (auto& s : masked) s.masked = true;
  const auto none = ga::fit(masked, options);
  ASSERT_EQ(none.fits.size(), 1u);
  EXPECT_FALSE(none.fits[0].ok);
  EXPECT_NE(none.fits[0].refusal.find("no usable samples"), std::string::npos);
  // An incidence absent from the data.
  options.incidence = 45.0 * kDeg;
  const auto absent = ga::fit(synthesize(truth, paper_sweep(2)), options);
  ASSERT_TRUE(absent.refusal);
  EXPECT_NE(absent.refusal->find("no sample matches"), std::string::npos);
}

TEST(Fit, RefusesBadDataAndOptionsWithAReason) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  auto data = synthesize(truth, paper_sweep(4));
  ga::FitOptions options;
  auto bad = data;
  bad[12].value = std::nan("");
  auto report = ga::fit(bad, options);
  ASSERT_TRUE(report.refusal);
  EXPECT_NE(report.refusal->find("sample 12"), std::string::npos) << *report.refusal;
  bad = data;
  bad[5].sigma = 0.0;
  report = ga::fit(bad, options);
  ASSERT_TRUE(report.refusal);
  EXPECT_NE(report.refusal->find("sigma"), std::string::npos);

  ga::FitOptions o = options;
  o.models.clear();
  EXPECT_TRUE(o.validate());
  o = options;
  o.models = {Distribution::ggx, Distribution::ggx};
  EXPECT_TRUE(o.validate());
  o = options;
  o.alpha_min = 0.0;
  EXPECT_TRUE(o.validate());
  o = options;
  o.starts = 0;
  EXPECT_TRUE(o.validate());
  o = options;
  o.loss_scale = -1.0;
  EXPECT_TRUE(o.validate());
  EXPECT_FALSE(options.validate());
}

TEST(Fit, AlphaAtBoundIsRefused) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  options.alpha_max = 0.2;
  options.start_alpha_max = 0.2;
  const auto report = ga::fit(synthesize(truth, paper_sweep(4)), options);
  ASSERT_EQ(report.fits.size(), 1u);
  EXPECT_FALSE(report.fits[0].ok);
  EXPECT_NE(report.fits[0].refusal.find("alpha at its upper bound"), std::string::npos)
      << report.fits[0].refusal;
  EXPECT_NE(report.fits[0].refusal.find("does not describe the data"), std::string::npos)
      << report.fits[0].refusal;
  EXPECT_TRUE(std::isfinite(report.fits[0].alpha));
  // The comparison names the refused model instead of leaving it out silently.
  EXPECT_NE(report.comparison.find("ggx refused"), std::string::npos) << report.comparison;
  EXPECT_FALSE(report.best);

  // A lobe the data cannot resolve: the lower bound, with the other reason.
  options.alpha_min = 0.6;
  options.alpha_max = 2.0;
  options.start_alpha_min = 0.6;
  options.start_alpha_max = 2.0;
  const auto low = ga::fit(synthesize(truth, paper_sweep(4)), options);
  ASSERT_EQ(low.fits.size(), 1u);
  EXPECT_FALSE(low.fits[0].ok);
  EXPECT_NE(low.fits[0].refusal.find("alpha at its lower bound"), std::string::npos)
      << low.fits[0].refusal;
}

TEST(Fit, NonPositiveValuesDroppedOrFloored) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  Sweep sw = paper_sweep(6);
  sw.incidences_deg = {0.0};
  sw.floor = 0.05;  // the far tail (theta_t > ~35 deg) is under the floor
  const auto data = synthesize(truth, sw);
  std::size_t under = 0;
  for (const auto& s : data) under += s.below_floor ? 1 : 0;
  ASSERT_GT(under, 10u);
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  const auto dropped = ga::fit(data, options);
  ASSERT_TRUE(dropped.fits[0].ok) << dropped.fits[0].refusal;
  EXPECT_EQ(dropped.fits[0].samples_used, data.size() - under);
  EXPECT_NEAR(dropped.fits[0].alpha / 0.394, 1.0, 0.02);
  options.non_positive = ga::NonPositivePolicy::floor;
  const auto floored = ga::fit(data, options);
  ASSERT_TRUE(floored.fits[0].ok) << floored.fits[0].refusal;
  EXPECT_EQ(floored.fits[0].samples_used, data.size());
  EXPECT_TRUE(std::isfinite(floored.fits[0].alpha));
}

// A reference's error multiplies every sample reduced with it alike: the covariance of the fit
// cannot see it, and sigma(scale) must carry it. Over many sweeps, each with three references
// (thirds of the theta_t sweep, as goniod re-measures along a run) whose errors are drawn anew,
// the scatter of the fitted scale matches the reported sigma; the covariance's part alone
// would be about half of it.
TEST(Fit, ScaleSigmaCarriesTheSharedReferencesError) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  options.fit_scale = true;
  constexpr double kReference = 0.01;  // relative standard uncertainty of each reference
  constexpr int kTrials = 40;
  std::mt19937 rng(11);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<double> scales, reported, covariance_part;
  for (int trial = 0; trial < kTrials; ++trial) {
    auto data = synthesize(truth, paper_sweep(100 + static_cast<unsigned>(trial)));
    const double errors[3] = {kReference * normal(rng), kReference * normal(rng), kReference * normal(rng)};
    for (std::size_t i = 0; i < data.size(); ++i) {
      const auto group = static_cast<std::int64_t>(3 * i / data.size());
      data[i].reference = group;
      data[i].reference_sigma = kReference;
      data[i].value *= 1.0 + errors[group];
      data[i].sigma *= 1.0 + errors[group];
    }
    const auto report = ga::fit(data, options);
    const auto& f = fit_of(report, Distribution::ggx);
    ASSERT_TRUE(f.ok) << f.refusal;
    ASSERT_GT(f.scale_sigma_reference, 0.0);
    scales.push_back(f.scale);
    reported.push_back(f.scale_sigma);
    covariance_part.push_back(std::sqrt(f.scale_sigma * f.scale_sigma - f.scale_sigma_reference * f.scale_sigma_reference));
  }
  double mean = 0, spread = 0, sigma = 0, own = 0;
  for (int k = 0; k < kTrials; ++k) {
    mean += scales[k] / kTrials;
    sigma += reported[k] / kTrials;
    own += covariance_part[k] / kTrials;
  }
  for (double x : scales) spread += (x - mean) * (x - mean) / (kTrials - 1);
  spread = std::sqrt(spread);
  RecordProperty("scale_scatter", std::to_string(spread));
  RecordProperty("scale_sigma", std::to_string(sigma));
  RecordProperty("covariance_part", std::to_string(own));
  EXPECT_NEAR(mean, 1.0, 3.0 * spread / std::sqrt(kTrials));
  // The scatter of 40 draws is known to about 11 %.
  EXPECT_NEAR(sigma / spread, 1.0, 0.3) << "scatter " << spread << ", reported " << sigma;
  EXPECT_LT(own / spread, 0.7) << "the covariance alone already covers the scatter: the test cannot tell";
}

TEST(Fit, ScaleAndEtaAsFreeParameters) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  auto data = synthesize(truth, paper_sweep(8));
  for (auto& s : data) {  // an unknown calibration factor of 0.8
    s.value *= 0.8;
    s.sigma *= 0.8;
  }
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  options.fit_scale = true;
  auto report = ga::fit(data, options);
  ASSERT_TRUE(report.fits[0].ok) << report.fits[0].refusal;
  EXPECT_EQ(report.fits[0].free_parameters, 2);
  EXPECT_NEAR(report.fits[0].alpha / 0.394, 1.0, 0.02);
  EXPECT_NEAR(report.fits[0].scale / 0.8, 1.0, 0.02);
  EXPECT_GT(report.fits[0].scale_sigma, 0.0);
  // eta with alpha (scale fixed and right): the index is recovered from the lobe's shape.
  options.fit_scale = false;
  options.fit_eta = true;
  const auto exact = synthesize(truth, paper_sweep(8));
  report = ga::fit(exact, options);
  ASSERT_TRUE(report.fits[0].ok) << report.fits[0].refusal;
  EXPECT_NEAR(report.fits[0].alpha / 0.394, 1.0, 0.02);
  EXPECT_NEAR(report.fits[0].eta, kGlass, 0.03);
  EXPECT_GT(report.fits[0].eta_sigma, 0.0);
}

// The reported sigma matches the scatter of alpha over independent noise realisations.
TEST(Fit, ReportedSigmaMatchesScatterOverSeeds) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  options.starts = 3;
  Sweep sw = paper_sweep();
  sw.incidences_deg = {0.0};
  sw.noise = 0.05;
  std::vector<double> alphas, sigmas;
  for (unsigned seed = 100; seed < 124; ++seed) {
    sw.seed = seed;
    const auto report = ga::fit(synthesize(truth, sw), options);
    ASSERT_TRUE(report.fits[0].ok) << report.fits[0].refusal;
    alphas.push_back(report.fits[0].alpha);
    sigmas.push_back(report.fits[0].alpha_sigma);
  }
  double mean = 0.0, mean_sigma = 0.0;
  for (std::size_t k = 0; k < alphas.size(); ++k) {
    mean += alphas[k];
    mean_sigma += sigmas[k];
  }
  mean /= static_cast<double>(alphas.size());
  mean_sigma /= static_cast<double>(alphas.size());
  double var = 0.0;
  for (double a : alphas) var += (a - mean) * (a - mean);
  const double scatter = std::sqrt(var / static_cast<double>(alphas.size() - 1));
  RecordProperty("scatter_over_reported_sigma", std::to_string(scatter / mean_sigma));
  EXPECT_GT(scatter / mean_sigma, 0.5) << scatter << " vs " << mean_sigma;
  EXPECT_LT(scatter / mean_sigma, 2.0) << scatter << " vs " << mean_sigma;
  EXPECT_NEAR(mean / 0.394, 1.0, 3.0 * mean_sigma / 0.394);
}

// Automatic derivatives of the residual against central finite differences, every family, with
// all three parameter blocks moving. (By hand: ceres::GradientChecker's Ridders extrapolation
// starts from a 1 % step and disagreed at 7 % on a Phong sample where plain central differences
// agree to 1e-7 at every step from 1e-2 to 1e-7.)
TEST(Fit, ResidualGradientMatchesFiniteDifferences) {
  const std::vector<std::pair<Distribution, double>> cases{
      {Distribution::ggx, 0.394}, {Distribution::beckmann, 0.2}, {Distribution::phong, 40.0}};
  int checked = 0;
  for (const auto& [d, alpha] : cases) {
    const ga::Microfacet<double> truth{d, alpha};
    Sweep sw = paper_sweep();
    sw.incidences_deg = {0.0, 60.0};
    sw.theta_t_deg = {0.0, 5.0, 25.0, 40.0, 50.0};
    for (const auto& s : synthesize(truth, sw)) {
      if (s.below_floor) continue;  // not a residual the fit forms
      for (bool fit_eta : {false, true}) {
        const auto cost = ga::make_residual(s, d, fit_eta);
        double p[3] = {std::log(alpha * 1.1), 1.48, 0.05};
        const double* params[] = {&p[0], &p[1], &p[2]};
        double r = 0.0, jac[3] = {0.0, 0.0, 0.0};
        double* jacobians[] = {&jac[0], &jac[1], &jac[2]};
        ASSERT_TRUE(cost->Evaluate(params, &r, jacobians));
        if (!fit_eta) {
          // The fixed-geometry fast path (eta fixed) against the general bsdf() path (eta free,
          // set to the sample's own index): the same residual.
          const auto general = ga::make_residual(s, d, true);
          double own_eta = std::max(s.eta_i, s.eta_t);
          const double* own[] = {&p[0], &own_eta, &p[2]};
          double r_general = 0.0;
          ASSERT_TRUE(general->Evaluate(own, &r_general, nullptr));
          EXPECT_NEAR(r, r_general, 1e-10 * std::max(1.0, std::abs(r)));
        }
        for (int b = 0; b < 3; ++b) {
          const double h = 1e-6 * std::max(1.0, std::abs(p[b]));
          const double keep = p[b];
          double rp = 0.0, rm = 0.0;
          p[b] = keep + h;
          ASSERT_TRUE(cost->Evaluate(params, &rp, nullptr));
          p[b] = keep - h;
          ASSERT_TRUE(cost->Evaluate(params, &rm, nullptr));
          p[b] = keep;
          const double fd = (rp - rm) / (2.0 * h);
          EXPECT_NEAR(jac[b], fd, 1e-5 * std::max(1.0, std::abs(fd)))
              << ga::to_string(d) << " block " << b << " fit_eta " << fit_eta << " wo.x " << s.wo.x;
          if (b == 1 && !fit_eta) {
            EXPECT_EQ(jac[b], 0.0);  // eta is fixed: no dependence
          }
          ++checked;
        }
      }
    }
  }
  EXPECT_GT(checked, 60);
}

// Light from the glass side at 40 deg, just under the critical angle (41.47 deg): transmission
// into air is squeezed toward grazing, and the lobe is steep and one-sided.
TEST(Fit, FromTheGlassSideNearTheCriticalAngle) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  std::mt19937 rng(31);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<MeasuredSample> data;
  const double inc = 40.0 * kDeg;
  for (double t : grid(-85.0, 85.0, 1.0)) {
    MeasuredSample s;
    s.wi = {std::sin(inc), 0.0, -std::cos(inc)};  // toward the source, inside the glass
    s.wo = {-std::sin(t * kDeg), 0.0, std::cos(t * kDeg)};  // detector in air
    s.eta_i = kGlass;
    s.eta_t = 1.0;
    s.incidence = inc;
    const double f = ga::bsdf(truth, s.wi, s.wo, s.eta_i, s.eta_t);
    if (!(f > 1e-6)) continue;
    s.value = f * std::exp(0.03 * normal(rng));
    s.sigma = 0.03 * s.value;
    data.push_back(s);
  }
  ASSERT_GT(data.size(), 40u);
  ga::FitOptions options;
  options.incidence = inc;
  const auto report = ga::fit(data, options);
  expect_recovered(report, Distribution::ggx, 0.394, 0.01);
}

// alpha and an overall scale from one geometry only: they cannot be told apart.
TEST(Fit, RankDeficientCovarianceIsRefused) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  Sweep sw = paper_sweep(13);
  sw.incidences_deg = {0.0};
  sw.theta_t_deg = {20.0, 20.0, 20.0, 20.0, 20.0, 20.0};
  auto data = synthesize(truth, sw);
  for (auto& s : data) {  // the same geometry read six times, with identical values
    s.value = data[0].value;
    s.sigma = data[0].sigma;
  }
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  options.fit_scale = true;
  const auto report = ga::fit(data, options);
  ASSERT_EQ(report.fits.size(), 1u);
  EXPECT_FALSE(report.fits[0].ok);
  EXPECT_FALSE(report.fits[0].refusal.empty());
  EXPECT_NE(report.fits[0].refusal.find("rank deficient"), std::string::npos)
      << report.fits[0].refusal;
  EXPECT_TRUE(std::isfinite(report.fits[0].alpha));
}

TEST(Fit, StartsSpanDecadesAndPhongEquivalents) {
  ga::FitOptions options;
  const auto ggx = ga::start_values(Distribution::ggx, options);
  ASSERT_EQ(ggx.size(), 7u);
  EXPECT_NEAR(ggx.front(), 1e-3, 1e-12);
  EXPECT_NEAR(ggx.back(), 2.0, 1e-12);
  const auto phong = ga::start_values(Distribution::phong, options);
  ASSERT_GE(phong.size(), 5u);
  EXPECT_NEAR(phong.front(), ga::phong_from_beckmann(1e-3), 1e-3);
  for (double p : phong) EXPECT_GE(p, options.phong_min_exponent);
}

// A wrong family at an odd optimum: Beckmann fitted to heavy-tailed GGX data runs to ever rougher
// surfaces to reach the tails. With wide bounds it returns a number past alpha 2 (rms facet
// slope near 55 deg) as ok; within the default bounds it is refused at the bound or marked by
// the comparison as not describing the data.
TEST(Fit, WrongFamilyRunningRoughIsRefusedAtTheBound) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.553};
  Sweep sw;
  sw.theta_t_deg = grid(0.0, 85.0, 5.0);
  sw.floor = 1e-9;  // deep tails: where GGX and Beckmann differ most
  const auto data = synthesize(truth, sw);
  ga::FitOptions options;  // the paper's protocol: normal incidence, Cauchy loss
  options.models = {Distribution::beckmann, Distribution::ggx};
  ga::FitOptions wide = options;
  wide.alpha_max = 10.0;
  const auto loose = ga::fit(data, wide);
  ASSERT_EQ(loose.fits.size(), 2u);
  EXPECT_GT(loose.fits[0].alpha, 2.0) << "the premise: Beckmann runs rough on these data";
  // Within the default bounds: a refusal at the bound, or an interior optimum that the
  // comparison marks as not describing the data; never the number past 2 reported as ok.
  const auto bounded = ga::fit(data, options);
  ASSERT_EQ(bounded.fits.size(), 2u);
  const auto& beck = bounded.fits[0];
  EXPECT_TRUE(std::isfinite(beck.alpha));
  EXPECT_LE(beck.alpha, 2.0);
  if (beck.ok) {
    EXPECT_NE(bounded.comparison.find("does not describe the data"), std::string::npos)
        << bounded.comparison;
    EXPECT_GT(beck.reduced_chi2, 100.0);
  } else {
    EXPECT_NE(beck.refusal.find("upper bound"), std::string::npos) << beck.refusal;
    EXPECT_NE(bounded.comparison.find("beckmann refused"), std::string::npos) << bounded.comparison;
  }
  ASSERT_TRUE(bounded.best);
  EXPECT_EQ(*bounded.best, Distribution::ggx);
  EXPECT_NEAR(bounded.fits[1].alpha, 0.553, 0.02 * 0.553);
}

// Past the cutoff the model is exactly 0; readings there that goniod did not flag (noise just
// above zero) must not dominate the validation metrics with the logarithm of zero.
TEST(Fit, ValidationIgnoresReadingsConsistentWithZero) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  auto data = synthesize(truth, paper_sweep());
  int unflagged = 0;
  for (auto& s : data) {
    if (!s.below_floor) continue;
    s.below_floor = false;  // as if the floor had not caught them
    s.value = 2.0 * s.sigma;
    ++unflagged;
  }
  ASSERT_GT(unflagged, 10);
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  const auto report = ga::fit(data, options);
  ASSERT_FALSE(report.refusal) << *report.refusal;
  for (const auto& row : report.validation.at(0)) {
    EXPECT_LT(row.log_rms, 0.05) << row.incidence / kDeg;
    EXPECT_LT(row.median_relative_error, 0.05) << row.incidence / kDeg;
  }
}

// A reading well above zero where the fitted model is exactly 0 (past its cutoff) is a real
// miss, but a bounded one: the log error is taken against the reading's uncertainty, not log(0).
TEST(Fit, ValidationBoundsTheLogErrorWhereTheModelIsZero) {
  const ga::Microfacet<double> truth{Distribution::ggx, 0.394};
  auto data = synthesize(truth, paper_sweep());
  int planted = 0;
  for (auto& s : data) {
    if (!s.below_floor || s.incidence != 80.0 * kDeg || planted >= 2) continue;
    if (ga::bsdf(truth, s.wi, s.wo, s.eta_i, s.eta_t) != 0.0) continue;  // past the cutoff only
    s.below_floor = false;
    s.sigma = 1e-6;
    s.value = 10.0 * s.sigma;  // significant, yet the model says 0 there
    ++planted;
  }
  ASSERT_EQ(planted, 2);
  ga::FitOptions options;
  options.models = {Distribution::ggx};
  const auto report = ga::fit(data, options);
  ASSERT_FALSE(report.refusal) << *report.refusal;
  for (const auto& row : report.validation.at(0)) {
    EXPECT_TRUE(std::isfinite(row.log_rms));
    EXPECT_LT(row.log_rms, 1.0) << row.incidence / kDeg;  // log(10) at worst, diluted by the rest
  }
}
