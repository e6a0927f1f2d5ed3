// Microfacet models for rough dielectric interfaces: Walter, Marschner, Li, Torrance,
// "Microfacet models for refraction through rough surfaces", EGSR 2007. Equation numbers are the
// paper's. Conventions (physics.md): sample frame with n = +z; wi points toward the source, wo
// toward the detector; eta_i is the index of wi's medium, eta_t the index across the interface.
//
// Everything is templated on the scalar T so the fitting stage differentiates through it with
// ceres::Jet; the scalar parameters (alpha) are T, the directions may be T or double.
//
// The distributions themselves are value types (distributions.hpp). Microfacet<T> names one at run
// time (config, CLI, fits); visit() is the one place that turns the name into the type, and the
// functions below taking a Microfacet visit once and call the typed code.
#pragma once

#include <cmath>
#include <numbers>
#include <optional>
#include <string>

#include "gonio/analysis/distributions.hpp"
#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

template <class T>
struct Microfacet {
  Distribution distribution = Distribution::ggx;
  T alpha = T(0.5);  // alpha_b, alpha_p (the Phong exponent) or alpha_g
  G1Form g1_form = G1Form::exact;
};

// Calls f with the model's distribution as its value type (Ggx<T>, Beckmann<T> or Phong<T>) and
// returns what f returns: the only switch on the family. Always inlined, so that a call through a
// Microfacet costs one call, as the typed code alone (measured in bench_analysis (a)).
template <class T, class F>
[[gnu::always_inline]] inline decltype(auto) visit(const Microfacet<T>& model, F&& f) {
  switch (model.distribution) {
    case Distribution::beckmann:
      return f(Beckmann<T>(model.alpha, model.g1_form));
    case Distribution::phong:
      return f(Phong<T>(model.alpha, model.g1_form));
    case Distribution::ggx:
      break;
  }
  return f(Ggx<T>(model.alpha));
}

// The family's name ("ggx", "beckmann", "phong") and back (exactly these names).
std::string to_string(Distribution distribution);
std::optional<Distribution> parse_distribution(std::string_view name);

// Why a parameter set is refused, or nullopt if the model is valid.
template <class T>
std::optional<std::string> validate(const Microfacet<T>& model) {
  const double a = static_cast<double>(scalar_part(model.alpha));
  if (!std::isfinite(a)) return "alpha is not a finite number";
  return visit(model, [&](const auto& dist) -> std::optional<std::string> {
    using Dist = std::decay_t<decltype(dist)>;
    if constexpr (Dist::parameter_is_width) {
      if (a < kSmoothAlpha) return "alpha below 1e-5 is an optically smooth surface (delta BSDF)";
      if (a > kMaxAlpha) return "alpha above 100 is outside the model's range";
    } else {
      if (a < 0.0) return "Phong exponent alpha_p must be >= 0";
      if (a > kSmoothPhongExponent)
        return "Phong exponent above 2e10 is an optically smooth surface (delta BSDF)";
    }
    if (model.g1_form == G1Form::rational && !Dist::has_rational_g1)
      return "the rational G1 approximation exists for Beckmann and Phong only";
    return std::nullopt;
  });
}

std::optional<std::string> validate_indices(double eta_i, double eta_t);

// Exact unpolarised Fresnel reflectance of a dielectric interface (22). c = |i.m|; eta_t is the
// index across the interface. Total internal reflection (g^2 < 0) gives 1.
template <class T>
T fresnel_dielectric(T c, T eta_i, T eta_t) {
  using std::abs;
  using std::sqrt;
  c = abs(c);
  const T ratio = eta_t / eta_i;
  const T g2 = ratio * ratio - T(1) + c * c;
  if (g2 < T(0)) return T(1);
  const T g = sqrt(g2);
  const T gmc = g - c, gpc = g + c;
  // g + c > 0 always (c >= 0, g > 0 unless c = 0 at the critical angle, where F = 1).
  if (!(gpc > T(0))) return T(1);
  const T a = (c * gpc - T(1)) / (c * gmc + T(1));
  return T(0.5) * (gmc * gmc) / (gpc * gpc) * (T(1) + a * a);
}

// Microfacet distribution D(m) in 1/sr, for a unit m; zero for m below the surface.
template <class T, class V>
T D(const Microfacet<T>& model, const Vec3<V>& m) {
  return visit(model, [&](const auto& dist) { return dist.D(m); });
}

// Smith shadowing-masking G1(v, m) for unit v and m, chi+((v.m)/(v.n)) included.
template <class T, class V>
T G1(const Microfacet<T>& model, const Vec3<V>& v, const Vec3<V>& m) {
  return visit(model, [&](const auto& dist) { return dist.G1(v, m); });
}

// Smith Lambda(v), G1 = 1 / (1 + Lambda) (no chi+ factor: Lambda belongs to the direction).
template <class T, class V>
T Lambda(const Microfacet<T>& model, const Vec3<V>& v) {
  return visit(model, [&](const auto& dist) { return dist.Lambda(v); });
}

// Separable Smith G (23).
template <class T, class V>
T G(const Microfacet<T>& model, const Vec3<V>& wi, const Vec3<V>& wo, const Vec3<V>& m) {
  return visit(model, [&](const auto& dist) { return dist.G(wi, wo, m); });
}

// Half-vectors. Reflection (13): h_r = sign(i.n) normalize(i + o). Refraction (16):
// h_t = -normalize(eta_i i + eta_o o), flipped to the +z side. Return nullopt when the vector
// has no direction (i + o = 0 cannot happen on one side; eta_i i + eta_o o = 0 is the
// index-matched straight-through ray, a delta).
template <class V>
std::optional<Vec3<V>> half_vector_reflection(const Vec3<V>& wi, const Vec3<V>& wo) {
  const Vec3<V> h = wi + wo;
  const V len2 = length_squared(h);
  if (!(len2 > V(1e-300))) return std::nullopt;
  Vec3<V> hr = normalize(h);
  if (wi.z < V(0)) hr = -hr;
  return hr;
}

template <class V>
std::optional<Vec3<V>> half_vector_refraction(const Vec3<V>& wi, const Vec3<V>& wo, V eta_i,
                                              V eta_o) {
  const Vec3<V> h = -(wi * eta_i + wo * eta_o);
  const V len2 = length_squared(h);
  if (!(len2 > V(1e-300))) return std::nullopt;
  Vec3<V> ht = normalize(h);
  if (ht.z < V(0)) ht = -ht;
  return ht;
}

// The BSDF f_s(wi, wo) in 1/sr for any pair of unit directions: BRDF (20) when both lie on one
// side, BTDF (21) when they lie on opposite sides. In transmission wo is in the eta_t medium.
// Directions exactly in the surface plane give 0 (the projected solid angle vanishes there).
// dist is a distribution type of distributions.hpp.
template <MicrofacetDistribution Dist, class V>
auto bsdf(const Dist& dist, const Vec3<V>& wi, const Vec3<V>& wo, V eta_i, V eta_t)
    -> decltype(dist.alpha) {
  using T = decltype(dist.alpha);
  using std::abs;
  const V cos_i = wi.z, cos_o = wo.z;
  if (cos_i == V(0) || cos_o == V(0)) return T(0);
  if (cos_i * cos_o > V(0)) {
    const auto hr = half_vector_reflection(wi, wo);
    if (!hr) return T(0);
    const T F = fresnel_dielectric(T(abs(dot(wi, *hr))), T(eta_i), T(eta_t));
    return F * dist.G(wi, wo, *hr) * dist.D(*hr) / T(V(4) * abs(cos_i) * abs(cos_o));
  }
  const V eta_o = eta_t;
  const auto ht = half_vector_refraction(wi, wo, eta_i, eta_o);
  if (!ht) return T(0);
  const V ih = dot(wi, *ht), oh = dot(wo, *ht);
  const T g = dist.G(wi, wo, *ht);
  if (!(g > T(0))) return T(0);  // also rules out index-matched "refraction" with i.h, o.h alike
  const T F = fresnel_dielectric(T(abs(ih)), T(eta_i), T(eta_t));
  // (eta_i (i.h) + eta_o (o.h))^2 = |eta_i i + eta_o o|^2 since h is parallel to that sum.
  const V denom = length_squared(wi * eta_i + wo * eta_o);
  return T(abs(ih) * abs(oh) / (abs(cos_i) * abs(cos_o)) * eta_o * eta_o / denom) * (T(1) - F) *
         g * dist.D(*ht);
}

template <class T, class V>
T bsdf(const Microfacet<T>& model, const Vec3<V>& wi, const Vec3<V>& wo, V eta_i, V eta_t) {
  return visit(model, [&](const auto& dist) { return bsdf(dist, wi, wo, eta_i, eta_t); });
}

// Directions of specular reflection and refraction about a microfacet normal m (eq. 40).
// Refraction returns nullopt under total internal reflection. eta = eta_i / eta_o.
inline Vec3d reflect(const Vec3d& wi, const Vec3d& m) { return m * (2.0 * dot(wi, m)) - wi; }
std::optional<Vec3d> refract(const Vec3d& wi, const Vec3d& m, double eta);

// Critical angle asin(eta_t / eta_i) when light comes from the denser side, else nullopt.
std::optional<double> critical_angle(double eta_i, double eta_t);

}  // namespace gonio::analysis
