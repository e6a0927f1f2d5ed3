// The references of a run: the arm detector's dark (on its most sensitive range) and the
// incident-beam reference through the beam monitor (with the monitor's own dark), measured at the
// start and whenever the plan's interval comes due, stored, and checked for source drift.
#pragma once

#include <cstdint>

#include "acquisition.hpp"
#include "gonio/analysis/reduction.hpp"
#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/store.hpp"
#include "hardware.hpp"

namespace gonio::goniod {

class EventLog;

class References {
 public:
  // The references in force.
  struct Current {
    std::int64_t dark_id = 0, reference_id = 0;
    double dark = 0, dark_spread = 0;  // detector units on the gain-1 scale (scaled by each reading's gain)
    int dark_repeats = 1;
    analysis::Reading reference;
  };

  References(const protocol::Rig& rig, Hardware& hardware, PointAcquisition& acquisition,
             const RunControl& control, daemon::Store& store, EventLog& events);

  void reset();  // a new run: no reference yet, no drift baseline
  // Measures and stores the dark and the incident reference; a drift beyond the plan's limit
  // since the run's first reference is a (non-retryable) device fault.
  drivers::Status measure(std::int64_t run_id, const daemon::Plan& plan);
  bool due(const daemon::Plan& plan) const;  // the plan's interval has passed
  bool due_after_next(const daemon::Plan& plan) const;  // ... will have passed after one more point
  void count_point() { ++measured_since_; }

  const Current& current() const { return current_; }
  // The read-noise model of every reading: the dark's spread as read noise; no flicker term
  // (flicker is in each reading's spread; the reduction takes the larger of spread and model).
  analysis::NoiseModel noise(const daemon::Plan& plan) const;

 private:
  const protocol::Rig& rig_;
  Hardware& hardware_;
  PointAcquisition& acquisition_;
  const RunControl& control_;
  daemon::Store& store_;
  EventLog& events_;
  Current current_;
  double first_reference_net_ = 0;  // the drift check's baseline
  int measured_since_ = 0;          // points since the last reference
};

}  // namespace gonio::goniod
