// What a run on the worker thread shares with the threads that command it: the rig clock, and the
// interrupts (pause, abort, emergency stop, shutdown) that end its waits. The run checks between
// steps and every wait is interruptible, so a command lands within one request to a device.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <mutex>

namespace gonio::goniod {

class RunControl {
 public:
  enum class Stop { none, pause, abort, estop, shutdown };
  struct Interrupted {
    Stop why = Stop::none;
  };

  explicit RunControl(double time_scale);

  double time_scale() const { return time_scale_; }
  double rig_now() const;  // rig seconds since goniod started

  // The run the worker is inside (0: none). A pause or abort of another run does not interrupt it.
  void enter(std::int64_t run_id);
  void leave();
  std::int64_t current() const;

  // From any thread. pause and abort name their run; estop and shutdown stop whatever runs, and
  // an estop holds until clear_estop() (the operator's resume).
  void interrupt(Stop why, std::int64_t run_id = 0);
  void clear_estop();
  bool estopped() const;
  bool shutting_down() const;

  Stop pending() const;                 // what would interrupt the current run now
  void check() const;                   // throws Interrupted when pending() != none
  void sleep(double rig_seconds) const;  // waits rig time; throws Interrupted when interrupted

 private:
  Stop pending_locked() const;

  const double time_scale_;
  const std::chrono::steady_clock::time_point epoch_;
  mutable std::mutex mutex_;
  mutable std::condition_variable changed_;
  std::int64_t run_ = 0;
  Stop command_ = Stop::none;  // pause or abort of command_run_
  std::int64_t command_run_ = 0;
  bool estop_ = false, shutdown_ = false;
};

}  // namespace gonio::goniod
