// The log-space residual of one sample, templated for ceres::Jet (private to the fitting stage).
#pragma once

#include <cmath>

#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/fit.hpp"
#include "gonio/analysis/microfacet.hpp"

namespace gonio::analysis::detail {

// The model underflows to exactly 0 far outside its lobe (Beckmann's exp cut at 700, Phong's
// cos^n): log 0 = -inf would poison the solver, so the log is floored. A residual there stays
// large and finite and its derivative is 0, which the multi-start copes with.
inline constexpr double kModelFloor = 1e-300;

template <class T>
T safe_log(const T& f) {
  using std::log;
  if (!(f > T(kModelFloor))) return T(std::log(kModelFloor));
  return log(f);
}

// The robust loss folded into the residual: r' = sign(r) sqrt(rho(r^2)), so that plain least
// squares on r' has exactly the cost 1/2 sum rho(r^2) and its gradient, while the Gauss-Newton
// model of each term stays quadratic in r'. (Ceres' own loss handling falls back to plain
// reweighting, H = rho' J^T J, wherever rho'' < 0 - all of Cauchy - which overestimates the
// curvature of residuals deep in the loss's tail by ~log(r^2/a^2): a wrong model, whose residuals
// all lie there, then crawls to its optimum in hundreds of tiny steps.)
template <class T>
T robust_residual(const T& r, LossKind loss, double a) {
  using std::abs;
  using std::log1p;
  using std::sqrt;
  if (loss == LossKind::none) return r;
  const double a2 = a * a;
  const T s = r * r;
  if (loss == LossKind::cauchy) {
    // rho(s) = a^2 log(1 + s/a^2): r' = r sqrt(log1p(x)/x), x = s/a^2. Below x = 1e-8 the series
    // 1 - x/2 is exact in double and avoids 0/0 at r = 0.
    const T x = s / T(a2);
    const T g = x < T(1e-8) ? T(1) - T(0.5) * x : log1p(x) / x;
    return r * sqrt(g);
  }
  // Huber: rho(s) = s for s <= a^2, else 2 a sqrt(s) - a^2.
  if (!(s > T(a2))) return r;
  return r * sqrt(T(2.0 * a) / abs(r) - T(a2) / s);
}

// r = (log(scale f_model) - log f) / (sigma / f), parameters {log alpha, eta, log scale}; the
// call operator returns it through robust_residual.
struct LogResidual {
  Vec3d wi, wo;
  double eta_i = 1.0, eta_t = 1.0;
  double log_value = 0.0;  // log f
  double inv_relative = 1.0;  // f / sigma
  Distribution distribution = Distribution::ggx;
  bool fit_eta = false;
  bool glass_is_i = false;  // the fitted eta replaces eta_i (else eta_t)
  const ApertureRule* rule = nullptr;  // aperture average through this rule (eta fixed)
  LossKind loss = LossKind::none;
  double loss_scale = 1.0;

  LogResidual(const MeasuredSample& s, Distribution d, bool fit_eta_,
              const ApertureRule* rule_ = nullptr, LossKind loss_ = LossKind::none,
              double loss_scale_ = 1.0)
      : wi(s.wi),
        wo(s.wo),
        eta_i(s.eta_i),
        eta_t(s.eta_t),
        log_value(std::log(s.value)),
        inv_relative(s.value / s.sigma),
        distribution(d),
        fit_eta(fit_eta_),
        glass_is_i(s.eta_i > s.eta_t),
        rule(rule_),
        loss(loss_),
        loss_scale(loss_scale_) {
    precompute();
  }

  // With eta fixed and the point model, everything in (20) and (21) but G and D is independent
  // of alpha: f = c G(wi, wo, m) D(m) with the half-vector m and the factor c computed once here
  // (the same expressions as bsdf() in microfacet.hpp). Saves the Fresnel term and the
  // half-vector in Jets at every evaluation.
  bool fixed_geometry = false;
  Vec3d m{0, 0, 1};
  double c = 0.0;
  void precompute() {
    if (fit_eta || rule != nullptr) return;
    fixed_geometry = true;
    const double cos_i = wi.z, cos_o = wo.z;
    if (cos_i == 0.0 || cos_o == 0.0) return;  // c = 0: f = 0 as bsdf() gives
    if (cos_i * cos_o > 0.0) {
      const auto hr = half_vector_reflection(wi, wo);
      if (!hr) return;
      m = *hr;
      c = fresnel_dielectric(std::abs(dot(wi, m)), eta_i, eta_t) /
          (4.0 * std::abs(cos_i) * std::abs(cos_o));
      return;
    }
    const auto ht = half_vector_refraction(wi, wo, eta_i, eta_t);
    if (!ht) return;
    m = *ht;
    const double ih = dot(wi, m), oh = dot(wo, m);
    const double F = fresnel_dielectric(std::abs(ih), eta_i, eta_t);
    const double denom = length_squared(wi * eta_i + wo * eta_t);
    c = std::abs(ih) * std::abs(oh) / (std::abs(cos_i) * std::abs(cos_o)) * eta_t * eta_t /
        denom * (1.0 - F);
  }

  template <class T>
  T log_model(const T* log_alpha, const T* eta, const T* log_scale) const {
    using std::exp;
    const Microfacet<T> model{distribution, exp(log_alpha[0]), G1Form::exact};
    T f;
    if (fixed_geometry) {
      f = c == 0.0 ? T(0.0) : visit(model, [&](const auto& dist) {
        return T(c) * dist.G(wi, wo, m) * dist.D(m);
      });
    } else if (rule != nullptr) {
      f = aperture_average(model, eta_i, eta_t, *rule);
    } else if (fit_eta) {
      const T ei = glass_is_i ? eta[0] : T(eta_i);
      const T et = glass_is_i ? T(eta_t) : eta[0];
      f = bsdf(model, Vec3<T>(wi), Vec3<T>(wo), ei, et);
    } else {
      f = bsdf(model, wi, wo, eta_i, eta_t);
    }
    return safe_log(f) + log_scale[0];
  }

  template <class T>
  T raw(const T* log_alpha, const T* eta, const T* log_scale) const {
    return (log_model(log_alpha, eta, log_scale) - T(log_value)) * T(inv_relative);
  }

  template <class T>
  bool operator()(const T* log_alpha, const T* eta, const T* log_scale, T* r) const {
    using std::isfinite;
    r[0] = robust_residual(raw(log_alpha, eta, log_scale), loss, loss_scale);
    return isfinite(r[0]);
  }
};

}  // namespace gonio::analysis::detail
