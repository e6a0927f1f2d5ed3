// The multiple-scattering random walk (multiple_scattering.hpp): the white furnace, the first
// bounce against the height-correlated single-scattering BSDF (quadratures written here),
// reciprocity of the rest, physics.md's GGX 0.9 reference, the cone estimates against the brute
// force of counting exits, and the extreme grid. Fixed seeds throughout.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <numbers>
#include <random>
#include <stdexcept>
#include <string>
#include <vector>

#include "gonio/analysis/albedo.hpp"
#include "gonio/analysis/distributions.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/multiple_scattering.hpp"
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

struct Lit {
  Vec3d wi;
  double eta_i, eta_t;
};

Lit lit(double theta_deg, bool inside) {
  return {wi_of(theta_deg, inside), inside ? kGlass : 1.0, inside ? 1.0 : kGlass};
}

ga::WalkResult walk(const ga::Microfacet<double>& m, const Lit& l,
                    const std::vector<ga::DetectorCone>& cones, std::int64_t n,
                    std::uint64_t seed, bool next_event = true) {
  ga::WalkOptions o;
  o.walks = n;
  o.next_event = next_event;
  std::mt19937_64 rng(seed);
  return ga::random_walk(m, l.wi, l.eta_i, l.eta_t, cones, o, rng);
}

// R and T of the height-correlated single-scattering BSDF, by Gauss-Legendre over the sphere of
// wo: theta from the light's side in pieces split at the horizon and where the refraction
// half-vector lies in the plane, phi in [0, pi] doubled (wi in the xz plane).
ga::Albedo single_scattering_albedo(const ga::Microfacet<double>& m, const Lit& l) {
  std::vector<double> x, w;
  gonio::test::gauss_legendre(8, x, w);
  constexpr int kPanels = 48;
  const double up = l.wi.z > 0 ? 1.0 : -1.0;
  // Refraction half-vector in the plane: eta_i wi.z + eta_t wo.z = 0.
  const double z_cut = -l.eta_i * std::abs(l.wi.z) / l.eta_t;
  std::vector<double> edges{0.0, std::numbers::pi / 2};
  if (z_cut > -1.0) edges.push_back(std::acos(z_cut));
  edges.push_back(std::numbers::pi);
  const double dphi = std::numbers::pi / kPanels;
  double R = 0, T = 0;
  for (std::size_t piece = 0; piece + 1 < edges.size(); ++piece) {
    const double dtheta = (edges[piece + 1] - edges[piece]) / kPanels;
    for (int a = 0; a < kPanels; ++a)
      for (std::size_t k = 0; k < x.size(); ++k) {
        const double theta = edges[piece] + dtheta * (a + 0.5 + 0.5 * x[k]);
        double ring = 0;
        for (int b = 0; b < kPanels; ++b)
          for (std::size_t j = 0; j < x.size(); ++j) {
            const double phi = dphi * (b + 0.5 + 0.5 * x[j]);
            const Vec3d wo{std::sin(theta) * std::cos(phi), std::sin(theta) * std::sin(phi),
                           up * std::cos(theta)};
            ring += w[j] * ga::bsdf_height_correlated(m, l.wi, wo, l.eta_i, l.eta_t) *
                    std::abs(wo.z);
          }
        (piece == 0 ? R : T) += 2.0 * 0.25 * dtheta * dphi * w[k] * std::sin(theta) * ring;
      }
  }
  return {R, T, 0.0, 0};
}

// <f> over a cone of the height-correlated single-scattering BSDF: Gauss-Legendre in polar
// coordinates about the axis.
double single_scattering_cone(const ga::Microfacet<double>& m, const Lit& l,
                              const ga::DetectorCone& cone) {
  std::vector<double> x, w;
  gonio::test::gauss_legendre(16, x, w);
  const ga::Frame frame(cone.axis);
  const double a = cone.half_angle;
  double sum = 0.0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    const double r = 0.5 * a * (1.0 + x[i]);
    for (int j = 0; j < 64; ++j) {
      const double psi = 2.0 * std::numbers::pi * (j + 0.5) / 64;
      const Vec3d d = frame.to_world(
          {std::sin(r) * std::cos(psi), std::sin(r) * std::sin(psi), std::cos(r)});
      sum += 0.5 * a * w[i] * (2.0 * std::numbers::pi / 64) * std::sin(r) *
             ga::bsdf_height_correlated(m, l.wi, d, l.eta_i, l.eta_t);
    }
  }
  return sum / (2.0 * std::numbers::pi * (1.0 - std::cos(a)));
}

ga::DetectorCone cone_at(double theta_deg, double phi_deg, double half_angle_deg) {
  return {ga::spherical_direction(theta_deg * kDeg, phi_deg * kDeg), half_angle_deg * kDeg};
}

double combined(const ga::McEstimate& a, const ga::McEstimate& b) {
  return std::hypot(a.sigma, b.sigma);
}

struct Case {
  Distribution d;
  double alpha;  // alpha_b / alpha_g, or the Beckmann width of a Phong model
  double theta;
  bool inside;
};

ga::Microfacet<double> model_of(const Case& c) {
  if (c.d == Distribution::phong) return {c.d, ga::phong_from_beckmann(c.alpha)};
  return {c.d, c.alpha};
}

std::string name(const Case& c) {
  return ga::to_string(c.d) + " " + std::to_string(c.alpha) + " theta " +
         std::to_string(c.theta) + (c.inside ? " from glass" : " from air");
}

}  // namespace

// No absorption: every walk leaves, so the exit fractions sum to 1 exactly; the next-event
// estimates of R and T (the evaluator the cone estimates use) must sum to 1 within their error,
// and agree with the exit fractions one by one.
TEST(MultipleScattering, WhiteFurnace) {
  std::vector<Case> cases;
  for (Distribution d : ga::kDistributions)
    for (double alpha : {0.1, 0.5, 1.0})
      for (double theta : {0.0, 50.0, 80.0})
        for (bool inside : {false, true}) cases.push_back({d, alpha, theta, inside});
  double worst = 0.0;
  for (const Case& c : cases) {
    SCOPED_TRACE(name(c));
    const ga::WalkResult r = walk(model_of(c), lit(c.theta, c.inside), {}, 4000, 7);
    EXPECT_EQ(r.lost, 0);
    EXPECT_NEAR(r.R.value + r.T.value, 1.0, 1e-12);
    const double nee = r.R_next_event.value + r.T_next_event.value;
    const double sigma = std::hypot(r.R_next_event.sigma, r.T_next_event.sigma);
    EXPECT_NEAR(nee, 1.0, 4.0 * sigma + 1e-9);
    EXPECT_NEAR(r.R_next_event.value, r.R.value, 4.0 * combined(r.R_next_event, r.R) + 1e-9);
    worst = std::max(worst, std::abs(nee - 1.0) / sigma);
  }
  std::printf("white furnace: %zu cases, worst |R + T - 1| of next-event estimation %.2f sigma\n",
              cases.size(), worst);
}

// The walks that leave after one bounce are the single-scattering BSDF with the height-correlated
// G2: R, T and cone averages against quadratures of bsdf_height_correlated. (That the check tells
// G2 from the separable G1 G1 is shown where they differ most, in Ggx09Reference.)
TEST(MultipleScattering, FirstBounceIsTheHeightCorrelatedBsdf) {
  const Case cases[] = {{Distribution::ggx, 0.5, 30.0, false},
                        {Distribution::ggx, 0.9, 60.0, true},
                        {Distribution::beckmann, 0.4, 45.0, false},
                        {Distribution::beckmann, 0.7, 20.0, true}};
  for (const Case& c : cases) {
    SCOPED_TRACE(name(c));
    const ga::Microfacet<double> m = model_of(c);
    const Lit l = lit(c.theta, c.inside);
    const std::vector<ga::DetectorCone> cones = {cone_at(170, 0, 4), cone_at(150, 180, 4),
                                                 cone_at(30, 180, 4)};
    std::vector<ga::DetectorCone> world = cones;
    if (c.inside)
      for (auto& k : world) k.axis.z = -k.axis.z;
    const ga::WalkResult r = walk(m, l, world, 60000, 11);
    const ga::Albedo ref = single_scattering_albedo(m, l);
    EXPECT_NEAR(r.R_single.value, ref.R, 4.0 * r.R_single.sigma + 1e-4);
    EXPECT_NEAR(r.T_single.value, ref.T, 4.0 * r.T_single.sigma + 1e-4);
    for (const ga::ConeEstimate& e : r.cones) {
      const double f1 = single_scattering_cone(m, l, e.cone);
      EXPECT_NEAR(e.next_event_single.value, f1, 4.0 * e.next_event_single.sigma + 1e-4 * f1);
      EXPECT_NEAR(e.exits_single.value, f1, 4.0 * e.exits_single.sigma + 1e-4 * f1);
    }
  }
}

// Reciprocity of what the walk adds to single scattering: f(i, o) = f(o, i) in reflection,
// f(i, o) / eta_o^2 = f(o, i) / eta_i^2 in transmission (physics.md), within the Monte Carlo
// error of next-event point estimates.
TEST(MultipleScattering, MultipleScatteringIsReciprocal) {
  const ga::Microfacet<double> models[] = {{Distribution::ggx, 0.7}, {Distribution::beckmann, 1.0}};
  struct Pair {
    Vec3d wi, wo;
  };
  const Pair pairs[] = {
      {ga::spherical_direction(20 * kDeg, 0), ga::spherical_direction(60 * kDeg, 2.0)},  // R air
      {ga::spherical_direction(40 * kDeg, 0), ga::spherical_direction(150 * kDeg, 0.5)},  // T
      {ga::spherical_direction(170 * kDeg, 0), ga::spherical_direction(120 * kDeg, 3.0)},  // R glass
  };
  for (const auto& m : models)
    for (const Pair& p : pairs) {
      const double eta_i = p.wi.z > 0 ? 1.0 : kGlass, eta_t = p.wi.z > 0 ? kGlass : 1.0;
      const bool transmit = p.wi.z * p.wo.z < 0;
      const double eta_o = transmit ? eta_t : eta_i;
      ga::WalkOptions o;
      o.walks = 50000;
      std::mt19937_64 rng(3);
      const auto forward = ga::random_walk(m, p.wi, eta_i, eta_t, {{p.wo, 0.0}}, o, rng);
      const auto backward =
          ga::random_walk(m, p.wo, eta_o, transmit ? eta_i : eta_t, {{p.wi, 0.0}}, o, rng);
      const ga::McEstimate& f = forward.cones[0].next_event_multiple;
      const ga::McEstimate& b = backward.cones[0].next_event_multiple;
      const double scale = transmit ? (eta_o * eta_o) / (eta_i * eta_i) : 1.0;
      SCOPED_TRACE(ga::to_string(m.distribution) + " wi.z " + std::to_string(p.wi.z) + " wo.z " +
                   std::to_string(p.wo.z));
      EXPECT_GT(f.value, 10.0 * f.sigma) << "a point the walk reaches";
      EXPECT_NEAR(f.value, b.value * scale, 4.0 * std::hypot(f.sigma, b.sigma * scale));
      std::printf("reciprocity %s: f(i,o) %.5g +- %.2g, f(o,i) eta^2 %.5g +- %.2g\n",
                  ga::to_string(m.distribution).c_str(), f.value, f.sigma, b.value * scale,
                  b.sigma * scale);
    }
}

// physics.md: GGX alpha 0.9, 45 deg from air into n = 1.51, the single-scattering model keeps
// R + T = 0.811; the walk conserves the rest (R + T = 1). Its own first bounce (G2) keeps less
// than the separable model here: in transmission the height correlation works against the light
// (a facet high up is seen from above but its refracted ray is masked below, B(1 + Li, 1 + Lo) <
// 1 / ((1 + Li)(1 + Lo))), which outweighs the gain in reflection; the walk resolves the
// difference.
TEST(MultipleScattering, Ggx09Reference) {
  const ga::Microfacet<double> m{Distribution::ggx, 0.9};
  const Lit l = lit(45.0, false);
  const ga::Albedo separable = ga::albedo(m, l.wi, l.eta_i, l.eta_t, 1e-7);
  EXPECT_NEAR(separable.R + separable.T, 0.811, 5e-4);
  const ga::WalkResult r = walk(m, l, {}, 150000, 5);
  EXPECT_EQ(r.lost, 0);
  EXPECT_NEAR(r.R.value + r.T.value, 1.0, 1e-12);
  const ga::Albedo ref = single_scattering_albedo(m, l);
  const double single = r.R_single.value + r.T_single.value;
  const double sigma = std::hypot(r.R_single.sigma, r.T_single.sigma);
  EXPECT_NEAR(single, ref.R + ref.T, 4.0 * sigma);
  EXPECT_LT(single, separable.R + separable.T - 5.0 * sigma);
  std::printf("GGX 0.9, 45 deg: separable single scattering %.4f, height-correlated %.4f "
              "(walk %.4f +- %.4f), multiple scattering %.4f, mean bounces %.3f\n",
              separable.R + separable.T, ref.R + ref.T, single,
              std::hypot(r.R_single.sigma, r.T_single.sigma), 1.0 - single, r.mean_bounces);
}

// Cone averages by next-event estimation against the brute force of counting exits in the cone,
// all orders and the multiple part alone, at points on both sides, at both poles and near the
// horizon, from one batch of walks.
TEST(MultipleScattering, ConeAverageAgreesWithCountedExits) {
  const ga::Microfacet<double> m{Distribution::ggx, 0.6};
  const Lit l = lit(40.0, false);
  const std::vector<ga::DetectorCone> cones = {
      cone_at(180, 0, 10), cone_at(160, 180, 10), cone_at(120, 180, 10), cone_at(130, 0, 10),
      cone_at(40, 180, 10), cone_at(0, 0, 10),    cone_at(80, 180, 8)};
  const ga::WalkResult r = walk(m, l, cones, 400000, 17);
  for (const ga::ConeEstimate& e : r.cones) {
    SCOPED_TRACE("cone axis z " + std::to_string(e.cone.axis.z) + ", " + std::to_string(e.hits) +
                 " hits");
    EXPECT_GT(e.hits, 100);
    EXPECT_NEAR(e.next_event.value, e.exits.value, 4.0 * combined(e.next_event, e.exits));
    EXPECT_NEAR(e.next_event_multiple.value, e.exits_multiple.value,
                4.0 * combined(e.next_event_multiple, e.exits_multiple));
    // Next-event estimation is the better estimator for a lobe smooth across the cone.
    EXPECT_LT(e.next_event.sigma, e.exits.sigma);
  }
}

// physics.md's extreme grid for the walk: grazing incidence, alpha 1e-4 and large, matched
// indices, total internal reflection, Phong's extreme exponents: finite, nothing lost (or, at the
// largest roughness, the lost walks counted), or a clear refusal.
TEST(MultipleScattering, ExtremesStayFiniteOrAreRefused) {
  const std::vector<ga::DetectorCone> cones = {cone_at(180, 0, 2), cone_at(60, 180, 2)};
  auto finite = [](const ga::WalkResult& r) {
    bool ok = std::isfinite(r.R.value) && std::isfinite(r.T.value) &&
              std::isfinite(r.R_next_event.value) && std::isfinite(r.T_next_event.value);
    for (const auto& c : r.cones)
      ok = ok && std::isfinite(c.exits.value) && std::isfinite(c.next_event.value) &&
           std::isfinite(c.next_event.sigma);
    return ok;
  };
  for (Distribution d : {Distribution::ggx, Distribution::beckmann})
    for (double alpha : {1e-4, 3.0, 30.0})
      for (double cos_i : {1.0, 1e-6})
        for (bool inside : {false, true}) {
          SCOPED_TRACE(ga::to_string(d) + " alpha " + std::to_string(alpha) + " cos_i " +
                       std::to_string(cos_i) + (inside ? " inside" : ""));
          const Vec3d wi{std::sqrt(1 - cos_i * cos_i), 0.0, inside ? -cos_i : cos_i};
          const ga::WalkResult r =
              walk({d, alpha}, {wi, inside ? kGlass : 1.0, inside ? 1.0 : kGlass}, cones, 2000, 1);
          EXPECT_TRUE(finite(r));
          EXPECT_LE(r.lost, alpha > 10 ? 20 : 0);
          EXPECT_NEAR(r.R.value + r.T.value + static_cast<double>(r.lost) / 2000.0, 1.0, 1e-12);
        }
  // Matched indices: the interface is invisible, everything goes through.
  const ga::WalkResult matched = walk({Distribution::ggx, 0.5}, {wi_of(30, false), 1.5, 1.5}, cones, 2000, 1);
  EXPECT_EQ(matched.T.value, 1.0);
  EXPECT_TRUE(finite(matched));
  // Total internal reflection: a nearly smooth face lit from the glass past 41.5 deg reflects it all.
  const ga::WalkResult tir = walk({Distribution::beckmann, 1e-4}, lit(60, true), cones, 2000, 1);
  EXPECT_EQ(tir.R.value, 1.0);
  // Phong walks as its Beckmann equivalent, and says so.
  for (double alpha_p : {0.0, 1e6}) {
    const ga::WalkResult r = walk({Distribution::phong, alpha_p}, lit(30, false), cones, 2000, 1);
    EXPECT_TRUE(finite(r));
    EXPECT_EQ(r.walked, Distribution::beckmann);
    EXPECT_DOUBLE_EQ(r.alpha_walked, ga::beckmann_from_phong(alpha_p));
  }
  auto message = [&](auto&& call) -> std::string {
    try {
      call();
    } catch (const std::invalid_argument& e) {
      return e.what();
    }
    return "";
  };
  const ga::WalkOptions o;
  std::mt19937_64 rng(1);
  EXPECT_NE(message([&] {
              ga::random_walk({Distribution::beckmann, 0.3, ga::G1Form::rational}, wi_of(0, false),
                              1.0, kGlass, {}, o, rng);
            }).find("rational"),
            std::string::npos);
  EXPECT_NE(message([&] {
              ga::random_walk({Distribution::ggx, 0.3}, {1, 0, 0}, 1.0, kGlass, {}, o, rng);
            }).find("surface plane"),
            std::string::npos);
  EXPECT_NE(message([&] {
              ga::random_walk({Distribution::ggx, 0.3}, wi_of(0, false), 1.0, kGlass,
                              {{Vec3d{0, 0, -2}, 0.1}}, o, rng);
            }).find("cone 0"),
            std::string::npos);
  EXPECT_NE(message([&] {
              ga::random_walk({Distribution::ggx, 1e-6}, wi_of(0, false), 1.0, kGlass, {}, o, rng);
            }).find("smooth"),
            std::string::npos);
}
