#include "gonio/analysis/fit.hpp"

#include <ceres/ceres.h>
#include <ceres/jet.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <map>
#include <sstream>
#include <stdexcept>

#include <Eigen/Dense>

#include "fit_residual.hpp"

namespace gonio::analysis {

namespace {

bool finite_vec(const Vec3d& v) {
  return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z);
}

std::string fmt_num(double x) {
  std::ostringstream s;
  s.precision(6);
  s << x;
  return s.str();
}

// Whether the family's parameter grows with roughness (alpha) or shrinks (Phong's exponent).
bool parameter_is_width(Distribution d) {
  return visit(Microfacet<double>{d, 1.0},
               [](const auto& dist) { return std::decay_t<decltype(dist)>::parameter_is_width; });
}

// The family's parameter equivalent to a roughness width alpha (alpha itself, or Phong's
// exponent 2 alpha^-2 - 2).
double parameter_from_width(Distribution d, double alpha) {
  return visit(Microfacet<double>{d, 1.0}, [&](const auto& dist) {
    return std::decay_t<decltype(dist)>::parameter_from_width(alpha);
  });
}

// Bounds of the fitted parameter (alpha, or Phong's exponent) in linear space.
std::pair<double, double> alpha_bounds(Distribution d, const FitOptions& o) {
  if (parameter_is_width(d)) return {o.alpha_min, o.alpha_max};
  // phong_from_beckmann is negative past alpha_b = sqrt 2, so the lower exponent bound is clipped.
  const double lo = std::max(o.phong_min_exponent, parameter_from_width(d, o.alpha_max));
  return {lo, parameter_from_width(d, o.alpha_min)};
}

// Why a sample that would be used is unusable as data, or nullopt.
std::optional<std::string> check_sample(const MeasuredSample& s, bool needs_sigma) {
  if (!finite_vec(s.wi) || !finite_vec(s.wo)) return "a direction is not finite";
  if (std::abs(length(s.wi) - 1.0) > 1e-6 || std::abs(length(s.wo) - 1.0) > 1e-6)
    return "wi and wo must be unit vectors";
  if (auto why = validate_indices(s.eta_i, s.eta_t)) return *why;
  if (!std::isfinite(s.value)) return "the BSDF value is not finite";
  if (needs_sigma && (!std::isfinite(s.sigma) || !(s.sigma > 0.0)))
    return "sigma (the standard uncertainty) must be finite and > 0";
  if (!std::isfinite(s.incidence)) return "the incidence label is not finite";
  return std::nullopt;
}

bool selected_by(const MeasuredSample& s, const FitOptions& o) {
  if (o.side && s.side != *o.side) return false;
  if (o.selection == FitOptions::Selection::incidence &&
      !(std::abs(s.incidence - o.incidence) <= o.incidence_tolerance))
    return false;
  return true;
}

double median(std::vector<double> v) {
  if (v.empty()) return 0.0;
  const auto mid = v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2);
  std::nth_element(v.begin(), mid, v.end());
  if (v.size() % 2 == 1) return *mid;
  const double upper = *mid;
  const double lower = *std::max_element(v.begin(), mid);
  return 0.5 * (lower + upper);
}

// One free parameter: after Levenberg-Marquardt, secant steps on the cost's gradient (Newton's
// method with the curvature taken from two gradients), safeguarded by the bounds, a step limit
// and backtracking on the cost. Why: a model that cannot fit the data has large residuals, its
// Gauss-Newton curvature overestimates the true one, and LM then approaches the optimum only
// linearly (hundreds of tiny steps along a flat valley); the secant converges superlinearly.
// Returns the number of cost evaluations; x is left at the best point found, cost its cost.
// The cost 1/2 sum r'^2 and its derivative in log alpha, straight from the residual functors
// (Problem::Evaluate would build a new evaluator at every call).
bool cost_and_gradient(const std::vector<detail::LogResidual>& residuals, double log_alpha,
                       double eta, double log_scale, double& cost, double& gradient) {
  using J = ceres::Jet<double, 1>;
  const J la(log_alpha, 0), e(eta), ls(log_scale);
  cost = 0.0;
  gradient = 0.0;
  for (const auto& res : residuals) {
    J r;
    if (!res(&la, &e, &ls, &r)) return false;
    cost += 0.5 * r.a * r.a;
    gradient += r.a * r.v[0];
  }
  return std::isfinite(cost) && std::isfinite(gradient);
}

// Interior local minima of the cost over a log grid of alpha (or Phong's exponent) between the
// bounds, spaced at most kGridStep in log, as linear starting values. 0.1: at 0.25 Beckmann's
// fits on the in-between truth flipped between basins again (seed scatter 100x sigma) and
// tests/fitting's anti-glare point fit missed its best optimum: the basins are narrower than that.
constexpr double kGridStep = 0.1;
std::vector<double> cost_grid_minima(const std::vector<detail::LogResidual>& residuals, double lo,
                                     double hi) {
  const int points = std::clamp(static_cast<int>(std::ceil((hi - lo) / kGridStep)) + 1, 3, 400);
  std::vector<double> x(static_cast<std::size_t>(points)), cost(x.size(), 0.0);
  const double eta = 0.0, log_scale = 0.0;  // unused without fit_eta; scale 1
  for (std::size_t i = 0; i < x.size(); ++i) {
    x[i] = lo + (hi - lo) * static_cast<double>(i) / static_cast<double>(points - 1);
    for (const auto& res : residuals) {
      double r = 0.0;
      if (!res(&x[i], &eta, &log_scale, &r)) {
        cost[i] = std::numeric_limits<double>::infinity();
        break;
      }
      cost[i] += 0.5 * r * r;
    }
  }
  // Interior minima only: the starts already include the bounds' neighbourhood.
  std::vector<double> out;
  for (std::size_t i = 1; i + 1 < x.size(); ++i)
    if (cost[i] < cost[i - 1] && cost[i] <= cost[i + 1] && std::isfinite(cost[i]))
      out.push_back(std::exp(x[i]));
  return out;
}

int polish_1d(const std::vector<detail::LogResidual>& residuals, double& x, double eta,
              double log_scale, double lo, double hi, double& cost) {
  int evaluations = 0;
  auto eval = [&](double at, double& c, double& g) {
    ++evaluations;
    return cost_and_gradient(residuals, at, eta, log_scale, c, g);
  };
  double xb = x, cb = 0.0, gb = 0.0;
  if (!eval(xb, cb, gb) || gb == 0.0) {
    x = xb;
    return evaluations;
  }
  cost = cb;
  // A probe a little downhill gives the first secant.
  double xa = std::clamp(xb - std::copysign(1e-4, gb), lo, hi), ca = 0.0, ga = 0.0;
  if (xa == xb || !eval(xa, ca, ga)) {
    x = xb;
    return evaluations;
  }
  if (ca < cb) {
    std::swap(xa, xb);
    std::swap(ca, cb);
    std::swap(ga, gb);
  }
  for (int step = 0; step < 50; ++step) {
    const double curvature = (gb - ga) / (xb - xa);
    // Downhill from xb; where the secant curvature is not positive the valley is concave or flat
    // there, so step on downhill by twice the last step instead.
    double xn = curvature > 0.0 ? xb - gb / curvature
                                : xb - std::copysign(2.0 * std::abs(xb - xa), gb);
    // Secant extrapolation can run far on a nearly flat gradient: at most one e-fold of alpha.
    xn = std::clamp(xn, std::max(lo, xb - 1.0), std::min(hi, xb + 1.0));
    if (xn == xb) break;
    double cn = 0.0, gn = 0.0;
    bool ok = eval(xn, cn, gn);
    for (int back = 0; back < 30 && (!ok || cn > cb); ++back) {
      xn = 0.5 * (xn + xb);
      ok = eval(xn, cn, gn);
    }
    if (!ok || cn > cb) break;
    xa = xb;
    ga = gb;
    xb = xn;
    cb = cn;
    gb = gn;
    if (std::abs(xb - xa) <= 1e-10 * (1.0 + std::abs(xb))) break;
  }
  x = xb;
  cost = cb;
  return evaluations;
}

// Adapters that expose only the free parameter blocks, so the Jets carry only the derivatives
// the fit needs (one instead of three with alpha alone: the common case, and the cheapest).
struct FreeAlpha {
  detail::LogResidual res;
  template <class T>
  bool operator()(const T* log_alpha, T* r) const {
    const T fixed(0.0);  // eta is unused without fit_eta; log scale 0 is scale 1
    return res(log_alpha, &fixed, &fixed, r);
  }
};
struct FreeAlphaEta {
  detail::LogResidual res;
  template <class T>
  bool operator()(const T* log_alpha, const T* eta, T* r) const {
    const T log_scale(0.0);
    return res(log_alpha, eta, &log_scale, r);
  }
};
struct FreeAlphaScale {
  detail::LogResidual res;
  template <class T>
  bool operator()(const T* log_alpha, const T* log_scale, T* r) const {
    const T eta(0.0);  // unused without fit_eta
    return res(log_alpha, &eta, log_scale, r);
  }
};

// Ends a start as soon as it enters the basin of an optimum an earlier start found (all free
// parameters within `tolerance` of it): running on would only find that optimum again.
class JoinedBasin : public ceres::IterationCallback {
 public:
  JoinedBasin(std::vector<double*> free, const std::vector<std::vector<double>>& optima,
              double tolerance)
      : free_(std::move(free)), optima_(optima), tolerance_(tolerance) {}
  ceres::CallbackReturnType operator()(const ceres::IterationSummary&) override {
    for (const auto& optimum : optima_) {
      bool near = true;
      for (std::size_t i = 0; i < free_.size() && near; ++i)
        near = std::abs(*free_[i] - optimum[i]) < tolerance_;
      if (near) {
        joined = true;
        return ceres::SOLVER_TERMINATE_SUCCESSFULLY;
      }
    }
    return ceres::SOLVER_CONTINUE;
  }
  bool joined = false;

 private:
  std::vector<double*> free_;
  const std::vector<std::vector<double>>& optima_;
  double tolerance_;
};

struct Parameters {
  double log_alpha = 0.0, eta = 1.51, log_scale = 0.0;
  bool fit_eta = false, fit_scale = false;
  std::vector<double*> free() {
    std::vector<double*> b{&log_alpha};
    if (fit_eta) b.push_back(&eta);
    if (fit_scale) b.push_back(&log_scale);
    return b;
  }
};

void add_residual(ceres::Problem& problem, const detail::LogResidual& res,
                  ceres::LossFunction* loss, Parameters& p) {
  if (p.fit_eta && p.fit_scale) {
    problem.AddResidualBlock(
        new ceres::AutoDiffCostFunction<detail::LogResidual, 1, 1, 1, 1>(
            new detail::LogResidual(res)),
        loss, &p.log_alpha, &p.eta, &p.log_scale);
  } else if (p.fit_eta) {
    problem.AddResidualBlock(
        new ceres::AutoDiffCostFunction<FreeAlphaEta, 1, 1, 1>(new FreeAlphaEta{res}), loss,
        &p.log_alpha, &p.eta);
  } else if (p.fit_scale) {
    problem.AddResidualBlock(
        new ceres::AutoDiffCostFunction<FreeAlphaScale, 1, 1, 1>(new FreeAlphaScale{res}), loss,
        &p.log_alpha, &p.log_scale);
  } else {
    problem.AddResidualBlock(new ceres::AutoDiffCostFunction<FreeAlpha, 1, 1>(new FreeAlpha{res}),
                             loss, &p.log_alpha);
  }
}

// The relative error of the fitted scale that the samples' shared references carry. In log space
// a reference's error e_g shifts all its samples' log values alike, and the free log scale moves
// by their weighted mean: sum_g (W_g / W) e_g, W_g the summed weight (robust weight times
// (value / sigma)^2) of reference g's samples. Its standard deviation, the e_g independent. Exact
// for one reference; with several it leaves out what alpha takes up of a shift confined to some
// incidences.
double shared_reference_sigma(const std::vector<MeasuredSample>& selected, const std::vector<double>& weights) {
  std::map<std::int64_t, std::pair<double, double>> groups;  // reference -> (W_g, e_g)
  double total = 0.0;
  for (std::size_t i = 0; i < selected.size(); ++i) {
    const MeasuredSample& s = selected[i];
    const double w = weights[i] * (s.value / s.sigma) * (s.value / s.sigma);
    total += w;
    if (s.reference < 0 || !(s.reference_sigma > 0)) continue;
    auto& [sum, e] = groups[s.reference];
    sum += w;
    e = s.reference_sigma;
  }
  if (!(total > 0)) return 0.0;
  double variance = 0.0;
  for (const auto& [reference, group] : groups) variance += std::pow(group.first / total * group.second, 2);
  return std::sqrt(variance);
}

// The covariance of the free parameters (in the fit's coordinates: log alpha, eta, log scale) of
// the M-estimator at its optimum, H^-1 M H^-1 (the sandwich, Huber 1967; White 1982), with
//   H = sum_k [psi'(r_k) J_k J_k^T + psi(r_k) d2 r_k]   the exact Hessian of 1/2 sum rho(r_k^2),
//   M = sum_k psi'(r_k)^2 J_k J_k^T                      (noise of unit variance in each r_k),
// psi(r) = rho'(r^2) r, J_k = d r_k / d p of the raw residual. H is the gradient's central
// difference (the gradient itself is exact, by Jets); M propagates each sample's stated noise
// through the estimating equation. Where the model describes the data, H -> J^T W J and this is
// the usual covariance; where it does not, the residuals are systematic, the r d2 r term of H is
// not small, and the Gauss-Newton curvature J^T W J misstates the estimate's sensitivity to the
// noise. `empirical` replaces M by sum psi(r_k)^2 J_k J_k^T (White's form, which reads the
// systematic residuals as noise). Nullopt when H is not positive definite.
std::optional<Eigen::MatrixXd> sandwich_covariance(const std::vector<detail::LogResidual>& residuals,
                                                   const double* at, const std::vector<int>& free,
                                                   const ceres::LossFunction* loss, bool empirical) {
  using J3 = ceres::Jet<double, 3>;
  const auto m = static_cast<Eigen::Index>(free.size());
  struct Term {
    double r, psi, dpsi;
    Eigen::VectorXd J;
  };
  auto terms = [&](const double* p, bool& ok) {
    std::vector<Term> out;
    ok = true;
    const J3 la(p[0], 0), e(p[1], 1), ls(p[2], 2);
    for (const auto& res : residuals) {
      const J3 rk = res.raw(&la, &e, &ls);
      Term t{rk.a, 0.0, 0.0, Eigen::VectorXd(m)};
      for (Eigen::Index i = 0; i < m; ++i) t.J(i) = rk.v[free[static_cast<std::size_t>(i)]];
      double rho[3] = {rk.a * rk.a, 1.0, 0.0};
      if (loss) loss->Evaluate(rk.a * rk.a, rho);
      t.psi = rho[1] * rk.a;
      t.dpsi = rho[1] + 2.0 * rk.a * rk.a * rho[2];
      ok = ok && std::isfinite(t.r) && t.J.allFinite();
      out.push_back(std::move(t));
    }
    return out;
  };
  auto gradient = [&](const double* p, bool& ok) {
    Eigen::VectorXd g = Eigen::VectorXd::Zero(m);
    for (const Term& t : terms(p, ok)) g += t.psi * t.J;
    return g;
  };
  bool ok = true;
  const std::vector<Term> at_optimum = terms(at, ok);
  Eigen::MatrixXd meat = Eigen::MatrixXd::Zero(m, m);
  for (const Term& t : at_optimum) {
    const double w = empirical ? t.psi * t.psi : t.dpsi * t.dpsi;
    meat += w * t.J * t.J.transpose();
  }
  Eigen::MatrixXd H(m, m);
  for (Eigen::Index j = 0; j < m; ++j) {
    // 1e-4 in log alpha (0.01 %), eta or log scale: the residuals are smooth there, and the
    // difference's rounding error (~1e-12 / 1e-4) stays far below the curvature.
    const double h = 1e-4;
    double plus[3] = {at[0], at[1], at[2]}, minus[3] = {at[0], at[1], at[2]};
    plus[free[static_cast<std::size_t>(j)]] += h;
    minus[free[static_cast<std::size_t>(j)]] -= h;
    H.col(j) = (gradient(plus, ok) - gradient(minus, ok)) / (2.0 * h);
  }
  if (!ok) return std::nullopt;
  H = 0.5 * (H + H.transpose());
  const Eigen::LLT<Eigen::MatrixXd> llt(H);
  if (llt.info() != Eigen::Success) return std::nullopt;
  const Eigen::MatrixXd Hinv = llt.solve(Eigen::MatrixXd::Identity(m, m));
  Eigen::MatrixXd cov = Hinv * meat * Hinv;
  if (!cov.allFinite()) return std::nullopt;
  return cov;
}

}  // namespace

std::optional<std::string> FitOptions::validate() const {
  if (models.empty()) return "models: empty; name at least one of ggx, beckmann, phong";
  for (std::size_t k = 0; k < models.size(); ++k)
    for (std::size_t j = k + 1; j < models.size(); ++j)
      if (models[k] == models[j]) return "models: " + to_string(models[k]) + " is listed twice";
  if (!(alpha_min >= kSmoothAlpha) || !(alpha_max <= kMaxAlpha) || !(alpha_min < alpha_max))
    return "alpha_min/alpha_max: need 1e-5 <= alpha_min < alpha_max <= 100";
  if (!(phong_min_exponent > 0.0) || !std::isfinite(phong_min_exponent))
    return "phong_min_exponent must be > 0 (alpha_p is fitted in log space)";
  if (starts < 1 || starts > 100) return "starts must be between 1 and 100";
  if (!(start_alpha_min > 0.0) || !(start_alpha_min <= start_alpha_max) ||
      !std::isfinite(start_alpha_max))
    return "start_alpha_min/start_alpha_max: need 0 < start_alpha_min <= start_alpha_max";
  if (fit_eta && !(1.0 <= eta_min && eta_min < eta_max && eta_max <= 10.0))
    return "eta_min/eta_max: need 1 <= eta_min < eta_max <= 10";
  if (fit_scale && !(0.0 < scale_min && scale_min < scale_max && std::isfinite(scale_max)))
    return "scale_min/scale_max: need 0 < scale_min < scale_max";
  if (loss != LossKind::none && !(loss_scale > 0.0 && std::isfinite(loss_scale)))
    return "loss_scale must be finite and > 0 (in units of sigma, e.g. 3)";
  if (!(incidence_tolerance > 0.0) || !std::isfinite(incidence_tolerance))
    return "incidence_tolerance must be finite and > 0 (rad)";
  if (!std::isfinite(incidence)) return "incidence must be finite (rad)";
  if (max_iterations < 1) return "max_iterations must be >= 1";
  if (!(function_tolerance > 0.0 && function_tolerance < 1.0) ||
      !(parameter_tolerance > 0.0 && parameter_tolerance < 1.0))
    return "function_tolerance and parameter_tolerance must be in (0, 1) (e.g. 1e-12, 1e-10)";
  if (aperture == ApertureModel::averaged) {
    if (auto why = gonio::analysis::validate(aperture_options)) return "aperture_options: " + *why;
    if (fit_eta)
      return "fit_eta with the aperture-averaged model: the rules are built for the samples' "
             "indices; fix eta or use the point model";
    if (!(aperture_rebuild_tolerance > 0.0 && aperture_rebuild_tolerance < 0.3))
      return "aperture_rebuild_tolerance must be in (0, 0.3) (rules hold to ~30 % in alpha)";
    if (aperture_max_rebuilds < 1) return "aperture_max_rebuilds must be >= 1";
  }
  return std::nullopt;
}

double chi2_upper_tail(double x, double dof) {
  if (!(dof > 0.0) || !std::isfinite(x)) return 0.0;
  if (!(x > 0.0)) return 1.0;
  // Wilson-Hilferty: (x / dof)^(1/3) is nearly normal, mean 1 - 2/(9 dof), variance 2/(9 dof).
  const double v = 2.0 / (9.0 * dof);
  const double z = (std::cbrt(x / dof) - (1.0 - v)) / std::sqrt(v);
  return 0.5 * std::erfc(z / std::sqrt(2.0));
}

std::vector<double> start_values(Distribution distribution, const FitOptions& o) {
  std::vector<double> alphas;
  const int n = std::max(1, o.starts);
  const double l0 = std::log(o.start_alpha_min), l1 = std::log(o.start_alpha_max);
  for (int k = 0; k < n; ++k) {
    const double t = n == 1 ? 0.5 : static_cast<double>(k) / static_cast<double>(n - 1);
    alphas.push_back(std::exp(l0 + t * (l1 - l0)));
  }
  const auto [lo, hi] = alpha_bounds(distribution, o);
  std::vector<double> out;
  for (double a : alphas) {
    double v = parameter_from_width(distribution, a);
    v = std::clamp(v, lo, hi);
    // Clamping can merge starts (Phong below exponent lo): keep distinct ones only.
    if (std::none_of(out.begin(), out.end(),
                     [&](double u) { return std::abs(std::log(u / v)) < 1e-9; }))
      out.push_back(v);
  }
  return out;
}

std::unique_ptr<ceres::CostFunction> make_residual(const MeasuredSample& sample,
                                                   Distribution distribution, bool fit_eta,
                                                   const ApertureRule* rule, LossKind loss,
                                                   double loss_scale) {
  return std::make_unique<ceres::AutoDiffCostFunction<detail::LogResidual, 1, 1, 1, 1>>(
      new detail::LogResidual(sample, distribution, fit_eta, rule, loss, loss_scale));
}

std::vector<MeasuredSample> select_samples(const std::vector<MeasuredSample>& samples,
                                           const FitOptions& o) {
  std::vector<MeasuredSample> out;
  for (const auto& s : samples) {
    if (s.overload || s.masked || !selected_by(s, o)) continue;
    if (s.below_floor || !(s.value > 0.0)) {
      if (o.non_positive == NonPositivePolicy::drop) continue;
      MeasuredSample floored = s;
      floored.value = std::max(s.value, s.sigma);
      out.push_back(floored);
      continue;
    }
    out.push_back(s);
  }
  return out;
}

ModelFit fit_model(const std::vector<MeasuredSample>& selected, Distribution distribution,
                   const FitOptions& o) {
  ModelFit r;
  r.distribution = distribution;
  r.free_parameters = 1 + (o.fit_eta ? 1 : 0) + (o.fit_scale ? 1 : 0);
  r.samples_used = selected.size();
  const auto k = static_cast<std::size_t>(r.free_parameters);
  if (selected.empty()) {
    r.refusal =
        "no usable samples: every selected sample is masked, overloaded or below the floor "
        "(check the selection, or use non_positive = floor)";
    return r;
  }
  if (selected.size() < k + 2) {
    r.refusal = "too few samples: " + std::to_string(selected.size()) + " for " +
                std::to_string(k) + " free parameter(s); need at least " +
                std::to_string(k + 2) + " to fit and estimate the uncertainty";
    return r;
  }
  const auto [alpha_lo, alpha_hi] = alpha_bounds(distribution, o);
  Parameters params;
  params.fit_eta = o.fit_eta;
  params.fit_scale = o.fit_scale;
  double& log_alpha = params.log_alpha;
  double& eta = params.eta;
  double& log_scale = params.log_scale;
  if (o.fit_eta) {
    // Start eta at the data's own glass index, clamped into the bounds.
    double glass = 0.0;
    for (const auto& s : selected) glass = std::max(glass, std::max(s.eta_i, s.eta_t));
    eta = std::clamp(glass, o.eta_min, o.eta_max);
  }

  ceres::Problem problem;
  // The loss is folded into the residual (fit_residual.hpp), so Ceres sees plain least squares;
  // `loss` is kept for the covariance weights rho'(r^2) only.
  std::unique_ptr<ceres::LossFunction> loss;
  if (o.loss == LossKind::huber) loss = std::make_unique<ceres::HuberLoss>(o.loss_scale);
  if (o.loss == LossKind::cauchy) loss = std::make_unique<ceres::CauchyLoss>(o.loss_scale);
  std::vector<detail::LogResidual> residuals;
  residuals.reserve(selected.size());
  for (const auto& s : selected) {
    residuals.emplace_back(s, distribution, o.fit_eta, nullptr, o.loss, o.loss_scale);
    add_residual(problem,
                 detail::LogResidual(s, distribution, o.fit_eta, nullptr, o.loss, o.loss_scale),
                 nullptr, params);
  }
  problem.SetParameterLowerBound(&log_alpha, 0, std::log(alpha_lo));
  problem.SetParameterUpperBound(&log_alpha, 0, std::log(alpha_hi));
  if (o.fit_eta) {
    problem.SetParameterLowerBound(&eta, 0, o.eta_min);
    problem.SetParameterUpperBound(&eta, 0, o.eta_max);
  }
  if (o.fit_scale) {
    problem.SetParameterLowerBound(&log_scale, 0, std::log(o.scale_min));
    problem.SetParameterUpperBound(&log_scale, 0, std::log(o.scale_max));
  }

  ceres::Solver::Options so;
  so.linear_solver_type = ceres::DENSE_QR;
  so.max_num_iterations = o.max_iterations;
  so.trust_region_strategy_type =
      o.trust_region == FitOptions::TrustRegion::dogleg ? ceres::DOGLEG : ceres::LEVENBERG_MARQUARDT;
  so.use_nonmonotonic_steps = o.nonmonotonic_steps;
  so.function_tolerance = o.function_tolerance;
  so.gradient_tolerance = 1e-3 * o.function_tolerance;
  so.parameter_tolerance = o.parameter_tolerance;
  so.num_threads = 1;  // the library starts no threads (design.md)
  so.logging_type = ceres::SILENT;
  so.minimizer_progress_to_stdout = false;

  const double eta0 = eta;
  std::vector<std::vector<double>> optima;  // of earlier starts, free parameters
  so.update_state_every_iteration = true;  // JoinedBasin reads the parameters
  double best_cost = std::numeric_limits<double>::infinity();
  double best[3] = {0.0, eta0, 0.0};
  ceres::Solver::Summary best_summary;
  std::vector<double> starts = start_values(distribution, o);
  // With alpha alone, also start from every local minimum of the cost on a log grid over the
  // bounds. Why: data no model describes put every residual in the robust loss's tail, the cost
  // then has several basins, and Levenberg-Marquardt's first steps from a start decades away
  // overshoot into whichever basin lies beyond; seeds then flip between a worse and the best
  // optimum (the seed scatter of alpha ran 10x its sigma on a GGX-Beckmann in-between truth).
  if (k == 1) {
    for (double start : cost_grid_minima(residuals, std::log(alpha_lo), std::log(alpha_hi)))
      starts.push_back(start);
  }
  for (double start : starts) {
    log_alpha = std::log(start);
    eta = eta0;
    log_scale = 0.0;
    ceres::Solver::Summary summary;
    // 1e-3 in log alpha (0.1 % of alpha): two optima that close are one for any data; the
    // earlier one was converged and polished.
    JoinedBasin joined(params.free(), optima, 1e-3);
    ceres::Solver::Options start_options = so;
    start_options.callbacks.push_back(&joined);
    ceres::Solve(start_options, &problem, &summary);
    ++r.starts_run;
    r.iterations_total += static_cast<int>(summary.iterations.size());
    r.time_seconds += summary.total_time_in_seconds;
    if (summary.termination_type == ceres::FAILURE || !std::isfinite(summary.final_cost))
      continue;
    if (joined.joined) {
      ++r.starts_joined;
      continue;  // an optimum already found (and polished)
    }
    double final_cost = summary.final_cost;
    if (k == 1) {
      r.polish_evaluations += polish_1d(residuals, log_alpha, eta, log_scale,
                                        std::log(alpha_lo), std::log(alpha_hi), final_cost);
    }
    std::vector<double> optimum;
    for (double* b : params.free()) optimum.push_back(*b);
    optima.push_back(optimum);
    if (final_cost < best_cost) {
      best_cost = final_cost;
      best[0] = log_alpha;
      best[1] = eta;
      best[2] = log_scale;
      best_summary = summary;
      r.start_alpha = start;
    }
  }
  if (!std::isfinite(best_cost)) {
    r.refusal = "the solver failed from every start (" + best_summary.message +
                "); check the samples for values the model cannot reach";
    return r;
  }
  log_alpha = best[0];
  eta = best[1];
  log_scale = best[2];

  // Aperture-averaged refinement from the point optimum: per-sample rules built at the current
  // alpha, solved, rebuilt while alpha still moves (a rule is accurate only near its alpha).
  std::vector<ApertureRule> rules;
  if (o.aperture == ApertureModel::averaged) {
    r.aperture = o.aperture_options;
    rules.resize(selected.size());  // never resized again: the residuals point into it
    auto rebuild = [&](double alpha_now) -> std::optional<std::string> {
      const Microfacet<double> model{distribution, alpha_now, G1Form::exact};
      try {
        for (std::size_t i = 0; i < selected.size(); ++i) {
          const auto& s = selected[i];
          rules[i] = make_aperture_rule(model, s.wi, s.wo, s.eta_i, s.eta_t, o.aperture_options);
        }
      } catch (const std::invalid_argument& e) {
        return std::string(e.what());
      }
      return std::nullopt;
    };
    ceres::Problem averaged;
    residuals.clear();
    for (std::size_t i = 0; i < selected.size(); ++i) {
      residuals.emplace_back(selected[i], distribution, false, &rules[i], o.loss, o.loss_scale);
      add_residual(averaged,
                   detail::LogResidual(selected[i], distribution, false, &rules[i], o.loss,
                                       o.loss_scale),
                   nullptr, params);
    }
    averaged.SetParameterLowerBound(&log_alpha, 0, std::log(alpha_lo));
    averaged.SetParameterUpperBound(&log_alpha, 0, std::log(alpha_hi));
    if (o.fit_scale) {
      averaged.SetParameterLowerBound(&log_scale, 0, std::log(o.scale_min));
      averaged.SetParameterUpperBound(&log_scale, 0, std::log(o.scale_max));
    }
    bool settled = false;
    double rule_alpha = std::exp(log_alpha);
    for (int round = 0; round <= o.aperture_max_rebuilds && !settled; ++round) {
      if (auto why = rebuild(rule_alpha)) {
        r.refusal = "aperture rule: " + *why;
        return r;
      }
      r.aperture_rebuilds = round;
      ceres::Solver::Summary summary;
      ceres::Solve(so, &averaged, &summary);
      r.iterations_total += static_cast<int>(summary.iterations.size());
      r.time_seconds += summary.total_time_in_seconds;
      if (summary.termination_type == ceres::FAILURE || !std::isfinite(summary.final_cost)) {
        r.refusal = "the aperture-averaged solve failed (" + summary.message + ")";
        return r;
      }
      best_cost = summary.final_cost;
      best_summary = summary;
      const double moved = std::abs(log_alpha - std::log(rule_alpha));
      settled = moved <= std::log1p(o.aperture_rebuild_tolerance);
      rule_alpha = std::exp(log_alpha);
    }
    if (!settled) {
      r.alpha = std::exp(log_alpha);
      r.refusal = "the aperture-averaged fit did not settle: alpha still moved by more than " +
                  fmt_num(o.aperture_rebuild_tolerance) + " after " +
                  std::to_string(o.aperture_max_rebuilds) + " rule rebuilds";
      return r;
    }
  }

  r.alpha = std::exp(log_alpha);
  r.eta = o.fit_eta ? eta : 0.0;
  r.scale = std::exp(log_scale);
  r.cost = best_cost;
  r.iterations = static_cast<int>(best_summary.iterations.size());
  r.termination = std::string(ceres::TerminationTypeToString(best_summary.termination_type)) +
                  ": " + best_summary.message;

  // Statistics without the loss, from the same residual code in double.
  double chi2 = 0.0, log2sum = 0.0;
  std::vector<double> abs_residuals;
  for (const auto& res : residuals) {
    const double rk = res.raw(&log_alpha, &eta, &log_scale);
    abs_residuals.push_back(std::abs(rk));
    chi2 += rk * rk;
    const double lk = rk / res.inv_relative;
    log2sum += lk * lk;
  }
  const auto n = static_cast<double>(selected.size());
  const auto kd = static_cast<double>(k);
  r.chi2 = chi2;
  r.reduced_chi2 = chi2 / (n - kd);
  r.residual_rms = std::sqrt(chi2 / n);
  // 1.4826 median |r| is 1 for residuals that are the stated noise, whatever a few outliers do.
  r.residual_scale = 1.4826 * median(abs_residuals);
  r.log_rms = std::sqrt(log2sum / n);
  r.aic = 2.0 * r.cost + 2.0 * kd;
  r.bic = 2.0 * r.cost + kd * std::log(n);

  // An optimum on a bound is no optimum: the data do not constrain the parameter there.
  const double bound_tol = 1e-6;
  const bool at_low = std::abs(log_alpha - std::log(alpha_lo)) < bound_tol;
  const bool at_high = std::abs(log_alpha - std::log(alpha_hi)) < bound_tol;
  if (at_low || at_high) {
    // The lowest cost lies at or past the bound: no optimum, whatever the number says. Which end
    // tells the operator why (Phong's exponent runs opposite to roughness).
    const bool too_rough = parameter_is_width(distribution) ? at_high : at_low;
    r.refusal = "alpha at its " + std::string(at_low ? "lower" : "upper") + " bound (" +
                fmt_num(r.alpha) + " in [" + fmt_num(alpha_lo) + ", " + fmt_num(alpha_hi) +
                "]): " +
                (too_rough ? "the fit runs to ever rougher surfaces, so this model does not "
                             "describe the data (compare the other models), or widen alpha_max"
                           : "the data do not resolve a lobe this narrow (e.g. narrower than "
                             "the detector cone); sample more finely or widen alpha_min");
    return r;
  }
  if (o.fit_eta && (std::abs(eta - o.eta_min) < bound_tol || std::abs(eta - o.eta_max) < bound_tol)) {
    r.refusal = "eta at its bound (" + fmt_num(eta) + "): fix eta or widen eta_min/eta_max";
    return r;
  }
  if (o.fit_scale && (std::abs(log_scale - std::log(o.scale_min)) < bound_tol ||
                      std::abs(log_scale - std::log(o.scale_max)) < bound_tol)) {
    r.refusal = "scale at its bound (" + fmt_num(r.scale) + "): check the calibration";
    return r;
  }

  // Covariance of the free parameters at the optimum, (J^T W J)^-1 with J the Jacobian of the
  // raw residuals and W the robust loss's weights rho'(r_k^2) there (the reweighting the robust
  // fit converged to; outliers carry little information). Not the Jacobian of the folded
  // residuals, whose Gauss-Newton curvature is not the information of the data.
  ceres::Problem cov_problem;
  std::vector<double> weights(selected.size(), 1.0);  // the robust loss's, kept for the references
  for (std::size_t i = 0; i < selected.size(); ++i) {
    double& w = weights[i];
    if (loss) {
      const double rk = residuals[i].raw(&log_alpha, &eta, &log_scale);
      double rho[3] = {0.0, 0.0, 0.0};
      loss->Evaluate(rk * rk, rho);
      w = rho[1];
    }
    const ApertureRule* rule = rules.empty() ? nullptr : &rules[i];
    add_residual(cov_problem, detail::LogResidual(selected[i], distribution, o.fit_eta, rule),
                 new ceres::ScaledLoss(nullptr, w, ceres::TAKE_OWNERSHIP), params);
  }
  std::vector<const double*> blocks;
  for (double* b : params.free()) blocks.push_back(b);
  ceres::Covariance::Options co;
  co.algorithm_type = ceres::DENSE_SVD;
  co.null_space_rank = 0;  // a singular J^T J is refused rather than pseudo-inverted
  co.min_reciprocal_condition_number = 1e-14;
  co.num_threads = 1;
  ceres::Covariance covariance(co);
  std::vector<std::pair<const double*, const double*>> pairs;
  for (std::size_t a = 0; a < blocks.size(); ++a)
    for (std::size_t b = a; b < blocks.size(); ++b) pairs.emplace_back(blocks[a], blocks[b]);
  std::vector<double> cov(blocks.size() * blocks.size(), 0.0);
  if (!covariance.Compute(pairs, &cov_problem) ||
      !covariance.GetCovarianceMatrix(blocks, cov.data())) {
    r.refusal =
        "covariance rank deficient at the optimum: the samples do not determine the free "
        "parameters independently (fix eta or scale, or add samples)";
    return r;
  }
  // Goodness of fit on the robust cost (fit.hpp): outliers the loss discounts do not count.
  const double dof = n - kd;
  r.robust_reduced_chi2 = 2.0 * r.cost / dof;
  r.reduced_chi2_bound = 1.0 + kGoodnessSigmas * std::sqrt(2.0 / dof);
  r.p_value = chi2_upper_tail(2.0 * r.cost, dof);
  r.describes_data = r.robust_reduced_chi2 <= r.reduced_chi2_bound;
  const std::size_t m = blocks.size();
  r.alpha_sigma_covariance = r.alpha * std::sqrt(std::max(0.0, cov[0]));
  double inflate = 1.0;
  if (o.inflate_sigma_by_chi2) {
    // The Birge ratio, as before issue 17 (whenever chi2/dof > 1), so stored settings reproduce.
    inflate = std::sqrt(std::max(1.0, r.robust_reduced_chi2));
    if (inflate > 1.0) r.sigma_method = "inflated";
  } else if (!r.describes_data) {
    std::vector<int> free{0};
    if (o.fit_eta) free.push_back(1);
    if (o.fit_scale) free.push_back(2);
    const double at[3] = {log_alpha, eta, log_scale};
    // With a robust loss the misfit left is model error (outliers are discounted): the stated
    // noise propagated. Without one nothing tells outliers from model error: White's form,
    // which takes the misfit as noise (fit.hpp).
    const bool white = o.loss == LossKind::none;
    const auto sandwich = sandwich_covariance(residuals, at, free, loss.get(), white);
    if (!sandwich) {
      r.refusal =
          "the model does not describe the data (robust chi2/dof " + fmt_num(r.robust_reduced_chi2) +
          ") and the cost's curvature at the optimum is not positive, so no honest sigma exists; "
          "compare the other models, or check the samples";
      return r;
    }
    for (std::size_t a = 0; a < m; ++a)
      for (std::size_t b = 0; b < m; ++b)
        cov[a * m + b] = (*sandwich)(static_cast<Eigen::Index>(a), static_cast<Eigen::Index>(b));
    r.sigma_method = white ? "white" : "sandwich";
  }
  auto sd = [&](std::size_t i) { return std::sqrt(std::max(0.0, cov[i * m + i])) * inflate; };
  // Delta method: sigma(alpha) = alpha sigma(log alpha); likewise for the scale.
  r.alpha_sigma = r.alpha * sd(0);
  std::size_t next = 1;
  if (o.fit_eta) r.eta_sigma = sd(next++);
  if (o.fit_scale) {
    r.scale_sigma_reference = r.scale * shared_reference_sigma(selected, weights);
    r.scale_sigma = std::hypot(r.scale * sd(next++), r.scale_sigma_reference);
  }

  const double numbers[] = {r.alpha, r.alpha_sigma, r.eta, r.eta_sigma, r.scale, r.scale_sigma,
                            r.cost, r.chi2, r.aic, r.bic};
  if (!std::all_of(std::begin(numbers), std::end(numbers),
                   [](double x) { return std::isfinite(x); })) {
    r.refusal = "a result is not finite (alpha, sigma or cost); the fit is not usable";
    r.alpha_sigma = 0.0;
    return r;
  }
  if (!(r.alpha_sigma > 0.0)) {
    r.refusal = "sigma(alpha) is zero: the residuals do not depend on alpha at the optimum";
    return r;
  }
  if (r.describes_data) {
    r.goodness = "describes the data within their uncertainties (robust chi2/dof " +
                 fmt_num(r.robust_reduced_chi2) + " <= " + fmt_num(r.reduced_chi2_bound) +
                 ", p = " + fmt_num(r.p_value) + ")";
  } else {
    r.goodness = "does not describe the data within their uncertainties (robust chi2/dof " +
                 fmt_num(r.robust_reduced_chi2) + " > " + fmt_num(r.reduced_chi2_bound) +
                 ", p = " + fmt_num(r.p_value) +
                 "): the surface is none of this family, or the stated sigmas are too small; " +
                 (r.sigma_method == "sandwich"
                      ? "sigma(alpha) " + fmt_num(r.alpha_sigma) + " is the sandwich's (the " +
                            "covariance alone gives " + fmt_num(r.alpha_sigma_covariance) +
                            ") and covers the noise, not the model error: see the validation"
                  : r.sigma_method == "white"
                      ? "without a robust loss the misfit is taken as noise: sigma(alpha) " +
                            fmt_num(r.alpha_sigma) + " is White's sandwich (the covariance alone " +
                            "gives " + fmt_num(r.alpha_sigma_covariance) +
                            "); a robust loss tells outliers from model error"
                      : "sigma(alpha) is the covariance's scaled by sqrt(chi2/dof)");
  }
  r.ok = true;
  return r;
}

double predict(const ModelFit& fit, const MeasuredSample& s) {
  const Microfacet<double> model{fit.distribution, fit.alpha, G1Form::exact};
  double eta_i = s.eta_i, eta_t = s.eta_t;
  if (fit.eta > 0.0) (s.eta_i > s.eta_t ? eta_i : eta_t) = fit.eta;
  if (fit.aperture) {
    // The options were validated before the fit; a throw here would be a programmer error.
    return fit.scale * aperture_average(model, s.wi, s.wo, eta_i, eta_t, *fit.aperture).value;
  }
  return fit.scale * bsdf(model, s.wi, s.wo, eta_i, eta_t);
}

std::vector<ValidationRow> validate_fit(const ModelFit& fit,
                                        const std::vector<MeasuredSample>& samples,
                                        const FitOptions& o) {
  struct Group {
    ValidationRow row;
    std::vector<double> log_err, rel_err;
  };
  std::vector<Group> groups;
  for (const auto& s : samples) {
    // Validation compares with measured values only: no flooring, no flagged samples.
    if (s.overload || s.masked || s.below_floor || !(s.value > 0.0)) continue;
    // A reading within 3 sigma of zero (noise past a lobe's cutoff, where the model is 0) has no
    // meaningful logarithm or ratio: it would swamp both metrics.
    if (s.value < 3.0 * s.sigma) continue;
    if (o.side && s.side != *o.side) continue;
    auto g = std::find_if(groups.begin(), groups.end(), [&](const Group& x) {
      return x.row.side == s.side &&
             std::abs(x.row.incidence - s.incidence) <= o.incidence_tolerance;
    });
    if (g == groups.end()) {
      Group fresh;
      fresh.row.incidence = s.incidence;
      fresh.row.side = s.side;
      fresh.row.in_fit = selected_by(s, o);
      groups.push_back(fresh);
      g = groups.end() - 1;
    }
    const double f = predict(fit, s);
    // A prediction below the reading's uncertainty (0 past the model's cutoff, where the cone still
    // sees a sliver of lobe) counts as that uncertainty: log(0) would say nothing but "huge".
    g->log_err.push_back(std::log(std::max(f, s.sigma)) - std::log(s.value));
    g->rel_err.push_back(std::abs(f / s.value - 1.0));
  }
  std::vector<ValidationRow> rows;
  for (auto& g : groups) {
    g.row.samples = g.log_err.size();
    double sum = 0.0;
    for (double e : g.log_err) sum += e * e;
    g.row.log_rms = std::sqrt(sum / static_cast<double>(g.row.samples));
    g.row.median_relative_error = median(g.rel_err);
    rows.push_back(g.row);
  }
  std::sort(rows.begin(), rows.end(), [](const ValidationRow& a, const ValidationRow& b) {
    if (a.side != b.side) return a.side < b.side;
    return a.incidence < b.incidence;
  });
  return rows;
}

FitReport fit(const std::vector<MeasuredSample>& samples, const FitOptions& o) {
  FitReport report;
  report.samples_total = samples.size();
  if (auto why = o.validate()) {
    report.refusal = "fit options: " + *why;
    return report;
  }
  for (std::size_t k = 0; k < samples.size(); ++k) {
    const auto& s = samples[k];
    if (s.masked || s.overload) continue;  // not measurements: their numbers are not used
    // A sample the non-positive policy drops needs no uncertainty; a NaN value is still refused.
    const bool dropped = o.non_positive == NonPositivePolicy::drop &&
                         (s.below_floor || (std::isfinite(s.value) && !(s.value > 0.0)));
    if (auto why = check_sample(s, !dropped)) {
      report.refusal = "sample " + std::to_string(k) + ": " + *why +
                       " (fix the reduction, or flag the sample masked)";
      return report;
    }
  }
  std::size_t in_selection = 0;
  for (const auto& s : samples) in_selection += selected_by(s, o) ? 1 : 0;
  const auto selected = select_samples(samples, o);
  report.samples_selected = selected.size();
  report.samples_left_out = in_selection - selected.size();
  if (in_selection == 0) {
    report.refusal =
        "no sample matches the selection (incidence " + fmt_num(o.incidence) + " rad +- " +
        fmt_num(o.incidence_tolerance) + "); choose an incidence present in the data";
    return report;
  }
  std::ostringstream cmp;
  double best_aic = std::numeric_limits<double>::infinity(), second_aic = best_aic;
  for (Distribution d : o.models) {
    report.fits.push_back(fit_model(selected, d, o));
    const ModelFit& f = report.fits.back();
    report.validation.push_back(f.ok ? validate_fit(f, samples, o) : std::vector<ValidationRow>{});
    if (!f.ok) {
      cmp << to_string(d) << " refused; ";  // its reason is in the fit's refusal
      continue;
    }
    cmp << to_string(d) << " AIC " << fmt_num(f.aic);
    // Goodness of fit (ModelFit::describes_data): chi2 / dof of a model that describes the data
    // is 1 +- sqrt(2 / dof); kGoodnessSigmas of those above says the model (or the stated sigma)
    // is wrong, whatever its alpha.
    if (!f.describes_data) {
      const double dof =
          static_cast<double>(f.samples_used) - static_cast<double>(f.free_parameters);
      cmp << " (robust chi2/dof " << fmt_num(f.robust_reduced_chi2) << ", expected 1 +- "
          << fmt_num(std::sqrt(2.0 / dof))
          << ": does not describe the data within their uncertainties - a wrong model, or outliers)";
    }
    cmp << "; ";
    if (f.describes_data) report.any_describes_data = true;
    if (f.aic < best_aic) {
      second_aic = best_aic;
      best_aic = f.aic;
      report.best = d;
    } else if (f.aic < second_aic) {
      second_aic = f.aic;
    }
  }
  if (report.best) {
    cmp << "best " << to_string(*report.best);
    if (std::isfinite(second_aic)) {
      report.best_margin = second_aic - best_aic;
      cmp << " by " << fmt_num(report.best_margin);
      // Delta AIC < 2: the data support the runner-up about as well (Burnham and Anderson).
      if (report.best_margin < 2.0) cmp << " (not decisive: delta AIC < 2)";
    }
  } else {
    cmp << "no model accepted";
  }
  report.comparison = cmp.str();
  // Whether any model describes the data, not only which is least bad.
  std::ostringstream good;
  if (!report.best) {
    good << "no model accepted";
  } else if (report.any_describes_data) {
    std::string which;
    for (const ModelFit& f : report.fits)
      if (f.ok && f.describes_data) which += (which.empty() ? "" : ", ") + to_string(f.distribution);
    good << which << " describe" << (which.find(',') == std::string::npos ? "s" : "")
         << " the data within their uncertainties (robust chi2/dof <= 1 + " << kGoodnessSigmas
         << " sqrt(2/dof))";
  } else {
    const auto best = std::find_if(report.fits.begin(), report.fits.end(), [&](const ModelFit& f) {
      return f.ok && f.distribution == *report.best;
    });
    good << "no model describes the data within their uncertainties: the best, "
         << to_string(*report.best) << ", has robust chi2/dof " << fmt_num(best->robust_reduced_chi2)
         << " (bound " << fmt_num(best->reduced_chi2_bound) << ", p = " << fmt_num(best->p_value)
         << "); its predictions carry a model error its sigma does not include (see the validation)";
  }
  report.goodness = good.str();
  return report;
}

}  // namespace gonio::analysis
