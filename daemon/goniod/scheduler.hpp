// The run scheduler: the queue of stored runs, the one worker thread that runs them one at a time,
// and the operator's commands. Every change of a run's state is a transition of the one table
// (daemon/store run_state.hpp), made as one compare-and-set in the store together with the event
// announcing it; a command in the wrong state is refused with the state it found. The worker
// waits on a condition (a submission, a resume, an abort, shutdown), never by re-reading the store.
#pragma once

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>

#include "acquisition.hpp"
#include "events.hpp"
#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/run_state.hpp"
#include "gonio/daemon/store.hpp"
#include "hardware.hpp"
#include "references.hpp"
#include "run.hpp"
#include "run_control.hpp"

namespace gonio::goniod {

struct SchedulerOptions {
  double time_scale = 1.0;  // rig seconds per wall second: 1 on hardware, gonio-sim's --time-scale
  AcquisitionOptions acquisition;
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// What GET /v1/status shows. Rig time is the engine's clock scaled by time_scale.
struct RigStatus {
  Activity activity = Activity::idle;
  std::int64_t run_id = 0;
  RunProgress progress;
  std::string reason;  // why paused or suspended, and what to do
  bool estopped = false;
};

// A command's answer: accepted, or refused with the state found (or no such run).
struct CommandResult {
  bool accepted = false;
  bool not_found = false;
  std::optional<daemon::RunState> found;
  std::string message;  // the refusal, for a 404 / 409 answer
};

struct EstopOutcome {
  EstopReport report;
  std::int64_t run_id = 0;          // the run that was measuring, 0 when none
  std::optional<daemon::RunState> run_state;  // its state after the stop
};

class Scheduler {
 public:
  Scheduler(const protocol::Rig& rig, Hardware& hardware, daemon::Store& store, EventLog& events,
            SchedulerOptions options);
  ~Scheduler();
  Scheduler(const Scheduler&) = delete;
  Scheduler& operator=(const Scheduler&) = delete;

  // Starts the worker. A run found `running` in the store (goniod was killed) resumes at its
  // cursor after re-homing; paused and suspended runs wait for resume.
  void start();
  // Stops the worker after the point in flight is stored (or abandoned before its commit); the
  // run stays `running` in the store so the next start resumes it.
  void shutdown();

  // Creates the run (queued; its points and plan stored in one transaction) and wakes the worker.
  std::int64_t submit(const daemon::Plan& plan, const daemon::ExpandedPlan& expanded, const std::string& plan_text);

  CommandResult pause(std::int64_t run_id);
  CommandResult resume(std::int64_t run_id);  // also releases an emergency stop; the axes are re-homed
  CommandResult abort(std::int64_t run_id);
  // Stops every axis at once from the calling thread (never queued behind the worker, a lock of
  // its or an HTTP worker), then pauses the measuring run. Positions are not trusted afterwards:
  // the next resume re-homes.
  EstopOutcome emergency_stop();

  RigStatus status() const;
  double poll_period() const { return acquisition_.poll_period(); }

 private:
  void worker();
  // The next run to take: one left running (goniod stopped inside it) first; else the oldest
  // queued one, unless a paused or suspended run (or one held in memory) waits for the operator.
  std::optional<daemon::RunSummary> next_run(std::optional<daemon::RunSummary>& waiting);
  void run_one(std::int64_t run_id);
  void finish(std::int64_t run_id, const RunEnd& end);
  // One transition with its state event; throws StoreError.
  daemon::TransitionResult transition(std::int64_t run_id, daemon::RunTransition t, const std::string& reason,
                                      const std::string& message);
  // Suspends (or fails) the run; when the store cannot take it (disk full) the run is held in
  // memory, so it is not taken again, and the reason says the database could not be written.
  void suspend(std::int64_t run_id, daemon::RunTransition t, const std::string& reason);
  void hold(std::int64_t run_id, const std::string& reason);
  void set_activity(Activity a, std::int64_t run_id = -1, const std::string* reason = nullptr);
  CommandResult refused(std::int64_t run_id, const daemon::TransitionResult& r, daemon::RunTransition t) const;

  const protocol::Rig& rig_;
  Hardware& hardware_;
  daemon::Store& store_;
  EventLog& events_;
  SchedulerOptions options_;
  RunControl control_;
  PointAcquisition acquisition_;
  References references_;
  RunExecution execution_;

  mutable std::mutex mutex_;
  std::condition_variable wake_;
  bool work_ = false;  // something changed since the worker last looked (guarded by mutex_)
  bool stop_worker_ = false;
  RigStatus status_;
  std::map<std::int64_t, std::string> held_;  // runs suspended in memory only (store unwritable)
  std::atomic<bool> rehome_{false};           // an emergency stop: positions are not trusted
  std::thread thread_;
};

}  // namespace gonio::goniod
