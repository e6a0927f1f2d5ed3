#include "acquisition.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>

#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/rig_model.hpp"

namespace gonio::goniod {
namespace {

namespace ga = gonio::analysis;
namespace gd = gonio::drivers;
namespace gp = gonio::protocol;
using nlohmann::json;

gd::DeviceError error_of(gd::ErrorKind kind, const std::string& message, bool retryable) {
  gd::DeviceError e;
  e.kind = kind;
  e.retryable = retryable;
  e.message = message;
  return e;
}

}  // namespace

const char* to_string(Activity a) {
  switch (a) {
    case Activity::idle: return "idle";
    case Activity::connecting: return "connecting";
    case Activity::homing: return "homing";
    case Activity::running: return "running";
    case Activity::paused: return "paused";
    case Activity::suspended: return "suspended";
  }
  return "idle";
}

PointAcquisition::PointAcquisition(const gp::Rig& rig, Hardware& hardware, RunControl& control,
                                   AcquisitionOptions options, std::function<void(Activity)> activity,
                                   std::function<void(std::int64_t, const std::string&)> note)
    : rig_(rig),
      hardware_(hardware),
      control_(control),
      options_(options),
      activity_(std::move(activity)),
      note_(std::move(note)) {}

gd::Status PointAcquisition::prepare(std::int64_t run_id) {
  if (connected_ && homed_) return gd::ok_status();
  if (!connected_) {
    if (activity_) activity_(Activity::connecting);
    if (auto st = hardware_.connect(); !st) return st;
    connected_ = true;
    // The instruments' identities (a power meter's sensor head too) go on the run's record.
    if (note_) {
      const std::string found = hardware_.instruments();
      note_(run_id, "connected to every device the rig file names" + (found.empty() ? "" : ": " + found));
    }
  }
  if (!homed_) {
    if (activity_) activity_(Activity::homing);
    if (note_) note_(run_id, "homing every axis (positions are not trusted until then)");
    for (AxisMotion& m : motion_) m.at_rest = false;  // homing moves them
    const auto cancelled = [this] { return control_.estopped() || control_.shutting_down(); };
    if (auto st = hardware_.home_all(options_.home_timeout / control_.time_scale(), cancelled); !st) return st;
    homed_ = true;
  }
  if (activity_) activity_(Activity::running);
  return gd::ok_status();
}

gd::Result<ga::Reading> PointAcquisition::read(gd::Detector& d, int repeats, bool dark,
                                                const gp::DetectorConfig& config, int& range) {
  std::vector<double> values;
  int current = -1;
  bool overload = false;
  for (int attempt = 0; attempt < 4 * repeats && static_cast<int>(values.size()) < repeats; ++attempt) {
    control_.check();
    auto r = dark ? d.read_dark() : d.read();
    if (!r) return r.error();
    if (r->range != current) {  // keep one range: an auto-range step restarts the average
      values.clear();
      current = r->range;
      overload = false;
    }
    values.push_back(r->value);
    overload = overload || r->overload;
  }
  if (current < 0 || current >= static_cast<int>(config.gains.size()))
    return error_of(gd::ErrorKind::protocol, "detector reported a range outside the rig file's table", true);
  ga::Reading out;
  double mean = 0;
  for (double v : values) mean += v;
  mean /= static_cast<double>(values.size());
  double var = 0;
  for (double v : values) var += (v - mean) * (v - mean);
  out.signal = mean;
  out.repeats = static_cast<unsigned>(values.size());
  out.spread = values.size() > 1 ? std::sqrt(var / static_cast<double>(values.size() - 1)) : 0.0;
  out.gain = config.gains[static_cast<size_t>(current)];
  out.full_scale = config.ranges[static_cast<size_t>(current)];
  out.overload = overload;
  range = current;
  return out;
}

gd::Status PointAcquisition::start_move(const ga::AxisAngles& target) {
  motion_.resize(hardware_.axis_count());
  for (size_t k = 0; k < hardware_.axis_count(); ++k) {
    const auto& config = hardware_.axis_config(k);
    const double angle = daemon::axis_angle(target, config.role);
    AxisMotion& m = motion_[k];
    m.legs.clear();  // not known until it is commanded: polled at the poll interval
    // An axis resting on this target already (the sample axis along one incidence) is not
    // commanded: no motion is needed, and the controller is spared three requests a point.
    if (m.at_rest && std::abs(m.position - angle) <= config.in_position_window) continue;
    m.at_rest = false;
    if (auto st = hardware_.axis(k).move_to(angle); !st) return st;
    if (std::isfinite(m.position)) m.legs = daemon::axis_leg_times(config, m.position, angle);
    m.leg = 0;
    m.leg_started = control_.rig_now();
    if (m.seen) m.seen = *m.seen + 1;  // the driver counts this move's first leg
  }
  return gd::ok_status();
}

double PointAcquisition::poll_period() const {
  // At least a millisecond of wall time between polls, whatever the simulated clock's speed.
  return std::max(options_.poll_interval, 0.001 * control_.time_scale());
}

double PointAcquisition::next_poll_delay() const {
  // Poll to supervise until the first moving axis's leg is due to end, then once at that moment
  // (a leg's end is seen without waiting out a poll period); after it (and for any axis whose
  // legs are not known, or that is late) at the poll interval.
  const double poll = poll_period();
  const double now = control_.rig_now();
  double delay = std::max(options_.supervise_interval, poll);
  bool predicted = false;
  for (const AxisMotion& m : motion_) {
    if (m.legs.empty()) continue;  // stays, or not known
    if (m.leg >= m.legs.size()) return poll;
    const double due = m.leg_started + m.legs[m.leg] - now;
    if (due <= 0) return poll;
    predicted = true;
    delay = std::min(delay, due);
  }
  return predicted ? delay : poll;
}

gd::Status PointAcquisition::wait_in_position(const ga::AxisAngles& target, double& position_error,
                                              std::string& readback_json) {
  const double deadline = control_.rig_now() + options_.move_timeout;
  while (true) {
    bool done = true;
    json readback;
    position_error = 0;
    motion_.resize(hardware_.axis_count());
    for (size_t k = 0; k < hardware_.axis_count(); ++k) {
      auto state = hardware_.axis(k).poll();
      if (!state) return state.error();
      AxisMotion& m = motion_[k];
      m.position = state->position;
      // A new leg started in this poll (the driver chains the backlash approach after the take-up).
      if (m.seen && state->legs_started != *m.seen && !m.legs.empty()) {
        ++m.leg;
        m.leg_started = control_.rig_now();
      }
      m.seen = state->legs_started;
      if (!state->moving && state->in_position) m.legs.clear();  // arrived: no more to predict
      const auto& config = hardware_.axis_config(k);
      if (!state->homed) {
        homed_ = false;
        return error_of(gd::ErrorKind::not_homed,
                        "axis " + hardware_.describe_axis(k) + " lost its homing (controller reset?)", true);
      }
      if (state->stop_input.value_or(false)) {
        homed_ = false;  // the drive may have dropped its torque
        return error_of(gd::ErrorKind::device_fault,
                        "axis " + hardware_.describe_axis(k) +
                            ": its hardware stop input is active (the emergency-stop button?); release it, "
                            "clear the controller's alarm, then resume (the axes are homed again)",
                        false);
      }
      if (state->faults.any()) {
        std::string what = state->faults.stall ? "stalled"
                           : state->faults.limit ? "hit a limit switch"
                           : state->faults.following_error ? "reported a following error"
                                                           : "lost communication";
        homed_ = false;  // a faulted controller's position is re-established by homing
        return error_of(gd::ErrorKind::device_fault, "axis " + hardware_.describe_axis(k) + " " + what, true);
      }
      if (state->moving || !state->in_position) done = false;
      const double want = daemon::axis_angle(target, config.role);
      position_error = std::max(position_error, std::abs(state->position - want));
      readback[config.name] = ga::rad_to_deg(state->position);
    }
    if (done) {
      for (AxisMotion& m : motion_) m.at_rest = true;
      readback_json = readback.dump();
      return gd::ok_status();
    }
    if (control_.rig_now() > deadline)
      return error_of(gd::ErrorKind::timeout, "axes did not reach their targets in time", true);
    control_.sleep(next_poll_delay());  // interruptible: an abort or pause lands at once
  }
}

void PointAcquisition::distrust(const gd::DeviceError& error) {
  for (AxisMotion& m : motion_) m.at_rest = false;  // every axis is commanded again
  if (error.kind == gd::ErrorKind::disconnected || error.kind == gd::ErrorKind::not_homed) {
    connected_ = false;
    homed_ = false;
  }
}

void PointAcquisition::forget_motion() { motion_.clear(); }

void PointAcquisition::stop_all() {
  for (size_t k = 0; k < hardware_.axis_count(); ++k) (void)hardware_.axis(k).stop();
  for (AxisMotion& m : motion_) m.at_rest = false;
}

}  // namespace gonio::goniod
