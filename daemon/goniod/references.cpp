#include "references.hpp"

#include <nlohmann/json.hpp>

#include <cmath>

#include "events.hpp"

namespace gonio::goniod {
namespace {

namespace ga = gonio::analysis;
namespace gd = gonio::drivers;
using nlohmann::json;

ga::SignalUnit unit_of(protocol::SignalUnit unit) {
  switch (unit) {
    case protocol::SignalUnit::ampere: return ga::SignalUnit::ampere;
    case protocol::SignalUnit::watt: return ga::SignalUnit::watt;
    case protocol::SignalUnit::volt: return ga::SignalUnit::volt;
  }
  return ga::SignalUnit::ampere;
}

gd::DeviceError error_of(gd::ErrorKind kind, const std::string& message) {
  gd::DeviceError e;
  e.kind = kind;
  e.message = message;
  return e;
}

}  // namespace

References::References(const protocol::Rig& rig, Hardware& hardware, PointAcquisition& acquisition,
                       const RunControl& control, daemon::Store& store, EventLog& events)
    : rig_(rig), hardware_(hardware), acquisition_(acquisition), control_(control), store_(store), events_(events) {}

void References::reset() {
  current_ = Current{};
  first_reference_net_ = 0;
  measured_since_ = 0;
}

bool References::due(const daemon::Plan& plan) const {
  const int every = plan.reference_interval();
  return every > 0 && measured_since_ >= every;
}

bool References::due_after_next(const daemon::Plan& plan) const {
  const int every = plan.reference_interval();
  return every > 0 && measured_since_ + 1 >= every;
}

ga::NoiseModel References::noise(const daemon::Plan& plan) const {
  ga::NoiseModel noise;
  noise.unit = unit_of(rig_.detector.unit);  // readings in the arm detector's unit ([detector] unit)
  noise.read_noise = current_.dark_spread;
  noise.integration_time = plan.integration;
  return noise;
}

gd::Status References::measure(std::int64_t run_id, const daemon::Plan& plan) {
  // The plan check refuses a rig without [monitor] at submission; a stored run from before that
  // check can still arrive here.
  if (!rig_.monitor || !hardware_.monitor())
    return error_of(gd::ErrorKind::invalid_argument,
                    "the rig file has no [monitor]: goniod measures the incident-beam reference "
                    "through the beam monitor; add [monitor] to the rig file");
  const double now = control_.rig_now();
  const int repeats = plan.reference_repeats();
  int range = 0;
  // Darks on the most sensitive range: a coarse range quantises the dark current to zero. The
  // dark is kept in the detector's unit and scaled by each reading's range gain.
  if (auto st = hardware_.detector().set_range(0); !st) return st;
  auto dark = acquisition_.read(hardware_.detector(), repeats, true, rig_.detector, range);
  if (!dark) return dark.error();
  if (auto st = hardware_.detector().set_auto_range(true); !st) return st;
  daemon::ReferenceRecord dr;
  dr.run_id = run_id;
  dr.kind = "dark";
  dr.rig_time = now;
  dr.signal = dark->signal;
  dr.signal_std = dark->spread;
  dr.range = range;
  dr.gain = dark->gain;
  dr.repeats = static_cast<int>(dark->repeats);
  current_.dark_id = store_.add_reference(dr);
  current_.dark = dark->signal / dark->gain;
  current_.dark_spread = dark->spread / dark->gain;
  current_.dark_repeats = static_cast<int>(dark->repeats);

  gd::Detector& monitor = *hardware_.monitor();
  int mrange = 0;
  if (auto st = monitor.set_range(0); !st) return st;
  auto mdark = acquisition_.read(monitor, repeats, true, rig_.monitor->instrument, mrange);
  if (!mdark) return mdark.error();
  if (auto st = monitor.set_auto_range(true); !st) return st;
  auto mon = acquisition_.read(monitor, repeats, false, rig_.monitor->instrument, mrange);
  if (!mon) return mon.error();
  const double ratio = rig_.monitor->ratio;
  ga::Reading ref;
  ref.signal = mon->signal / ratio;
  ref.dark = mdark->signal / mdark->gain * mon->gain / ratio;  // the dark current on the reading's range
  ref.gain = mon->gain;
  ref.full_scale = mon->full_scale / ratio;
  ref.overload = mon->overload;
  ref.repeats = mon->repeats;
  ref.spread = mon->spread / ratio;
  ref.dark_repeats = mdark->repeats;
  ref.dark_spread = mdark->spread / mdark->gain * mon->gain / ratio;
  daemon::ReferenceRecord rr;
  rr.run_id = run_id;
  rr.kind = "reference";
  rr.rig_time = now;
  rr.signal = ref.signal;
  rr.signal_std = ref.spread;
  rr.range = mrange;
  rr.gain = ref.gain;
  rr.repeats = static_cast<int>(ref.repeats);
  // The reference is the monitor's reading (in its own unit, whatever the ratio converts it to).
  ga::NoiseModel monitor_noise = noise(plan);
  monitor_noise.unit = unit_of(rig_.monitor->instrument.unit);
  rr.relative_sigma = ga::reference_relative_sigma(ref, monitor_noise);
  current_.reference_id = store_.add_reference(rr);
  current_.reference = ref;
  measured_since_ = 0;
  const double net = (ref.signal - ref.dark) / ref.gain;
  events_.append(run_id, "reference", "incident reference and dark measured",
                 json{{"reference", net}, {"dark", current_.dark}}.dump());
  if (first_reference_net_ == 0) {
    first_reference_net_ = net;
  } else {
    const double drift = net / first_reference_net_ - 1.0;
    if (std::abs(drift) > plan.drift_limit) {
      first_reference_net_ = net;  // resuming accepts the new level
      return error_of(gd::ErrorKind::device_fault,
                      "source power drifted by " + std::to_string(100.0 * drift) + " % (limit " +
                          std::to_string(100.0 * plan.drift_limit) +
                          " %): check the source, then resume (the reference is re-measured)");
    }
  }
  return gd::ok_status();
}

}  // namespace gonio::goniod
