#include "run_control.hpp"

#include <algorithm>

namespace gonio::goniod {

RunControl::RunControl(double time_scale) : time_scale_(time_scale), epoch_(std::chrono::steady_clock::now()) {}

double RunControl::rig_now() const {
  const std::chrono::duration<double> wall = std::chrono::steady_clock::now() - epoch_;
  return wall.count() * time_scale_;
}

void RunControl::enter(std::int64_t run_id) {
  std::lock_guard lock(mutex_);
  run_ = run_id;
  // A command for this run that came before the worker got to it still applies; one for another
  // run is stale.
  if (command_run_ != run_id) {
    command_ = Stop::none;
    command_run_ = 0;
  }
}

void RunControl::leave() {
  std::lock_guard lock(mutex_);
  if (command_run_ == run_) {
    command_ = Stop::none;
    command_run_ = 0;
  }
  run_ = 0;
}

std::int64_t RunControl::current() const {
  std::lock_guard lock(mutex_);
  return run_;
}

void RunControl::interrupt(Stop why, std::int64_t run_id) {
  {
    std::lock_guard lock(mutex_);
    switch (why) {
      case Stop::none: return;
      case Stop::estop: estop_ = true; break;
      case Stop::shutdown: shutdown_ = true; break;
      case Stop::pause:
      case Stop::abort:
        // An abort outranks a pause of the same run.
        if (command_run_ != run_id || command_ != Stop::abort) {
          command_ = why;
          command_run_ = run_id;
        }
        break;
    }
  }
  changed_.notify_all();
}

void RunControl::clear_estop() {
  std::lock_guard lock(mutex_);
  estop_ = false;
}

bool RunControl::estopped() const {
  std::lock_guard lock(mutex_);
  return estop_;
}

bool RunControl::shutting_down() const {
  std::lock_guard lock(mutex_);
  return shutdown_;
}

RunControl::Stop RunControl::pending_locked() const {
  if (estop_) return Stop::estop;
  if (command_ != Stop::none && command_run_ == run_ && run_ != 0) return command_;
  if (shutdown_) return Stop::shutdown;
  return Stop::none;
}

RunControl::Stop RunControl::pending() const {
  std::lock_guard lock(mutex_);
  return pending_locked();
}

void RunControl::check() const {
  if (const Stop why = pending(); why != Stop::none) throw Interrupted{why};
}

void RunControl::sleep(double rig_seconds) const {
  std::unique_lock lock(mutex_);
  const auto wall = std::chrono::duration<double>(std::max(0.0, rig_seconds) / time_scale_);
  changed_.wait_for(lock, wall, [&] { return pending_locked() != Stop::none; });
  if (const Stop why = pending_locked(); why != Stop::none) throw Interrupted{why};
}

}  // namespace gonio::goniod
