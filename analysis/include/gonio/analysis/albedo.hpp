// Directional albedo of a rough dielectric interface: R and T, the cosine-weighted integrals of
// f_r and f_t over the outgoing sphere, for light from wi (either side; conventions of
// microfacet.hpp).
//
// Computed deterministically in microfacet-normal space: the map wm -> wo is a bijection on each
// branch and its Jacobian cancels against the one inside f (14, 17), so
//   R = int F(wi, wm) G(wi, wo_r(wm), wm) |wi.wm| D(wm) / |wi.n| dw_m,
//   T = int (1 - F(wi, wm)) G(wi, wo_t(wm), wm) |wi.wm| D(wm) / |wi.n| dw_m,
// over the unit square mapped through the D|wm.n| sampling transform (u1 -> theta_m, u2 -> phi_m).
// Inner integral over u1: Gauss-Legendre on pieces split where the integrand is cut or kinked
// (back-facing microfacets, scattered ray in the plane, onset of total internal reflection),
// each piece's order doubling until the change is below tolerance / 20. Outer integral over phi
// (wi is rotated into the xz plane, so phi in [0, pi] suffices): 16-point Gauss-Legendre panels
// halved adaptively until each agrees with its halves, because the cuts appearing at particular
// phi leave kinks there that a single global order would resolve only slowly.
#pragma once

#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

struct Albedo {
  double R, T;
  double error_estimate;  // change of R + T at the last doubling of the rule's order
  int evaluations;        // integrand evaluations
};

// Throws std::invalid_argument (naming the problem) for a refused model (validate), indices
// (validate_indices), a non-finite or zero wi, wi in the surface plane, or tolerance <= 0.
// wi need not be normalised.
Albedo albedo(const Microfacet<double>& model, const Vec3d& wi, double eta_i, double eta_t,
              double tolerance = 1e-6);

}  // namespace gonio::analysis
