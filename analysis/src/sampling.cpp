#include "gonio/analysis/sampling.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace gonio::analysis {

namespace {

constexpr double kPi = std::numbers::pi;
constexpr double kSqrtPi = 1.7724538509055160273;
using detail::kBelowOne;

double clamp_unit(double u) {
  if (!(u > 0.0)) return 0.0;  // also maps NaN to 0
  return u < kBelowOne ? u : kBelowOne;
}

// Indices this close give a transmitted lobe narrower than ~1e-9 rad around -wi: a delta for
// sampling purposes (its pdf would be ~1e18 and h_t would be lost to rounding).
bool index_matched(double eta_i, double eta_t) {
  return std::abs(eta_i - eta_t) <= 1e-9 * std::max(eta_i, eta_t);
}

Vec3d from_cos2_sin2(double cos2, double sin2, double u2) {
  const double phi = 2.0 * kPi * u2;
  const double sin_t = std::sqrt(sin2);
  return {sin_t * std::cos(phi), sin_t * std::sin(phi), std::sqrt(cos2)};
}

// Normals with density D(m)|m.n| (physics.md table, the type's d_cos_transform), written with
// cos^2 and sin^2 so that no tan or angle is formed; u1 = 0 is the normal for all three. 1 - u1 is
// exact for u1 >= 1/2, and >= 2^-53, so cos^2 > 0.
template <class Dist>
Vec3d sample_d_cos(const Dist& dist, double u1, double u2) {
  u1 = clamp_unit(u1);
  const Cos2Sin2 cs = dist.d_cos_transform({u1, 1.0 - u1});
  return from_cos2_sin2(cs.cos2, cs.sin2, u2);
}

// wi on the +z side: visibility from below is visibility of -wi from above, with the same m.
Vec3d upper(const Vec3d& wi) {
  return wi.z < 0.0 ? -wi : wi;
}

// Heitz 2018: sample the visible hemisphere of the stretched (alpha = 1) configuration as a
// projected disk warped toward the view, then unstretch.
Vec3d sample_visible_ggx_impl(double alpha, const Vec3d& wi_up, double u1, double u2) {
  const Vec3d vh = normalize(Vec3d{alpha * wi_up.x, alpha * wi_up.y, wi_up.z});
  const double len2 = vh.x * vh.x + vh.y * vh.y;
  const Vec3d t1 = len2 > 0.0 ? Vec3d{-vh.y, vh.x, 0.0} / std::sqrt(len2) : Vec3d{1.0, 0.0, 0.0};
  const Vec3d t2 = cross(vh, t1);
  const double r = std::sqrt(clamp_unit(u1));
  const double phi = 2.0 * kPi * u2;
  const double p1 = r * std::cos(phi);
  double p2 = r * std::sin(phi);
  const double s = 0.5 * (1.0 + vh.z);
  p2 = (1.0 - s) * std::sqrt(std::max(0.0, 1.0 - p1 * p1)) + s * p2;
  const Vec3d nh = t1 * p1 + t2 * p2 + vh * std::sqrt(std::max(0.0, 1.0 - p1 * p1 - p2 * p2));
  // Rounding can put nh a hair below the plane at the disk's rim: keep m above it.
  const double nz = std::max(nh.z, std::numeric_limits<double>::min());
  return normalize(Vec3d{alpha * nh.x, alpha * nh.y, nz});
}

// The x slope of the stretched Beckmann visible-slope density, proportional to
// (cos t - x sin t)+ exp(-x^2) (Heitz & d'Eon 2014), by inverting its CDF
//   C(x) = [cos t erfc(-x) + sin t exp(-x^2) / sqrt(pi)] / 2   (all terms positive: no
//   cancellation)
// with Newton on log C, which is concave (log-concave density), safeguarded by bisection.
double sample_beckmann_slope_x(double cos_t, double sin_t, double u1) {
  auto cdf = [&](double x) {
    return 0.5 * (cos_t * std::erfc(-x) + sin_t * std::exp(-x * x) / kSqrtPi);
  };
  // Past |x| = 26 exp(-x^2) and erfc underflow: the density is exactly 0 there in double.
  double hi = sin_t > 0.0 ? std::min(cos_t / sin_t, 26.0) : 26.0;
  double lo = -26.0;
  // u1 = 0 would ask for x = -inf; 2^-60 puts it at x ~ -6.4, far in the tail.
  const double target = std::max(clamp_unit(u1), 0x1p-60) * cdf(hi);
  const double log_target = std::log(target);
  // Converged when C matches the target to rounding: in the upper part C is flat and known only
  // to ~1e-16 absolute (as is u1 itself), so x cannot be resolved further there.
  const double tol_c = target < 0.5 * cdf(hi) ? 4e-16 * target : 4e-16 * cdf(hi);
  double x = std::min(0.0, hi);
  for (int k = 0; k < 100; ++k) {
    const double c = cdf(x);
    if (std::abs(c - target) <= tol_c) break;
    const double dens = (cos_t - x * sin_t) * std::exp(-x * x) / kSqrtPi;
    if (c > target)
      hi = x;
    else
      lo = x;
    double next = 0.5 * (lo + hi);
    if (c > 0.0 && dens > 0.0) {
      const double newton = x - (std::log(c) - log_target) * c / dens;
      if (newton > lo && newton < hi) next = newton;
    }
    const bool done = std::abs(next - x) <= 1e-14 * (1.0 + std::abs(x));
    x = next;
    if (done) break;
  }
  return x;
}

Vec3d sample_visible_beckmann_impl(double alpha, const Vec3d& wi_up, double u1, double u2) {
  const Vec3d v = normalize(Vec3d{alpha * wi_up.x, alpha * wi_up.y, wi_up.z});
  const double sin_t = std::sqrt(v.x * v.x + v.y * v.y);
  const double cos_t = v.z;
  const double cos_phi = sin_t > 0.0 ? v.x / sin_t : 1.0;
  const double sin_phi = sin_t > 0.0 ? v.y / sin_t : 0.0;
  const double sx = sample_beckmann_slope_x(cos_t, sin_t, u1);
  // The y slope is independent, density exp(-y^2)/sqrt(pi): (1 + erf y)/2 = u2, taken from the
  // nearer tail so that neither end loses precision (u2 = 0 is clamped to 2^-60).
  u2 = clamp_unit(u2);
  const double sy =
      u2 < 0.5 ? -erfc_inverse(2.0 * std::max(u2, 0x1p-60)) : erfc_inverse(2.0 * (1.0 - u2));
  const double gx = alpha * (cos_phi * sx - sin_phi * sy);
  const double gy = alpha * (sin_phi * sx + cos_phi * sy);
  return normalize(Vec3d{-gx, -gy, 1.0});
}

bool refused(const Microfacet<double>& model, SamplingMethod method) {
  return validate(model).has_value() || sampling_supported(model.distribution, method).has_value();
}

double widening(double cos_i) { return 1.2 - 0.2 * std::sqrt(std::min(std::abs(cos_i), 1.0)); }

// Density of sample_wm, assuming the combination is supported.
template <class Dist>
double pdf_wm_unchecked(const Dist& dist, const Vec3d& wi, const Vec3d& wm, SamplingMethod method) {
  if (!(wm.z > 0.0)) return 0.0;
  switch (method) {
    case SamplingMethod::walter:
      return dist.D(wm) * wm.z;
    case SamplingMethod::walter_widened:
      return dist.widened(widening(wi.z)).D(wm) * wm.z;
    case SamplingMethod::visible:
      if constexpr (VisibleNormalSampler<Dist>) return dist.pdf_visible(wi, wm);
      break;
  }
  return 0.0;
}

template <class Dist>
Vec3d sample_wm_unchecked(const Dist& dist, const Vec3d& wi, double u1, double u2,
                          SamplingMethod method) {
  switch (method) {
    case SamplingMethod::walter:
      return sample_d_cos(dist, u1, u2);
    case SamplingMethod::walter_widened:
      return sample_d_cos(dist.widened(widening(wi.z)), u1, u2);
    case SamplingMethod::visible:
      if constexpr (VisibleNormalSampler<Dist>) return dist.sample_visible(upper(wi), u1, u2);
      break;
  }
  return {0.0, 0.0, 1.0};
}

template <class Dist>
std::optional<BsdfSample> sample_bsdf_of(const Dist& dist, const Vec3d& wi, double eta_i,
                                         double eta_t, double u_select, double u1, double u2,
                                         SamplingMethod method) {
  const Vec3d wm = sample_wm_unchecked(dist, wi, u1, u2, method);
  const double c = dot(wi, wm);
  if (!(c * wi.z > 0.0)) return std::nullopt;  // microfacet faces away from the light
  const double pm = pdf_wm_unchecked(dist, wi, wm, method);
  const double F = fresnel_dielectric(std::abs(c), eta_i, eta_t);

  BsdfSample s{};
  s.reflected = u_select < F;
  if (s.reflected) {
    s.wo = reflect(wi, wm);
    if (!(s.wo.z * wi.z > 0.0)) return std::nullopt;  // reflected into the surface
    s.pdf = pm * F / (4.0 * std::abs(c));             // (14); |wo.m| = |wi.m|
  } else {
    if (index_matched(eta_i, eta_t)) return std::nullopt;  // straight-through delta
    const auto wt = refract(wi, wm, eta_i / eta_t);
    if (!wt) return std::nullopt;  // unreachable: F = 1 under total internal reflection
    s.wo = *wt;
    if (!(s.wo.z * wi.z < 0.0)) return std::nullopt;  // refracted back to wi's side
    const double denom = length_squared(wi * eta_i + s.wo * eta_t);
    s.pdf = pm * (1.0 - F) * eta_t * eta_t * std::abs(dot(s.wo, wm)) / denom;  // (17)
  }
  // F and the Jacobian cancel between f_s |wo.n| and the pdf (both branches):
  // weight = |wi.m| G(wi, wo, m) D(m) / (|wi.n| p_m(m)).
  switch (method) {
    case SamplingMethod::walter:  // (41)
      s.weight = std::abs(c) * dist.G(wi, s.wo, wm) / (std::abs(wi.z) * wm.z);
      break;
    case SamplingMethod::walter_widened:
      s.weight = std::abs(c) * dist.G(wi, s.wo, wm) * dist.D(wm) / (std::abs(wi.z) * pm);
      break;
    case SamplingMethod::visible:  // G1(wo, m) for the exact Smith form
      s.weight = dist.G(wi, s.wo, wm) / dist.exact_g1().G1(wi, wm);
      break;
  }
  // Measure-zero leftovers of rounding (m at the rim, pdf underflow) carry no density.
  if (!(s.pdf > 0.0) || !std::isfinite(s.pdf) || !std::isfinite(s.weight)) return std::nullopt;
  return s;
}

template <class Dist>
double pdf_bsdf_of(const Dist& dist, const Vec3d& wi, const Vec3d& wo, double eta_i, double eta_t,
                   SamplingMethod method) {
  if (wi.z * wo.z > 0.0) {
    const auto h = half_vector_reflection(wi, wo);
    if (!h) return 0.0;
    const double c = dot(wi, *h);
    if (!(c * wi.z > 0.0)) return 0.0;
    const double F = fresnel_dielectric(std::abs(c), eta_i, eta_t);
    return pdf_wm_unchecked(dist, wi, *h, method) * F / (4.0 * std::abs(dot(wo, *h)));
  }
  if (index_matched(eta_i, eta_t)) return 0.0;
  const auto h = half_vector_refraction(wi, wo, eta_i, eta_t);
  if (!h) return 0.0;
  const double ci = dot(wi, *h), co = dot(wo, *h);
  // Only a pair that refraction about h really produces: wi and wo each on h's facing side.
  if (!(ci * wi.z > 0.0) || !(co * wo.z > 0.0)) return 0.0;
  const double F = fresnel_dielectric(std::abs(ci), eta_i, eta_t);
  if (!(F < 1.0)) return 0.0;
  const double denom = length_squared(wi * eta_i + wo * eta_t);
  return pdf_wm_unchecked(dist, wi, *h, method) * (1.0 - F) * eta_t * eta_t * std::abs(co) / denom;
}

}  // namespace

std::string_view to_string(SamplingMethod method) {
  switch (method) {
    case SamplingMethod::walter:
      return "walter";
    case SamplingMethod::walter_widened:
      return "walter-widened";
    case SamplingMethod::visible:
      return "visible";
  }
  return "?";
}

std::optional<SamplingMethod> parse_sampling_method(std::string_view name) {
  if (name == "walter") return SamplingMethod::walter;
  if (name == "walter-widened") return SamplingMethod::walter_widened;
  if (name == "visible") return SamplingMethod::visible;
  return std::nullopt;
}

std::optional<std::string> sampling_supported(Distribution d, SamplingMethod m) {
  if (m != SamplingMethod::visible) return std::nullopt;
  return visit(Microfacet<double>{d, 1.0}, [](const auto& dist) -> std::optional<std::string> {
    using Dist = std::decay_t<decltype(dist)>;
    if constexpr (VisibleNormalSampler<Dist>)
      return std::nullopt;
    else
      return std::string(Dist::no_visible_normals);
  });
}

double widened_alpha(Distribution d, double alpha, double cos_i) {
  return visit(Microfacet<double>{d, alpha},
               [&](const auto& dist) { return dist.widened(widening(cos_i)).alpha; });
}

double erfc_inverse(double q) {
  if (!(q > 0.0)) q = std::numeric_limits<double>::min();  // also NaN; erfc^-1(0) = +inf
  if (!(q < 2.0)) q = 2.0 - 0x1p-52;
  if (q > 1.0) return -erfc_inverse(2.0 - q);
  if (q == 1.0) return 0.0;
  // Start from the normal-tail quantile of Abramowitz & Stegun 26.2.23 (|error| < 4.5e-4 in
  // z = x sqrt 2), then Newton on log erfc(x) = log q (log erfc is concave: Newton converges
  // quadratically from there), kept inside [0, 27] (erfc(27) underflows) by bisection.
  const double t = std::sqrt(-2.0 * std::log(0.5 * q));
  const double z = t - (2.515517 + 0.802853 * t + 0.010328 * t * t) /
                           (1.0 + 1.432788 * t + 0.189269 * t * t + 0.001308 * t * t * t);
  const double log_q = std::log(q);
  double lo = 0.0, hi = 27.0, x = std::clamp(z / std::sqrt(2.0), 0.0, 27.0);
  for (int k = 0; k < 100; ++k) {
    const double e = std::erfc(x);
    if (std::abs(e - q) <= 4e-16 * q) break;
    if (e > q)
      lo = x;
    else
      hi = x;
    double next = 0.5 * (lo + hi);
    const double dens = 2.0 / kSqrtPi * std::exp(-x * x);
    if (e > 0.0 && dens > 0.0) {
      const double newton = x + (std::log(e) - log_q) * e / dens;
      if (newton > lo && newton < hi) next = newton;
    }
    const bool done = std::abs(next - x) <= 1e-15 * (1.0 + x);
    x = next;
    if (done) break;
  }
  return x;
}

namespace detail {
Vec3d sample_visible_ggx(double alpha, const Vec3d& w_up, double u1, double u2) {
  return sample_visible_ggx_impl(alpha, w_up, u1, u2);
}
Vec3d sample_visible_beckmann(double alpha, const Vec3d& w_up, double u1, double u2) {
  return sample_visible_beckmann_impl(alpha, w_up, u1, u2);
}
}  // namespace detail

Vec3d sample_wm(const Microfacet<double>& model, const Vec3d& wi, double u1, double u2,
                SamplingMethod method) {
  if (refused(model, method)) return {0.0, 0.0, 1.0};
  return visit(model, [&](const auto& dist) { return sample_wm_unchecked(dist, wi, u1, u2, method); });
}

double pdf_wm(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wm,
              SamplingMethod method) {
  if (refused(model, method)) return 0.0;
  return visit(model, [&](const auto& dist) { return pdf_wm_unchecked(dist, wi, wm, method); });
}

std::optional<BsdfSample> sample_bsdf(const Microfacet<double>& model, const Vec3d& wi,
                                      double eta_i, double eta_t, double u_select, double u1,
                                      double u2, SamplingMethod method) {
  if (refused(model, method) || validate_indices(eta_i, eta_t)) return std::nullopt;
  if (!(wi.z != 0.0)) return std::nullopt;  // in the surface plane (or NaN): nothing arrives
  return visit(model, [&](const auto& dist) {
    return sample_bsdf_of(dist, wi, eta_i, eta_t, u_select, u1, u2, method);
  });
}

double pdf_bsdf(const Microfacet<double>& model, const Vec3d& wi, const Vec3d& wo, double eta_i,
                double eta_t, SamplingMethod method) {
  if (refused(model, method) || validate_indices(eta_i, eta_t)) return 0.0;
  if (!(wi.z != 0.0) || !(wo.z != 0.0)) return 0.0;
  return visit(model,
               [&](const auto& dist) { return pdf_bsdf_of(dist, wi, wo, eta_i, eta_t, method); });
}

}  // namespace gonio::analysis
