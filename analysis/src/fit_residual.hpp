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

// r = (log(scale f_model) - log f) / (sigma / f), parameters {log alpha, eta, log scale}.
struct LogResidual {
  Vec3d wi, wo;
  double eta_i = 1.0, eta_t = 1.0;
  double log_value = 0.0;  // log f
  double inv_relative = 1.0;  // f / sigma
  Distribution distribution = Distribution::ggx;
  bool fit_eta = false;
  bool glass_is_i = false;  // the fitted eta replaces eta_i (else eta_t)
  const ApertureRule* rule = nullptr;  // aperture average through this rule (eta fixed)

  LogResidual(const MeasuredSample& s, Distribution d, bool fit_eta_,
              const ApertureRule* rule_ = nullptr)
      : wi(s.wi),
        wo(s.wo),
        eta_i(s.eta_i),
        eta_t(s.eta_t),
        log_value(std::log(s.value)),
        inv_relative(s.value / s.sigma),
        distribution(d),
        fit_eta(fit_eta_),
        glass_is_i(s.eta_i > s.eta_t),
        rule(rule_) {}

  template <class T>
  T log_model(const T* log_alpha, const T* eta, const T* log_scale) const {
    using std::exp;
    const Microfacet<T> model{distribution, exp(log_alpha[0]), G1Form::exact};
    T f;
    if (rule != nullptr) {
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
  bool operator()(const T* log_alpha, const T* eta, const T* log_scale, T* r) const {
    using std::isfinite;
    r[0] = (log_model(log_alpha, eta, log_scale) - T(log_value)) * T(inv_relative);
    return isfinite(r[0]);
  }
};

}  // namespace gonio::analysis::detail
