// The rig's virtual clock: rig time runs time_scale times faster than wall time, so an hour's
// sweep runs in seconds and its rig time is still measured. Thread-safe.
#pragma once

#include <chrono>
#include <thread>

namespace gonio::sim {

class VirtualClock {
 public:
  explicit VirtualClock(double time_scale = 1.0)
      : scale_(time_scale), start_(std::chrono::steady_clock::now()) {}

  double time_scale() const { return scale_; }

  // Rig seconds since the simulator started.
  double now() const {
    const std::chrono::duration<double> wall = std::chrono::steady_clock::now() - start_;
    return wall.count() * scale_;
  }

  // Blocks for the wall time that `rig_seconds` of rig time takes.
  void sleep_for(double rig_seconds) const {
    if (rig_seconds <= 0) return;
    std::this_thread::sleep_for(std::chrono::duration<double>(rig_seconds / scale_));
  }

 private:
  double scale_;
  std::chrono::steady_clock::time_point start_;
};

}  // namespace gonio::sim
