// Fits that stay honest on data no model describes exactly (issue 17): the fit says so, its
// sigma(alpha) matches the scatter of alpha over noise seeds (the sandwich, fit.hpp) where the
// covariance alone and the scale-inflated covariance do not, the comparison says whether any
// model describes the data, and the multi-start finds the best basin. Truths evaluated here: a
// two-roughness mixture, a GGX-Beckmann in-between, and the random walk's GGX 0.9 with multiple
// scattering. 20 normal-incidence transmission points, 3 % noise, 30 seeds each.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <functional>
#include <numbers>
#include <random>
#include <string>
#include <vector>

#include "gonio/analysis/fit.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/multiple_scattering.hpp"

namespace ga = gonio::analysis;
using ga::Distribution;
using ga::Vec3d;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
constexpr double kGlass = 1.51;
constexpr int kPoints = 20;
constexpr double kNoise = 0.03;

Vec3d outgoing(int k) {
  const double theta_t = -70.0 + 140.0 * k / (kPoints - 1);  // from -n, in the plane
  return ga::spherical_direction((180.0 - theta_t) * kDeg, 0.0);
}

double ggx(double alpha, const Vec3d& wo) {
  return ga::bsdf(ga::Microfacet<double>{Distribution::ggx, alpha}, Vec3d{0, 0, 1}, wo, 1.0, kGlass);
}
double beckmann(double alpha, const Vec3d& wo) {
  return ga::bsdf(ga::Microfacet<double>{Distribution::beckmann, alpha}, Vec3d{0, 0, 1}, wo, 1.0,
                  kGlass);
}

// The truths, as values at the kPoints directions.
std::vector<double> mixture() {
  std::vector<double> f;
  for (int k = 0; k < kPoints; ++k) f.push_back(0.6 * ggx(0.3, outgoing(k)) + 0.4 * ggx(0.6, outgoing(k)));
  return f;
}
std::vector<double> in_between() {
  std::vector<double> f;
  for (int k = 0; k < kPoints; ++k) f.push_back(std::sqrt(ggx(0.4, outgoing(k)) * beckmann(0.4, outgoing(k))));
  return f;
}
// Single scattering with the walk's own G2 (exact), plus the walk's multiple scattering by
// next-event estimation (its Monte Carlo error, ~0.3 % of the total, is part of the fixed truth).
std::vector<double> walk_ggx(double alpha) {
  std::vector<ga::DetectorCone> cones;
  for (int k = 0; k < kPoints; ++k) cones.push_back({outgoing(k), 0.0});
  ga::WalkOptions o;
  o.walks = 40000;
  std::mt19937_64 rng(5);
  const ga::Microfacet<double> m{Distribution::ggx, alpha};
  const auto w = ga::random_walk(m, Vec3d{0, 0, 1}, 1.0, kGlass, cones, o, rng);
  std::vector<double> f;
  for (int k = 0; k < kPoints; ++k)
    f.push_back(ga::bsdf_height_correlated(m, Vec3d{0, 0, 1}, outgoing(k), 1.0, kGlass) +
                w.cones[static_cast<std::size_t>(k)].next_event_multiple.value);
  return f;
}

// Noisy samples of a truth; sigma relative to the reading, as the reduction states it.
std::vector<ga::MeasuredSample> samples(const std::vector<double>& truth, std::uint64_t seed) {
  std::mt19937_64 rng(seed);
  std::normal_distribution<double> n01;
  std::vector<ga::MeasuredSample> out;
  for (int k = 0; k < kPoints; ++k) {
    ga::MeasuredSample s;
    s.wi = {0, 0, 1};
    s.wo = outgoing(k);
    s.eta_i = 1.0;
    s.eta_t = kGlass;
    s.incidence = 0.0;
    s.value = truth[static_cast<std::size_t>(k)] * (1.0 + kNoise * n01(rng));
    s.sigma = kNoise * s.value;
    out.push_back(s);
  }
  return out;
}

struct SeedStudy {
  int accepted = 0;
  double scatter = 0.0;  // standard deviation of alpha over the seeds
  double reported = 0.0, covariance = 0.0, inflated = 0.0;  // mean sigmas
  bool all_poor = true, all_sandwich = true;
};

SeedStudy study(const std::vector<double>& truth, Distribution d, int seeds) {
  std::vector<double> alphas;
  SeedStudy s;
  for (int seed = 1; seed <= seeds; ++seed) {
    const auto data = samples(truth, static_cast<std::uint64_t>(seed));
    ga::FitOptions o;
    o.models = {d};
    const ga::FitReport r = ga::fit(data, o);
    o.inflate_sigma_by_chi2 = true;
    const ga::FitReport birge = ga::fit(data, o);
    const ga::ModelFit& f = r.fits.at(0);
    if (!f.ok || !birge.fits.at(0).ok) continue;
    ++s.accepted;
    alphas.push_back(f.alpha);
    s.reported += f.alpha_sigma;
    s.covariance += f.alpha_sigma_covariance;
    s.inflated += birge.fits.at(0).alpha_sigma;
    s.all_poor = s.all_poor && !f.describes_data && !r.any_describes_data;
    s.all_sandwich = s.all_sandwich && f.sigma_method == "sandwich";
  }
  const double n = static_cast<double>(alphas.size());
  double mean = 0.0, var = 0.0;
  for (double a : alphas) mean += a / n;
  for (double a : alphas) var += (a - mean) * (a - mean) / (n - 1.0);
  s.scatter = std::sqrt(var);
  s.reported /= n;
  s.covariance /= n;
  s.inflated /= n;
  return s;
}

}  // namespace

// The reported sigma(alpha) against the scatter of alpha over 30 seeds, for every family on
// every truth: within a factor 1.5 (measured 0.85-1.3). The covariance alone falls short on the
// rough walk truth, and the scale-inflated covariance (the old method) overstates everywhere.
TEST(FitHonest, SigmaMatchesTheSeedScatterWhereNoModelFits) {
  struct Truth {
    const char* name;
    std::vector<double> values;
  };
  const Truth truths[] = {{"mixture 0.6 GGX 0.3 + 0.4 GGX 0.6", mixture()},
                          {"GGX-Beckmann in-between 0.4", in_between()},
                          {"walk GGX 0.9", walk_ggx(0.9)}};
  double covariance_worst = 10.0;
  for (const Truth& t : truths)
    for (Distribution d : ga::kDistributions) {
      SCOPED_TRACE(std::string(t.name) + ", fitted " + ga::to_string(d));
      const SeedStudy s = study(t.values, d, 30);
      ASSERT_GE(s.accepted, 25);
      EXPECT_TRUE(s.all_poor) << "the fit must say it does not describe the data";
      EXPECT_TRUE(s.all_sandwich);
      const double ratio = s.reported / s.scatter;
      EXPECT_GT(ratio, 1.0 / 1.5);
      EXPECT_LT(ratio, 1.5);
      EXPECT_GT(s.inflated / s.scatter, 2.0) << "the premise: scaling by sqrt(chi2/dof) overstates";
      covariance_worst = std::min(covariance_worst, s.covariance / s.scatter);
      std::printf("%-36s %-8s scatter %.3g: reported %.2f x, covariance %.2f x, inflated %.2f x\n",
                  t.name, ga::to_string(d).c_str(), s.scatter, ratio, s.covariance / s.scatter,
                  s.inflated / s.scatter);
    }
  EXPECT_LT(covariance_worst, 0.8) << "the premise: somewhere the covariance alone is too small";
}

// Whether any model describes the data: yes for the right model on its own data (p-value not
// small), no on the mixture, with the sentence saying so; the bound is stated in both.
TEST(FitHonest, ComparisonSaysWhetherAnyModelDescribesTheData) {
  std::vector<double> truth;
  for (int k = 0; k < kPoints; ++k) truth.push_back(ggx(0.394, outgoing(k)));
  const ga::FitReport good = ga::fit(samples(truth, 3), ga::FitOptions{});
  ASSERT_TRUE(good.best.has_value());
  EXPECT_EQ(*good.best, Distribution::ggx);
  EXPECT_TRUE(good.any_describes_data);
  const ga::ModelFit& g = good.fits.at(0);
  EXPECT_TRUE(g.describes_data);
  EXPECT_EQ(g.sigma_method, "covariance");
  EXPECT_EQ(g.alpha_sigma, g.alpha_sigma_covariance);
  EXPECT_GT(g.p_value, 1e-3);
  EXPECT_NE(good.goodness.find("ggx describes the data"), std::string::npos) << good.goodness;
  EXPECT_NE(g.goodness.find("p = "), std::string::npos) << g.goodness;

  const ga::FitReport bad = ga::fit(samples(mixture(), 3), ga::FitOptions{});
  ASSERT_TRUE(bad.best.has_value());
  EXPECT_FALSE(bad.any_describes_data);
  EXPECT_NE(bad.goodness.find("no model describes the data"), std::string::npos) << bad.goodness;
  for (const ga::ModelFit& f : bad.fits) {
    if (!f.ok) continue;
    EXPECT_FALSE(f.describes_data);
    EXPECT_GT(f.robust_reduced_chi2, f.reduced_chi2_bound);
    EXPECT_LT(f.p_value, 1e-6);
    EXPECT_NE(f.goodness.find("does not describe the data"), std::string::npos) << f.goodness;
  }
}

// The chi-square tail against tabulated 5 % and 1 % points.
TEST(FitHonest, Chi2TailMatchesTables) {
  struct Point {
    double dof, x, p;
  };
  const Point table[] = {{3, 7.815, 0.05}, {10, 18.307, 0.05}, {10, 23.209, 0.01},
                         {30, 43.773, 0.05}, {30, 50.892, 0.01}, {100, 124.342, 0.05}};
  for (const Point& t : table) EXPECT_NEAR(ga::chi2_upper_tail(t.x, t.dof), t.p, 2e-3) << t.dof;
  EXPECT_EQ(ga::chi2_upper_tail(0.0, 10), 1.0);
  EXPECT_LT(ga::chi2_upper_tail(1e6, 10), 1e-300);
}

// On the in-between truth GGX has two basins; from the seven log-spaced starts Levenberg-
// Marquardt overshoots into the worse one (alpha 0.158) for this seed, the grid's local minima
// find the better (0.393).
TEST(FitHonest, StartsFromTheCostGridFindTheBestBasin) {
  const auto data = samples(in_between(), 2);
  ga::FitOptions o;
  o.models = {Distribution::ggx};
  const ga::ModelFit f = ga::fit(data, o).fits.at(0);
  ASSERT_TRUE(f.ok) << f.refusal;
  o.alpha_max = o.start_alpha_max = 0.25;  // confined to the other basin
  const ga::ModelFit other = ga::fit(data, o).fits.at(0);
  ASSERT_TRUE(other.ok) << other.refusal;
  EXPECT_NEAR(f.alpha, 0.393, 0.01);
  EXPECT_LT(f.cost, other.cost - 1.0) << "the basin near 0.158 is worse: " << other.alpha;
}
