// The run engine: turns a stored, checked run into motion, readings and committed samples, one
// point at a time, on one worker thread. Commands (pause, resume, abort, emergency stop) arrive
// from the API threads and take effect between steps, or at once for the emergency stop.
// Every sample commits with the run's cursor, so a restart resumes at the first missing point.
#pragma once

#include <atomic>
#include <cmath>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "gonio/analysis/reduction.hpp"
#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/store.hpp"
#include "hardware.hpp"

namespace gonio::goniod {

struct EngineOptions {
  double time_scale = 1.0;      // rig seconds per wall second: 1 on hardware, gonio-sim's --time-scale
  double poll_interval = 0.01;  // rig seconds between axis polls near a leg's predicted end
  // Rig seconds between polls while every moving axis is predicted to be mid-leg: a stall or a
  // limit trip is seen within this; the emergency stop does not wait for a poll.
  double supervise_interval = 0.1;
  double move_timeout = 120.0;  // rig seconds a single move may take before it counts as stalled
  double home_timeout = 300.0;  // rig seconds for homing every axis
  std::string validate() const;
};

// What the API and the event stream show. Rig time is the engine's clock scaled by time_scale.
struct EngineStatus {
  std::string state = "idle";  // idle | connecting | homing | running | paused | suspended
  std::int64_t run_id = 0;
  std::int64_t points_done = 0, points_total = 0;
  double rig_time = 0;       // seconds of rig time spent on the current run
  double estimated_left = 0; // seconds of rig time, from the planner's model
  double last_bsdf = 0;      // 1/sr, of the last stored sample
  std::int64_t last_point = -1;
  std::string reason;        // why paused or suspended, and what to do
  bool estopped = false;
};

// An event for the store's log and the live stream.
using EventSink = std::function<void(const daemon::EventRecord&)>;

class Engine {
 public:
  Engine(const protocol::Rig& rig, Hardware& hardware, daemon::Store& store, EventSink events,
         EngineOptions options);
  ~Engine();
  Engine(const Engine&) = delete;
  Engine& operator=(const Engine&) = delete;

  // Starts the worker. A run found `running` in the store (goniod was killed) resumes at its
  // cursor after re-homing; paused and suspended runs wait for resume.
  void start();
  // Stops the worker after the point in flight is stored (or abandoned before its commit); the
  // run stays `running` in the store so the next start resumes it.
  void shutdown();

  // Creates the run (points and plan stored in one transaction) and queues it.
  std::int64_t submit(const daemon::Plan& plan, const daemon::ExpandedPlan& expanded,
                      const std::string& plan_text);

  // Each returns an empty string when accepted, else why not (for a 409 answer).
  std::string pause(std::int64_t run_id);
  std::string resume(std::int64_t run_id);
  std::string abort(std::int64_t run_id);
  // Stops every axis at once (CONTROL = 5 on each), from the calling thread, then pauses the run.
  // Positions are not trusted afterwards: the next resume re-homes.
  void emergency_stop();

  EngineStatus status() const;
  // Rig seconds between the polls near a leg's end: the estimate's poll lag (EstimateOptions).
  double poll_period() const;

 private:
  enum class Command { none, pause, abort };
  struct Interrupted {};  // thrown inside a point when a pause, abort, estop or shutdown arrives

  void worker();
  void run_one(std::int64_t run_id);
  void suspend(std::int64_t run_id, daemon::RunState state, const std::string& reason);
  void set_status(const std::function<void(EngineStatus&)>& change);
  void event(std::int64_t run_id, const std::string& kind, const std::string& message,
             const std::string& data_json = "{}");
  // The run's new state and the event announcing it, in one transaction; throws StoreError.
  // False when the store refused it (the run had left the states it may come from).
  bool change_state(std::int64_t run_id, daemon::RunState state, const std::string& reason,
                    const std::string& kind, const std::string& message, const std::string& data_json,
                    const std::function<void(EngineStatus&)>& status_change = {});

  double rig_now() const;               // rig seconds since the engine started
  void rig_sleep(double rig_seconds);   // interruptible; throws Interrupted
  void check_interrupt();               // throws Interrupted

  drivers::Status prepare_hardware(std::int64_t run_id);
  // A move is started (every axis commanded) and then waited for, so the previous point's commit
  // can run while the axes travel to the next one.
  drivers::Status start_move(const analysis::AxisAngles& target);
  drivers::Status wait_in_position(const analysis::AxisAngles& target, double& position_error,
                                   std::string& readback_json);
  bool interrupt_pending() const;
  void distrust(const drivers::DeviceError& error);  // after this error: reconnect and re-home  // check_interrupt without the throw
  // Suspends in memory when the store cannot take the state (disk full): the run is held until
  // resumed, and the reason says the database could not be written.
  void hold(std::int64_t run_id, const std::string& reason);
  // Mean, spread and range of `repeats` readings on one range (a range change restarts them).
  drivers::Result<analysis::Reading> read_detector(drivers::Detector& d, int repeats, bool dark,
                                                   const protocol::DetectorConfig& config,
                                                   int& range);
  // Dark and incident-beam reference through the beam monitor; stores both and checks drift.
  drivers::Status measure_references(std::int64_t run_id, const daemon::Plan& plan);
  analysis::NoiseModel reduction_noise(const daemon::Plan& plan) const;  // of every reading

  // The references in force for the current run.
  struct References {
    std::int64_t dark_id = 0, reference_id = 0;
    double dark = 0, dark_spread = 0;
    int dark_repeats = 1;
    analysis::Reading reference;
    double first_reference_net = 0;  // for the drift check
    int measured_since = 0;          // points since the last reference
  } refs_;

  const protocol::Rig& rig_;
  Hardware& hardware_;
  daemon::Store& store_;
  EventSink events_;
  EngineOptions options_;
  std::chrono::steady_clock::time_point epoch_;

  mutable std::mutex mutex_;
  std::condition_variable wake_;
  EngineStatus status_;
  Command command_ = Command::none;
  std::int64_t command_run_ = 0;
  bool shutdown_ = false;
  std::atomic<bool> estop_{false};
  bool connected_ = false;
  // Since start, the last controller fault or emergency stop (cleared by the API's thread too).
  std::atomic<bool> homed_{false};
  // The move under way, axis by axis, to time the polls by its trapezoids (worker thread only).
  struct AxisMotion {
    std::vector<double> legs;             // seconds of each leg (plan.hpp axis_leg_times)
    std::size_t leg = 0;                  // the leg under way
    double leg_started = 0;               // rig time it was commanded
    std::optional<std::uint32_t> seen;    // the driver's legs_started at the last poll
    double position = std::nan("");       // last polled position, radians (NaN: not known)
    bool at_rest = false;  // in position at the end of the last move, and nothing since doubts it
  };
  std::vector<AxisMotion> motion_;
  double next_poll_delay() const;  // rig seconds to the next poll of the move under way
  std::map<std::int64_t, std::string> held_;  // runs suspended in memory only (store unwritable)
  std::thread thread_;
};

}  // namespace gonio::goniod
