// Importance sampling of the rough-dielectric BSDF (Walter et al. 2007, section 5.3) and of the
// distribution of visible normals (Heitz & d'Eon 2014 for Beckmann; Heitz 2018 for GGX).
//
// Conventions are those of microfacet.hpp: n = +z; wi points toward the source and lies in the
// eta_i medium; light may arrive from either side (wi.z < 0: light inside the glass, eta_i is then
// the glass index). Microfacet normals always have wm.z > 0; the side of wi is handled by
// symmetry (visibility from below is visibility of -wi from above).
//
// Methods:
//   walter          wm with density D(wm)|wm.n|; reflect with probability F(wi, wm), else refract
//                   (40); total internal reflection always reflects. pdf via the Jacobians (14),
//                   (17); weight (41) = |wi.wm| G(wi, wo, wm) / (|wi.n| |wm.n|).
//   walter_widened  the same with alpha_s = (1.2 - 0.2 sqrt|wi.n|) alpha for the normals (Phong:
//                   the equivalent Beckmann width is widened, alpha_p = 2 alpha_b^-2 - 2); the
//                   weight is f |wo.n| / p with the common factors cancelled, not (41).
//   visible         wm with density G1(wi, wm) (wi.wm)+ D(wm) / |wi.n| (exact Smith G1 whatever
//                   model.g1_form says, since that is what the construction samples); the weight
//                   is G(wi, wo, wm) / G1(wi, wm), i.e. G1(wo, wm) <= 1 for the exact form.
//                   GGX and Beckmann only: Phong is refused (no closed-form visible sampler;
//                   fit or sample a Beckmann model with alpha_b = sqrt(2 / (alpha_p + 2)) instead).
//
// Random numbers are in [0, 1). xi1 = 0 gives the normal, xi1 -> 1 the grazing microfacet; both
// ends are finite (log1p, no log(0)). No function returns NaN or Inf.
#pragma once

#include <optional>
#include <string>
#include <string_view>

#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

enum class SamplingMethod { walter, walter_widened, visible };

// "walter", "walter-widened", "visible" (the names gonioctl uses); parse accepts exactly these.
std::string_view to_string(SamplingMethod method);
std::optional<SamplingMethod> parse_sampling_method(std::string_view name);

// One sampled outgoing direction. weight = f_s(wi, wo) |wo.n| / pdf; pdf is in 1/sr of wo.
struct BsdfSample {
  Vec3d wo;
  double weight;
  double pdf;
  bool reflected;
};

// Why a method cannot sample a distribution (e.g. visible + phong), or nullopt if it can.
std::optional<std::string> sampling_supported(Distribution d, SamplingMethod m);

// Samples wo for unit wi. u_select chooses reflection vs refraction, (u1, u2) the microfacet
// normal. Returns nullopt when no sample exists: the microfacet faces away from wi (walter), the
// scattered ray goes to the wrong side of the surface, wi or wo lies in the surface plane, the
// refracted branch is chosen with matched indices (|eta_i - eta_t| <= 1e-9 max(eta_i, eta_t):
// the straight-through ray is a delta, no density), or the model/method/indices are refused
// (validate, validate_indices, sampling_supported). A zero-weight sample can occur.
std::optional<BsdfSample> sample_bsdf(const Microfacet<double>& model, const Vec3d& wi,
                                      double eta_i, double eta_t, double u_select, double u1,
                                      double u2, SamplingMethod method);

// Density of sample_bsdf's wo in 1/sr, for ANY pair of unit directions (0 where the sampler never
// goes, e.g. transmission with matched indices). Integrates over the sphere to 1 minus the
// probability that sample_bsdf returns nullopt.
double pdf_bsdf(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo, double eta_i,
                double eta_t, SamplingMethod method);

// A microfacet normal (unit, wm.z > 0) drawn with density pdf_wm. For a refused model or method
// it returns +z, and pdf_wm returns 0.
Vec3d sample_wm(const Microfacet<double>& model, const Vec3d& wi, double u1, double u2,
                SamplingMethod method);
// Density of sample_wm in 1/sr of wm.
double pdf_wm(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wm,
              SamplingMethod method);

// The roughness walter_widened samples with: (1.2 - 0.2 sqrt|cos_i|) alpha (Beckmann, GGX); for
// Phong the widened equivalent Beckmann width converted back to an exponent.
double widened_alpha(Distribution d, double alpha, double cos_i);

// x with erfc(x) = q, for q in (0, 2); finite for every such q (safeguarded Newton on erfc).
double erfc_inverse(double q);

}  // namespace gonio::analysis
