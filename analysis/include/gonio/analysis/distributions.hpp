// The microfacet distributions, one value type each (design.md example 12, after pbrt-v4's
// TrowbridgeReitzDistribution): D, Lambda, G1, the D|wm.n| sampling transform, and, where a closed
// form exists, the visible-normal sampler and its pdf, side by side. Formulas: physics.md's table
// (Walter et al. 2007, eqs. 25-34); Lambda from G1 = 1 / (1 + Lambda) (Heitz 2014, "Understanding
// the masking-shadowing function", eqs. 72 and 86); visible normals: Heitz & d'Eon 2014 (Beckmann),
// Heitz 2018 (GGX).
//
// The family is chosen once, at the edge: Microfacet<T> (microfacet.hpp) names it at run time and
// visit() turns it into one of these types; everything past that is written against the type, so a
// new family is a new type here plus one case in visit(). T is double or ceres::Jet (the fit
// differentiates through D, Lambda and G1); the samplers are double only.
#pragma once

#include <cmath>
#include <concepts>
#include <limits>
#include <numbers>
#include <optional>
#include <string>
#include <string_view>

#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

enum class Distribution { beckmann, phong, ggx };
// Every family, for loops over them (a new family: a value in both, a type below, a case in
// visit()).
inline constexpr Distribution kDistributions[] = {Distribution::ggx, Distribution::beckmann,
                                                  Distribution::phong};
enum class G1Form { exact, rational };

// Validity range of the roughness parameter. Below kSmoothAlpha (Beckmann/GGX), or above
// kSmoothPhongExponent (Phong), the surface is optically smooth: its BSDF is a delta that a
// density cannot represent, so the model is refused (use fresnel_dielectric for a smooth face).
inline constexpr double kSmoothAlpha = 1e-5;
inline constexpr double kMaxAlpha = 100.0;
inline constexpr double kSmoothPhongExponent = 2.0 / (kSmoothAlpha * kSmoothAlpha) - 2.0;

// Phong exponent equivalent to a Beckmann width, and back: alpha_p = 2 alpha_b^-2 - 2.
inline double phong_from_beckmann(double alpha_b) { return 2.0 / (alpha_b * alpha_b) - 2.0; }
inline double beckmann_from_phong(double alpha_p) { return std::sqrt(2.0 / (alpha_p + 2.0)); }

// The value part of a double or a ceres::Jet (Jets expose .a); used for branching only.
inline double scalar_part(double x) { return x; }
template <class J>
auto scalar_part(const J& x) -> decltype(x.a) {
  return x.a;
}

// A point u of the D|wm.n| sampling square's first coordinate together with its complement
// 1 - u, carried separately so that either end (u -> 0: the normal; u -> 1: grazing
// microfacets) keeps full precision.
struct UnitInterval {
  double u, comp;
};

// cos^2 and sin^2 of theta_m: the sampling transforms return these, never an angle or a tan.
struct Cos2Sin2 {
  double cos2, sin2;
};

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

// Beckmann-form Lambda(a) = (exp(-a^2) / (a sqrt(pi)) - erfc(a)) / 2 (exact form), so that
// 1 / (1 + Lambda) is smith_g1_beckmann_a; the rational form's Lambda is 1 / G1 - 1. a = 0 (a
// grazing direction) gives +inf.
template <class T>
T smith_lambda_beckmann_a(T a, G1Form form) {
  using std::erfc;
  using std::exp;
  if (form == G1Form::rational) return T(1) / smith_g1_beckmann_a(a, form) - T(1);
  if (a > T(26)) return T(0);  // both terms underflow: nothing is masked
  if (!(a > T(0))) return T(std::numeric_limits<double>::infinity());
  const T sqrt_pi = T(std::sqrt(std::numbers::pi));
  const T lambda = T(0.5) * (exp(-a * a) / (a * sqrt_pi) - erfc(a));
  // Both terms agree to many digits for large a: rounding must not make Lambda negative.
  return lambda > T(0) ? lambda : T(0);
}

namespace detail {
// The visible-normal samplers (sampling.cpp). w_up: the view direction, w_up.z > 0. Random
// numbers in [0, 1); the result is a unit normal with z > 0.
Vec3d sample_visible_ggx(double alpha, const Vec3d& w_up, double u1, double u2);
Vec3d sample_visible_beckmann(double alpha, const Vec3d& w_up, double u1, double u2);

// The smallest double above 0 and the largest below 1: random numbers are in [0, 1), and 1 itself
// would put the microfacet exactly in the surface plane.
inline constexpr double kBelowOne = 1.0 - 0x1p-53;
}  // namespace detail

// What every Smith microsurface derives from its Lambda: masking G1, the chi+ factors, the
// separable G (23), the height-correlated G2 of the uniform height distribution (Heitz 2014 eqs.
// 99 and 101: the masking-shadowing of one bounce of the random walk, multiple_scattering.hpp),
// and the density of visible normals (Heitz 2014 eq. 38). Derived provides
// g1_cos_sin(cos, sin) and lambda_cos_sin(cos, sin), for |cos theta_v| and sin theta_v > 0.
template <class Derived, class T>
struct SmithMicrosurface {
  // Smith masking of w alone (either side: |w.z| is used), 1 / (1 + Lambda(w)).
  template <class V>
  T G1(const Vec3<V>& w) const {
    using std::abs;
    using std::sqrt;
    const T cos_v = T(abs(w.z));
    const T sin_v = T(sqrt(sin2_theta(w)));
    if (!(sin_v > T(0))) return T(1);  // w along the normal: nothing is shadowed
    return self().g1_cos_sin(cos_v, sin_v);
  }

  // G1(w, wm) with chi+((w.wm)/(w.n)): zero for a microfacet facing away from w.
  template <class V>
  T G1(const Vec3<V>& w, const Vec3<V>& wm) const {
    const V vm = dot(w, wm);
    if (!(vm * w.z > V(0))) return T(0);  // backfacing microfacet (chi+)
    return G1(w);
  }

  // Lambda(w) >= 0, the same on both sides; +inf for w in the surface plane.
  template <class V>
  T Lambda(const Vec3<V>& w) const {
    using std::abs;
    using std::sqrt;
    const T cos_v = T(abs(w.z));
    const T sin_v = T(sqrt(sin2_theta(w)));
    if (!(sin_v > T(0))) return T(0);
    return self().lambda_cos_sin(cos_v, sin_v);
  }

  // Separable Smith G (23): what analysis' BSDF uses.
  template <class V>
  T G(const Vec3<V>& wi, const Vec3<V>& wo, const Vec3<V>& wm) const {
    return G1(wi, wm) * G1(wo, wm);
  }

  // Height-correlated G2 for the uniform height distribution, chi+ factors included. Both
  // directions on one side (reflection): 1 / (1 + Lambda(wi) + Lambda(wo)); on opposite sides
  // (transmission): the Beta function B(1 + Lambda(wi), 1 + Lambda(wo)), since a facet at height
  // CDF c is seen from above with probability c^Lambda and from below with (1 - c)^Lambda.
  // double only (std::lgamma).
  double G2(const Vec3d& wi, const Vec3d& wo, const Vec3d& wm) const {
    if (!(dot(wi, wm) * wi.z > 0.0) || !(dot(wo, wm) * wo.z > 0.0)) return 0.0;
    const double li = Lambda(wi), lo = Lambda(wo);
    if (!std::isfinite(li) || !std::isfinite(lo)) return 0.0;  // a grazing direction
    if (wi.z * wo.z > 0.0) return 1.0 / (1.0 + li + lo);
    return std::exp(std::lgamma(1.0 + li) + std::lgamma(1.0 + lo) - std::lgamma(2.0 + li + lo));
  }

  // Density (1/sr of wm) of the normals visible from w: G1(w) (w.wm)+ D(wm) / |w.n|, with the
  // exact Smith G1 (the construction samples that one); w from below is -w seen from above.
  double pdf_visible(const Vec3d& w, const Vec3d& wm) const {
    const Vec3d v = w.z < 0.0 ? -w : w;
    if (!(v.z > 0.0) || !(wm.z > 0.0)) return 0.0;
    const double vm = dot(v, wm);
    if (!(vm > 0.0)) return 0.0;
    const Derived exact = self().exact_g1();
    return exact.G1(v, wm) * vm * exact.D(wm) / v.z;
  }

 private:
  const Derived& self() const { return static_cast<const Derived&>(*this); }
};

// GGX (Trowbridge-Reitz), alpha_g.
template <class T>
struct Ggx : SmithMicrosurface<Ggx<T>, T> {
  static constexpr Distribution kind = Distribution::ggx;
  static constexpr std::string_view name = "ggx";
  static constexpr bool has_visible_normals = true;
  static constexpr bool has_rational_g1 = false;
  // The fitted parameter grows with roughness (Phong's exponent does not).
  static constexpr bool parameter_is_width = true;

  T alpha;
  explicit Ggx(T alpha_) : alpha(alpha_) {}

  // alpha^2 / (pi cos^4 (alpha^2 + tan^2)^2) = alpha^2 / (pi (alpha^2 cos^2 + sin^2)^2), so no
  // tan theta_m is ever formed.
  template <class V>
  T D(const Vec3<V>& wm) const {
    if (!(wm.z > V(0))) return T(0);
    const T cos2 = T(wm.z * wm.z);
    const T sin2 = T(sin2_theta(wm));
    const T a2 = alpha * alpha;
    const T s = a2 * cos2 + sin2;
    return a2 / (T(std::numbers::pi) * s * s);
  }
  // 2 / (1 + sqrt(1 + alpha^2 tan^2)) multiplied through by cos: finite at grazing.
  T g1_cos_sin(T cos_v, T sin_v) const {
    using std::sqrt;
    const T a2 = alpha * alpha;
    return T(2) * cos_v / (cos_v + sqrt(cos_v * cos_v + a2 * sin_v * sin_v));
  }
  // (sqrt(1 + alpha^2 tan^2) - 1) / 2, written without the cancellation near the normal.
  T lambda_cos_sin(T cos_v, T sin_v) const {
    using std::sqrt;
    const T a2s2 = alpha * alpha * sin_v * sin_v;
    if (!(cos_v > T(0))) return T(std::numeric_limits<double>::infinity());
    return a2s2 / (T(2) * cos_v * (cos_v + sqrt(cos_v * cos_v + a2s2)));
  }
  Ggx exact_g1() const { return *this; }
  Ggx widened(double scale) const { return Ggx(alpha * T(scale)); }
  // An rms-slope-like width of the lobe (the aperture quadrature grades its panels with it).
  double width() const { return static_cast<double>(scalar_part(alpha)); }
  static double parameter_from_width(double alpha_g) { return alpha_g; }

  // theta_m of the D|wm.n| sampler, tan^2 = alpha^2 u / (1 - u).
  Cos2Sin2 d_cos_transform(UnitInterval p) const {
    const double a2 = static_cast<double>(scalar_part(alpha)) * static_cast<double>(scalar_part(alpha));
    const double den = p.comp + a2 * p.u;
    return {p.comp / den, a2 * p.u / den};
  }
  // The inverse along theta_m, from cos and sin of theta_m (0 < theta_m < pi/2).
  UnitInterval d_cos_inverse(double c, double s) const {
    const double t2 = (s * s) / (c * c);
    const double a2 = static_cast<double>(scalar_part(alpha)) * static_cast<double>(scalar_part(alpha));
    return {t2 / (a2 + t2), a2 / (a2 + t2)};
  }
  Vec3d sample_visible(const Vec3d& w_up, double u1, double u2) const {
    return detail::sample_visible_ggx(static_cast<double>(scalar_part(alpha)), w_up, u1, u2);
  }
};

// Beckmann, alpha_b.
template <class T>
struct Beckmann : SmithMicrosurface<Beckmann<T>, T> {
  static constexpr Distribution kind = Distribution::beckmann;
  static constexpr std::string_view name = "beckmann";
  static constexpr bool has_visible_normals = true;
  static constexpr bool has_rational_g1 = true;
  static constexpr bool parameter_is_width = true;

  T alpha;
  G1Form g1_form = G1Form::exact;
  explicit Beckmann(T alpha_, G1Form form = G1Form::exact) : alpha(alpha_), g1_form(form) {}

  template <class V>
  T D(const Vec3<V>& wm) const {
    using std::exp;
    if (!(wm.z > V(0))) return T(0);
    const T cos2 = T(wm.z * wm.z);
    const T sin2 = T(sin2_theta(wm));
    const T a2 = alpha * alpha;
    const T exponent = sin2 / (cos2 * a2);
    // exp underflows past 745; stop there so a vanishing cos^4 cannot give 0/0.
    if (exponent > T(700)) return T(0);
    return exp(-exponent) / (T(std::numbers::pi) * a2 * cos2 * cos2);
  }
  // a = 1 / (alpha_b tan theta_v)
  T g1_cos_sin(T cos_v, T sin_v) const {
    return smith_g1_beckmann_a(cos_v / (alpha * sin_v), g1_form);
  }
  T lambda_cos_sin(T cos_v, T sin_v) const {
    return smith_lambda_beckmann_a(cos_v / (alpha * sin_v), g1_form);
  }
  Beckmann exact_g1() const { return Beckmann(alpha, G1Form::exact); }
  Beckmann widened(double scale) const { return Beckmann(alpha * T(scale), g1_form); }
  double width() const { return static_cast<double>(scalar_part(alpha)); }
  static double parameter_from_width(double alpha_b) { return alpha_b; }

  // tan^2 = -alpha^2 log(1 - u): log1p from u near the normal, log of the complement past it.
  Cos2Sin2 d_cos_transform(UnitInterval p) const {
    const double a = static_cast<double>(scalar_part(alpha));
    const double log_comp = p.u < 0.5 ? std::log1p(-p.u) : std::log(p.comp);
    const double t2 = -a * a * log_comp;
    return {1.0 / (1.0 + t2), t2 / (1.0 + t2)};
  }
  UnitInterval d_cos_inverse(double c, double s) const {
    const double a = static_cast<double>(scalar_part(alpha));
    const double e = (s * s) / (c * c) / (a * a);
    return {-std::expm1(-e), std::exp(-e)};
  }
  Vec3d sample_visible(const Vec3d& w_up, double u1, double u2) const {
    return detail::sample_visible_beckmann(static_cast<double>(scalar_part(alpha)), w_up, u1, u2);
  }
};

// Phong, exponent alpha_p, with Beckmann's G1 form borrowed (physics.md), which is not the Smith
// function of this D: R + T can exceed 1 a little at low exponents or grazing incidence. No
// closed-form visible-normal sampler: has_visible_normals is false and there is no
// sample_visible, so code that needs one does not compile for Phong (see VisibleNormalSampler).
template <class T>
struct Phong : SmithMicrosurface<Phong<T>, T> {
  static constexpr Distribution kind = Distribution::phong;
  static constexpr std::string_view name = "phong";
  static constexpr bool has_visible_normals = false;
  static constexpr bool has_rational_g1 = true;
  static constexpr bool parameter_is_width = false;
  // Why a visible-normal sampler is refused, and what to use instead.
  static constexpr std::string_view no_visible_normals =
      "visible-normal sampling has no closed form for Phong: use --method walter or "
      "walter-widened (or a Beckmann model with alpha_b = sqrt(2 / (alpha_p + 2)))";

  T alpha;  // the exponent alpha_p
  G1Form g1_form = G1Form::exact;
  explicit Phong(T alpha_p, G1Form form = G1Form::exact) : alpha(alpha_p), g1_form(form) {}

  template <class V>
  T D(const Vec3<V>& wm) const {
    using std::exp;
    using std::log;
    if (!(wm.z > V(0))) return T(0);
    const T cos2 = T(wm.z * wm.z);
    // cos^alpha_p as exp(alpha_p log cos): exponents up to 1e10 without pow overflow.
    const T logcos = T(0.5) * log(cos2);
    return (alpha + T(2)) / T(2 * std::numbers::pi) * exp(alpha * logcos);
  }
  // Beckmann's form with a = sqrt(0.5 alpha_p + 1) / tan theta_v.
  T g1_cos_sin(T cos_v, T sin_v) const {
    using std::sqrt;
    return smith_g1_beckmann_a(sqrt(T(0.5) * alpha + T(1)) * cos_v / sin_v, g1_form);
  }
  T lambda_cos_sin(T cos_v, T sin_v) const {
    using std::sqrt;
    return smith_lambda_beckmann_a(sqrt(T(0.5) * alpha + T(1)) * cos_v / sin_v, g1_form);
  }
  Phong exact_g1() const { return Phong(alpha, G1Form::exact); }
  // Widens the equivalent Beckmann width. The result can be negative (down to -0.61 for
  // alpha_p = 0): D and its sampler stay normalised for any exponent above -2.
  Phong widened(double scale) const {
    return Phong(T(phong_from_beckmann(scale * beckmann_from_phong(static_cast<double>(scalar_part(alpha))))), g1_form);
  }
  double width() const { return beckmann_from_phong(static_cast<double>(scalar_part(alpha))); }
  static double parameter_from_width(double alpha_b) { return phong_from_beckmann(alpha_b); }

  // cos = (1 - u)^(1/(alpha_p + 2)); sin^2 by expm1 so exponents up to 1e10 keep it.
  Cos2Sin2 d_cos_transform(UnitInterval p) const {
    const double a = static_cast<double>(scalar_part(alpha));
    const double log_comp = p.u < 0.5 ? std::log1p(-p.u) : std::log(p.comp);
    const double log_cos = log_comp / (a + 2.0);
    return {std::exp(2.0 * log_cos), -std::expm1(2.0 * log_cos)};
  }
  UnitInterval d_cos_inverse(double c, double /*s*/) const {
    const double a = static_cast<double>(scalar_part(alpha));
    const double l = (a + 2.0) * std::log(c);
    return {-std::expm1(l), std::exp(l)};
  }
};

// One of the distribution types above.
template <class Dist>
concept MicrofacetDistribution = requires(const Dist& d) {
  { Dist::kind } -> std::convertible_to<Distribution>;
  { Dist::name } -> std::convertible_to<std::string_view>;
  d.alpha;
};

// A distribution type with a visible-normal sampler (GGX, Beckmann; not Phong).
template <class Dist>
concept VisibleNormalSampler = Dist::has_visible_normals && requires(const Dist& d, const Vec3d& w) {
  { d.sample_visible(w, 0.5, 0.5) } -> std::same_as<Vec3d>;
};

}  // namespace gonio::analysis
