// The simulated rig's ground truth: the noiseless photocurrent the arm detector sees for given axis
// angles. It is the exact inverse of the daemon's reduction (analysis/reduction.hpp, R4), so the
// simulator and goniod agree by construction:
//
//   I(t) = (R4) with dark 0, gain 1 and reference (S_i - D_i)/G_i = P(t)
//        = f_stored Omega_d cos theta_s K P(t)   (analysis::expected_signal)
//   f_stored = to_stored_convention(<f>(wi, wo)),  <f> = aperture_average(model, wi, wo, eta_i,
//              eta_t, {atan(r/L), source divergence})   (analysis/aperture.hpp), or another
//              truth: multiple scattering, a mixture, a measured table (truth.hpp)
//   P(t) = P0 (1 + drift t / 3600 s)  (rig [simulator] source_drift plus the scripted source.drift)
//
// (wi, wo) come from the axis angles through analysis::directions_from_axes; the lit side follows
// the geometry (|sample| < 90 deg: air). The detector shadows the beam (reads 0) when it is within
// the aperture plus beam half-angle of the source direction; grazing directions read 0.
// The beam monitor reads ratio * P(t) (docs/rig-file.md, [monitor]).
#pragma once

#include <memory>
#include <mutex>
#include <optional>

#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/reduction.hpp"
#include "gonio/protocol/rig.hpp"
#include "gonio/sim/sim_config.hpp"
#include "gonio/sim/truth.hpp"

namespace gonio::sim {

struct OpticsConfig {
  analysis::Kinematics kinematics = analysis::Kinematics::in_plane;
  analysis::Microfacet<double> model;  // the simulated sample
  double sample_index = 1.51;          // eta of the glass side of the rough face
  analysis::RigOptics rig;             // hemisphere, mode, convention, solid angle
  double detector_half_angle = 0.0;    // radians
  double source_half_angle = 0.0;      // radians
  double source_power = 1e-3;          // amperes at the arm detector in the direct beam, t = 0
  double drift_per_hour = 0.0;         // fractional change of source power per rig hour
  double tolerance = 1e-4;             // relative accuracy of the aperture average
  TruthOptions truth;                  // what the sample really is beyond `model` (truth.hpp)

  // Empty when usable, else what is wrong.
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// The configuration the rig file describes (its [simulator] table: the source's power and drift),
// with the simulated sample (model, alpha, eta) and the extra drift of a fault script. eta <= 0
// takes [sample] index.
OpticsConfig optics_from_rig(const protocol::Rig& rig, const SimulatorConfig& simulator, SampleModel model,
                             double alpha, double eta, double extra_drift_per_hour = 0.0);

class Optics {
 public:
  explicit Optics(OpticsConfig config);  // throws std::invalid_argument when validate() fails

  const OpticsConfig& config() const { return config_; }
  const SampleTruth& truth() const { return *truth_; }
  double source_power(double rig_time) const;
  // Photocurrent / source power for these angles (radians): the geometry and the sample.
  double fraction(const analysis::AxisAngles& angles) const;
  // Noiseless photocurrent (amperes) at the arm detector at rig time t.
  double photocurrent(const analysis::AxisAngles& angles, double rig_time) const;

 private:
  OpticsConfig config_;
  std::unique_ptr<SampleTruth> truth_;
  mutable std::mutex mutex_;  // the one-entry cache below (a settled pose is read many times)
  mutable std::optional<analysis::AxisAngles> cached_angles_;
  mutable double cached_fraction_ = 0.0;
};

analysis::Distribution to_distribution(SampleModel model);

}  // namespace gonio::sim
