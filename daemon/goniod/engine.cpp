#include "engine.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <ctime>
#include <stdexcept>

#include "gonio/daemon/rig_model.hpp"
#include "gonio/protocol/version.hpp"

namespace gonio::goniod {
namespace {

namespace ga = gonio::analysis;
namespace gd = gonio::drivers;
namespace gp = gonio::protocol;
using daemon::RunState;
using nlohmann::json;

gd::DeviceError error_of(gd::ErrorKind kind, const std::string& message, bool retryable) {
  gd::DeviceError e;
  e.kind = kind;
  e.retryable = retryable;
  e.message = message;
  return e;
}


ga::AxisAngles axes_from_json(const std::string& text) {
  const json j = json::parse(text);
  ga::AxisAngles a;
  a.sample = ga::deg_to_rad(j.value("sample", 0.0));
  a.detector = ga::deg_to_rad(j.value("detector", 0.0));
  a.detector_elevation = ga::deg_to_rad(j.value("detector_elevation", 0.0));
  a.sample_azimuth = ga::deg_to_rad(j.value("sample_azimuth", 0.0));
  return a;
}

}  // namespace

std::string EngineOptions::validate() const {
  if (!(time_scale > 0 && time_scale <= 1e4)) return "time scale must be in (0, 10000]";
  if (!(poll_interval > 0)) return "poll interval must be > 0";
  if (!(supervise_interval >= poll_interval)) return "supervise interval must be at least the poll interval";
  if (!(move_timeout > 0) || !(home_timeout > 0)) return "timeouts must be > 0";
  return {};
}

Engine::Engine(const gp::Rig& rig, Hardware& hardware, daemon::Store& store, EventSink events,
               EngineOptions options)
    : rig_(rig),
      hardware_(hardware),
      store_(store),
      events_(std::move(events)),
      options_(options),
      epoch_(std::chrono::steady_clock::now()) {}

Engine::~Engine() { shutdown(); }

void Engine::start() {
  if (thread_.joinable()) return;
  thread_ = std::thread([this] { worker(); });
}

void Engine::shutdown() {
  {
    std::lock_guard lock(mutex_);
    shutdown_ = true;
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
}

double Engine::rig_now() const {
  const std::chrono::duration<double> wall = std::chrono::steady_clock::now() - epoch_;
  return wall.count() * options_.time_scale;
}

bool Engine::interrupt_pending() const {
  std::lock_guard lock(mutex_);
  return shutdown_ || estop_ || (command_ != Command::none && command_run_ == status_.run_id);
}

void Engine::check_interrupt() {
  if (interrupt_pending()) throw Interrupted{};
}

void Engine::rig_sleep(double rig_seconds) {
  std::unique_lock lock(mutex_);
  const auto wall = std::chrono::duration<double>(std::max(0.0, rig_seconds) / options_.time_scale);
  const bool interrupted = wake_.wait_for(lock, wall, [&] {
    return shutdown_ || estop_ || (command_ != Command::none && command_run_ == status_.run_id);
  });
  if (interrupted) throw Interrupted{};
}

void Engine::set_status(const std::function<void(EngineStatus&)>& change) {
  std::lock_guard lock(mutex_);
  change(status_);
}

EngineStatus Engine::status() const {
  std::lock_guard lock(mutex_);
  EngineStatus s = status_;
  s.estopped = s.estopped || estop_;
  return s;
}

namespace {
daemon::EventRecord make_event(std::int64_t run_id, const std::string& kind, const std::string& message,
                               const std::string& data_json) {
  daemon::EventRecord e;
  e.run_id = run_id;
  e.kind = kind;
  e.message = message;
  e.data_json = data_json;
  e.at = daemon::utc_timestamp();  // the store stamps its own copy; the live stream needs one too
  return e;
}
}  // namespace

void Engine::event(std::int64_t run_id, const std::string& kind, const std::string& message,
                   const std::string& data_json) {
  auto e = make_event(run_id, kind, message, data_json);
  try {
    e.id = store_.append_event(e);
  } catch (const daemon::StoreError&) {
    // A full disk must not hide the event from live subscribers; the log shows the gap.
  }
  if (events_) events_(e);
}

namespace {
// The store's transition that takes a run to `state` (until the engine names its transitions):
// `running` is start from queued, else resume from paused or suspended.
daemon::TransitionResult transition_to(daemon::Store& store, std::int64_t run_id, RunState state,
                                       const std::string& reason, const daemon::EventRecord* e) {
  using T = daemon::RunTransition;
  switch (state) {
    case RunState::running: {
      const auto started = store.transition(run_id, T::start, reason, e);
      if (started.applied || started.found == RunState::running) return started;
      return store.transition(run_id, T::resume, reason, e);
    }
    case RunState::paused: return store.transition(run_id, T::pause, reason, e);
    case RunState::suspended: return store.transition(run_id, T::suspend, reason, e);
    case RunState::completed: return store.transition(run_id, T::complete, reason, e);
    case RunState::aborted: return store.transition(run_id, T::abort, reason, e);
    case RunState::failed: return store.transition(run_id, T::fail, reason, e);
    case RunState::queued: break;
  }
  throw std::logic_error("no transition leads to queued");
}
}  // namespace

bool Engine::change_state(std::int64_t run_id, daemon::RunState state, const std::string& reason,
                          const std::string& kind, const std::string& message, const std::string& data_json,
                          const std::function<void(EngineStatus&)>& status_change) {
  auto e = make_event(run_id, kind, message, data_json);
  // Throws before anything is published; refused (another state won the race): nothing to say.
  const auto result = transition_to(store_, run_id, state, reason, &e);
  if (!result.applied) return false;
  e.id = result.event_id;
  if (status_change) set_status(status_change);       // /v1/status agrees before the event is out
  if (events_) events_(e);
  return true;
}

std::int64_t Engine::submit(const daemon::Plan& plan, const daemon::ExpandedPlan& expanded,
                            const std::string& plan_text) {
  daemon::NewRun run;
  run.plan_name = plan.name;
  run.plan_toml = plan_text;
  run.rig_toml = gp::to_toml(rig_);
  run.sample_json = gp::to_json(rig_)["sample"].dump();
  run.software_version = gp::kSoftwareVersion;
  run.estimated_rig_time = expanded.estimate.total();
  std::int64_t index = 0;
  for (const daemon::SweepPoint& p : expanded.points) {
    daemon::PlannedPoint pp;
    pp.index = index++;
    pp.theta_i = ga::rad_to_deg(p.point.theta_i);
    pp.theta_o = ga::rad_to_deg(p.point.theta_o);
    pp.phi_o = ga::rad_to_deg(p.point.phi_o);
    pp.lit_from = std::string(ga::to_string(p.point.lit_from));
    pp.side = std::string(ga::to_string(p.point.lobe));
    pp.axes_json = json{{"sample", ga::rad_to_deg(p.axes.sample)},
                        {"detector", ga::rad_to_deg(p.axes.detector)},
                        {"detector_elevation", ga::rad_to_deg(p.axes.detector_elevation)},
                        {"sample_azimuth", ga::rad_to_deg(p.axes.sample_azimuth)}}
                       .dump();
    pp.masked = p.masked;
    pp.mask_reason = p.mask_reason;
    run.points.push_back(std::move(pp));
  }
  const std::int64_t id = store_.create_run(run);
  event(id, "state", "queued",
        json{{"state", "queued"}, {"points", expanded.points.size()}, {"masked", expanded.masked},
             {"estimated_rig_time", run.estimated_rig_time}}
            .dump());
  wake_.notify_all();
  return id;
}

std::string Engine::pause(std::int64_t run_id) {
  const auto run = store_.run(run_id);
  if (!run) return "no run " + std::to_string(run_id);
  if (run->state == RunState::queued) {
    change_state(run_id, RunState::paused, "paused by the operator before it started", "state", "paused",
                 json{{"state", "paused"}}.dump());
    return {};
  }
  if (run->state != RunState::running)
    return "run " + std::to_string(run_id) + " is " + daemon::to_string(run->state) + ", not running";
  {
    std::lock_guard lock(mutex_);
    command_ = Command::pause;
    command_run_ = run_id;
  }
  wake_.notify_all();
  return {};
}

std::string Engine::resume(std::int64_t run_id) {
  const auto run = store_.run(run_id);
  if (!run) return "no run " + std::to_string(run_id);
  bool held = false;
  {
    std::lock_guard lock(mutex_);
    held = held_.count(run_id) > 0;
  }
  if (!held && run->state != RunState::paused && run->state != RunState::suspended)
    return "run " + std::to_string(run_id) + " is " + daemon::to_string(run->state) +
           ": only a paused or suspended run can be resumed";
  try {
    change_state(run_id, RunState::running, "", "command", "resume", json{{"state", "running"}}.dump());
  } catch (const daemon::StoreError& e) {
    return std::string("cannot write to the database: ") + e.what() +
           " - free disk space or fix the database, then resume again";
  }
  {
    std::lock_guard lock(mutex_);
    held_.erase(run_id);
    estop_ = false;
    status_.estopped = false;
  }
  hardware_.release_emergency_stop();
  wake_.notify_all();
  return {};
}

std::string Engine::abort(std::int64_t run_id) {
  const auto run = store_.run(run_id);
  if (!run) return "no run " + std::to_string(run_id);
  if (daemon::is_terminal(run->state))
    return "run " + std::to_string(run_id) + " has already ended (" + daemon::to_string(run->state) + ")";
  bool active = false;
  {
    std::lock_guard lock(mutex_);
    // Only a run the worker is inside is aborted by the worker; a paused, suspended or held run
    // waits outside it and is aborted here.
    const bool waiting = run->state == RunState::paused || run->state == RunState::suspended ||
                         held_.count(run_id) > 0;
    held_.erase(run_id);
    active = !waiting && status_.run_id == run_id && status_.state != "idle";
    if (active) {
      command_ = Command::abort;
      command_run_ = run_id;
    }
  }
  if (!active) {
    change_state(run_id, RunState::aborted, "aborted by the operator", "state", "aborted",
                 json{{"state", "aborted"}}.dump());
  }
  wake_.notify_all();
  return {};
}

void Engine::emergency_stop() {
  estop_ = true;
  // From this thread, now: the worker may be inside a move or a commit.
  const auto result = hardware_.emergency_stop();
  {
    std::lock_guard lock(mutex_);
    homed_ = false;
    status_.estopped = true;
  }
  wake_.notify_all();
  event(0, "estop", result ? "emergency stop: every axis stopped"
                           : "emergency stop: " + result.error().describe() +
                                 " - check the controllers and stop them by hand");
}

void Engine::distrust(const gd::DeviceError& error) {
  for (AxisMotion& m : motion_) m.at_rest = false;  // every axis is commanded again
  // A link that went away or a controller that lost its homing may have been power-cycled: its
  // configuration and position are re-established (connect, configure, home) before it moves.
  if (error.kind == gd::ErrorKind::disconnected || error.kind == gd::ErrorKind::not_homed) {
    connected_ = false;
    homed_ = false;
  }
}

void Engine::hold(std::int64_t run_id, const std::string& reason) {
  std::lock_guard lock(mutex_);
  held_[run_id] = reason;
  status_.run_id = run_id;
  status_.state = "suspended";
  status_.reason = reason;
}

void Engine::suspend(std::int64_t run_id, RunState state, const std::string& reason) {
  try {
    change_state(run_id, state, reason, "state", std::string(daemon::to_string(state)) + ": " + reason,
                 json{{"state", daemon::to_string(state)}, {"reason", reason}}.dump(), [&](EngineStatus& s) {
                   s.state = daemon::to_string(state);
                   s.reason = reason;
                 });
  } catch (const daemon::StoreError& e) {
    // The database cannot take the state either (disk full): hold the run in memory so it is not
    // picked again, and say so; resume writes the state once the database can be written.
    hold(run_id, reason + " (the database could not record this: " + e.what() +
                     " - free disk space or fix the database, then resume)");
    event(run_id, "state", "suspended: " + reason, json{{"state", "suspended"}, {"reason", reason}}.dump());
    return;
  }
}

void Engine::worker() {
  // A run left `running` by a crash resumes first.
  while (true) {
    std::optional<std::int64_t> next;
    {
      std::unique_lock lock(mutex_);
      if (shutdown_) return;
    }
    bool blocked = false;
    std::optional<daemon::RunSummary> waiting;  // the paused or suspended run the engine waits on
    std::map<std::int64_t, std::string> held;
    {
      std::lock_guard lock(mutex_);
      held = held_;
    }
    try {
      for (const daemon::RunSummary& r :
           store_.runs_in_states({RunState::queued, RunState::running, RunState::paused, RunState::suspended})) {
        if (held.count(r.id)) {
          blocked = true;
          continue;
        }
        if (r.state == RunState::running) {
          next = r.id;
          break;
        }
        if (r.state == RunState::paused || r.state == RunState::suspended) {
          if (!blocked) waiting = r;
          blocked = true;
        }
      }
      if (!next && !blocked) {
        for (const daemon::RunSummary& r : store_.runs_in_states({RunState::queued}))
          if (r.state == RunState::queued) {
            next = r.id;
            break;
          }
      }
    } catch (const std::exception& e) {
      event(0, "fault", std::string("cannot read the runs from the database: ") + e.what());
    }
    if (!next) {
      std::unique_lock lock(mutex_);
      // A paused or suspended run is what the status shows (and why), not "idle".
      if (waiting && held_.empty()) {
        status_.state = daemon::to_string(waiting->state);
        status_.run_id = waiting->id;
        status_.reason = waiting->reason;
      } else if (held_.empty()) {
        status_.state = "idle";
      }
      wake_.wait_for(lock, std::chrono::milliseconds(200));
      continue;
    }
    try {
      run_one(*next);
    } catch (const std::exception& e) {
      // Whatever escaped the run (a store write outside a point, say) holds the run, never the
      // daemon: goniod keeps serving and says why.
      hold(*next, std::string("stopped by an unexpected error: ") + e.what() +
                      " - fix the cause (goniod's log has the details), then resume");
      event(*next, "state", "suspended", json{{"state", "suspended"}}.dump());
    }
  }
}

drivers::Status Engine::prepare_hardware(std::int64_t run_id) {
  if (!connected_) {
    set_status([](EngineStatus& s) { s.state = "connecting"; });
    if (auto st = hardware_.connect(); !st) return st;
    connected_ = true;
    event(run_id, "device", "connected to every device the rig file names");
  }
  if (!homed_) {
    set_status([](EngineStatus& s) { s.state = "homing"; });
    event(run_id, "device", "homing every axis (positions are not trusted until then)");
    auto cancelled = [this] {
      std::lock_guard lock(mutex_);
      return shutdown_ || estop_.load();
    };
    for (AxisMotion& m : motion_) m.at_rest = false;  // homing moves them
    if (auto st = hardware_.home_all(options_.home_timeout / options_.time_scale, cancelled); !st)
      return st;
    homed_ = true;
  }
  return gd::ok_status();
}

gd::Result<ga::Reading> Engine::read_detector(gd::Detector& d, int repeats, bool dark,
                                               const gp::DetectorConfig& config, int& range) {
  std::vector<double> values;
  int current = -1;
  bool overload = false;
  for (int attempt = 0; attempt < 4 * repeats && static_cast<int>(values.size()) < repeats; ++attempt) {
    check_interrupt();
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

ga::NoiseModel Engine::reduction_noise(const daemon::Plan& plan) const {
  // The dark's spread as read noise; no flicker term: flicker is in each reading's spread (the
  // reduction takes the larger of spread and model).
  ga::NoiseModel noise;
  noise.read_noise = refs_.dark_spread;
  noise.integration_time = plan.integration;
  return noise;
}

gd::Status Engine::measure_references(std::int64_t run_id, const daemon::Plan& plan) {
  if (!rig_.monitor || !hardware_.monitor())
    return error_of(gd::ErrorKind::invalid_argument,
                    "the rig file has no [monitor]: goniod measures the incident-beam reference "
                    "through the beam monitor; add [monitor] to the rig file",
                    false);
  const double now = rig_now();
  const int repeats = plan.reference_repeats();
  int range = 0;
  // Darks on the most sensitive range: a coarse range quantises the dark current to zero. The
  // dark is kept in amperes and scaled by each reading's range gain.
  if (auto st = hardware_.detector().set_range(0); !st) return st;
  auto dark = read_detector(hardware_.detector(), repeats, true, rig_.detector, range);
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
  refs_.dark_id = store_.add_reference(dr);
  refs_.dark = dark->signal / dark->gain;
  refs_.dark_spread = dark->spread / dark->gain;
  refs_.dark_repeats = static_cast<int>(dark->repeats);

  gd::Detector& monitor = *hardware_.monitor();
  int mrange = 0;
  if (auto st = monitor.set_range(0); !st) return st;
  auto mdark = read_detector(monitor, repeats, true, rig_.monitor->instrument, mrange);
  if (!mdark) return mdark.error();
  if (auto st = monitor.set_auto_range(true); !st) return st;
  auto mon = read_detector(monitor, repeats, false, rig_.monitor->instrument, mrange);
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
  rr.relative_sigma = ga::reference_relative_sigma(ref, reduction_noise(plan));
  refs_.reference_id = store_.add_reference(rr);
  refs_.reference = ref;
  refs_.measured_since = 0;
  const double net = (ref.signal - ref.dark) / ref.gain;
  event(run_id, "reference", "incident reference and dark measured",
        json{{"reference", net}, {"dark", refs_.dark}}.dump());
  if (refs_.first_reference_net == 0) {
    refs_.first_reference_net = net;
  } else {
    const double drift = net / refs_.first_reference_net - 1.0;
    if (std::abs(drift) > plan.drift_limit) {
      refs_.first_reference_net = net;  // resuming accepts the new level
      return error_of(gd::ErrorKind::device_fault,
                      "source power drifted by " + std::to_string(100.0 * drift) + " % (limit " +
                          std::to_string(100.0 * plan.drift_limit) +
                          " %): check the source, then resume (the reference is re-measured)",
                      false);
    }
  }
  return gd::ok_status();
}

gd::Status Engine::start_move(const ga::AxisAngles& target) {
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
    m.leg_started = rig_now();
    if (m.seen) m.seen = *m.seen + 1;  // the driver counts this move's first leg
  }
  return gd::ok_status();
}

double Engine::poll_period() const {
  // At least a millisecond of wall time between polls, whatever the simulated clock's speed.
  return std::max(options_.poll_interval, 0.001 * options_.time_scale);
}

double Engine::next_poll_delay() const {
  // Poll to supervise until the first moving axis's leg is due to end, then once at that moment
  // (a leg's end is seen without waiting out a poll period); after it (and for any axis whose
  // legs are not known, or that is late) at the poll interval.
  const double poll = poll_period();
  const double now = rig_now();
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

gd::Status Engine::wait_in_position(const ga::AxisAngles& target, double& position_error,
                                    std::string& readback_json) {
  const double deadline = rig_now() + options_.move_timeout;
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
        m.leg_started = rig_now();
      }
      m.seen = state->legs_started;
      if (!state->moving && state->in_position) m.legs.clear();  // arrived: no more to predict
      const auto& config = hardware_.axis_config(k);
      if (!state->homed) {
        homed_ = false;
        return error_of(gd::ErrorKind::not_homed,
                        "axis " + hardware_.describe_axis(k) + " lost its homing (controller reset?)", true);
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
    if (rig_now() > deadline)
      return error_of(gd::ErrorKind::timeout, "axes did not reach their targets in time", true);
    // Interruptible, so an abort or pause lands at once.
    rig_sleep(next_poll_delay());
  }
}

void Engine::run_one(std::int64_t run_id) {
  auto run = store_.run(run_id);
  if (!run) return;
  daemon::Plan plan;
  try {
    plan = daemon::parse_plan(run->plan_toml, run->plan_name + ".toml", rig_);
  } catch (const std::exception& e) {
    suspend(run_id, RunState::failed, std::string("stored plan no longer parses: ") + e.what());
    return;
  }
  const bool resumed = run->state == RunState::running && run->cursor > 0;
  if (run->state == RunState::queued &&
      !change_state(run_id, RunState::running, "", "state", "running", json{{"state", "running"}}.dump()))
    return;  // aborted (or paused) since it was read: it is not measured
  const auto points = store_.planned_points(run_id);
  const double started_at = rig_now();
  {
    std::lock_guard lock(mutex_);
    if (command_run_ != run_id) command_ = Command::none;  // a command for this run still applies
    status_ = EngineStatus{};
    status_.state = "running";
    status_.run_id = run_id;
    status_.points_total = static_cast<std::int64_t>(points.size());
    status_.points_done = run->cursor;
    status_.estimated_left = run->estimated_rig_time;
  }
  refs_ = References{};
  motion_.clear();  // what the last run saw of the axes is not trusted
  if (resumed) event(run_id, "state", "resuming at point " + std::to_string(run->cursor));

  try {
    if (auto st = prepare_hardware(run_id); !st) {
      check_interrupt();  // homing refused or cancelled by an emergency stop: a pause
      distrust(st.error());
      suspend(run_id, RunState::suspended, st.error().describe());
      return;
    }
    set_status([](EngineStatus& s) { s.state = "running"; s.reason.clear(); });
    // The plan's integration time, auto-range on every instrument (the driver waits out each
    // range change's settle time).
    for (gd::Detector* d : {&hardware_.detector(), hardware_.monitor()}) {
      if (!d) continue;
      gd::Status st = d->set_integration(plan.integration);
      if (st) st = d->set_auto_range(true);
      if (!st) {
        distrust(st.error());
        suspend(run_id, RunState::suspended, "detector: " + st.error().describe());
        return;
      }
    }
    if (auto st = measure_references(run_id, plan); !st) {
      distrust(st.error());
      suspend(run_id, RunState::suspended, st.error().describe());
      return;
    }
    bool retaken = resumed;
    const int reference_every = plan.reference_interval();
    double settle = 0, window = 0;
    for (const auto& a : rig_.axes) {
      settle = std::max(settle, a.settle);
      window = std::max(window, a.in_position_window);
    }
    const auto total = static_cast<std::int64_t>(points.size());
    // The point whose move was started while the previous point was being stored, and the link
    // trouble count when it started.
    std::int64_t moving_to = -1;
    std::uint64_t moving_trouble = 0;
    std::int64_t failed_early = -1;  // the point whose early start failed: a retry of that point
    for (std::int64_t idx = run->cursor; idx < total; ++idx) {
      check_interrupt();
      const daemon::PlannedPoint& p = points[static_cast<size_t>(idx)];
      daemon::SampleRecord s;
      s.run_id = run_id;
      s.point_index = idx;
      s.rig_time = rig_now();
      s.readback_json = "{}";
      s.dark_id = refs_.dark_id;
      s.reference_id = refs_.reference_id;
      if (p.masked) {
        s.flags = daemon::kFlagMasked;
        store_.commit_sample(s, idx + 1);
        continue;
      }
      if (reference_every > 0 && refs_.measured_since >= reference_every) {
        if (auto st = measure_references(run_id, plan); !st) {
          distrust(st.error());
          suspend(run_id, RunState::suspended, st.error().describe());
          return;
        }
        s.dark_id = refs_.dark_id;
        s.reference_id = refs_.reference_id;
      }
      const ga::AxisAngles target = axes_from_json(p.axes_json);
      ga::Reading reading;
      int range = 0;
      double position_error = 0;
      std::string readback;
      int retries = 0;
      bool started = moving_to == idx;
      const std::uint64_t trouble_before = started ? moving_trouble : hardware_.link_trouble();
      if (failed_early == idx) retries = 1;
      moving_to = -1;
      failed_early = -1;
      while (true) {
        gd::Status st = started ? gd::ok_status() : start_move(target);
        started = false;
        if (st) st = wait_in_position(target, position_error, readback);
        if (st) {
          rig_sleep(settle);
          auto r = read_detector(hardware_.detector(), plan.repeats, false, rig_.detector, range);
          if (r) {
            reading = *r;
            break;
          }
          st = r.error();
        }
        // Axes refuse motion after an emergency stop: that is a pause (Interrupted), not a fault.
        check_interrupt();
        distrust(st.error());
        if (!st.error().retryable || retries >= plan.retries) {
          suspend(run_id, RunState::suspended,
                  "point " + std::to_string(idx) + ": " + st.error().describe() + " after " +
                      std::to_string(retries) + " retries; fix the cause, then resume");
          return;
        }
        ++retries;
        event(run_id, "fault", "point " + std::to_string(idx) + ": " + st.error().describe() + "; retrying",
              json{{"point", idx}, {"retry", retries}}.dump());
        if (!homed_ || !connected_) {
          if (auto h = prepare_hardware(run_id); !h) {
            check_interrupt();
            suspend(run_id, RunState::suspended, h.error().describe());
            return;
          }
          set_status([](EngineStatus& x) { x.state = "running"; });
        }
      }
      // Faults the Modbus link absorbed by its own retries or a reconnect during this point.
      const std::uint64_t link_retries = hardware_.link_trouble() - trouble_before;

      // Start the next measured point's move now: this point's reduction, commit (a disk sync)
      // and events then run while the axes travel. Not when a reference is due first (it is
      // measured before that move) or a command is waiting.
      std::int64_t next = idx + 1;
      while (next < total && points[static_cast<size_t>(next)].masked) ++next;
      const bool reference_due = reference_every > 0 && refs_.measured_since + 1 >= reference_every;
      if (next < total && !reference_due && !interrupt_pending()) {
        moving_trouble = hardware_.link_trouble();
        if (start_move(axes_from_json(points[static_cast<size_t>(next)].axes_json))) moving_to = next;
        else failed_early = next;  // started again, as any retry, when the loop gets there
      }

      reading.dark = refs_.dark * reading.gain;
      reading.dark_repeats = static_cast<unsigned>(refs_.dark_repeats);
      reading.dark_spread = refs_.dark_spread * reading.gain;
      ga::ReductionInput in;
      in.scatter = reading;
      in.reference = refs_.reference;
      const ga::MeasurementPoint mp{ga::deg_to_rad(p.theta_i),
                                    ga::parse_medium(p.lit_from).value_or(ga::Medium::air),
                                    ga::deg_to_rad(p.theta_o),
                                    ga::parse_lobe(p.side).value_or(ga::Lobe::transmission),
                                    ga::deg_to_rad(p.phi_o), 0.0};
      in.geometry = ga::scatter_case(ga::directions_from_point(mp));
      in.optics = daemon::rig_optics(rig_);
      in.noise = reduction_noise(plan);
      in.noise.noise_floor = 3.0 * refs_.dark_spread / std::max(reading.gain, 1e-300);
      const auto reduced = ga::reduce(in);
      if (const auto* why = std::get_if<std::string>(&reduced)) {
        suspend(run_id, RunState::suspended, "point " + std::to_string(idx) + ": reduction refused: " + *why);
        return;
      }
      const ga::Reduced& r = std::get<ga::Reduced>(reduced);
      s.rig_time = rig_now();
      s.raw_signal = reading.signal;
      s.raw_std = reading.spread;
      s.repeats = static_cast<int>(reading.repeats);
      s.range = range;
      s.gain = reading.gain;
      s.bsdf = r.bsdf;
      s.bsdf_sigma = r.u_bsdf;
      s.cos_corrected = r.cc_bsdf;
      s.readback_json = readback;
      s.retries = retries + static_cast<int>(std::min<std::uint64_t>(link_retries, 1000));
      s.position_error = ga::rad_to_deg(position_error);
      if (r.flags & ga::reduction_flag::overload) s.flags |= daemon::kFlagOverload;
      if (r.flags & ga::reduction_flag::below_noise_floor) s.flags |= daemon::kFlagBelowFloor;
      if (s.retries > 0) s.flags |= daemon::kFlagFaulted;
      if (retaken) s.flags |= daemon::kFlagRetaken;
      retaken = false;
      if (position_error > window) s.flags |= daemon::kFlagPositionError;

      const double spent = rig_now() - started_at;
      const std::int64_t done = idx + 1;
      const double per_point = spent / static_cast<double>(done - run->cursor);
      const double left = per_point * static_cast<double>(total - done);
      daemon::EventRecord stored;
      stored.run_id = run_id;
      stored.kind = "point";
      stored.message = "point " + std::to_string(idx) + " stored";
      stored.data_json = json{{"point", idx}, {"done", done}, {"total", total}, {"bsdf", r.bsdf},
                              {"sigma", r.u_bsdf}, {"flags", s.flags}, {"retries", s.retries},
                              {"rig_time", spent}, {"estimated_left", left}}
                             .dump();
      stored.at = daemon::utc_timestamp();
      // The sample, the cursor and the point's event: one transaction, one disk sync.
      stored.id = store_.commit_sample(s, done, &stored);
      ++refs_.measured_since;
      set_status([&](EngineStatus& x) {
        x.points_done = done;
        x.last_point = idx;
        x.last_bsdf = r.bsdf;
        x.rig_time = spent;
        x.estimated_left = left;
      });
      if (events_) events_(stored);
    }
    change_state(run_id, RunState::completed, "", "state", "completed",
                 json{{"state", "completed"}, {"rig_time", rig_now() - started_at}}.dump(),
                 [](EngineStatus& x) { x.state = "idle"; x.estimated_left = 0; });
  } catch (const Interrupted&) {
    Command command;
    bool stopping;
    {
      std::lock_guard lock(mutex_);
      command = command_;
      command_ = Command::none;
      stopping = shutdown_;
    }
    if (estop_) {
      suspend(run_id, RunState::paused,
              "emergency stop: every axis was stopped; resume re-homes the axes and re-takes the point");
    } else if (command == Command::abort) {
      for (size_t k = 0; k < hardware_.axis_count(); ++k) (void)hardware_.axis(k).stop();
      change_state(run_id, RunState::aborted, "aborted by the operator", "state", "aborted",
                   json{{"state", "aborted"}}.dump(), [](EngineStatus& x) { x.state = "idle"; });
    } else if (command == Command::pause) {
      suspend(run_id, RunState::paused, "paused by the operator; resume to continue at the next point");
    } else if (stopping) {
      event(run_id, "state", "goniod stopping: the run resumes at its next point when goniod restarts");
    }
  } catch (const daemon::StoreError& e) {
    suspend(run_id, RunState::suspended,
            std::string("cannot store: ") + e.what() +
                (e.retryable() ? " - free disk space or fix the database, then resume" : ""));
  }
}

}  // namespace gonio::goniod
