// Microfacet models for rough dielectric interfaces: Walter, Marschner, Li, Torrance,
// "Microfacet models for refraction through rough surfaces", EGSR 2007. Equation numbers are the
// paper's. Conventions (physics.md): sample frame with n = +z; wi points toward the source, wo
// toward the detector; eta_i is the index of wi's medium, eta_t the index across the interface.
//
// Everything is templated on the scalar T so the fitting stage differentiates through it with
// ceres::Jet; the scalar parameters (alpha) are T, the directions may be T or double.
#pragma once

#include <cmath>
#include <numbers>
#include <optional>
#include <string>

#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

enum class Distribution { beckmann, phong, ggx };
enum class G1Form { exact, rational };

// Validity range of the roughness parameter. Below kSmoothAlpha (Beckmann/GGX), or above
// kSmoothPhongExponent (Phong), the surface is optically smooth: its BSDF is a delta that a
// density cannot represent, so the model is refused (use fresnel_dielectric for a smooth face).
inline constexpr double kSmoothAlpha = 1e-5;
inline constexpr double kMaxAlpha = 100.0;
inline constexpr double kSmoothPhongExponent = 2.0 / (kSmoothAlpha * kSmoothAlpha) - 2.0;

template <class T>
struct Microfacet {
  Distribution distribution = Distribution::ggx;
  T alpha = T(0.5);  // alpha_b, alpha_p (the Phong exponent) or alpha_g
  G1Form g1_form = G1Form::exact;
};

// The value part of a double or a ceres::Jet (Jets expose .a); used for branching only.
inline double scalar_part(double x) { return x; }
template <class J>
auto scalar_part(const J& x) -> decltype(x.a) {
  return x.a;
}

// Why a parameter set is refused, or nullopt if the model is valid.
template <class T>
std::optional<std::string> validate(const Microfacet<T>& model) {
  const double a = static_cast<double>(scalar_part(model.alpha));
  if (!std::isfinite(a)) return "alpha is not a finite number";
  if (model.distribution == Distribution::phong) {
    if (a < 0.0) return "Phong exponent alpha_p must be >= 0";
    if (a > kSmoothPhongExponent)
      return "Phong exponent above 2e10 is an optically smooth surface (delta BSDF)";
  } else {
    if (a < kSmoothAlpha) return "alpha below 1e-5 is an optically smooth surface (delta BSDF)";
    if (a > kMaxAlpha) return "alpha above 100 is outside the model's range";
  }
  if (model.g1_form == G1Form::rational && model.distribution == Distribution::ggx)
    return "the rational G1 approximation exists for Beckmann and Phong only";
  return std::nullopt;
}

std::optional<std::string> validate_indices(double eta_i, double eta_t);

// Phong exponent equivalent to a Beckmann width, and back: alpha_p = 2 alpha_b^-2 - 2.
inline double phong_from_beckmann(double alpha_b) { return 2.0 / (alpha_b * alpha_b) - 2.0; }
inline double beckmann_from_phong(double alpha_p) { return std::sqrt(2.0 / (alpha_p + 2.0)); }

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
// Written in terms of cos^2 and sin^2 = x^2 + y^2 so no tan theta_m is ever formed.
template <class T, class V>
T D(const Microfacet<T>& model, const Vec3<V>& m) {
  using std::exp;
  using std::log;
  if (!(m.z > V(0))) return T(0);
  const T cos2 = T(m.z * m.z);
  const T sin2 = T(sin2_theta(m));
  const T& alpha = model.alpha;
  constexpr double pi = std::numbers::pi;
  switch (model.distribution) {
    case Distribution::beckmann: {
      const T a2 = alpha * alpha;
      const T exponent = sin2 / (cos2 * a2);
      // exp underflows past 745; stop there so a vanishing cos^4 cannot give 0/0.
      if (exponent > T(700)) return T(0);
      return exp(-exponent) / (T(pi) * a2 * cos2 * cos2);
    }
    case Distribution::phong: {
      // cos^alpha_p as exp(alpha_p log cos): exponents up to 1e10 without pow overflow.
      using std::log;
      const T logcos = T(0.5) * log(cos2);
      return (alpha + T(2)) / T(2 * pi) * exp(alpha * logcos);
    }
    case Distribution::ggx: {
      // alpha^2 / (pi cos^4 (alpha^2 + tan^2)^2) = alpha^2 / (pi (alpha^2 cos^2 + sin^2)^2)
      const T a2 = alpha * alpha;
      const T s = a2 * cos2 + sin2;
      return a2 / (T(pi) * s * s);
    }
  }
  return T(0);
}

// Beckmann-form Smith G1 as a function of a = 1/(alpha_b tan theta_v), exact or rational.
// Exact: 2 / (1 + erf(a) + exp(-a^2)/(a sqrt(pi))), rewritten to need no division by a.
template <class T>
T smith_g1_beckmann_a(T a, G1Form form) {
  using std::erf;
  using std::exp;
  if (form == G1Form::rational) {
    if (!(a < T(1.6))) return T(1);
    const T r = (T(3.535) * a + T(2.181) * a * a) / (T(1) + T(2.276) * a + T(2.577) * a * a);
    // The rational form exceeds 1 slightly just below a = 1.6 (physics.md): clamp.
    return r < T(1) ? r : T(1);
  }
  // Past a = 26 erf(a) is 1 and exp(-a^2) is 0 in double: G1 = 1 without forming a^2.
  if (a > T(26)) return T(1);
  const T sqrt_pi = T(std::sqrt(std::numbers::pi));
  return T(2) * a * sqrt_pi / (a * sqrt_pi * (T(1) + erf(a)) + exp(-a * a));
}

// Smith shadowing-masking G1(v, m) for unit v and m, chi+((v.m)/(v.n)) included.
template <class T, class V>
T G1(const Microfacet<T>& model, const Vec3<V>& v, const Vec3<V>& m) {
  using std::abs;
  using std::sqrt;
  const V vm = dot(v, m);
  if (!(vm * v.z > V(0))) return T(0);  // backfacing microfacet (chi+)
  const T cos_v = T(abs(v.z));
  const T sin_v = T(sqrt(sin2_theta(v)));
  if (!(sin_v > T(0))) return T(1);  // v along the normal: nothing is shadowed
  const T& alpha = model.alpha;
  switch (model.distribution) {
    case Distribution::ggx: {
      // 2 / (1 + sqrt(1 + alpha^2 tan^2)) multiplied through by cos: finite at grazing.
      const T a2 = alpha * alpha;
      return T(2) * cos_v / (cos_v + sqrt(cos_v * cos_v + a2 * sin_v * sin_v));
    }
    case Distribution::beckmann:
      return smith_g1_beckmann_a(cos_v / (alpha * sin_v), model.g1_form);
    case Distribution::phong:
      return smith_g1_beckmann_a(sqrt(T(0.5) * alpha + T(1)) * cos_v / sin_v, model.g1_form);
  }
  return T(0);
}

// Separable Smith G (23).
template <class T, class V>
T G(const Microfacet<T>& model, const Vec3<V>& wi, const Vec3<V>& wo, const Vec3<V>& m) {
  return G1(model, wi, m) * G1(model, wo, m);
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
template <class T, class V>
T bsdf(const Microfacet<T>& model, const Vec3<V>& wi, const Vec3<V>& wo, V eta_i, V eta_t) {
  using std::abs;
  const V cos_i = wi.z, cos_o = wo.z;
  if (cos_i == V(0) || cos_o == V(0)) return T(0);
  if (cos_i * cos_o > V(0)) {
    const auto hr = half_vector_reflection(wi, wo);
    if (!hr) return T(0);
    const T F = fresnel_dielectric(T(abs(dot(wi, *hr))), T(eta_i), T(eta_t));
    return F * G(model, wi, wo, *hr) * D(model, *hr) / T(V(4) * abs(cos_i) * abs(cos_o));
  }
  const V eta_o = eta_t;
  const auto ht = half_vector_refraction(wi, wo, eta_i, eta_o);
  if (!ht) return T(0);
  const V ih = dot(wi, *ht), oh = dot(wo, *ht);
  const T g = G(model, wi, wo, *ht);
  if (!(g > T(0))) return T(0);  // also rules out index-matched "refraction" with i.h, o.h alike
  const T F = fresnel_dielectric(T(abs(ih)), T(eta_i), T(eta_t));
  // (eta_i (i.h) + eta_o (o.h))^2 = |eta_i i + eta_o o|^2 since h is parallel to that sum.
  const V denom = length_squared(wi * eta_i + wo * eta_o);
  return T(abs(ih) * abs(oh) / (abs(cos_i) * abs(cos_o)) * eta_o * eta_o / denom) * (T(1) - F) *
         g * D(model, *ht);
}

// Directions of specular reflection and refraction about a microfacet normal m (eq. 40).
// Refraction returns nullopt under total internal reflection. eta = eta_i / eta_o.
inline Vec3d reflect(const Vec3d& wi, const Vec3d& m) { return m * (2.0 * dot(wi, m)) - wi; }
std::optional<Vec3d> refract(const Vec3d& wi, const Vec3d& m, double eta);

// Critical angle asin(eta_t / eta_i) when light comes from the denser side, else nullopt.
std::optional<double> critical_angle(double eta_i, double eta_t);

}  // namespace gonio::analysis
