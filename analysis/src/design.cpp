#include "gonio/analysis/design.hpp"

#include <ceres/jet.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>

namespace gonio::analysis {

double BsdfNoise::relative_at(double f) const {
  // f <= 0: the point carries no signal; an infinite relative noise gives it zero information.
  if (!(f > 0.0)) return std::numeric_limits<double>::infinity();
  return std::hypot(relative, floor / f);
}

std::optional<std::string> DesignOptions::validate() const {
  if (!(noise.relative >= 0.0) || !std::isfinite(noise.relative))
    return "noise.relative must be finite and >= 0";
  if (!(noise.floor >= 0.0) || !std::isfinite(noise.floor))
    return "noise.floor must be finite and >= 0 (1/sr)";
  if (!(noise.relative > 0.0 || noise.floor > 0.0))
    return "noise: relative and floor are both 0; noiseless data have no finite sigma";
  if (!(drop_below_floor >= 0.0)) return "drop_below_floor must be >= 0";
  if (auto why = gonio::analysis::validate(aperture)) return "aperture: " + *why;
  return std::nullopt;
}

double dlogf_dlogalpha(const Microfacet<double>& model, const PlannedPoint& p) {
  using J = ceres::Jet<double, 1>;
  // Differentiate in log alpha: alpha = exp(u), du = 1.
  const Microfacet<J> m{model.distribution, exp(J(std::log(model.alpha), 0)), model.g1_form};
  const J f = bsdf(m, p.wi, p.wo, p.eta_i, p.eta_t);
  if (!(f.a > 0.0) || !std::isfinite(f.a)) return 0.0;  // no signal: no information
  const double d = f.v[0] / f.a;
  return std::isfinite(d) ? d : 0.0;
}

namespace {

bool is_point(const ApertureOptions& a) {
  return a.detector_half_angle == 0.0 && a.source_half_angle == 0.0;
}

}  // namespace

double dlogf_dlogalpha(const Microfacet<double>& model, const PlannedPoint& p,
                       const ApertureOptions& aperture) {
  if (is_point(aperture)) return dlogf_dlogalpha(model, p);
  using J = ceres::Jet<double, 1>;
  // The rule's nodes and weights stay fixed in alpha (aperture.hpp), so the Jet runs through
  // the weighted sum exactly as in the averaged fit's residual.
  const ApertureRule rule = make_aperture_rule(model, p.wi, p.wo, p.eta_i, p.eta_t, aperture);
  const Microfacet<J> m{model.distribution, exp(J(std::log(model.alpha), 0)), model.g1_form};
  const J f = aperture_average(m, p.eta_i, p.eta_t, rule);
  if (!(f.a > 0.0) || !std::isfinite(f.a)) return 0.0;  // no signal: no information
  const double d = f.v[0] / f.a;
  return std::isfinite(d) ? d : 0.0;
}

double planned_value(const Microfacet<double>& model, const PlannedPoint& p,
                     const ApertureOptions& aperture) {
  if (is_point(aperture)) return bsdf(model, p.wi, p.wo, p.eta_i, p.eta_t);
  return aperture_average(model, p.wi, p.wo, p.eta_i, p.eta_t, aperture).value;
}

namespace {

struct PointInfo {
  double g = 0.0;  // d log f / d log alpha
  double w = 0.0;  // 1 / s^2
};

std::vector<PointInfo> point_infos(const Microfacet<double>& model,
                                   const std::vector<PlannedPoint>& points,
                                   const DesignOptions& o) {
  std::vector<PointInfo> out;
  out.reserve(points.size());
  for (const auto& p : points) {
    PointInfo info;
    const double f = planned_value(model, p, o.aperture);
    if (f > o.drop_below_floor * o.noise.floor && f > 0.0) {
      const double s = o.noise.relative_at(f);
      info.g = dlogf_dlogalpha(model, p, o.aperture);
      info.w = 1.0 / (s * s);
    }
    out.push_back(info);
  }
  return out;
}

SigmaPrediction from_infos(const Microfacet<double>& model, const std::vector<PointInfo>& infos,
                           const std::vector<std::size_t>& use, bool fit_scale) {
  SigmaPrediction r;
  double iaa = 0.0, ias = 0.0, iss = 0.0;
  for (std::size_t k : use) {
    const auto& p = infos[k];
    iaa += p.g * p.g * p.w;
    ias += p.g * p.w;
    iss += p.w;
    r.information_per_point.push_back(p.g * p.g * p.w);
    if (p.g * p.g * p.w > 0.0) ++r.points_informative;
  }
  r.information = iaa;
  double var = 0.0;
  if (fit_scale) {
    const double det = iaa * iss - ias * ias;
    // A determinant at round-off level of its terms: alpha and scale are not separable.
    if (!(det > 1e-12 * iaa * iss)) {
      r.refusal = "alpha and scale cannot be told apart on these points (singular information)";
      return r;
    }
    var = iss / det;
  } else {
    if (!(iaa > 0.0)) {
      r.refusal = "no point carries information on alpha (model zero or below the floor)";
      return r;
    }
    var = 1.0 / iaa;
  }
  r.sigma_log_alpha = std::sqrt(var);
  r.sigma_alpha = model.alpha * r.sigma_log_alpha;
  r.ok = std::isfinite(r.sigma_alpha);
  if (!r.ok) r.refusal = "predicted sigma is not finite";
  return r;
}

std::optional<std::string> check_inputs(const Microfacet<double>& model, const DesignOptions& o) {
  if (auto why = validate(model)) return "model: " + *why;
  if (auto why = o.validate()) return "design options: " + *why;
  return std::nullopt;
}

}  // namespace

SigmaPrediction predict_sigma(const Microfacet<double>& model,
                              const std::vector<PlannedPoint>& points, const DesignOptions& o) {
  if (auto why = check_inputs(model, o)) {
    SigmaPrediction r;
    r.refusal = *why;
    return r;
  }
  std::vector<std::size_t> all(points.size());
  std::iota(all.begin(), all.end(), std::size_t{0});
  return from_infos(model, point_infos(model, points, o), all, o.fit_scale);
}

PlanChoice shortest_plan(const Microfacet<double>& model,
                         const std::vector<PlannedPoint>& candidates, double target_sigma_alpha,
                         const DesignOptions& o) {
  PlanChoice choice;
  if (auto why = check_inputs(model, o)) {
    choice.prediction.refusal = *why;
    return choice;
  }
  if (!(target_sigma_alpha > 0.0)) {
    choice.prediction.refusal = "target sigma(alpha) must be > 0";
    return choice;
  }
  const auto infos = point_infos(model, candidates, o);
  std::vector<std::size_t> order;
  for (std::size_t k = 0; k < infos.size(); ++k)
    if (infos[k].g * infos[k].g * infos[k].w > 0.0 || (o.fit_scale && infos[k].w > 0.0))
      order.push_back(k);
  std::stable_sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) {
    return infos[a].g * infos[a].g * infos[a].w > infos[b].g * infos[b].g * infos[b].w;
  });
  std::vector<std::size_t> chosen;
  for (std::size_t k : order) {
    chosen.push_back(k);
    const auto pred = from_infos(model, infos, chosen, o.fit_scale);
    if (pred.ok && pred.sigma_alpha <= target_sigma_alpha) {
      choice.reached = true;
      break;
    }
  }
  std::sort(chosen.begin(), chosen.end());
  choice.points = chosen;
  choice.prediction = from_infos(model, infos, chosen, o.fit_scale);
  return choice;
}

}  // namespace gonio::analysis
