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
  // Rig time 0 on steady_clock (CLOCK_MONOTONIC, one clock for every process on the machine):
  // another process reads this clock as (its steady_clock now - start) * time_scale.
  std::chrono::steady_clock::time_point start() const { return start_; }

  // Rig seconds since the simulator started.
  double now() const {
    const std::chrono::duration<double> wall = std::chrono::steady_clock::now() - start_;
    return wall.count() * scale_;
  }

  // Blocks for the wall time that `rig_seconds` of rig time takes. The kernel wakes a sleeper
  // some tens of microseconds late, which at a time scale of 100 is milliseconds of rig time per
  // reply: the last stretch is spun (yielding), so the simulated latency is the one asked for.
  void sleep_for(double rig_seconds) const {
    if (rig_seconds <= 0) return;
    using namespace std::chrono;
    const auto until = steady_clock::now() + duration_cast<steady_clock::duration>(duration<double>(rig_seconds / scale_));
    constexpr auto kSpin = microseconds(100);
    if (until - steady_clock::now() > kSpin) std::this_thread::sleep_until(until - kSpin);
    while (steady_clock::now() < until) std::this_thread::yield();
  }

 private:
  double scale_;
  std::chrono::steady_clock::time_point start_;
};

}  // namespace gonio::sim
