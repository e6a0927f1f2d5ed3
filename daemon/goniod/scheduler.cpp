#include "scheduler.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <stdexcept>

#include "gonio/analysis/geometry.hpp"
#include "gonio/protocol/version.hpp"

namespace gonio::goniod {
namespace {

namespace ga = gonio::analysis;
namespace gp = gonio::protocol;
using daemon::RunState;
using daemon::RunTransition;
using nlohmann::json;

std::string states_text(const std::vector<RunState>& states) {
  std::string out;
  for (std::size_t k = 0; k < states.size(); ++k) {
    if (k > 0) out += k + 1 == states.size() ? " or " : ", ";
    out += daemon::to_string(states[k]);
  }
  return out;
}

}  // namespace

std::optional<std::string> SchedulerOptions::validate() const {
  if (!(time_scale > 0 && time_scale <= 1e4)) return "time scale must be in (0, 10000]";
  if (!(acquisition.poll_interval > 0)) return "poll interval must be > 0";
  if (!(acquisition.supervise_interval >= acquisition.poll_interval))
    return "supervise interval must be at least the poll interval";
  if (!(acquisition.move_timeout > 0) || !(acquisition.home_timeout > 0)) return "timeouts must be > 0";
  return std::nullopt;
}

Scheduler::Scheduler(const gp::Rig& rig, Hardware& hardware, daemon::Store& store, EventLog& events,
                     SchedulerOptions options)
    : rig_(rig),
      hardware_(hardware),
      store_(store),
      events_(events),
      options_(options),
      control_(options.time_scale),
      acquisition_(
          rig, hardware, control_, options.acquisition, [this](Activity a) { set_activity(a); },
          [this](std::int64_t run_id, const std::string& message) { events_.append(run_id, "device", message); }),
      references_(rig, hardware, acquisition_, control_, store, events),
      execution_(rig, hardware, store, events, control_, acquisition_, references_, [this](const RunProgress& p) {
        std::lock_guard lock(mutex_);
        status_.progress = p;
      }) {
  if (const auto why = options_.validate()) throw std::invalid_argument("scheduler options: " + *why);
}

Scheduler::~Scheduler() { shutdown(); }

void Scheduler::start() {
  if (thread_.joinable()) return;
  thread_ = std::thread([this] { worker(); });
}

void Scheduler::shutdown() {
  control_.interrupt(RunControl::Stop::shutdown);
  {
    std::lock_guard lock(mutex_);
    stop_worker_ = true;
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
}

void Scheduler::set_activity(Activity a, std::int64_t run_id, const std::string* reason) {
  std::lock_guard lock(mutex_);
  status_.activity = a;
  if (run_id >= 0) status_.run_id = run_id;
  if (reason) status_.reason = *reason;
}

RigStatus Scheduler::status() const {
  std::lock_guard lock(mutex_);
  RigStatus s = status_;
  s.estopped = control_.estopped();
  return s;
}

daemon::TransitionResult Scheduler::transition(std::int64_t run_id, RunTransition t, const std::string& reason,
                                               const std::string& message) {
  const auto& rule = daemon::rule_of(t);
  json data{{"state", daemon::to_string(rule.to)}, {"transition", daemon::to_string(t)}};
  if (!reason.empty()) data["reason"] = reason;
  daemon::EventRecord e = EventLog::make(run_id, "state", message, data.dump());
  daemon::TransitionResult result;
  events_.write_with(e, [&](const daemon::EventRecord* event) {
    result = store_.transition(run_id, t, reason, event);
    return result.applied ? result.event_id : std::int64_t{0};
  });
  return result;
}

CommandResult Scheduler::refused(std::int64_t run_id, const daemon::TransitionResult& r, RunTransition t) const {
  CommandResult out;
  out.found = r.found;
  out.message = "run " + std::to_string(run_id) + " is " + daemon::to_string(r.found) + ": " + daemon::to_string(t) +
                " applies only to a " + states_text(daemon::rule_of(t).from) + " run";
  return out;
}

std::int64_t Scheduler::submit(const daemon::Plan& plan, const daemon::ExpandedPlan& expanded,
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
  events_.append(id, "state", "queued",
                 json{{"state", "queued"}, {"points", expanded.points.size()}, {"masked", expanded.masked},
                      {"estimated_rig_time", run.estimated_rig_time}}
                     .dump());
  {
    std::lock_guard lock(mutex_);
    work_ = true;
  }
  wake_.notify_all();
  return id;
}

CommandResult Scheduler::pause(std::int64_t run_id) {
  if (!store_.run_summary(run_id)) return CommandResult{false, true, std::nullopt, "no run " + std::to_string(run_id)};
  const auto r = transition(run_id, RunTransition::pause, "paused by the operator; resume to continue at the next point",
                            "paused");
  if (!r.applied)
    return refused(run_id, r, RunTransition::pause);
  // A run being measured stops at once; the point in flight is measured again on resume.
  if (r.found == RunState::running) control_.interrupt(RunControl::Stop::pause, run_id);
  return CommandResult{true, false, r.found, {}};
}

CommandResult Scheduler::resume(std::int64_t run_id) {
  const auto run = store_.run_summary(run_id);
  if (!run) return CommandResult{false, true, std::nullopt, "no run " + std::to_string(run_id)};
  bool was_held = false;
  {
    std::lock_guard lock(mutex_);
    was_held = held_.erase(run_id) > 0;
  }
  daemon::TransitionResult r;
  r.found = run->state;
  // A run held in memory (its suspension could not be written) is still `running` in the store:
  // releasing it is enough.
  if (!(was_held && run->state == RunState::running)) {
    try {
      r = transition(run_id, RunTransition::resume, "", "resume");
    } catch (const daemon::StoreError& e) {
      if (was_held) hold(run_id, run->reason);
      return CommandResult{false, false, run->state,
                           std::string("cannot write to the database: ") + e.what() +
                               " - free disk space or fix the database, then resume again"};
    }
    if (!r.applied) return refused(run_id, r, RunTransition::resume);
  }
  // The operator's resume releases an emergency stop; the axes are homed again before they move.
  control_.clear_estop();
  hardware_.release_emergency_stop();
  {
    std::lock_guard lock(mutex_);
    work_ = true;
  }
  wake_.notify_all();
  return CommandResult{true, false, r.found, {}};
}

CommandResult Scheduler::abort(std::int64_t run_id) {
  if (!store_.run_summary(run_id)) return CommandResult{false, true, std::nullopt, "no run " + std::to_string(run_id)};
  const auto r = transition(run_id, RunTransition::abort, "aborted by the operator", "aborted");
  if (!r.applied) return refused(run_id, r, RunTransition::abort);
  if (r.found == RunState::running) control_.interrupt(RunControl::Stop::abort, run_id);
  {
    std::lock_guard lock(mutex_);
    held_.erase(run_id);
    work_ = true;  // an aborted paused run no longer blocks the queue
  }
  wake_.notify_all();
  return CommandResult{true, false, r.found, {}};
}

EstopOutcome Scheduler::emergency_stop() {
  EstopOutcome out;
  // The axes first, from this thread: nothing the worker does (a move, a poll, a commit) is waited for.
  control_.interrupt(RunControl::Stop::estop);
  rehome_ = true;
  out.report = hardware_.emergency_stop();
  out.run_id = control_.current();
  if (out.run_id != 0) {
    try {
      const auto r = transition(out.run_id, RunTransition::pause,
                                "emergency stop: every axis was stopped; resume re-homes the axes and re-takes the point",
                                "paused by the emergency stop");
      out.run_state = r.applied ? daemon::rule_of(RunTransition::pause).to : r.found;
    } catch (const daemon::StoreError&) {
      // The worker holds the run in memory when it sees the stop; the stop itself is done.
    }
  }
  json axes = json::array();
  for (const auto& a : out.report.axes)
    axes.push_back(json{{"axis", a.axis}, {"confirmed", a.confirmed}, {"error", a.error}, {"seconds", a.seconds}});
  events_.append(out.run_id, "estop", "emergency stop: " + out.report.summary(),
                 json{{"confirmed", out.report.all_confirmed()}, {"axes", axes}}.dump());
  return out;
}

std::optional<daemon::RunSummary> Scheduler::next_run(std::optional<daemon::RunSummary>& waiting) {
  std::map<std::int64_t, std::string> held;
  {
    std::lock_guard lock(mutex_);
    held = held_;
  }
  bool blocked = !held.empty();
  for (const auto& r : store_.runs_in_states({RunState::running, RunState::paused, RunState::suspended})) {
    if (held.count(r.id)) continue;
    if (r.state == RunState::running) return r;
    if (!waiting) waiting = r;
    blocked = true;
  }
  if (blocked) return std::nullopt;
  for (const auto& r : store_.runs_in_states({RunState::queued})) return r;
  return std::nullopt;
}

void Scheduler::worker() {
  while (true) {
    {
      std::lock_guard lock(mutex_);
      if (stop_worker_) return;
      work_ = false;
    }
    std::optional<daemon::RunSummary> next, waiting;
    bool store_failed = false;
    try {
      next = next_run(waiting);
    } catch (const std::exception& e) {
      store_failed = true;
      events_.append(0, "fault", std::string("cannot read the runs from the database: ") + e.what());
    }
    if (!next) {
      std::unique_lock lock(mutex_);
      // A paused or suspended run is what the status shows (and why), not "idle".
      if (waiting && held_.empty()) {
        status_.activity = waiting->state == RunState::paused ? Activity::paused : Activity::suspended;
        status_.run_id = waiting->id;
        status_.reason = waiting->reason;
      } else if (held_.empty()) {
        status_.activity = Activity::idle;
      }
      // Woken by a submission, a resume, an abort or shutdown; a store that could not be read is
      // tried again after a while.
      if (store_failed) wake_.wait_for(lock, std::chrono::seconds(1), [&] { return work_ || stop_worker_; });
      else wake_.wait(lock, [&] { return work_ || stop_worker_; });
      continue;
    }
    try {
      run_one(next->id);
    } catch (const std::exception& e) {
      // Whatever escaped the run (a store write outside a point, say) holds the run, never the
      // daemon: goniod keeps serving and says why.
      hold(next->id, std::string("stopped by an unexpected error: ") + e.what() +
                         " - fix the cause (goniod's log has the details), then resume");
      events_.append(next->id, "state", "suspended", json{{"state", "suspended"}}.dump());
    }
    control_.leave();
  }
}

void Scheduler::run_one(std::int64_t run_id) {
  auto run = store_.run(run_id);
  if (!run) return;
  daemon::Plan plan;
  try {
    plan = daemon::parse_plan(run->plan_toml, run->plan_name + ".toml", rig_);
  } catch (const std::exception& e) {
    suspend(run_id, RunTransition::fail, std::string("stored plan no longer parses: ") + e.what());
    return;
  }
  const bool resumed = run->state == RunState::running && run->cursor > 0;
  control_.enter(run_id);
  if (run->state == RunState::queued) {
    // The compare-and-set decides a race with an abort or pause: the loser measures nothing.
    if (!transition(run_id, RunTransition::start, "", "running").applied) return;
  }
  if (rehome_.exchange(false)) acquisition_.lose_homing();
  {
    std::lock_guard lock(mutex_);
    status_ = RigStatus{};
    status_.activity = Activity::running;
    status_.run_id = run_id;
  }
  if (resumed) events_.append(run_id, "state", "resuming at point " + std::to_string(run->cursor));
  RunEnd end;
  try {
    end = execution_.execute(*run, plan, resumed);
  } catch (const daemon::StoreError& e) {
    suspend(run_id, RunTransition::suspend,
            std::string("cannot store: ") + e.what() +
                (e.retryable() ? " - free disk space or fix the database, then resume" : ""));
    return;
  }
  finish(run_id, end);
}

void Scheduler::finish(std::int64_t run_id, const RunEnd& end) {
  using Kind = RunEnd::Kind;
  using Stop = RunControl::Stop;
  const auto idle = [this] { set_activity(Activity::idle); };
  switch (end.kind) {
    case Kind::completed:
      try {
        const auto r = transition(run_id, RunTransition::complete, "", "completed");
        (void)r;  // not applied: an abort or pause came after the last commit; it stands
      } catch (const daemon::StoreError& e) {
        hold(run_id, std::string("measured every point, but the database could not record the end: ") + e.what());
        return;
      }
      idle();
      return;
    case Kind::suspend:
      suspend(run_id, RunTransition::suspend, end.reason);
      return;
    case Kind::state_changed:
    case Kind::interrupted: {
      if (end.why == Stop::shutdown) {
        events_.append(run_id, "state", "goniod stopping: the run resumes at its next point when goniod restarts");
        return;
      }
      if (end.why == Stop::estop) {
        acquisition_.lose_homing();
        // The stop's own thread paused the run; if the run started after it looked, pause it here.
        try {
          (void)transition(run_id, RunTransition::pause,
                           "emergency stop: every axis was stopped; resume re-homes the axes and re-takes the point",
                           "paused by the emergency stop");
        } catch (const daemon::StoreError& e) {
          hold(run_id, std::string("emergency stop (the database could not record the pause: ") + e.what() + ")");
          return;
        }
      }
      const auto run = store_.run(run_id);
      if (run && run->state == RunState::aborted) acquisition_.stop_all();  // decelerate what still moves
      if (run) {
        const std::string reason = run->reason;
        const Activity a = run->state == RunState::paused ? Activity::paused
                           : run->state == RunState::suspended ? Activity::suspended
                                                                : Activity::idle;
        set_activity(a, run_id, &reason);
      }
      return;
    }
  }
}

void Scheduler::hold(std::int64_t run_id, const std::string& reason) {
  std::lock_guard lock(mutex_);
  held_[run_id] = reason;
  status_.run_id = run_id;
  status_.activity = Activity::suspended;
  status_.reason = reason;
}

void Scheduler::suspend(std::int64_t run_id, RunTransition t, const std::string& reason) {
  try {
    const auto r = transition(run_id, t, reason, std::string(daemon::to_string(daemon::rule_of(t).to)) + ": " + reason);
    if (r.applied) {
      const Activity a = t == RunTransition::fail ? Activity::idle : Activity::suspended;
      set_activity(a, run_id, &reason);
    }
    // Not applied: the operator paused or aborted it meanwhile; that state stands.
  } catch (const daemon::StoreError& e) {
    // The database cannot take the state either (disk full): hold the run in memory so it is not
    // picked again, and say so; resume writes the state once the database can be written.
    hold(run_id, reason + " (the database could not record this: " + e.what() +
                     " - free disk space or fix the database, then resume)");
    events_.append(run_id, "state", "suspended: " + reason, json{{"state", "suspended"}, {"reason", reason}}.dump());
  }
}

}  // namespace gonio::goniod
