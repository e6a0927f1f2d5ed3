// Aperture averaging: the BSDF averaged uniformly over the solid angle of the detector cone (and,
// optionally, of the source divergence cone), as a detector of finite aperture measures it
// (physics.md, "From detector signal to BSDF"):
//
//   <f>(wi, wo) = 1/Omega_d  int_{cone(wo, a_d)} f_s(wi, w) dw,      Omega = 2 pi (1 - cos a)
//   with a source cone:  1/Omega_s int_{cone(wi, a_s)} <f>(v, wo) dv.
//
// Method: nested globally adaptive Gauss-Kronrod (G7/K15) quadrature in polar coordinates on the
// sphere. The pole is put on the lobe's peak direction (the specular reflection or refraction of
// wi about the macro normal, whichever lies nearest the cone; the reciprocal direction for a source
// cone) when the lobe is under a third of the cone's half-angle wide and its peak lies inside the
// cone or within a few lobe widths of it, and the radial
// integrals start with panels graded geometrically from the lobe width (estimated from alpha and
// the reflection/refraction Jacobian). So a lobe much narrower than the cone is found and resolved
// wherever it sits; a peak outside the cone is integrated over the wedge of rays that cross the
// cone (exact great-circle / small-circle intersection, with a substitution that removes the
// square-root behaviour at the tangent rays). Otherwise the pole is the cone axis. The error
// estimate is QUADPACK's scaled |K15 - G7| per panel plus the propagated error of the inner
// integrals (inner tolerances a third of the outer); panels are split where the error is largest
// until it is below tolerance * |value|, so the composite order follows the tolerance.
// Cost: 225 evaluations at least per cone; with both cones the product (tens of thousands).
//
// Directions of the cone past the surface plane contribute what bsdf() gives them (a cone may
// straddle the plane).
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

struct ApertureOptions {
  double detector_half_angle = 0;  // radians, in [0, pi/2)
  double source_half_angle = 0;    // radians, in [0, pi/2); 0: a collimated source
  double tolerance = 1e-4;         // requested relative accuracy, in [1e-13, 1)
  // BSDF evaluations allowed for refinement; past it the result is returned unconverged. The first
  // panels are always evaluated (225 per cone level), so the count may exceed a tiny budget.
  int max_evaluations = 1 << 20;
};

// Why the options are refused (names the field and its allowed range), or nullopt.
std::optional<std::string> validate(const ApertureOptions& options);

struct ApertureAverage {
  double value = 0;           // the averaged BSDF, 1/sr
  double error_estimate = 0;  // estimated absolute error of value
  int evaluations = 0;        // BSDF evaluations it took (1 for a point value)
  bool converged = false;     // error_estimate <= tolerance * |value| within max_evaluations
};

// The adaptive average for one (wi, wo) pair (unit vectors, wi in the eta_i medium). Both half
// angles 0: the point value bsdf(), 1 evaluation. Throws std::invalid_argument with the reason for
// a refused model (validate), indices (validate_indices), options, or non-unit directions.
ApertureAverage aperture_average(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo,
                                 double eta_i, double eta_t, const ApertureOptions& options);

// A fixed cubature rule for one (wi, wo) pair: <f> ~ sum_k weights[k] f_s(wi_nodes[k],
// wo_nodes[k]). The nodes and weights are those of the adaptive average's final panels for the
// model it was built with, so in double the rule reproduces aperture_average() for that model;
// they stay fixed while alpha changes (a fit through ceres::Jet differentiates the sum in alpha).
// The rule is accurate while the lobe stays about as wide as at build time: measured within 1e-9
// of the adaptive value for alpha from 0.5x to 2x model_at_start.alpha (Beckmann 0.023 and 1e-3,
// GGX 0.394, half-angles 0.5-2 deg, built at tolerance 1e-4); rebuild it beyond that.
struct ApertureRule {
  std::vector<Vec3d> wi_nodes;  // source directions (all equal to wi without a source cone)
  std::vector<Vec3d> wo_nodes;  // detector directions
  std::vector<double> weights;  // sum to 1 (up to the quadrature error), all > 0
  ApertureAverage built;        // the adaptive result the rule was taken from
};

// Throws std::invalid_argument like aperture_average().
ApertureRule make_aperture_rule(const Microfacet<double>& model_at_start, const Vec3d& wi,
                                const Vec3d& wo, double eta_i, double eta_t,
                                const ApertureOptions& options);

// The rule applied to a model with scalar T (double or ceres::Jet). eta_i, eta_t must be those the
// rule was built with.
template <class T>
T aperture_average(const Microfacet<T>& model, double eta_i, double eta_t,
                   const ApertureRule& rule) {
  return visit(model, [&](const auto& dist) {
    T sum = T(0);
    for (std::size_t k = 0; k < rule.weights.size(); ++k)
      sum += T(rule.weights[k]) * bsdf(dist, rule.wi_nodes[k], rule.wo_nodes[k], eta_i, eta_t);
    return sum;
  });
}

}  // namespace gonio::analysis
