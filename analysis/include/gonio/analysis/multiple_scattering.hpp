// Multiple scattering on the Smith microsurface of a rough dielectric: the stochastic random walk
// of Heitz, Hanika, d'Eon, Dachsbacher, "Multiple-scattering microfacet BSDFs with the Smith
// model" (SIGGRAPH 2016), as physics.md ("Beyond single scattering") specifies it. A ground truth
// that no single-scattering model fits exactly.
//
// The microsurface is a random medium with the uniform height distribution on [-1, 1]: C1(h) =
// (h + 1) / 2, and a ray leaving height h upward in direction w escapes with probability
// G1(w, h) = C1(h)^Lambda(w). The walk keeps the ray's direction w, c = C1(h) and its medium, and
// repeats: (1) the next intersection height (the paper's height sampling): going up, escape when
// U > 1 - c^Lambda(w), else c' = c / (1 - U)^(1 / Lambda(w)); going down, c' = c U^(1 / (1 +
// Lambda(-w))) (the probability of reaching c' from c without a hit is (c'/c)^(1 + Lambda(-w));
// physics.md's "h' = C1^-1(U C1(h))" is the vertical case Lambda = 0 of it); (2) a microfacet
// normal from the distribution of normals visible from -w (for -w below the horizon: rejection
// from the normals visible from -w mirrored above it, exact since <-w, m> <= <mirrored, m> for
// every upward m); (3) reflection with the dielectric Fresnel probability F, else refraction,
// which swaps the medium: the walk goes on in the mirrored frame (w -> -w, h -> -h, so c -> 1 - c)
// with the same height sampling. It ends when the ray escapes upward: reflected if it is in the
// medium it started in, transmitted if it has crossed.
//
// The walk's first bounce alone is the single-scattering BSDF of eqs. 20/21 with the
// height-correlated G2 (SmithMicrosurface::G2), not the separable G1 G1 that analysis' bsdf()
// uses: bsdf_height_correlated() below is that form.
//
// Estimates from one batch of walks (what a rig's detector reads, physics.md):
//  - R and T, the fractions of walks that leave reflected and transmitted, with their binomial
//    standard errors, and their single-scattering parts (walks that leave after one bounce);
//  - for each detector cone around a direction wo, the aperture average of f_s,
//    <f> = 1 / Omega int_cone f_s(wi, w) dw, two ways: counting exits (each exit w in the cone
//    adds 1 / (Omega |w.n|), since f_s |w.n| is the exit density), exact for any lobe but noisy
//    for a small cone; and next-event estimation (the paper's BSDF evaluation): at every bounce the
//    density of scattering toward a direction d drawn uniformly in the cone, times the masking
//    of d from that height, divided by |d.n| - the same expectation with far less variance for a
//    lobe that is smooth across the cone, but blind to deltas (index-matched straight-through).
//    Both come with their Monte Carlo standard errors, split into single and multiple scattering.
// One batch serves every cone (a whole sweep at one incidence): exits are binned by the cones
// whose polar-angle band they fall in.
//
// Pure: the caller passes the seeded generator; no globals or clocks. Phong has no visible-normal
// sampler, so it walks as its Beckmann equivalent alpha_b = sqrt(2 / (alpha_p + 2)) (the result
// says so); the rational G1 form is refused (the walk needs the exact Smith Lambda).
#pragma once

#include <cstdint>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "gonio/analysis/distributions.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

// A detector cone in the sample frame: unit axis toward the detector, half-angle in [0, pi/2).
// Half-angle 0 is a point detector: next-event estimation then estimates f_s(wi, axis) itself
// and the exit count is 0 (a point has no exits).
struct DetectorCone {
  Vec3d axis{0.0, 0.0, -1.0};
  double half_angle = 0.0;
};

struct WalkOptions {
  std::int64_t walks = 100000;
  // A walk still on the surface after this many bounces is counted as lost (reported, not
  // silently dropped); the mean bounce count is a few at alpha ~ 1, so this is never reached
  // outside extreme roughness.
  int max_bounces = 1000;
  bool next_event = true;  // also estimate the cones by next-event estimation
  // Why these options are refused, or nullopt.
  std::optional<std::string> validate() const;
};

// A Monte Carlo estimate and its standard error.
struct McEstimate {
  double value = 0.0;
  double sigma = 0.0;
};

struct ConeEstimate {
  DetectorCone cone;
  // Aperture average <f> in 1/sr: all orders, the first bounce only, and bounces 2 and on.
  McEstimate exits, exits_single, exits_multiple;
  McEstimate next_event, next_event_single, next_event_multiple;  // zero without next_event
  std::int64_t hits = 0;  // exits inside the cone
};

struct WalkResult {
  Distribution walked = Distribution::ggx;  // beckmann for a Phong model (its equivalent)
  double alpha_walked = 0.0;
  std::int64_t walks = 0;
  std::int64_t lost = 0;  // walks that reached max_bounces (counted in neither R nor T)
  McEstimate R, T;  // fractions leaving reflected / transmitted (the directional albedo)
  McEstimate R_single, T_single;  // the part that left after exactly one bounce
  // R and T by next-event estimation (with next_event): at every bounce, the density toward a
  // direction drawn cosine-weighted on each hemisphere, times its masking, over that pdf. The
  // exit fractions above sum to 1 by construction; these test the phase density and masking
  // that the cone estimates use (a white furnace for the evaluator).
  McEstimate R_next_event, T_next_event;
  // bounces[k]: walks that left after k bounces (bounces[0] = 0: every walk hits the surface).
  std::vector<std::int64_t> bounces;
  double mean_bounces = 0.0;
  std::vector<ConeEstimate> cones;  // in the order asked
};

// Runs options.walks walks for light from unit direction wi (in the eta_i medium, either side:
// wi.z < 0 is light from inside the glass) and estimates R, T and every cone. Throws
// std::invalid_argument naming the problem for a refused model (validate; rational G1), indices
// (validate_indices), options, a non-unit or in-plane wi, or a cone with a non-unit axis or a
// half-angle outside [0, pi/2).
WalkResult random_walk(const Microfacet<double>& model, const Vec3d& wi, double eta_i,
                       double eta_t, const std::vector<DetectorCone>& cones,
                       const WalkOptions& options, std::mt19937_64& rng);

// The single-scattering BSDF the walk's first bounce reproduces: eq. 20/21 with the
// height-correlated G2 in place of the separable G (same conventions as bsdf()).
template <MicrofacetDistribution Dist>
double bsdf_height_correlated(const Dist& dist, const Vec3d& wi, const Vec3d& wo, double eta_i,
                              double eta_t) {
  const double cos_i = wi.z, cos_o = wo.z;
  if (cos_i == 0.0 || cos_o == 0.0) return 0.0;
  if (cos_i * cos_o > 0.0) {
    const auto hr = half_vector_reflection(wi, wo);
    if (!hr) return 0.0;
    const double F = fresnel_dielectric(std::abs(dot(wi, *hr)), eta_i, eta_t);
    return F * dist.G2(wi, wo, *hr) * dist.D(*hr) / (4.0 * std::abs(cos_i) * std::abs(cos_o));
  }
  const auto ht = half_vector_refraction(wi, wo, eta_i, eta_t);
  if (!ht) return 0.0;
  const double ih = dot(wi, *ht), oh = dot(wo, *ht);
  const double g = dist.G2(wi, wo, *ht);
  if (!(g > 0.0)) return 0.0;
  const double F = fresnel_dielectric(std::abs(ih), eta_i, eta_t);
  const double denom = length_squared(wi * eta_i + wo * eta_t);
  return std::abs(ih) * std::abs(oh) / (std::abs(cos_i) * std::abs(cos_o)) * eta_t * eta_t /
         denom * (1.0 - F) * g * dist.D(*ht);
}

double bsdf_height_correlated(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo,
                              double eta_i, double eta_t);

}  // namespace gonio::analysis
