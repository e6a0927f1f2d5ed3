// The fitting stage: microfacet models (GGX, Beckmann, Phong) fitted to measured BSDF samples the
// way the paper did it (physics.md, "Fitting, as the paper did it"): alpha in log space within
// bounds, residuals in log space weighted by each sample's relative uncertainty,
//   r_k = (log f_model(wi_k, wo_k) - log f_k) / (sigma_k / f_k),
// an optional robust loss, several starts spread over decades of alpha (and, with alpha alone,
// every local minimum of the cost on a log grid), the best kept, and the parameter uncertainty at
// the optimum. Options in, summary out (design.md example 5). Pure: no I/O, threads or clocks
// (the times reported are Ceres Solver's own).
//
// Goodness of fit and an honest sigma. A model that describes the data has robust chi2/dof
// (2 cost / (N - k)) of 1 +- sqrt(2 / (N - k)); beyond 1 + 5 sqrt(2 / (N - k)) (kGoodnessSigmas)
// the fit says it does not describe the data (ModelFit::describes_data, ::goodness, and the
// report's goodness line), whatever its alpha. Its alpha is then still the best of its family,
// but the residuals are systematic and the Gauss-Newton covariance (J^T W J)^-1 misstates how the
// estimate moves with the noise: sigma comes from the sandwich H^-1 M H^-1 instead (fit.cpp,
// sandwich_covariance: H the exact Hessian of the robust cost, M the stated noise propagated
// through the estimating equation). Why this one, measured on data no model describes (a
// two-roughness mixture, a GGX-Beckmann in-between, the random walk's GGX 0.9 with multiple
// scattering; 20 normal-incidence points, 3 % noise, 30 seeds, Cauchy loss, every family;
// FitHonest.SigmaMatchesTheSeedScatterWhereNoModelFits), as the ratio of the reported sigma to the
// scatter of alpha over the seeds: the sandwich 0.89-1.25; the covariance alone 0.40-1.16 (too
// small on the rough walk truth); the covariance scaled by sqrt(chi2/dof) 2.0-8.8 (it reads the
// systematic misfit as noise). White's empirical sandwich (the meat from the actual residuals) gave
// 0.7-4 on the same data. The sandwich assumes the stated sigmas are right; without a robust loss
// nothing tells outliers (extra noise) from model error, and there the fit uses White's form
// (sigma_method "white"), which covers an outlier-induced error (GGX with 10 % of the points
// doubled: 0.92 of the scatter, where the noise-only sandwich gave 0.14) and overstates the
// repeatability under model error. Neither includes the model error itself: the validation rows
// show that.
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <numbers>
#include <optional>
#include <string>
#include <vector>

#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/vec3.hpp"

namespace ceres {
class CostFunction;
}

namespace gonio::analysis {

// The goodness bound: robust chi2/dof above 1 + kGoodnessSigmas sqrt(2 / dof) does not describe
// the data.
inline constexpr double kGoodnessSigmas = 5.0;

enum class Side { reflection, transmission };

// One stored measurement, in the sample frame (n = +z).
struct MeasuredSample {
  Vec3d wi{0, 0, 1};  // toward the source, unit
  Vec3d wo{0, 0, -1};  // toward the detector, unit
  double eta_i = 1.0;  // index of wi's medium
  double eta_t = 1.51;  // index across the interface
  double value = 0.0;  // reduced BSDF, 1/sr
  double sigma = 0.0;  // its standard uncertainty, 1/sr (> 0)
  bool overload = false;  // detector saturated: value is a lower bound, left out
  bool masked = false;  // geometry blocked the beam: no measurement, left out
  bool below_floor = false;  // under the noise floor (see NonPositivePolicy)
  double incidence = 0.0;  // nominal incidence label theta_i, rad (groups samples)
  Side side = Side::transmission;
  // The incident reference the value was reduced with (reduction.hpp (R3)). Samples with the same
  // reference >= 0 share its error, a common factor 1 + e with e of standard deviation
  // reference_sigma (relative); sigma holds only the sample's own, independent part.
  std::int64_t reference = -1;  // -1: none, or not known
  double reference_sigma = 0.0;
};

enum class LossKind { none, huber, cauchy };

// What to do with a measurement that cannot enter a log-space residual: flagged below_floor, or
// a value <= 0 (noise made it negative).
enum class NonPositivePolicy {
  drop,  // leave the sample out (default): its log is undefined and its weight would be nil
  floor  // replace the value by max(value, sigma) - the floor the detector could resolve - and
         // keep the sample; its relative uncertainty is then sigma / max(value, sigma) <= 1
};

// What the model predicts for one sample: the point value f_s(wi, wo), or the average over the
// detector (and source) cones that the detector actually saw (aperture.hpp). The averaged fit
// uses a fixed cubature rule per sample (make_aperture_rule) built at the current alpha and
// rebuilt whenever alpha has moved by more than aperture_rebuild_tolerance; the multi-start runs
// on the point model (cheap) and the averaged fit refines from its best optimum.
enum class ApertureModel { point, averaged };

struct FitOptions {
  std::vector<Distribution> models{Distribution::ggx, Distribution::beckmann, Distribution::phong};

  // Which samples are fitted. By default the paper's protocol: normal incidence only.
  enum class Selection { all, incidence };
  Selection selection = Selection::incidence;
  double incidence = 0.0;  // rad, with Selection::incidence
  double incidence_tolerance = 0.5 * std::numbers::pi / 180.0;  // rad; also groups validation
  std::optional<Side> side;  // restrict to one side; nullopt: both

  // Bounds of alpha (alpha_b, alpha_g); Phong's exponent bounds are the equivalents
  // alpha_p = 2 alpha_b^-2 - 2 of these, clipped below at phong_min_exponent. alpha 2 is an rms
  // facet slope near 55 deg: beyond it multiple scattering, which the models leave out, dominates,
  // so a wrong family's optimum out there (Beckmann on heavy-tailed GGX data) is refused as "at
  // its bound" instead of reported as a number.
  double alpha_min = 1e-4;
  double alpha_max = 2.0;
  double phong_min_exponent = 1e-2;

  // Optional free parameters besides alpha. eta replaces the larger of (eta_i, eta_t) of every
  // sample (the glass side); scale multiplies the model (an unknown calibration factor).
  bool fit_eta = false;
  double eta_min = 1.2, eta_max = 2.5;
  bool fit_scale = false;
  double scale_min = 0.1, scale_max = 10.0;

  LossKind loss = LossKind::cauchy;
  double loss_scale = 3.0;  // in units of sigma: residuals beyond a few sigma are down-weighted

  // Starts log-spaced over [start_alpha_min, start_alpha_max] (Phong: the equivalent exponents).
  int starts = 7;
  double start_alpha_min = 1e-3;
  double start_alpha_max = 2.0;

  NonPositivePolicy non_positive = NonPositivePolicy::drop;
  ApertureModel aperture = ApertureModel::point;
  ApertureOptions aperture_options;  // cone half-angles and quadrature tolerance (averaged only)
  double aperture_rebuild_tolerance = 0.02;  // relative change of alpha that rebuilds the rules
  int aperture_max_rebuilds = 10;

  // Solver settings (Ceres' trust-region minimiser; "fit cost against error" varies these).
  enum class TrustRegion { levenberg_marquardt, dogleg };
  TrustRegion trust_region = TrustRegion::levenberg_marquardt;
  int max_iterations = 10;  // LM iterations per start (then the 1-D polish, see ModelFit)
  double function_tolerance = 1e-12;  // relative cost change that ends a solve
  double parameter_tolerance = 1e-10;  // relative step that ends a solve
  bool nonmonotonic_steps = false;
  // For a fit that does not describe the data: false (default), sigma from the sandwich (see the
  // top of this file); true, the covariance's sigma scaled by sqrt(2 cost / (N - k)) (the Birge
  // ratio, on the robust cost) - the method before issue 17, measured 2-9x the seed scatter on
  // such data; kept so that stored settings reproduce their fits.
  bool inflate_sigma_by_chi2 = false;

  // Why these options are refused, or nullopt.
  std::optional<std::string> validate() const;
};

// Result of one model (design.md example 5). When refused, `refusal` says why and the numbers
// are the best the solver reached (finite, possibly meaningless); they are never NaN.
struct ModelFit {
  Distribution distribution = Distribution::ggx;
  bool ok = false;
  std::string refusal;

  double alpha = 0.0;  // alpha_b, alpha_p (Phong exponent) or alpha_g
  double alpha_sigma = 0.0;  // standard uncertainty (sigma_method says how it was obtained)
  // From the covariance (J^T W J)^-1 of log alpha alone: the stated uncertainties taken as the
  // whole story. Equal to alpha_sigma when the model describes the data.
  double alpha_sigma_covariance = 0.0;
  // "covariance"; "sandwich" when the model does not describe the data; "inflated" (Birge) with
  // FitOptions::inflate_sigma_by_chi2.
  std::string sigma_method = "covariance";
  double eta = 0.0, eta_sigma = 0.0;  // when fitted (else eta = 0)
  double scale = 1.0, scale_sigma = 0.0;  // when fitted (else 1, 0)
  // The part of scale_sigma the samples' shared references contribute (MeasuredSample::reference):
  // scale * sqrt(sum_g (W_g / W)^2 e_g^2), W_g the fit weight of reference g's samples. It is
  // added in quadrature to the covariance's part, which cannot see an error all samples share.
  double scale_sigma_reference = 0.0;
  int free_parameters = 1;
  std::optional<ApertureOptions> aperture;  // set when the aperture-averaged model was fitted
  int aperture_rebuilds = 0;  // times the per-sample rules were rebuilt at a new alpha

  double cost = 0.0;  // final cost 1/2 sum rho(r^2), robust loss included (rho(s) = s without)
  double chi2 = 0.0;  // sum r^2 without the loss
  double reduced_chi2 = 0.0;  // chi2 / (samples - free parameters)
  double residual_rms = 0.0;  // sqrt(mean r^2), in units of sigma
  // Robust scale of the residuals, 1.4826 median |r| (units of sigma): about 1 when the bulk of
  // the samples agree with the model within their sigmas, even if a few outliers do not.
  double residual_scale = 0.0;
  double log_rms = 0.0;  // sqrt(mean (log f_model - log f)^2), unweighted
  double aic = 0.0, bic = 0.0;  // on the weighted cost 2*cost: 2c + 2k, 2c + k ln N

  // Goodness of fit, on the robust cost (outliers the loss discounts do not count).
  double robust_reduced_chi2 = 0.0;  // 2 cost / (N - k)
  double reduced_chi2_bound = 0.0;  // 1 + kGoodnessSigmas sqrt(2 / (N - k))
  // P(chi2 with N - k degrees of freedom >= 2 cost), by the Wilson-Hilferty cube-root normal
  // approximation (within ~1e-3 of the exact tail for N - k >= 3); small: the model, or the
  // stated sigma, does not describe the data.
  double p_value = 0.0;
  bool describes_data = false;  // robust_reduced_chi2 <= reduced_chi2_bound
  std::string goodness;  // one sentence: the above in words, and what sigma then means

  int iterations = 0;  // of the best start
  int iterations_total = 0;  // over all starts
  int starts_run = 0;
  int starts_joined = 0;  // starts ended early on entering the basin of an earlier optimum
  // With alpha the only free parameter each start ends with secant steps on the gradient
  // (superlinear where LM crawls: a poorly fitting model); their cost evaluations, all starts.
  int polish_evaluations = 0;
  double start_alpha = 0.0;  // the start that won
  double time_seconds = 0.0;  // Ceres' solver time over all starts (not the polish, covariance)
  std::string termination;  // Ceres' termination type and message, best start
  std::size_t samples_used = 0;
};

// The fitted model evaluated on one incidence group of the data.
struct ValidationRow {
  double incidence = 0.0;  // rad, group label
  Side side = Side::transmission;
  bool in_fit = false;  // this group was used to fit (in-sample)
  std::size_t samples = 0;
  double log_rms = 0.0;  // sqrt(mean (log f_model - log f)^2)
  double median_relative_error = 0.0;  // median |f_model / f - 1|
};

struct FitReport {
  std::vector<ModelFit> fits;  // in the order of FitOptions::models
  std::vector<std::vector<ValidationRow>> validation;  // per fit, per incidence group
  // Model comparison: the accepted fit with the lowest AIC; nullopt if every fit was refused.
  std::optional<Distribution> best;
  double best_margin = 0.0;  // AIC of the runner-up minus the best's (0 with one accepted fit)
  std::string comparison;  // one line: AIC of each accepted model and the margin of the best
  // Whether any accepted model describes the data within their uncertainties (ModelFit::
  // describes_data), not only which is least bad by AIC; goodness says it in one sentence.
  bool any_describes_data = false;
  std::string goodness;
  std::optional<std::string> refusal;  // options or data refused as a whole
  std::size_t samples_total = 0, samples_selected = 0, samples_left_out = 0;
};

// Fits every model of `options` to `samples`. Never throws for bad data: refusals are reported.
FitReport fit(const std::vector<MeasuredSample>& samples, const FitOptions& options);

// One model only (the building block of fit); the samples are already selected.
ModelFit fit_model(const std::vector<MeasuredSample>& selected, Distribution distribution,
                   const FitOptions& options);

// Per-incidence validation of a fitted model against all usable samples.
std::vector<ValidationRow> validate_fit(const ModelFit& fit,
                                        const std::vector<MeasuredSample>& samples,
                                        const FitOptions& options);

// The model a fit describes (alpha, and eta / scale when fitted), evaluated at a sample's
// geometry: the point value, or the adaptive aperture average when the fit was averaged.
double predict(const ModelFit& fit, const MeasuredSample& sample);

// Samples of `samples` that the options select and that can enter the fit (not overload,
// masked, or dropped by the non-positive policy), with the value floored if so asked.
std::vector<MeasuredSample> select_samples(const std::vector<MeasuredSample>& samples,
                                           const FitOptions& options);

// The log-space residual of one sample as a Ceres cost function (automatic differentiation),
// parameter blocks {log alpha, eta, log scale}, each of size 1. With a rule, the model is the
// aperture average through that rule (which must outlive the cost function; eta fixed). With a
// loss, the residual returned is sign(r) sqrt(rho(r^2)) (the loss folded in: its square is the
// robust cost). Exposed for gradient checks.
std::unique_ptr<ceres::CostFunction> make_residual(const MeasuredSample& sample,
                                                   Distribution distribution, bool fit_eta,
                                                   const ApertureRule* rule = nullptr,
                                                   LossKind loss = LossKind::none,
                                                   double loss_scale = 1.0);

// P(chi2 with dof degrees of freedom >= x), Wilson-Hilferty approximation (ModelFit::p_value).
double chi2_upper_tail(double x, double dof);

// Log-spaced starting values of the fitted parameter (alpha, or Phong's exponent).
std::vector<double> start_values(Distribution distribution, const FitOptions& options);

}  // namespace gonio::analysis
