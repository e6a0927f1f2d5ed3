#include "sample_assembly.hpp"

#include <algorithm>

#include "gonio/daemon/rig_model.hpp"

namespace gonio::goniod {

namespace ga = gonio::analysis;

double position_window(const protocol::Rig& rig) {
  double window = 0;
  for (const auto& a : rig.axes) window = std::max(window, a.in_position_window);
  return window;
}

double settle_time(const protocol::Rig& rig) {
  double settle = 0;
  for (const auto& a : rig.axes) settle = std::max(settle, a.settle);
  return settle;
}

std::variant<daemon::SampleRecord, std::string> assemble_sample(const daemon::PlannedPoint& p,
                                                                const PointMeasurement& m,
                                                                const References::Current& refs,
                                                                const ga::NoiseModel& noise,
                                                                const protocol::Rig& rig, std::int64_t run_id) {
  ga::Reading reading = m.reading;
  reading.dark = refs.dark * reading.gain;
  reading.dark_repeats = static_cast<unsigned>(refs.dark_repeats);
  reading.dark_spread = refs.dark_spread * reading.gain;
  ga::ReductionInput in;
  in.scatter = reading;
  in.reference = refs.reference;
  const ga::MeasurementPoint mp{ga::deg_to_rad(p.theta_i), ga::parse_medium(p.lit_from).value_or(ga::Medium::air),
                                ga::deg_to_rad(p.theta_o), ga::parse_lobe(p.side).value_or(ga::Lobe::transmission),
                                ga::deg_to_rad(p.phi_o), 0.0};
  in.geometry = ga::scatter_case(ga::directions_from_point(mp));
  in.optics = daemon::rig_optics(rig);
  in.noise = noise;
  // Three dark spreads on this range: below it a reading is noise.
  in.noise.noise_floor = 3.0 * refs.dark_spread / std::max(reading.gain, 1e-300);
  const auto reduced = ga::reduce(in);
  if (const auto* why = std::get_if<std::string>(&reduced)) return "reduction refused: " + *why;
  const ga::Reduced& r = std::get<ga::Reduced>(reduced);

  daemon::SampleRecord s;
  s.run_id = run_id;
  s.point_index = p.index;
  s.rig_time = m.rig_time;
  s.raw_signal = reading.signal;
  s.raw_std = reading.spread;
  s.repeats = static_cast<int>(reading.repeats);
  s.range = m.range;
  s.gain = reading.gain;
  s.dark_id = refs.dark_id;
  s.reference_id = refs.reference_id;
  s.bsdf = r.bsdf;
  s.bsdf_sigma = r.u_bsdf;
  s.cos_corrected = r.cc_bsdf;
  s.readback_json = m.readback_json;
  s.retries = m.retries;
  s.position_error = ga::rad_to_deg(m.position_error);
  if (r.flags & ga::reduction_flag::overload) s.flags |= daemon::kFlagOverload;
  if (r.flags & ga::reduction_flag::below_noise_floor) s.flags |= daemon::kFlagBelowFloor;
  if (s.retries > 0) s.flags |= daemon::kFlagFaulted;
  if (m.retaken) s.flags |= daemon::kFlagRetaken;
  if (m.position_error > position_window(rig)) s.flags |= daemon::kFlagPositionError;
  return s;
}

}  // namespace gonio::goniod
