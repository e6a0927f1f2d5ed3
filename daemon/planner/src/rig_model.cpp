#include "gonio/daemon/rig_model.hpp"

namespace gonio::daemon {

namespace ga = gonio::analysis;
namespace gp = gonio::protocol;

ga::RigOptics rig_optics(const gp::Rig& rig) {
  ga::RigOptics o;
  o.sample_index = rig.sample.index;
  o.hemisphere_index = rig.sample.hemisphere_index;
  o.detector_mode = rig.sample.detector_mode == gp::DetectorMode::power ? ga::DetectorMode::power
                                                                        : ga::DetectorMode::radiance;
  o.btdf_convention = rig.sample.btdf_convention == gp::BtdfConvention::incident
                          ? ga::BtdfConvention::incident
                          : ga::BtdfConvention::transmitted;
  o.solid_angle = ga::detector_solid_angle(rig.aperture.detector_radius, rig.aperture.detector_distance);
  return o;
}

double axis_angle(const ga::AxisAngles& a, gp::AxisRole role) {
  switch (role) {
    case gp::AxisRole::sample_rotation: return a.sample;
    case gp::AxisRole::detector_arm: return a.detector;
    case gp::AxisRole::detector_elevation: return a.detector_elevation;
    case gp::AxisRole::sample_azimuth: return a.sample_azimuth;
  }
  return 0;
}

}  // namespace gonio::daemon
