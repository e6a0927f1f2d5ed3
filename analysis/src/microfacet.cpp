#include "gonio/analysis/microfacet.hpp"

namespace gonio::analysis {

std::string to_string(Distribution distribution) {
  return visit(Microfacet<double>{distribution, 1.0},
               [](const auto& dist) { return std::string(dist.name); });
}

std::optional<Distribution> parse_distribution(std::string_view name) {
  for (Distribution d : kDistributions)
    if (name == to_string(d)) return d;
  return std::nullopt;
}

std::optional<std::string> validate_indices(double eta_i, double eta_t) {
  if (!std::isfinite(eta_i) || !std::isfinite(eta_t)) return "refractive index is not finite";
  if (eta_i < 1.0 || eta_t < 1.0) return "refractive indices must be >= 1 (dielectric)";
  if (eta_i > 10.0 || eta_t > 10.0) return "refractive indices above 10 are outside the model";
  return std::nullopt;
}

std::optional<Vec3d> refract(const Vec3d& wi, const Vec3d& m, double eta) {
  const double c = dot(wi, m);
  const double k = 1.0 + eta * eta * (c * c - 1.0);
  if (k < 0.0) return std::nullopt;  // total internal reflection
  const double sign = wi.z >= 0.0 ? 1.0 : -1.0;
  return normalize(m * (eta * c - sign * std::sqrt(k)) - wi * eta);
}

std::optional<double> critical_angle(double eta_i, double eta_t) {
  if (eta_t >= eta_i) return std::nullopt;
  return std::asin(eta_t / eta_i);
}

}  // namespace gonio::analysis
