// Ground truth of the simulated rig (optics.hpp).
#include "gonio/sim/optics.hpp"

#include <cmath>
#include <stdexcept>

#include "gonio/analysis/aperture.hpp"

namespace gonio::sim {
namespace {

// A direction this close to the surface plane is grazing: the holder's edge takes the light.
constexpr double kGrazingCos = 1e-6;

bool same(const analysis::AxisAngles& a, const analysis::AxisAngles& b) {
  return a.sample == b.sample && a.detector == b.detector &&
         a.detector_elevation == b.detector_elevation && a.sample_azimuth == b.sample_azimuth;
}

}  // namespace

analysis::Distribution to_distribution(SampleModel model) {
  switch (model) {
    case SampleModel::beckmann: return analysis::Distribution::beckmann;
    case SampleModel::phong: return analysis::Distribution::phong;
    case SampleModel::ggx: break;
  }
  return analysis::Distribution::ggx;
}

std::optional<std::string> OpticsConfig::validate() const {
  if (const auto problem = analysis::validate(model)) return "sample model: " + *problem;
  if (!(sample_index >= 1.0)) return "sample index must be >= 1";
  if (const auto problem = analysis::validate(rig)) return "rig optics: " + *problem;
  if (!(detector_half_angle > 0 && detector_half_angle < analysis::kPi / 2))
    return "detector half-angle must be in (0, 90) deg";
  if (!(source_half_angle >= 0 && source_half_angle < analysis::kPi / 2))
    return "source half-angle must be in [0, 90) deg";
  if (!(source_power > 0)) return "source power must be positive";
  if (!std::isfinite(drift_per_hour)) return "source drift must be finite";
  if (!(tolerance > 0 && tolerance < 1)) return "aperture tolerance must be in (0, 1)";
  if (const auto problem = truth.validate()) return *problem;
  return std::nullopt;
}

OpticsConfig optics_from_rig(const protocol::Rig& rig, const SimulatorConfig& simulator, SampleModel model,
                             double alpha, double eta, double extra_drift_per_hour) {
  OpticsConfig config;
  config.kinematics = rig.kinematics == protocol::Kinematics::out_of_plane
                          ? analysis::Kinematics::out_of_plane
                          : analysis::Kinematics::in_plane;
  config.model.distribution = to_distribution(model);
  config.model.alpha = alpha;
  config.sample_index = eta > 0 ? eta : rig.sample.index;
  config.rig.sample_index = config.sample_index;
  config.rig.hemisphere_index = rig.sample.hemisphere_index;
  config.rig.ambient_index = 1.0;
  config.rig.detector_mode = rig.sample.detector_mode == protocol::DetectorMode::radiance
                                 ? analysis::DetectorMode::radiance
                                 : analysis::DetectorMode::power;
  config.rig.btdf_convention = rig.sample.btdf_convention == protocol::BtdfConvention::transmitted
                                   ? analysis::BtdfConvention::transmitted
                                   : analysis::BtdfConvention::incident;
  config.rig.solid_angle = analysis::detector_solid_angle(rig.aperture.detector_radius,
                                                          rig.aperture.detector_distance);
  config.detector_half_angle =
      analysis::half_angle(rig.aperture.detector_radius, rig.aperture.detector_distance);
  config.source_half_angle = rig.aperture.source_divergence;
  config.source_power = simulator.source_power;
  config.drift_per_hour = simulator.source_drift + extra_drift_per_hour;
  return config;
}

Optics::Optics(OpticsConfig config) : config_(std::move(config)) {
  if (const auto problem = config_.validate())
    throw std::invalid_argument("simulated optics: " + *problem);
  truth_ = std::make_unique<SampleTruth>(config_.model, config_.truth, config_.rig);
}

double Optics::source_power(double rig_time) const {
  // Linear drift; a source does not emit negative power however long the run.
  return config_.source_power * std::max(0.0, 1.0 + config_.drift_per_hour * rig_time / 3600.0);
}

double Optics::fraction(const analysis::AxisAngles& angles) const {
  {
    const std::lock_guard lock(mutex_);
    if (cached_angles_ && same(*cached_angles_, angles)) return cached_fraction_;
  }
  double value = 0.0;
  const double separation = analysis::source_detector_separation(config_.kinematics, angles);
  if (separation > config_.detector_half_angle + config_.source_half_angle) {
    const analysis::Directions d = analysis::directions_from_axes(config_.kinematics, angles);
    if (std::abs(d.wi.z) > kGrazingCos && std::abs(d.wo.z) > kGrazingCos) {
      const analysis::ScatterCase scatter = analysis::scatter_case(d);
      const bool from_air = scatter.lit_from == analysis::Medium::air;
      const double eta_i = from_air ? config_.rig.ambient_index : config_.sample_index;
      const double eta_t = from_air ? config_.sample_index : config_.rig.ambient_index;
      analysis::ApertureOptions options;
      options.detector_half_angle = config_.detector_half_angle;
      options.source_half_angle = config_.source_half_angle;
      options.tolerance = config_.tolerance;
      const double stored = truth_->stored_average(d, eta_i, eta_t, options);
      value = analysis::expected_signal(stored, scatter, config_.rig, 1.0, 1.0, 0.0);
    }
  }
  const std::lock_guard lock(mutex_);
  cached_angles_ = angles;
  cached_fraction_ = value;
  return value;
}

double Optics::photocurrent(const analysis::AxisAngles& angles, double rig_time) const {
  return fraction(angles) * source_power(rig_time);
}

}  // namespace gonio::sim
