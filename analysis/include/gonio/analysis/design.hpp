// Experiment design: predict sigma(alpha) of a fit before the sweep is run.
// With log-space residuals r_k = (log f(alpha) - log f_k) / s_k (s_k the relative noise of point
// k), the Fisher information of log alpha is
//   I = sum_k (d log f_k / d log alpha)^2 / s_k^2,
// so sigma(log alpha) = I^-1/2 and sigma(alpha) = alpha sigma(log alpha) (Cramer-Rao bound, which
// the covariance of fit.hpp reaches at the optimum). With a free overall scale (d log f / d log
// scale = 1) the 2x2 information matrix is inverted instead. The derivative comes from ceres::Jet
// through the templated model (microfacet.hpp), the same code the fit differentiates. With a
// detector (or source) cone the model is the aperture average through the fixed rule of
// aperture.hpp built at the true alpha, differentiated the same way (what the averaged fit sees).
#pragma once

#include <cstddef>
#include <optional>
#include <string>
#include <vector>

#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/vec3.hpp"

namespace gonio::analysis {

// Expected noise of one BSDF value (reduction.hpp's NoiseModel is that of a detector reading): a
// relative part and an absolute floor (1/sr, e.g. the detector's NEP over P_i Omega_d cos theta_s),
// added in quadrature: s = hypot(relative, floor/f).
struct BsdfNoise {
  double relative = 0.03;
  double floor = 0.0;
  double relative_at(double f) const;
};

struct PlannedPoint {
  Vec3d wi{0, 0, 1};
  Vec3d wo{0, 0, -1};
  double eta_i = 1.0, eta_t = 1.51;
};

struct DesignOptions {
  BsdfNoise noise;
  bool fit_scale = false;  // an overall scale is fitted too (costs information)
  // Points whose predicted value falls below drop_below_floor * noise.floor would be flagged
  // below the floor and dropped by the fit; they are given no information.
  double drop_below_floor = 1.0;
  // Cone half-angles of the fitted model: both 0, the point value; else the aperture average.
  ApertureOptions aperture;
  std::optional<std::string> validate() const;
};

struct SigmaPrediction {
  bool ok = false;
  std::string refusal;
  double sigma_alpha = 0.0;
  double sigma_log_alpha = 0.0;
  double information = 0.0;  // of log alpha, sum over points
  std::vector<double> information_per_point;  // (d log f / d log alpha)^2 / s^2
  std::size_t points_informative = 0;  // points with non-zero information
};

// d log f / d log alpha at one point (0 where the model vanishes).
double dlogf_dlogalpha(const Microfacet<double>& model, const PlannedPoint& point);

// The same with the options' aperture (the point value when both half-angles are 0). Throws
// std::invalid_argument for refused aperture options, like make_aperture_rule.
double dlogf_dlogalpha(const Microfacet<double>& model, const PlannedPoint& point,
                       const ApertureOptions& aperture);

// The model's value at one point as the fit sees it (point value or aperture average).
double planned_value(const Microfacet<double>& model, const PlannedPoint& point,
                     const ApertureOptions& aperture);

// Predicted sigma(alpha) of a fit of `model`'s distribution on `points`, at the true `model`.
SigmaPrediction predict_sigma(const Microfacet<double>& model,
                              const std::vector<PlannedPoint>& points,
                              const DesignOptions& options);

struct PlanChoice {
  bool reached = false;  // target met; else `points` is every informative candidate
  std::vector<std::size_t> points;  // indices into the candidates, ascending
  SigmaPrediction prediction;  // for the chosen points
};

// The fewest candidates reaching sigma(alpha) <= target: the most informative first. Without a
// free scale the information is additive, so this greedy choice is the shortest plan exactly.
PlanChoice shortest_plan(const Microfacet<double>& model, const std::vector<PlannedPoint>& candidates,
                         double target_sigma_alpha, const DesignOptions& options);

}  // namespace gonio::analysis
